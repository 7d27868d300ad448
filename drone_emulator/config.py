"""Configuration of the drone emulator: typed, frozen models loaded from TOML.

Built on :mod:`mambo.settings` (pydantic v2), like the ground station's configuration. Every
quantity has a documented SI unit (in the field's docstring and in
``drone_emulator/defaults.toml``). In a TOML file a value may be written

- as a bare number, meaning the documented unit (``t_level = 0.5`` is 0.5 s), or
- as a string with a unit, ``t_level = "500 ms"``, ``crash_tilt = "60 deg"``,
  ``rate = "120 Hz"``, ``m = "63 g"``, ``outlier_prob = "2 %"``; a unit of the wrong kind
  (``t_level = "5 m"``) is an error.

Unknown keys, wrong types (``true`` for a number, ``4.5`` for an integer), wrong units and
impossible values (negative mass, rate 0, a probability above 1, ...) raise
:class:`mambo.errors.ConfigError`, one line naming the dotted key, the value and what was
expected (``sensors.ultrasound.rate: 0 is out of range: expected a rate in Hz in (0, 200]``);
also when a model is constructed in Python (``ModesSection(t_level=500)``) or copied with
:meth:`~mambo.settings.Settings.replace`. Plausibility ranges also catch the common unit slip
of a bare number in the wrong unit (``t_level = 500`` meant as ms is outside the allowed
0 < t_level <= 60 s, and the message asks ``did you mean "500 ms"?``).

:meth:`EmulatorConfig.from_toml` / :meth:`EmulatorConfig.from_dict` are the entry points;
``EmulatorConfig()`` is the documented default, identical to the packaged
``drone_emulator/defaults.toml`` (:func:`defaults`, what ``drone-emulator run`` uses without
``--config``) and to the example ``deploy/emulator.toml``.
"""

from __future__ import annotations

import importlib.resources
import math
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Annotated, Literal

from pydantic import BeforeValidator, Field, field_validator, model_validator

from mambo import paper
from mambo.rt import RealtimeConfig
from mambo.settings import (
    UNITS,
    Celsius,
    Expect,
    Hertz,
    Kilograms,
    Meters,
    MetersPerSecond,
    MetersPerSecond2,
    Period,
    Radians,
    RadiansPerSecond,
    Ratio,
    Seconds,
    Section,
    Settings,
    Tuple,
    Unit,
    invalid,
    load_toml,
    one_of,
    parse_quantity,
)
from mambo.vehicle.params import VehicleParams
from protocol.ids import DroneId, HexKey

_DEG = math.pi / 180.0

DragCoefficient = Annotated[float, Unit("N s/m")]
DriftPerDegree = Annotated[float, Unit("rad/s/degC")]
GyroWalk = Annotated[float, Unit("rad/s/sqrt(s)")]
Walk = Annotated[float, Unit("m/sqrt(s)")]
Newtons = Annotated[float, Unit("N")]
Inertia = Annotated[float, Expect("an inertia in kg m^2")]

_Range = Annotated[tuple[Meters, Meters], Tuple, Expect("[min, max] in m")]
_Wind = Annotated[MetersPerSecond, Field(ge=-10.0, le=10.0)]
_Gust = Annotated[MetersPerSecond, Field(ge=0.0, le=10.0)]
_AccelBias = Annotated[MetersPerSecond2, Field(ge=-5.0, le=5.0)]
_Drift = Annotated[DriftPerDegree, Field(ge=-0.1, le=0.1)]


def _endpoints(v: object) -> object:
    if isinstance(v, str):
        return (v,)
    return tuple(v) if isinstance(v, list) else v


_Endpoints = Annotated[
    tuple[str, ...],
    BeforeValidator(_endpoints),
    Expect('a list of zenoh endpoints like "tcp/127.0.0.1:7447"'),
]

DEFAULTS_RESOURCE = "defaults.toml"
"""The packaged defaults (``drone_emulator/defaults.toml``)."""


