"""The whole stack in virtual time: ground station -> codec -> lossy link -> jitter buffer ->
onboard estimator + inner loop -> nonlinear plant -> emulated mocap -> ground station.

The same objects the daemons run (:class:`groundstation.node.StationNode`,
:class:`drone_emulator.drone.Drone`, :class:`drone_emulator.mocap.MocapEmulator`,
:class:`protocol.link.LinkModel`) are stepped by :class:`experiments.vtime.VirtualClock`:

- every T_s^i = 5 ms (priority 10): ``drone.tick(t)``, then the mocap emulator samples
  the true pose (frames arrive at the station ``latency`` after capture, direct path);
- every T_s^o = 30 ms (priority 30, phase ``station_phase``): ``station.tick(t)`` with the
  newest mocap frame; the command bytes go through the uplink :class:`LinkModel`, whose
  deliveries are scheduled as events at their arrival time (priority 5, so a packet that
  arrives at an inner-tick instant is in the jitter buffer before that tick runs).

Deterministic for a seed: all randomness comes from one ``numpy.random.SeedSequence``.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from drone_emulator.config import EmulatorConfig
from drone_emulator.drone import Drone
from drone_emulator.mocap import MocapEmulator
from experiments.metrics import AxisMetrics, axis_metrics
from experiments.variants import ATTITUDE_WEIGHT_SCALE, designs, get_variant
from experiments.vtime import VirtualClock, link_sender
from groundstation.config import DroneConfig, HealthConfig
from groundstation.node import StationNode
from groundstation.references import Scenario
from mambo import paper
from mambo.design.inner_lqr import InnerDesign
from mambo.design.outer_lqr import OuterDesign
from mambo.design.smith_predictor import FSPDesign
from protocol.link import LinkConfig, LinkModel
from protocol.messages import OperatorRequest, StationTelemetry

ESCAPE_RADIUS = 3.0
"""|x| or |y| beyond this (m) counts as escaping the OptiTrack volume (Sec. VI, Fig. 6)."""


@dataclass(frozen=True, slots=True)
class Case:
    """One run of the paper scenario."""

    delay: int = 4
    """n_tau: constant delay tau = n_tau T_s^o enforced by the jitter buffer."""
    compensation: str = "fsp"
    """``fsp`` or ``none``."""
    variant: str = "paper"
    """Design variant, see :mod:`experiments.variants`."""
    seed: int = 1
    t_end: float = paper.SCENARIO_END
    """Scenario time at which the run ends (s after take-off)."""
    link: str = "bluetooth"
    """Uplink profile of :class:`protocol.link.LinkConfig`."""
    link_overrides: tuple[tuple[str, float], ...] = ()
    """(field, value) pairs replacing fields of the link profile (e.g. loss)."""
    redundancy: int = 0
    """Commands repeated in each packet (RFC 2198 style)."""
    d_predictor: int | None = None
    """Delay the predictor is designed for (default: ``delay``), for mismatch studies."""
    mass_scale: float = 1.0
    inertia_scale: float = 1.0
    thrust_scale: float = 1.0
    wind: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Constant wind (m/s, world)."""
    gust: float = 0.0
    """Dryden gust intensity (m/s rms); 0 disables."""
    clock_offset: float = 3.7
    """Drone clock offset from the station clock (s)."""
    clock_drift: float = 1e-4
    """Drone clock drift (1e-4 = 100 ppm)."""
    compensate_floor: bool = True
    """Tell the jitter buffer the link's delay floor (``d_min``) so that the applied delay is
    exactly tau (otherwise it is tau + floor, ~15 ms on the bluetooth profile)."""
    tilt_max: float = 0.2
    """Station saturation of phi_r, theta_r (rad). Not a paper number; fixed here (not taken
    from the daemon's default) so that the experiment does not change when a deployment
    default does."""
    emulator: tuple[tuple[str, str, object], ...] = ()
    """Extra (section, key, value) overrides of the emulator configuration."""
    uio: bool = False
    """The station's unknown-input observer (``drones.<id>.uio``); also set by a
    ``<variant>+uio`` variant name."""
    detector: bool = False
    """The station's attack detector (``drones.<id>.detector``)."""
    on_attack: str = "alert"
    watermark: float = 0.0
    """Replay watermark std (rad), ``drones.<id>.watermark``."""
    attack: tuple[tuple[str, object], ...] = ()
    """An injected attack, :func:`experiments.attacks.make_attack` (e.g. ``(("kind", "bias"),
    ("t", 50.0), ("size", 0.05))``); times from take-off."""


