"""Ground-station configuration: one TOML file, one ``[drones.<id>]`` section per drone.

Typed models on :mod:`mambo.settings` (pydantic v2), validated on construction (from a file
or from Python) and by :meth:`~mambo.settings.Settings.replace`: an unknown key, a wrong type
or an impossible value raises :class:`mambo.errors.ConfigError`, one line naming the dotted
key, the value and what was expected (``drones.1.tilt_max: 5 is out of range: expected an
angle in rad in (0, 0.5]``); docs/configuration.md lists the messages. Defaults fly a single
drone with id ``1`` from emulated mocap over zenoh, listening on ``tcp/127.0.0.1:7447``
(``groundstation/defaults.toml``, shipped with the package; ``deploy/groundstation.toml`` is
the documented example; ``docs/groundstation.md``).

Units: SI (m, s, rad, Hz); ``*_ms`` keys are milliseconds. A quantity may also be written as
a string with a unit (``period = "30 ms"``, ``tilt_max = "5 deg"``).
"""

from __future__ import annotations

import importlib.resources
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Annotated, Literal, get_args

from pydantic import BeforeValidator, Field, model_validator

from mambo import paper
from mambo.errors import ConfigError
from mambo.rt import RealtimeConfig
from mambo.settings import (
    Expect,
    Hertz,
    Meters,
    MetersPerSecond,
    Milliseconds,
    Period,
    Radians,
    Ratio,
    Seconds,
    Settings,
    Tuple,
    invalid,
    kind_of,
    load_toml,
    show,
    unknown_key,
)
from protocol import auth_keys as _auth_keys
from protocol.auth import ANGLE_MAX
from protocol.ids import DroneId, HexKey

DEFAULT_LISTEN: tuple[str, ...] = ("tcp/127.0.0.1:7447",)
"""Default zenoh listen endpoint of ``groundstation run``: the CLI and user scripts connect here."""

def _redundancy(v: object) -> int | str:
    """``redundancy``: an int in 0..8 or "auto"."""
    if v == "auto" or (type(v) is int and 0 <= v <= 8):
        return v
    raise ValueError("not a redundancy")


MocapBackend = Literal["zenoh", "natnet"]
ZenohMode = Literal["peer", "client"]
FspModel = Literal["double_integrator", "inner_loop"]
OnAttack = Literal["drop", "hold", "alert"]
MOCAP_BACKENDS: tuple[str, ...] = get_args(MocapBackend)
FSP_MODELS: tuple[str, ...] = get_args(FspModel)

DEFAULTS_RESOURCE = "defaults.toml"
"""The packaged defaults (``groundstation/defaults.toml``), read by :func:`load` without a path."""


def _endpoints(v: object) -> object:
    """One endpoint string or a list of them."""
    if isinstance(v, str):
        return (v,)
    return tuple(v) if isinstance(v, list) else v


Endpoints = Annotated[
    tuple[str, ...],
    BeforeValidator(_endpoints),
    Expect('a list of zenoh endpoints like "tcp/127.0.0.1:7447"'),
]
Range = Annotated[tuple[Meters, Meters], Tuple, Expect("[min, max] in m")]


class Volume(Settings):
    """Axis-aligned flight volume (m) in the world frame; go-to targets must lie inside."""

    x: Range = (-2.0, 2.0)
    y: Range = (-2.0, 2.0)
    z: Range = (0.2, 2.0)

    @model_validator(mode="after")
    def _ordered(self) -> Volume:
        for name, (lo, hi) in (("x", self.x), ("y", self.y), ("z", self.z)):
            if not lo < hi:
                raise invalid("is out of range", field=name, value=[lo, hi],
                              expected="[min, max] in m with min < max")
        return self

    def contains(self, x: float, y: float, z: float) -> bool:
        return (
            self.x[0] <= x <= self.x[1]
            and self.y[0] <= y <= self.y[1]
            and self.z[0] <= z <= self.z[1]
        )

    def why_outside(self, x: float, y: float, z: float) -> str | None:
        for name, v, (lo, hi) in (("x", x, self.x), ("y", y, self.y), ("z", z, self.z)):
            if not (lo <= v <= hi):
                return f"{name}={v:g} m is outside the flight volume [{lo:g}, {hi:g}] m"
        return None