# --- sections --------------------------------------------------------------------------------
class DroneSection(Settings):
    id: DroneId = "1"
    """Drone id used in the key space (``mambo/<id>/...``) and in telemetry
    (:data:`protocol.ids.DroneId`: 1 to 32 of A-Z a-z 0-9 _ -)."""
    key: HexKey = ""
    """Per-drone authentication key, hex. Empty: read ``key_file`` or the environment
    variable ``MAMBO_DRONE_KEY`` (never commit a key)."""
    key_file: str = ""
    """File holding the hex key (alternative to ``key``)."""


class UncertaintySection(Settings):
    """Model uncertainty: the true plant differs from the nominal model used by the design."""

    mass_scale: Annotated[Ratio, Field(gt=0.2, le=5.0)] = 1.0
    """True mass = nominal m * mass_scale."""
    inertia_scale: Annotated[Ratio, Field(gt=0.2, le=5.0)] = 1.0
    """True I_x, I_y, I_z = nominal * inertia_scale."""
    thrust_scale: Annotated[Ratio, Field(gt=0.2, le=5.0)] = 1.0
    """True rotor thrust = commanded thrust * thrust_scale (also scales T_max)."""


class PlantSection(Settings):
    dt: Annotated[Seconds, Field(gt=0.0, le=0.001)] = 0.001
    """Maximum RK4 sub-step (s); the plant is advanced to every tick time in steps <= dt."""
    drag_z: Annotated[DragCoefficient, Field(ge=0.0, le=1.0)] = 0.01
    """Linear vertical (body z) drag coefficient; horizontal drag is ``vehicle.drag``."""
    crash_speed: Annotated[MetersPerSecond, Field(gt=0.0, le=20.0)] = 2.0
    """Ground impact faster than this is a crash (about a 20 cm free fall)."""
    crash_tilt: Annotated[Radians, Field(gt=0.0, le=math.pi)] = 60 * _DEG
    """|roll| or |pitch| beyond this is a crash (loss of control)."""
    x_range: _Range = (-4.0, 4.0)
    """Flight volume along x (m); leaving it is a crash ("escaped the cameras")."""
    y_range: _Range = (-4.0, 4.0)
    z_max: Annotated[Meters, Field(gt=0.0, le=100.0)] = 3.0
    x0: Annotated[Meters, Field(ge=-100.0, le=100.0)] = 0.0
    """Initial position on the ground (m)."""
    y0: Annotated[Meters, Field(ge=-100.0, le=100.0)] = 0.0
    psi0: Annotated[Radians, Field(ge=-math.pi, le=math.pi)] = 0.0
    """Initial yaw (rad)."""
    z0: Annotated[Meters, Field(ge=0.0, le=100.0)] = 0.0
    """Initial height (m). 0: on the ground, idle. > 0: start *airborne in hover*: mode
    ``flight``, armed, z_r = z0, rotors at hover thrust, filter at the true initial state
    (no gyro ground calibration: the power-on residual biases remain)."""

    @model_validator(mode="after")
    def _volume(self) -> PlantSection:
        for name, (lo, hi) in (("x_range", self.x_range), ("y_range", self.y_range)):
            if not lo < hi:
                raise invalid("is out of range", field=name, value=[lo, hi],
                              expected="[min, max] in m with min < max")
        for name, v, (lo, hi) in (("x0", self.x0, self.x_range), ("y0", self.y0, self.y_range)):
            if not lo < v < hi:
                raise invalid("is out of range", field=name, value=v,
                              expected=f"an initial position in m inside the flight volume ({lo:g}, {hi:g})")
        if not self.z0 < self.z_max:
            raise invalid("is out of range", field="z0", value=self.z0,
                          expected=f"an initial height in m in [0, z_max = {self.z_max:g})")
        return self