@dataclass(slots=True)
class Trace:
    """Samples at the outer rate (lists of floats), time from take-off (s)."""

    t: list[float] = field(default_factory=list)
    x: list[float] = field(default_factory=list)
    y: list[float] = field(default_factory=list)
    z: list[float] = field(default_factory=list)
    x_ref: list[float] = field(default_factory=list)
    y_ref: list[float] = field(default_factory=list)
    x_pred: list[float] = field(default_factory=list)
    y_pred: list[float] = field(default_factory=list)
    phi_r: list[float] = field(default_factory=list)
    theta_r: list[float] = field(default_factory=list)
    tilt: list[float] = field(default_factory=list)


@dataclass(slots=True)
class Result:
    case: Case
    trace: Trace
    metrics_x: AxisMetrics
    metrics_y: AxisMetrics
    max_tilt_deg: float
    crashed: bool
    crash_time: float | None
    crash_reason: str
    stats: dict

    def summary(self) -> dict:
        """The ``--json`` contract of one case."""
        c, mx, my = self.case, self.metrics_x, self.metrics_y
        return {
            "delay": c.delay, "compensation": c.compensation, "variant": c.variant,
            "seed": c.seed,
            "iae_x": mx.iae, "iae_y": my.iae, "ise_x": mx.ise, "ise_y": my.ise,
            "overshoot_x_pct": mx.overshoot_pct, "overshoot_y_pct": my.overshoot_pct,
            "settling_x_s": mx.settling_s, "settling_y_s": my.settling_s,
            "ss_error_x": mx.ss_error, "ss_error_y": my.ss_error,
            "max_tilt_deg": self.max_tilt_deg,
            "crashed": self.crashed, "crash_time": self.crash_time,
            "crash_reason": self.crash_reason,
            "stats": self.stats,
        }


def emulator_config(case: Case) -> EmulatorConfig:
    """Emulator configuration of a case (validated by EmulatorConfig.from_dict)."""
    variant = get_variant(case.variant)
    data: dict[str, dict] = {
        "link": {"tau": case.delay * paper.T_s_o,
                 "grace": paper.T_s_o if case.delay == 0 else 0.0, "profile": "",
                 "d_min": link_floor(_link_config(case), COMMAND_BYTES + 7 * case.redundancy)
                 if case.compensate_floor else 0.0},
        "uncertainty": {"mass_scale": case.mass_scale, "inertia_scale": case.inertia_scale,
                        "thrust_scale": case.thrust_scale},
    }
    if variant.separated:
        data["inner"] = {"attitude_weight_scale": ATTITUDE_WEIGHT_SCALE}
    if case.wind != (0.0, 0.0, 0.0) or case.gust:
        data["wind"] = {"mean": list(case.wind), "gust_sigma": [case.gust, case.gust, case.gust / 2]}
    for sec, key, val in case.emulator:
        data.setdefault(sec, {})[key] = val
    return EmulatorConfig.from_dict(data)


COMMAND_BYTES = 28
"""Typical command packet on the wire (20 B payload + 8 B MAC, docs/protocol.md)."""


def _link_config(case: Case) -> LinkConfig:
    lc = LinkConfig.profile(case.link)
    if case.link_overrides:
        lc = lc.replace(**dict(case.link_overrides))
    return lc


def link_floor(lc: LinkConfig, payload_bytes: int) -> float:
    """Smallest one-way delay of a packet on an idle link (s): the jitter buffer's
    ``d_min``. Uniform jitter: delay - jitter; normal: delay - 3 sigma; Pareto: delay; plus
    the serialization time at the link rate."""
    if lc.jitter_dist == "uniform":
        base = lc.delay - lc.jitter
    elif lc.jitter_dist == "normal":
        base = lc.delay - 3.0 * lc.jitter
    else:
        base = lc.delay
    tx = (payload_bytes + lc.overhead_bytes) * 8.0 / lc.rate_bps if lc.rate_bps > 0 else 0.0
    return max(0.0, base) + tx


@functools.lru_cache(maxsize=64)
def _designs(variant: str, delay: int, compensation: str, d_predictor: int | None
             ) -> tuple[InnerDesign, OuterDesign, FSPDesign | None]:
    """:func:`experiments.variants.designs` of a case, cached per process (pure and read-only:
    the station copies the gains it uses; ~40 ms of LQR and predictor design per call, as
    much as ~6 % of a 45 s case)."""
    return designs(get_variant(variant), delay, compensation, d_predictor=d_predictor)