class DroneConfig(Settings):
    """Per-drone settings (section ``[drones.<id>]``; the id is the section name)."""

    id: DroneId = "1"
    mocap: MocapBackend = "zenoh"
    """Mocap backend: ``"zenoh"`` (emulated frames on KeySpace.mocap) or ``"natnet"``."""
    natnet_host: str = "127.0.0.1"
    """NatNet server address (``mocap = "natnet"``), an IP address."""
    natnet_port: Annotated[int, Field(ge=1, le=65535), Expect("a port number")] = 1510
    """NatNet command port of the server."""
    natnet_up: Literal["y", "z"] = "z"
    """Up axis of the NatNet stream: ``"z"`` (emulator, Motive z-up) or ``"y"`` (Motive default)."""
    natnet_interface: str = ""
    """Local address the NatNet client binds to and joins multicast on; empty: the address
    the OS uses to reach ``natnet_host`` (never 0.0.0.0: frames from other sources and
    networks are not accepted)."""
    rigid_body: str = ""
    """NatNet rigid-body name; empty = the drone id."""
    key: HexKey = ""
    """Per-drone authentication key, hex (never logged). Empty: ``key_file``, then the
    environment (``MAMBO_DRONE_KEY_<ID>``, ``MAMBO_DRONE_KEY``), see :func:`resolve_key`."""
    key_file: str = ""
    """File holding the hex key (alternative to ``key``); relative to the config file."""
    n_tau: Annotated[int, Field(ge=0, le=100)] = 4
    """Constant delay tau = n_tau * T_s^o enforced by the drone's jitter buffer (Sec. III);
    must match the drone (the emulator's default tau = 0.12 s is n_tau = 4, the paper's
    first delay case)."""
    redundancy: Annotated[int | str, BeforeValidator(_redundancy), Expect("0..8 past commands per packet or \"auto\"")] = "auto"
    """Past commands repeated in each command packet (RFC 2198 style, +6-7 B each: 28 B
    with none, 42 B with 2), so that one lost packet costs nothing. ``"auto"``: 2 until the
    drone reports its loss, then the smallest k with p^(k+1) <= 1e-3 for the measured loss
    rate p, from 1 to min(n_tau, 4) (only copies that still arrive before their play-out
    time help)."""
    fsp: bool | None = None
    """Filtered Smith predictor on/off; default: on when n_tau > 0."""
    alpha: Annotated[float, Field(gt=0.0, lt=1.0), Expect("a filter pole")] | None = None
    """FSP filter pole alpha in (0, 1); default: the paper's value for n_tau (Sec. VI) or 0.8."""
    fsp_model: FspModel = "double_integrator"
    """Nominal model of the Smith predictor: ``"double_integrator"`` (eq. (11), the paper) or
    ``"inner_loop"`` (the closed inner attitude loop times the double integrator, per channel,
    :func:`mambo.design.smith_predictor.nominal_from_inner`)."""
    inner_attitude_weight_scale: Annotated[Ratio, Field(gt=0.0, le=1e6)] = 1.0
    """For ``fsp_model = "inner_loop"``: the multiplier of Q_i(phi), Q_i(theta) of the drone's
    inner LQR; must match the emulator's ``inner.attitude_weight_scale``."""
    uio: bool = False
    """Unknown-input observer: estimate the unknown horizontal acceleration (wind, drag,
    thrust/mass error) from mocap and the commands sent, through the delay, and cancel it in
    the outer loop (:mod:`mambo.design.uio`, docs/resilience.md). Uses the drone's inner
    loop as ``inner_attitude_weight_scale`` describes it."""
    detector: bool = False
    """Attack detector on the mocap stream and the command link
    (:mod:`groundstation.detector`, docs/resilience.md)."""
    on_attack: OnAttack = "alert"
    """Response to a detected attack: ``"drop"`` ignore the suspect mocap frames (the
    staleness tiers then hold, level and land), ``"hold"`` level hover and land on the
    drone's own estimate, ``"alert"`` report only."""
    watermark: Annotated[Radians, Field(ge=0.0, le=0.05)] = 0.0
    """Standard deviation (rad) of the secret zero-mean watermark added to phi_r, theta_r
    for replay detection (needs ``detector``); 0: off."""
    tilt_max: Annotated[Radians, Field(gt=0.0, le=ANGLE_MAX)] = 0.1
    """Saturation of phi_r and theta_r (rad), at most the wire limit protocol.auth.ANGLE_MAX
    (0.5 rad); anti-windup engages here. 0.1 rad (5.7 deg,
    ~1 m/s^2) tracks the paper scenario best on the emulator (virtual-time harness, n_tau =
    0/4/8: overshoot 6/7/35 % vs 13/20/75 % at 0.2 rad); see docs/groundstation.md."""
    z_r: Annotated[Meters, Field(gt=0.0, le=10.0)] = paper.z_r
    """Altitude reference sent with every command (m, Remark 1); inside the volume's z range."""
    volume: Volume = Field(default_factory=Volume)
    """Flight volume (m): go-to targets outside are refused."""
    scenario: str = "paper"
    """Scenario run by ``groundstation scenario`` without a name: ``paper`` or a CSV/TOML path."""
    fresh_max: Annotated[Seconds, Field(gt=0.0, le=10.0)] = 0.1
    """Mocap counts as fresh when its newest good frame is younger than this (s); take-off needs it."""
    stale_hold: Annotated[Seconds, Field(gt=0.0, le=60.0)] = 0.25
    """Up to this age (s) of the last good frame, the outer loop holds the last good estimate."""
    stale_land: Annotated[Seconds, Field(gt=0.0, le=600.0)] = 1.5
    """Beyond stale_hold the station commands a level hover; beyond this age (s) it lands."""
    gate_speed: Annotated[MetersPerSecond, Field(gt=0.0, le=100.0)] = 4.0
    """Velocity gate (m/s): a frame implying a faster move from the last good one is rejected."""
    gate_margin: Annotated[Meters, Field(ge=0.0, le=10.0)] = 0.03
    """Position tolerance added to the gate (m): noise and latency jitter."""
    relock_frames: Annotated[int, Field(ge=2, le=100000)] = 15
    """Consecutive mutually consistent rejected frames after which the gate re-locks on them."""
    drone_timeout: Annotated[Seconds, Field(gt=0.0, le=60.0)] = 1.0
    """Time (s) an operator request forwarded to the drone may take."""
    drone_silent: Annotated[Seconds, Field(ge=0.2, le=60.0)] = 2.0
    """Drone telemetry silent this long (s) while taking off or flying: the station lands the
    drone through the protocol (and says so); its own watchdog lands it if commands stop."""

    @model_validator(mode="after")
    def _consistent(self) -> DroneConfig:
        lo, hi = self.volume.z
        if not lo <= self.z_r <= hi:
            raise invalid("is out of range", field="z_r", value=self.z_r,
                          expected=f"an altitude in m in the flight volume's z range [{lo:g}, {hi:g}]")
        if not self.stale_hold < self.stale_land:
            raise invalid("is out of range", field="stale_land", value=self.stale_land,
                          expected=f"a time in seconds > stale_hold = {self.stale_hold:g}")
        return self