class WindSection(Settings):
    """Constant wind plus first-order Dryden gusts (per axis, world frame)."""

    mean: Annotated[tuple[_Wind, _Wind, _Wind], Tuple] = (0.0, 0.0, 0.0)
    """Constant wind velocity (m/s), world frame."""
    gust_sigma: Annotated[tuple[_Gust, _Gust, _Gust], Tuple] = (0.0, 0.0, 0.0)
    """RMS gust velocity per axis (m/s); 0 disables."""
    gust_length: Annotated[Meters, Field(gt=0.0, le=1000.0)] = 2.0
    """Dryden turbulence scale length L (m)."""
    gust_airspeed: Annotated[MetersPerSecond, Field(gt=0.0, le=50.0)] = 1.0
    """Reference airspeed V (m/s) of the frozen-turbulence model: correlation time L/V."""


class AccelSection(Settings):
    noise_std: Annotated[MetersPerSecond2, Field(ge=0.0, le=10.0)] = 0.08
    """White noise per axis (m/s^2) at 200 Hz (MPU-6000 class: 400 ug/sqrt(Hz) plus
    propeller vibration)."""
    bias_std: Annotated[MetersPerSecond2, Field(ge=0.0, le=5.0)] = 0.03
    """Residual bias after factory calibration, drawn once per axis (m/s^2)."""
    bias: Annotated[tuple[_AccelBias, _AccelBias, _AccelBias], Tuple] = (0.0, 0.0, 0.0)
    """Additional deterministic bias (m/s^2) per body axis."""
    delay: Annotated[Seconds, Field(ge=0.0, le=0.5)] = 0.0


class GyroSection(Settings):
    noise_std: Annotated[RadiansPerSecond, Field(ge=0.0, le=1.0)] = 1.5e-3
    """White noise per axis (rad/s) at 200 Hz (0.005 deg/s/sqrt(Hz) plus vibration)."""
    roll_bias: Annotated[RadiansPerSecond, Field(ge=-1.0, le=1.0)] = 0.02
    """Roll-rate bias b of Sec. IV (rad/s) that appears *in flight* (motor heating and
    vibration), estimated by the filter's b state; invisible to the ground calibration."""
    roll_bias_onset: Annotated[Seconds, Field(gt=0.0, le=600.0)] = 5.0
    """Time constant (s) with which the in-flight roll bias appears once the motors run
    (and fades after they stop)."""
    bias_std: Annotated[RadiansPerSecond, Field(ge=0.0, le=0.5)] = 1e-3
    """Random residual bias per axis, drawn once (rad/s)."""
    temp_coeff: Annotated[tuple[_Drift, _Drift, _Drift], Tuple] = (2e-4, 5e-5, 1e-3)
    """Bias drift per degree of heating for p, q, r (rad/s/degC), Sec. IV."""
    bias_walk: Annotated[GyroWalk, Field(ge=0.0, le=0.1)] = 2e-5
    """Bias random walk (rad/s/sqrt(s))."""
    delay: Annotated[Seconds, Field(ge=0.0, le=0.5)] = 0.0


class TemperatureSection(Settings):
    ambient: Annotated[Celsius, Field(ge=-40.0, le=80.0)] = 22.0
    """Temperature at power-on (degC); the gyro bias drift is relative to it."""
    rise: Annotated[Celsius, Field(ge=0.0, le=80.0)] = 15.0
    """Final heating with the motors running (degC above ambient)."""
    heat_time_constant: Annotated[Seconds, Field(gt=0.0, le=3600.0)] = 60.0
    cool_time_constant: Annotated[Seconds, Field(gt=0.0, le=3600.0)] = 180.0
    noise_std: Annotated[Celsius, Field(ge=0.0, le=5.0)] = 0.05