def _every(clock: VirtualClock, period: float, fn: Callable[[float], None], *, t0: float,
           priority: int) -> None:
    """``clock.every(period, fn, t0=t0, priority=priority)`` without its per-event
    :class:`mambo.schedule.DeadlineSchedule` wake-up (a virtual clock never misses a
    deadline): the same instants ``t0 + k period`` (the same float expression), the next one
    scheduled after ``fn`` returns, as ``every`` does, so ties break in the same order."""
    t0, period = float(t0), float(period)
    k = 0
    at = clock.at

    def tick(t: float) -> None:
        nonlocal k
        fn(t)
        k += 1
        at(t0 + k * period, tick, priority)

    at(t0, tick, priority)


def run_case(case: Case) -> Result:
    """Fly the Sec. VI scenario once through the whole stack in virtual time."""
    variant = get_variant(case.variant)
    inner, outer, fsp = _designs(case.variant, case.delay, case.compensation, case.d_predictor)
    ss = np.random.SeedSequence(case.seed)
    r_drone, r_link = (np.random.default_rng(s) for s in ss.spawn(2))
    cfg = emulator_config(case)
    drone = Drone(cfg, r_drone, clock_offset=case.clock_offset, clock_drift=case.clock_drift)
    mocap = MocapEmulator(cfg, r_drone.spawn(1)[0])
    link = LinkModel(_link_config(case), r_link)
    extra: dict[str, object] = {}
    if case.uio or variant.uio:
        extra = {"uio": True, "inner_attitude_weight_scale": ATTITUDE_WEIGHT_SCALE if variant.separated else 1.0}
    if case.detector:
        extra.update(detector=True, on_attack=case.on_attack, watermark=case.watermark,
                     inner_attitude_weight_scale=ATTITUDE_WEIGHT_SCALE if variant.separated else 1.0)
    scfg = DroneConfig(id=drone.id, n_tau=case.delay, fsp=case.compensation == "fsp",
                       tilt_max=case.tilt_max, **extra)
    node = StationNode(scfg, drone.key, outer, HealthConfig(), period=paper.T_s_o, fsp=fsp,
                       redundancy=case.redundancy, telemetry_every=0)
    attack = None
    watch = bool(case.detector or case.attack)
    if watch:
        from experiments.attacks import make_attack

        attack = make_attack(dict(case.attack), t_offset=0.5) if case.attack else None
        if node.station.detector is not None:  # the secret watermark, deterministic per seed
            node.station.detector.rng = np.random.default_rng(ss.spawn(3)[2])
    alarms: list[tuple[float, str]] = []
    dev = {"max": 0.0}

    clock = VirtualClock()
    tr = Trace()
    t_takeoff = 0.5
    t_stop = t_takeoff + case.t_end
    state = {"frame": None, "started": False}
    samples: list[tuple[float, tuple[float, ...], StationTelemetry]] = []
    """(time from take-off, true state, station telemetry) per station tick once started:
    the trace is built from them after the run (both are immutable)."""

    send = link_sender(clock, link, drone.receive_command)

    def downlink(t: float) -> None:  # drone telemetry, 50 Hz as the runtime publishes it
        node.on_telemetry(t, drone.telemetry(t))

    escape: list[bool] = []
    """Non-empty once the drone crashed or left the volume (checked after each inner tick,
    the only event that moves the plant; ``run_until`` stops after it)."""

    plant = drone.plant
    d_tick, m_sample, on_mocap = drone.tick, mocap.sample, node.on_mocap

    def drone_tick(t: float) -> None:
        d_tick(t)
        s = plant.state  # drone.true_state, drone.crashed: the plant's
        if plant.crashed or abs(s[0]) > ESCAPE_RADIUS or abs(s[1]) > ESCAPE_RADIUS:
            escape.append(True)
        f = m_sample(t, s)
        if f is None:
            return
        if attack is not None:
            for g in attack.mocap(t, f):
                on_mocap(t, g)
        else:
            on_mocap(t, f)
        state["frame"] = f

    def station_tick(t: float) -> None:
        if not state["started"] and t >= t_takeoff and state["frame"] is not None:
            node.apply_request(t, OperatorRequest(1, t, "takeoff", {}))
            node.apply_request(t, OperatorRequest(2, t, "scenario", {"name": "paper"}))
            state["started"] = True
        out = node.tick(t)
        data, tel = out.command, out.telemetry
        if watch:
            for ev in out.events:
                if type(ev).__name__ == "AttackDetected":
                    alarms.append((t - t_takeoff, ev.kind))  # type: ignore[union-attr]
            if attack is not None and t - t_takeoff >= attack.t and str(node.station.mode) in ("flight", "landing"):
                s = drone.true_state
                dev["max"] = max(dev["max"], math.hypot(s[0] - tel.x_ref, s[1] - tel.y_ref))
        extra_delay = attack.extra_delay(t) if attack is not None else 0.0
        if data is not None and extra_delay > 0.0:
            def late_send(tt: float, data: bytes = data) -> None:
                send(tt, data)
            clock.at(t + extra_delay, late_send, priority=6)
        elif data is not None:
            send(t, data)
        if state["started"]:
            samples.append((t - t_takeoff, drone.true_state, tel))

    clock.lane(paper.T_s_i, drone_tick, t0=0.0, priority=10)  # 60 % of the events, no heap
    _every(clock, paper.T_s_o, station_tick, t0=0.0011, priority=30)
    _every(clock, 0.02, downlink, t0=0.0012, priority=20)

    clock.run_until(t_stop, stop=escape.__len__)  # a C call per event (truthy once escaped)
    _fill_trace(tr, samples)
    s = drone.true_state
    crashed = drone.crashed or abs(s[0]) > ESCAPE_RADIUS or abs(s[1]) > ESCAPE_RADIUS
    crash_time = None
    reason = ""
    if crashed:
        ct = drone.crash_time if drone.crashed else clock.now
        crash_time = (ct if ct is not None else clock.now) - t_takeoff
        reason = drone.plant.crash_reason if drone.crashed else "escaped the mocap volume"
        # hold the last sample to the end so metrics integrate the failure
        _extend_after_crash(tr, case.t_end)
    mx = axis_metrics(tr.t, tr.x, tr.x_ref)
    my = axis_metrics(tr.t, tr.y, tr.y_ref)
    stats = {"jitter_buffer": drone.jitter.stats.as_dict(), "link": link.stats.as_dict(),
             "codec": drone.codec.stats.as_dict(), "drone_rejected": drone.rejected}
    if watch:
        det = node.station.detector
        stats["attack"] = {"alarms": alarms, "max_deviation": dev["max"],
                           "station_mode": str(node.station.mode), "drone_mode": str(drone.mode),
                           "max_chi2": det.max_chi2 if det else None, "max_z": det.max_z if det else None}
        if det is not None:
            stats["attack"].update(det.stats())
    return Result(case, tr, mx, my, max(tr.tilt) if tr.tilt else 0.0, crashed, crash_time,
                  reason, _jsonable(stats))