class HealthConfig(Settings):
    """Thresholds of the health monitor (section ``[health]``)."""

    window: Annotated[Seconds, Field(gt=0.0, le=600.0)] = 2.0
    """Sliding window (s) for rates."""
    mocap_rate_min: Annotated[Hertz, Field(ge=0.0, le=10000.0)] = 60.0
    """Mocap frame rate band (Hz): warn outside [min, max]."""
    mocap_rate_max: Annotated[Hertz, Field(gt=0.0, le=10000.0)] = 400.0
    latency_max_ms: Annotated[Milliseconds, Field(gt=0.0, le=60000.0)] = 100.0
    """Warn when the command latency reported by the drone exceeds this (ms)."""
    loss_max: Annotated[Ratio, Field(gt=0.0, le=1.0)] = 0.2
    """Warn when the command loss rate reported by the drone exceeds this (0..1)."""
    late_max_ms: Annotated[Milliseconds, Field(gt=0.0, le=60000.0)] = 5.0
    """Warn when a tick wakes later than this (ms)."""
    warn_interval: Annotated[Seconds, Field(gt=0.0, le=3600.0)] = 5.0
    """Minimum time (s) between two log lines of the same warning."""
    tau_tolerance_ms: Annotated[Milliseconds, Field(gt=0.0, le=60000.0)] = 15.0
    """Warn when the drone's delay tau, inferred from its applied-delay statistics, differs
    from the station's n_tau * T_s^o by more than this (ms), in either direction (a tau
    reported explicitly by the drone must match to 1 ms)."""

    @model_validator(mode="after")
    def _band(self) -> HealthConfig:
        if not self.mocap_rate_min < self.mocap_rate_max:
            raise invalid("is out of range", field="mocap_rate_min", value=self.mocap_rate_min,
                          expected=f"a rate in Hz in [0, mocap_rate_max = {self.mocap_rate_max:g})")
        return self