class UltrasoundSection(Settings):
    rate: Annotated[Hertz, Field(gt=0.0, le=200.0)] = 25.0
    """Update rate (Hz); the 200 Hz reader sees the held last value."""
    delay: Annotated[Seconds, Field(ge=0.0, le=0.5)] = 0.02
    noise_std: Annotated[Meters, Field(ge=0.0, le=1.0)] = 0.005
    min_range: Annotated[Meters, Field(ge=0.0, le=10.0)] = 0.1
    """Below this the echo is not resolved: the reading is invalid (e.g. on the ground)."""
    max_range: Annotated[Meters, Field(gt=0.0, le=20.0)] = 3.0
    dropout_prob: Annotated[Ratio, Field(ge=0.0, le=1.0)] = 0.02
    """Probability that an update is missing (invalid)."""
    spike_prob: Annotated[Ratio, Field(ge=0.0, le=1.0)] = 0.01
    """Probability that an update is a false echo, uniform in [min_range, max_range]."""

    @model_validator(mode="after")
    def _ranges(self) -> UltrasoundSection:
        if not self.min_range < self.max_range:
            raise invalid("is out of range", field="min_range", value=self.min_range,
                          expected=f"a length in m in [0, max_range = {self.max_range:g})")
        return self


class FlowSection(Settings):
    rate: Annotated[Hertz, Field(gt=0.0, le=200.0)] = 60.0
    delay: Annotated[Seconds, Field(ge=0.0, le=0.5)] = 0.05
    noise_std: Annotated[MetersPerSecond, Field(ge=0.0, le=5.0)] = 0.05
    scale_error: Annotated[Ratio, Field(ge=-0.9, le=0.9)] = 0.05
    """Multiplicative scale error of the velocity (height/focal calibration)."""
    min_height: Annotated[Meters, Field(ge=0.0, le=10.0)] = 0.2
    """Invalid below this height (image out of focus, too close)."""
    max_speed: Annotated[MetersPerSecond, Field(gt=0.0, le=20.0)] = 1.5
    """Invalid above this horizontal speed (motion blur)."""
    max_rate: Annotated[RadiansPerSecond, Field(gt=0.0, le=50.0)] = 3.0
    """Invalid when the body rotates faster than this."""
    outlier_prob: Annotated[Ratio, Field(ge=0.0, le=1.0)] = 0.01
    """Probability of a wrong (corner-matching) velocity, uniform in +-max_speed."""


class BaroSection(Settings):
    rate: Annotated[Hertz, Field(gt=0.0, le=200.0)] = 25.0
    delay: Annotated[Seconds, Field(ge=0.0, le=0.5)] = 0.0
    noise_std: Annotated[Meters, Field(ge=0.0, le=10.0)] = 0.08
    walk: Annotated[Walk, Field(ge=0.0, le=1.0)] = 5e-3
    """Random walk of the pressure altitude (weather, heating) (m/sqrt(s))."""


class SensorsSection(Settings):
    enabled: bool = True
    """False makes every sensor ideal (no noise, bias, delay, dropout) - for debugging."""
    accel: AccelSection = Field(default_factory=AccelSection)
    gyro: GyroSection = Field(default_factory=GyroSection)
    temperature: TemperatureSection = Field(default_factory=TemperatureSection)
    ultrasound: UltrasoundSection = Field(default_factory=UltrasoundSection)
    flow: FlowSection = Field(default_factory=FlowSection)
    baro: BaroSection = Field(default_factory=BaroSection)