def _fill_trace(tr: Trace, samples: list[tuple[float, tuple[float, ...], StationTelemetry]]) -> None:
    cos, acos, degrees = math.cos, math.acos, math.degrees
    for t, s, tel in samples:
        tr.t.append(t)
        tr.x.append(s[0])
        tr.y.append(s[1])
        tr.z.append(s[2])
        tr.x_ref.append(tel.x_ref)
        tr.y_ref.append(tel.y_ref)
        tr.x_pred.append(tel.x_pred)
        tr.y_pred.append(tel.y_pred)
        tr.phi_r.append(tel.phi_r)
        tr.theta_r.append(tel.theta_r)
        tr.tilt.append(degrees(acos(max(-1.0, min(1.0, cos(s[3]) * cos(s[4]))))))


def _extend_after_crash(tr: Trace, t_end: float) -> None:
    if not tr.t:
        return
    dt = paper.T_s_o
    refs = _scenario_refs()
    while tr.t[-1] < t_end - 1e-9:
        t = tr.t[-1] + dt
        tr.t.append(t)
        xr, yr = refs(t)
        tr.x_ref.append(xr)
        tr.y_ref.append(yr)
        for name in ("x", "y", "z", "x_pred", "y_pred", "phi_r", "theta_r", "tilt"):
            lst = getattr(tr, name)
            lst.append(lst[-1])


def _scenario_refs():
    sc = Scenario.paper()

    def at(t: float) -> tuple[float, float]:
        x, y, _ = sc.at(t)
        return x, y

    return at


def _jsonable(o):
    if isinstance(o, dict):
        return {str(k): _jsonable(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_jsonable(v) for v in o]
    if isinstance(o, float) and not math.isfinite(o):
        return None
    return o