def _drone_sections(v: object) -> object:
    """The id of a ``[drones.<id>]`` section is its name."""
    if isinstance(v, Mapping):
        return {k: ({"id": k, **s} if isinstance(s, Mapping) and "id" not in s else s)
                for k, s in v.items()}
    return v


def _one_drone() -> dict[str, DroneConfig]:
    return {"1": DroneConfig()}


class StationConfig(Settings):
    """Top level: ``[station]`` (the fields up to ``shutdown_timeout``), ``[health]``,
    ``[drones.<id>]``."""

    toml_prefix = "station"
    toml_tables = ("health", "drones", "realtime")
    hidden_keys = ("health", "drones", "realtime")

    listen: Endpoints = DEFAULT_LISTEN
    connect: Endpoints = ()
    zenoh_mode: ZenohMode = "peer"
    """zenoh session mode: ``"peer"`` (the CLI, the emulator and scripts connect to the
    ``listen`` endpoint) or ``"client"`` (behind a zenoh router, ``groundstation router``:
    ``connect`` = the router's endpoint, ``listen = []``; the CLI then connects to the router
    too). docs/protocol.md "Deployment"."""
    zenoh_config: str = ""
    """A zenoh json5 configuration file (e.g. TLS: the CA, certificates) under the keys
    above (``listen``/``connect`` when non-empty and ``zenoh_mode`` win); relative to this
    file; used by the daemon and the CLI. Empty: none."""
    period: Annotated[Period, Field(ge=0.001, le=1.0)] = paper.T_s_o
    """Outer-loop period (s), T_s^o = 30 ms."""
    spin: Annotated[Seconds, Field(ge=0.0, lt=1.0)] = 0.0015
    """Wake up this long (s) before each deadline and spin with sleep(0) for precision;
    below ``period``."""
    spin_yield: bool = True
    """During the spin, yield the GIL with ``time.sleep(0)`` (default; zenoh threads keep
    running). ``false`` busy-spins: tick lateness p99 0.18 ms instead of ~1.1 ms on a 2-core
    PC (bench/bench_loop_timing.py --no-yield), at the cost of one core for ``spin`` s per tick."""
    record: bool = False
    """Write every telemetry sample to MCAP (groundstation.recording)."""
    record_path: str = "recordings/groundstation-%Y%m%dT%H%M%S.mcap"
    """MCAP path; strftime patterns expanded at start."""
    foxglove_port: Annotated[int, Field(ge=0, le=65535)] = 0
    """Serve live telemetry to Foxglove / Lichtblick on this WebSocket port
    (:mod:`groundstation.foxglove_live`; the recording's channels); 0: off."""
    foxglove_host: str = "127.0.0.1"
    """Interface of the Foxglove server (viewers are not authenticated: loopback unless the
    lab network is trusted)."""
    command_udp: str = "auto"
    """UDP port (``host:port``) the commands go out of as datagrams to the drones that said
    hello there (:mod:`protocol.command_udp`); ``"auto"``: the host of the first ``listen``
    endpoint, its port + 1 (7448 by default); ``""``: commands over zenoh only. A drone
    without a fresh hello gets its commands over zenoh."""
    scenario_dir: str = ""
    """Directory of the scenario files an operator may name (``groundstation scenario NAME``
    plays ``NAME.toml`` / ``NAME.csv`` from here; relative to the config file). Empty: only
    the built-in ``paper`` and scenarios whose points travel in the request."""
    telemetry_every: Annotated[int, Field(ge=1, le=100000)] = 1
    """Publish station telemetry every N ticks."""
    log_format: Literal["text", "json"] = "text"
    """Structured logs: ``text`` (key=value) or ``json``."""
    status_every: Annotated[Seconds, Field(ge=0.0, le=3600.0)] = 10.0
    """Period (s) of the periodic status log line (0 disables)."""
    shutdown_timeout: Annotated[Seconds, Field(gt=0.0, le=600.0)] = 8.0
    """On SIGINT/SIGTERM, keep ticking this long (s) for flying drones to land (the systemd
    unit allows 10 s)."""
    batch_commands: bool = True
    """Send the commands of one tick for the members of one emulator fleet as one sample on
    ``<prefix>/fleet/<fleet>/cmd`` (each still sealed with its own drone's key; docs/protocol.md
    2b); false: every command on its drone's own key."""
    mirror: bool = True
    """Publish every drone's control state (integrators, predictor, references, mode, seq,
    epoch) each tick on ``<prefix>/<id>/station/state``, sealed with the drone key (key domain
    ``mambo-gsst-v1``), for a standby station (``groundstation run --standby``,
    :mod:`groundstation.standby`)."""
    takeover_after: Annotated[Seconds, Field(ge=0.03, le=0.4)] = 0.1
    """A standby takes over once the active station's state samples have been missing this
    long (s); below the drone's 0.5 s command watchdog."""
    min_separation: Annotated[Meters, Field(ge=0.0, le=10.0)] = 0.3
    """Separation guard of a fleet (m): two flying drones predicted to come closer than this
    within 1 s (each along its own reference, offset by how far and how fast it is leaving
    it) both hold where they are; a go-to, scenario or formation whose path comes closer
    than this plus ``plan_margin`` to another drone's is refused
    (:mod:`groundstation.formation`). 0 disables."""
    plan_margin: Annotated[Meters, Field(ge=0.0, le=10.0)] = 0.1
    """Room (m) a plan must leave above ``min_separation`` for tracking error: plans are
    checked for ``min_separation + plan_margin``, the measured guard holds at
    ``min_separation``."""
    health: HealthConfig = Field(default_factory=HealthConfig)
    realtime: RealtimeConfig = Field(default_factory=RealtimeConfig)
    """``[realtime]``: real-time scheduling of ``groundstation run`` (:mod:`mambo.rt`)."""
    drones: Annotated[
        dict[DroneId, DroneConfig],
        BeforeValidator(_drone_sections),
        Expect("a table of [drones.<id>] sections"),
    ] = Field(default_factory=_one_drone)

    @model_validator(mode="after")
    def _consistent(self) -> StationConfig:
        if not self.spin < self.period:
            raise invalid("is out of range", field="spin", value=self.spin,
                          expected=f"a time in seconds in [0, period = {self.period:g})")
        if not self.drones:
            raise invalid("is empty", field="drones", value={},
                          expected="at least one [drones.<id>] section")
        for did, d in self.drones.items():
            if d.id != did:
                raise invalid("is not allowed", field=("drones", did, "id"), value=d.id,
                              expected=f"the section name {show(did)}")
        return self

    @classmethod
    def from_toml(cls, path: str | Path) -> StationConfig:
        """Read a TOML file; ``key_file`` paths are relative to it."""
        p = Path(path)
        return cls.from_dict(load_toml(p), base=p.parent)

    @classmethod
    def from_dict(cls, data: Mapping[str, object], *, base: Path | None = None) -> StationConfig:
        """Build from the tables of a file (``station``, ``health``, ``drones``)."""
        if not isinstance(data, Mapping):
            raise ConfigError("<root>", f"{show(data)} is {kind_of(data)}: expected a table")
        for k in data:
            if k not in ("station", "health", "drones", "realtime"):
                raise unknown_key(str(k), str(k), ("station", "health", "drones", "realtime"))
        st = data.get("station", {})
        if not isinstance(st, Mapping):
            raise ConfigError("station", f"{show(st)} is {kind_of(st)}: expected a table")
        station_keys = [n for n in cls.model_fields if n not in cls.toml_tables]
        for k in st:
            if k in cls.toml_tables:
                raise unknown_key(f"station.{k}", str(k), station_keys)
        kw: dict[str, object] = dict(st)
        for rel in ("scenario_dir", "zenoh_config"):
            sd = kw.get(rel)
            if base is not None and isinstance(sd, str) and sd and not Path(sd).is_absolute():
                kw[rel] = str(base / sd)
        if "health" in data:
            kw["health"] = data["health"]
        if "realtime" in data:
            kw["realtime"] = data["realtime"]
        if "drones" in data:
            kw["drones"] = _relative_key_files(data["drones"], base)
        return cls.from_mapping(kw)

    def with_endpoints(
        self, listen: list[str] | None = None, connect: list[str] | None = None
    ) -> StationConfig:
        """Override the zenoh endpoints from the command line (``--listen``/``--connect``)."""
        cfg = self
        if listen:
            cfg = cfg.replace(listen=tuple(listen))
        if connect:
            cfg = cfg.replace(connect=tuple(connect))
        return cfg

    def with_session(self, mode: str | None = None, config_file: str | Path | None = None) -> StationConfig:
        """Override the zenoh session settings from the command line (``--mode``,
        ``--zenoh-config``)."""
        cfg = self
        if mode:
            cfg = cfg.replace(zenoh_mode=mode)
        if config_file:
            cfg = cfg.replace(zenoh_config=str(Path(config_file).resolve()))
        return cfg

    def fsp_params(self, drone_id: str) -> tuple[int, float] | None:
        """(d, alpha) of the filtered Smith predictor for a drone, or None when off."""
        return fsp_params(self.drones[drone_id])