class EstimatorSection(Settings):
    design: str = "flow-aided"
    """Kalman weights: ``paper`` (w_Q, w_R of Sec. VI as mapped by mambo.design.kalman) or
    ``flow-aided`` (documented alternative, drone_emulator.estimator.FLOW_AIDED_W_Q/_W_R).
    Default ``flow-aided``: with the paper weights the attitude is the open-loop integral of
    the gyro (K rows of phi, theta ~ 0), so the in-flight roll bias of Sec. IV is not learnt
    (b reaches 13 % of it after 60 s) and the roll estimate drifts ~0.8 deg/s; see
    docs/emulator.md."""
    spike_threshold: Annotated[Meters, Field(gt=0.0, le=10.0)] = 0.08
    """Ultrasound updates whose innovation exceeds this are rejected as false echoes."""
    resync_updates: Annotated[int, Field(ge=2, le=1000)] = 5
    """Re-synchronisation: when this many of the last 2x rejected ultrasound updates agree
    with the newest within ``resync_tolerance``, the ultrasound is trusted again."""
    resync_tolerance: Annotated[Meters, Field(gt=0.0, le=1.0)] = 0.03
    yaw_temp_coeff: Annotated[DriftPerDegree, Field(ge=-0.1, le=0.1)] = 1e-3
    """Yaw-rate correction per degree of heating (Sec. IV): r_corr = r - c (T - T_0)."""
    takeoff_variant: bool = True
    """Use the filter without ultrasound during take-off (Sec. IV)."""
    switch_height: Annotated[Meters, Field(ge=0.0, le=5.0)] = 0.3
    """Estimated height above which the take-off filter hands over to the full filter."""

    @field_validator("design")
    @classmethod
    def _known_design(cls, v: str) -> str:
        from drone_emulator.estimator import KALMAN_WEIGHTS

        if v not in KALMAN_WEIGHTS:
            one_of(v, list(KALMAN_WEIGHTS))
        return v


class InnerSection(Settings):
    design: Literal["paper"] = "paper"
    """Inner-loop gain: ``paper`` (LQR of eq. (7) with Q_i, R_i of Sec. VI)."""
    attitude_weight_scale: Annotated[Ratio, Field(gt=0.0, le=1e6)] = 1.0
    """Multiplies Q_i(phi) and Q_i(theta) of the paper's weights (1 = the paper). The
    ``separated`` variants of :mod:`experiments.variants` use 100 (faster attitude loop)."""
    tilt_max: Annotated[Radians, Field(gt=0.0, le=1.0)] = 0.35
    """Limit on |phi_r|, |theta_r| (rad)."""
    tilt_compensation: bool = False
    """Divide U_coll by cos(phi)cos(theta) (not in the paper; off by default)."""


class ModesSection(Settings):
    takeoff_altitude: Annotated[Meters, Field(gt=0.0, le=3.0)] = paper.z_r
    """z_r after take-off (m); the paper flies at 1 m."""
    climb_rate: Annotated[MetersPerSecond, Field(gt=0.0, le=3.0)] = 0.5
    """z_r ramps up at this rate during take-off."""
    takeoff_tolerance: Annotated[Meters, Field(gt=0.0, le=1.0)] = 0.05
    """Take-off is complete when |z_hat - z_r| < this for 0.5 s."""
    descent_rate: Annotated[MetersPerSecond, Field(gt=0.0, le=2.0)] = 0.3
    """z_r ramps down at this rate during landing (bounded descent rate)."""
    touchdown_speed: Annotated[MetersPerSecond, Field(gt=0.0, le=5.0)] = 0.5
    """Documented bound on the vertical speed at touchdown of a controlled landing."""
    t_level: Annotated[Seconds, Field(gt=0.0, le=60.0)] = 0.5
    """Watchdog tier 1: no valid outer-loop command for this long -> level, hold altitude."""
    t_land: Annotated[Seconds, Field(gt=0.0, le=600.0)] = 2.0
    """Watchdog tier 2: this much longer without a command -> controlled landing."""
    flight_time_limit: Annotated[Seconds, Field(gt=0.0, le=3600.0)] = paper.MAX_FLIGHT_TIME
    """Battery: land after this much flight (the Mambo flies at most ~2 min, Sec. II-A)."""
    failsafe_hold: bool = True
    """In the watchdog tiers (level, then the failsafe landing), and while the station's
    commands carry HOLD (stale mocap, a detected attack), hold the horizontal velocity at zero
    on the drone's own optical-flow estimate (PI below) instead of only levelling."""
    failsafe_hold_kp: Annotated[float, Expect("a gain in rad/(m/s)"), Field(ge=0.0, le=2.0)] = 0.172
    """Velocity-hold proportional gain (rad per m/s): ``mambo.design.velocity_hold``
    (omega 1.2 rad/s, zeta 0.9; cascade poles -1.16, -1.30 +- 1.64j rad/s)."""
    failsafe_hold_ki: Annotated[float, Expect("a gain in rad/m"), Field(ge=0.0, le=2.0)] = 0.147
    """Velocity-hold integral gain (rad per m of integrated estimated velocity)."""
    failsafe_hold_trim_max: Annotated[Radians, Field(ge=0.0, le=0.35)] = 0.05
    """The hold starts from the station's recent attitude references (1 s low-pass: the
    wind trim), each clipped to +- this (rad)."""


class MocapSection(Settings):
    rate: Annotated[Hertz, Field(gt=0.0, le=1000.0)] = 120.0
    noise_std: Annotated[Meters, Field(ge=0.0, le=0.1)] = 3e-4
    """Position noise per axis (m): OptiTrack is sub-millimetre."""
    angle_noise_std: Annotated[Radians, Field(ge=0.0, le=0.5)] = 2e-3
    latency: Annotated[Seconds, Field(ge=0.0, le=1.0)] = 0.005
    loss_prob: Annotated[Ratio, Field(ge=0.0, le=1.0)] = 0.005
    """Probability that a single frame is lost."""
    dropout_prob: Annotated[Ratio, Field(ge=0.0, le=1.0)] = 0.001
    """Probability per frame that a marker goes missing for a while (Sec. VI)."""
    dropout_mean: Annotated[Seconds, Field(gt=0.0, le=10.0)] = 0.1
    """Mean duration of such a dropout (s), exponential."""


class LinkSection(Settings):
    profile: str = ""
    """In-process lossy link in front of the jitter buffer: a ``protocol`` LinkModel profile
    name (e.g. ``bluetooth``); empty disables it."""
    tau: Annotated[Seconds, Field(ge=0.0, le=5.0)] = 4 * paper.T_s_o
    """Constant delay tau = n_tau T_s^o enforced by the jitter buffer (s); 0.12 is n_tau=4."""
    period: Annotated[Period, Field(ge=0.001, le=1.0)] = paper.T_s_o
    """Outer-loop command period T_s^o (s)."""
    grace: Annotated[Seconds, Field(ge=0.0, le=1.0)] = 0.0
    """Extra tolerance of the jitter buffer for late commands (s)."""
    d_min: Annotated[Seconds, Field(ge=0.0, le=1.0)] = 0.0
    """Known one-way delay floor of the link (s). One-way arrivals cannot separate the clock
    offset from the path delay, so the jitter buffer's applied delay is tau + (floor -
    d_min): set d_min to the floor (e.g. half the measured round trip) to get exactly tau."""
    replay_window: Annotated[int, Field(ge=1, le=100000)] = 64
    """Replay window (packets) of the command codec."""

    @field_validator("profile")
    @classmethod
    def _known_profile(cls, v: str) -> str:
        from protocol.link import PROFILES

        if v and v not in PROFILES:
            one_of(v, ["", *sorted(PROFILES)])
        return v