def _relative_key_files(drones: object, base: Path | None) -> object:
    """``key_file`` of each drone section relative to the config file's directory."""
    if base is None or not isinstance(drones, Mapping):
        return drones
    out: dict[object, object] = {}
    for did, sec in drones.items():
        kf = sec.get("key_file") if isinstance(sec, Mapping) else None
        if isinstance(kf, str) and kf and not Path(kf).is_absolute():
            sec = {**sec, "key_file": str(base / kf)}
        out[did] = sec
    return out


def fsp_params(d: DroneConfig) -> tuple[int, float] | None:
    """(d, alpha) of the filtered Smith predictor of a drone, or None when off: on when
    ``fsp`` (default: n_tau > 0) and n_tau > 0; alpha from the config, else the paper's
    value for n_tau (Sec. VI), else 0.8. The one place this default is decided."""
    on = d.fsp if d.fsp is not None else d.n_tau > 0
    if not on or d.n_tau == 0:
        return None
    if d.alpha is not None:
        return d.n_tau, d.alpha
    for n, alpha, _a in paper.FSP_PAPER:
        if n == d.n_tau:
            return n, alpha
    return d.n_tau, 0.8


def client_endpoints(cfg: StationConfig) -> list[str]:
    """Where a client on this host (the CLI) connects: the station's listen endpoints, with
    the wildcard addresses 0.0.0.0 / [::] replaced by loopback; in ``zenoh_mode = "client"``
    (behind a router) the station's ``connect`` endpoints, the router."""
    if cfg.zenoh_mode == "client":
        return list(cfg.connect)
    out = []
    for ep in cfg.listen:
        ep = ep.replace("/0.0.0.0:", "/127.0.0.1:").replace("/[::]:", "/[::1]:")
        out.append(ep)
    return out