class RuntimeSection(Settings):
    telemetry_rate: Annotated[Hertz, Field(gt=0.0, le=200.0)] = 50.0
    mocap: bool = True
    """Publish emulated mocap frames (direct path)."""
    fleet_mocap: Literal["members", "frame"] = "frame"
    """A fleet's mocap (``run --fleet``): ``"frame"`` (default), one fleet mocap frame per
    capture instant carrying every member's body on ``<prefix>/fleet/<id>/mocap``
    (docs/protocol.md 3b), as a real mocap system delivers it (and what lets a station batch
    the fleet's commands, docs/protocol.md 2b); ``"members"``, one sealed ``MocapFrame`` per
    member and capture instant on each member's ``<prefix>/<id>/mocap``. A single drone
    always publishes its own frames."""
    telemetry_form: Literal["auto", "full", "compact"] = "auto"
    """Drone telemetry on the downlink: ``"full"`` (every field, link statistic and extra,
    ~730 B sealed) or ``"compact"`` (the same state as float32, the link statistics by
    position, only the extras the station reads: ~270 B, docs/protocol.md 3c), sized for
    the 64 kbit/s link; a fleet member then sends up to 20 Hz instead of 10 Hz. ``"auto"``
    (default): compact for the members of a fleet (``run --fleet``), full for a lone drone."""
    listen: _Endpoints = ()
    """zenoh endpoints to listen on, e.g. ``udp/127.0.0.1:7447``."""
    connect: _Endpoints = ("tcp/127.0.0.1:7447",)
    """zenoh endpoints to connect to. Default: the ground station's documented default
    listen endpoint, so that ``drone-emulator run`` and ``groundstation run`` without
    arguments find each other on one machine."""
    zenoh_mode: Literal["peer", "client"] = "peer"
    """zenoh session mode: ``"peer"`` (connect straight to the station's listen endpoint) or
    ``"client"`` (behind a zenoh router, ``groundstation router``: ``connect`` = the router's
    endpoint). docs/protocol.md "Deployment"."""
    zenoh_config: str = ""
    """A zenoh json5 configuration file (e.g. TLS: the CA) under the keys above
    (``listen``/``connect`` when non-empty and ``zenoh_mode`` win); relative to the config
    file. Empty: none."""
    command_key: Literal["cmd", "link/cmd"] = "cmd"
    """Which command key to subscribe: ``cmd`` (straight from the ground station) or
    ``link/cmd`` (after a ``protocol`` relay process emulating the link)."""
    command_udp: str = "auto"
    """The station's UDP command port (``host:port``), where this drone says hello and
    from which it receives its commands as datagrams (:mod:`protocol.command_udp`);
    ``"auto"``: the host of the first ``connect`` endpoint, its port + 1 (none when there is
    no connect endpoint); ``""``: commands over zenoh only."""
    clock_offset: Annotated[Seconds, Field(ge=-1e6, le=1e6)] = 0.0
    """Offset of the emulated drone clock from the process clock (s)."""
    clock_drift: Annotated[Ratio, Field(ge=-0.01, le=0.01)] = 0.0
    """Drift of the emulated drone clock (e.g. 1e-4 = 100 ppm)."""




class VehicleSection(Settings):
    """``[vehicle]``: validated into a :class:`mambo.vehicle.params.VehicleParams`, same
    fields and rules (``EmulatorConfig.vehicle`` is a VehicleParams)."""

    m: Annotated[Kilograms, Field(gt=0.0)] = paper.m
    g: Annotated[MetersPerSecond2, Field(gt=0.0)] = paper.g
    I_x: Annotated[Inertia, Field(gt=0.0)] = paper.I_x
    I_y: Annotated[Inertia, Field(gt=0.0)] = paper.I_y
    I_z: Annotated[Inertia, Field(gt=0.0)] = paper.I_z
    arm: Annotated[Meters, Field(gt=0.0)] = 0.0624
    k_tau: Annotated[Meters, Field(ge=0.0)] = 0.0024
    T_max: Annotated[Newtons, Field(gt=0.0)] = 0.33
    T_min: Annotated[Newtons, Field(ge=0.0)] = 0.0
    tau_motor: Annotated[Seconds, Field(ge=0.0)] = 0.02
    drag: Annotated[DragCoefficient, Field(ge=0.0)] = 0.03

    @model_validator(mode="after")
    def _physical(self) -> VehicleSection:
        if not self.T_min < self.T_max:
            raise invalid("is out of range", field="T_min", value=self.T_min,
                          expected=f"a thrust in N in [0, T_max = {self.T_max:g})")
        if not 4 * self.T_max > self.m * self.g:
            raise invalid("is out of range", field="T_max", value=self.T_max,
                          expected=f"a thrust in N > m g / 4 = {self.m * self.g / 4:g} "
                                   "(four rotors must lift the mass)")
        return self

    def params(self) -> VehicleParams:
        return VehicleParams(**{name: getattr(self, name) for name in type(self).model_fields})


def _vehicle(v: object) -> object:
    if isinstance(v, Mapping):
        return VehicleSection.from_mapping(v).params()
    return v


class EmulatorConfig(Settings):
    """The whole emulator configuration (see ``drone_emulator/defaults.toml``)."""

    seed: Annotated[int, Field(ge=0, le=2**63 - 1)] = 0
    drone: DroneSection = Field(default_factory=DroneSection)
    vehicle: Annotated[VehicleParams, BeforeValidator(_vehicle), Section(VehicleSection)] = Field(
        default_factory=VehicleParams)
    uncertainty: UncertaintySection = Field(default_factory=UncertaintySection)
    plant: PlantSection = Field(default_factory=PlantSection)
    wind: WindSection = Field(default_factory=WindSection)
    sensors: SensorsSection = Field(default_factory=SensorsSection)
    estimator: EstimatorSection = Field(default_factory=EstimatorSection)
    inner: InnerSection = Field(default_factory=InnerSection)
    modes: ModesSection = Field(default_factory=ModesSection)
    mocap: MocapSection = Field(default_factory=MocapSection)
    link: LinkSection = Field(default_factory=LinkSection)
    runtime: RuntimeSection = Field(default_factory=RuntimeSection)
    realtime: RealtimeConfig = Field(default_factory=RealtimeConfig)
    """``[realtime]``: real-time scheduling of ``drone-emulator run`` (:mod:`mambo.rt`)."""

    @model_validator(mode="after")
    def _consistent(self) -> EmulatorConfig:
        if not self.modes.takeoff_altitude < self.plant.z_max:
            raise invalid("is out of range", field=("modes", "takeoff_altitude"),
                          value=self.modes.takeoff_altitude,
                          expected=f"a length in m in (0, plant.z_max = {self.plant.z_max:g})")
        return self

    # -- loaders --------------------------------------------------------------------------------
    @classmethod
    def from_dict(cls, data: Mapping[str, object]) -> EmulatorConfig:
        """Build from a nested mapping (as read from TOML); errors name the dotted key."""
        return cls.from_mapping(data)

    @classmethod
    def from_toml(cls, path: str | Path) -> EmulatorConfig:
        """Read a TOML file; a missing file or a syntax error is a ConfigError naming it.
        ``runtime.zenoh_config`` is relative to the file."""
        data = load_toml(path)
        rt = data.get("runtime")
        if isinstance(rt, Mapping):
            zc = rt.get("zenoh_config")
            if isinstance(zc, str) and zc and not Path(zc).is_absolute():
                data = {**data, "runtime": {**rt, "zenoh_config": str(Path(path).parent / zc)}}
        return cls.from_dict(data)

    def with_overrides(self, **sections: object) -> EmulatorConfig:
        """Copy with whole sections replaced (``cfg.with_overrides(sensors=...)``), validated."""
        return self.replace(**sections)

    @property
    def true_vehicle(self) -> VehicleParams:
        """The plant's parameters: nominal vehicle scaled by the uncertainty knobs."""
        u = self.uncertainty
        return self.vehicle.scaled(mass=u.mass_scale, inertia=u.inertia_scale,
                                   thrust=u.thrust_scale)


def defaults() -> EmulatorConfig:
    """The packaged defaults, ``drone_emulator/defaults.toml`` (equal to ``EmulatorConfig()``);
    found in an installed package from any working directory."""
    res = importlib.resources.files("drone_emulator").joinpath(DEFAULTS_RESOURCE)
    return EmulatorConfig.from_dict(tomllib.loads(res.read_text("utf-8")))


def default_toml_path() -> Path:
    """``deploy/emulator.toml`` of the source tree: the documented example (equal to
    :func:`defaults`); absent in an installed package."""
    return Path(__file__).resolve().parent.parent / "deploy" / "emulator.toml"


__all__ = ["EmulatorConfig", "VehicleSection", "parse_quantity", "UNITS", "defaults",
           "default_toml_path"]