def default_key_file(drone_id: str, env: dict[str, str] | None = None) -> Path:
    """``$MAMBO_KEY_DIR/drone-<id>.key`` (see :mod:`protocol.auth_keys`)."""
    return _auth_keys.default_key_file(drone_id, env)


def resolve_key(d: DroneConfig, env: dict[str, str] | None = None, *, create: bool = False) -> bytes:
    """The drone's authentication key by the one rule of :mod:`protocol.auth_keys` (shared
    with the drone emulator): ``key``, ``key_file``, ``MAMBO_DRONE_KEY_<ID>`` /
    ``MAMBO_DRONE_KEY``, the per-user key file (generated when ``create``: the daemon creates
    it, the CLI on the same machine reads it). The key is never logged."""
    return _auth_keys.resolve_drone_key(d.id, key=d.key, key_file=d.key_file,
                                        prefix=f"drones.{d.id}", env=env, create=create)


def defaults() -> StationConfig:
    """The packaged defaults, ``groundstation/defaults.toml`` (equal to ``StationConfig()``)."""
    text = importlib.resources.files("groundstation").joinpath(DEFAULTS_RESOURCE).read_text("utf-8")
    return StationConfig.from_dict(tomllib.loads(text))


def load(path: str | Path | None) -> StationConfig:
    """The configuration from ``path``, or the packaged defaults (drone ``1``) when None."""
    if path is None:
        return defaults()
    return StationConfig.from_toml(path)
