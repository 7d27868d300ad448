"""The composite emulated drone of docs/architecture.md: plant + sensors + estimator + modes +
inner loop + jitter buffer, one ``tick(now)`` every T_s^i = 5 ms of true time.

Order inside a tick (the control computed at tick k acts on the plant over [t_k, t_k+1]):

1. plant advanced to ``now`` with the rotor thrusts commanded at the previous tick;
2. sensors sampled at ``now``;
3. estimator updated with the readings and the previous command;
4. packets due from the optional in-process lossy link handed to the jitter buffer;
5. setpoint of the jitter buffer at the *drone clock* ``offset + (1 + drift) now``;
6. flight-mode logic and tiered watchdog;
7. inner LQR (7) on the estimate -> rotor thrusts for the next interval.

The drone sees only sensor readings, its own commands and the received bytes; the true
state is exposed (``true_state``) for tests, telemetry of the emulation and the mocap
emulator only.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence

import numpy as np

from drone_emulator.config import EmulatorConfig
from drone_emulator.estimator import IXD, IYD, Estimator, kalman_weights
from drone_emulator.inner_loop import InnerLoop, VelocityHold
from drone_emulator.modes import Failsafe, FlightModes
from drone_emulator.plant import Plant
from drone_emulator.sensors import Readings, Sensors
from mambo import paper
from mambo.design.inner_lqr import InnerDesign, design_inner
from mambo.design.kalman import KalmanDesign, design_kalman
from mambo.errors import MamboError, ProtocolError, SafetyError
from mambo.frozen import maker
from mambo.vehicle.params import VehicleParams
from protocol.auth import CommandCodec
from protocol.jitter_buffer import JitterBuffer, JitterStats, Setpoint
from protocol.link import LinkConfig, LinkModel
from protocol.messages import ArgValue, DroneTelemetry, FrozenDict, OperatorReply, Scalar
from protocol.vocab import CommandFlags, DroneMode, Op, SetpointStatus
from protocol.wire import CodecStats

TICK = paper.T_s_i
_ON_GROUND = (DroneMode.IDLE, DroneMode.LANDED, DroneMode.CRASHED)
_APPLIED = (SetpointStatus.FRESH, SetpointStatus.RECOVERED)
_CRASHED, _IDLE, _TAKEOFF_M = DroneMode.CRASHED, DroneMode.IDLE, DroneMode.TAKEOFF
_SP_NONE = SetpointStatus.NONE
"""Enum members as module constants (an Enum attribute read is ~0.1 us on Python 3.11)."""
_HOLD_TIERS = (Failsafe.LEVEL, Failsafe.LAND)
_HOLD_BIT = int(CommandFlags.HOLD)
_ESTOP_BIT, _LAND_BIT, _TAKEOFF_BIT = (int(CommandFlags.ESTOP), int(CommandFlags.LAND),
                                       int(CommandFlags.TAKEOFF))
_MODE_BITS = _ESTOP_BIT | _LAND_BIT | _TAKEOFF_BIT
_int_and = int.__and__
"""``flags & HOLD`` as a plain int (IntFlag's ``&`` is a Python-level call, ~1 us)."""
TRIM_TAU = 1.0
"""Time constant (s) of the low-pass of the applied attitude references whose value (the
station's trim, e.g. leaning into the wind) starts the failsafe velocity hold."""


@functools.lru_cache(maxsize=16)
def _designs(vehicle: VehicleParams, est_design: str, attitude_weight_scale: float = 1.0
             ) -> tuple[InnerDesign, KalmanDesign, KalmanDesign]:
    """Inner LQR and the two Kalman designs (cached: identical for every drone)."""
    q = list(paper.Q_i)
    q[1] *= attitude_weight_scale
    q[2] *= attitude_weight_scale
    inner = design_inner(Q=tuple(q), R=paper.R_i, params=vehicle)
    wq, wr = kalman_weights(est_design)
    full = design_kalman(w_Q=wq, w_R=wr, use_ultrasound=True)
    to = design_kalman(w_Q=wq, w_R=wr, use_ultrasound=False)
    return inner, full, to


class Drone:
    """One emulated drone (pure step object).

    Parameters
    ----------
    config : EmulatorConfig
    rng : numpy.random.Generator
        The only source of randomness; child generators are spawned from it for the plant
        (gusts), the sensors, the link stage and the key.
    clock_offset, clock_drift : float
        The drone clock is ``clock_offset + (1 + clock_drift) * now`` (jitter buffer,
        telemetry time).
    key : bytes, optional
        Per-drone authentication key (16..64 bytes). Default: ``config.drone.key`` (hex);
        if empty, a random key drawn from ``rng`` (available as ``drone.key`` for an
        in-process ground station).
    """

    def __init__(self, config: EmulatorConfig, rng: np.random.Generator, *, clock_offset: float = 0.0,
                 clock_drift: float = 0.0, key: bytes | None = None, boot: int = 0) -> None:
        self.config = config
        self.id = config.drone.id
        r_plant, r_sens, r_link, r_key = rng.spawn(4)
        if key is None:
            key = bytes.fromhex(config.drone.key) if config.drone.key else r_key.bytes(32)
        self.key = key
        self.clock_offset = clock_offset
        self.clock_drift = clock_drift
        nominal = config.vehicle
        self.nominal = nominal
        inner_d, full_d, to_d = _designs(nominal, config.estimator.design,
                                         config.inner.attitude_weight_scale)
        self.inner_design = inner_d
        self.kalman_design = full_d
        self.plant = Plant(config, r_plant)
        self.sensors = Sensors(config, r_sens, TICK)
        self.estimator = Estimator(full_d, to_d, config.estimator, nominal.g, TICK)
        self.inner = InnerLoop(inner_d.K, nominal, config.inner.tilt_max, config.inner.tilt_compensation)
        self.modes = FlightModes(config.modes, TICK)
        mc = config.modes
        self.hold: VelocityHold | None = (
            VelocityHold(mc.failsafe_hold_kp, mc.failsafe_hold_ki, config.inner.tilt_max, TICK)
            if mc.failsafe_hold else None)
        """The onboard velocity hold of the watchdog tiers (None: they only level)."""
        self.holding = False
        """The velocity hold commands phi_r/theta_r this tick."""
        self._trim = (0.0, 0.0)
        lc = config.link
        self.codec = CommandCodec(self.id, key, 0, lc.replay_window, boot=boot)
        """Commands: MAC over the boot id ``boot`` (the shell draws it at random per start;
        0 in the lab), the station epoch followed in ``codec.epoch`` (lower ones fenced)."""
        self.jitter = JitterBuffer(lc.tau, lc.period, lc.grace, d_min=lc.d_min)
        self.link = LinkModel(LinkConfig.profile(lc.profile), r_link) if lc.profile else None
        self.thrust_cmd: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
        self.u_prev: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
        self.phi_r = 0.0
        self.theta_r = 0.0
        self.setpoint: Setpoint | None = None
        self._readings: Readings | None = None
        self._lazy_readings = False
        """``readings`` is the sensors' last sample, made into a Readings on first read."""
        self.t = 0.0
        self.ticks = 0
        self.rejected = 0
        self.behind_ms = 0.0
        """Set by the real-time shell: its worst lateness (ms) since the previous telemetry."""
        self.catchup_ticks = 0
        """Set by the real-time shell: missed ticks it ran late to catch up (total)."""
        self.skipped_ticks = 0
        """Set by the real-time shell: missed ticks beyond its catch-up bound (total)."""
        self.commands_in = 0
        """Set by the real-time shell: command datagrams it received (zenoh and UDP)."""
        """Command packets refused (bad bytes, bad MAC, replay, or a jitter-buffer error)."""
        self.operator_rejected = 0
        self._last_valid: float | None = None
        self._last_seq = -1
        self._t_level = config.modes.t_level
        self._z_cap = config.plant.z_max - 0.5
        """The highest altitude reference a command may set (m)."""
        z0 = config.plant.z0
        if z0 > 0.0:  # airborne start (plant.z0): hovering in flight mode
            self.modes.start_airborne(0.0, z0)
            s = list(self.estimator.s)
            s[0] = z0
            self.estimator.s = tuple(s)
            self.estimator.x, self.estimator.y = config.plant.x0, config.plant.y0
            self.estimator.psi = config.plant.psi0
            ks = config.uncertainty.thrust_scale
            th = self.plant.thrust
            self.thrust_cmd = (th[0] / ks, th[1] / ks, th[2] / ks, th[3] / ks)

    # -- clocks ------------------------------------------------------------------------------
    def drone_time(self, now: float) -> float:
        """Drone clock at true time ``now``."""
        return self.clock_offset + (1.0 + self.clock_drift) * now

    # -- per tick ----------------------------------------------------------------------------
    def tick(self, now: float) -> None:
        """Advance everything to true time ``now`` (called every T_s^i)."""
        self.t = now
        self.ticks += 1
        pl = self.plant
        m = self.modes
        pl.advance(now, self.thrust_cmd if m.motors_on else (0.0, 0.0, 0.0, 0.0))
        if pl.crashed and m.mode != _CRASHED:
            m.crash(now, pl.crash_reason)
        se, est = self.sensors, self.estimator
        mon = m.motors_on
        mode = m.mode
        ground = mode in _ON_GROUND or not mon
        calibrate = mode == _IDLE and m.t_takeoff is None and not mon
        taking_off = mode == _TAKEOFF_M
        if type(est) is Estimator and type(se) is Sensors and "sample" not in se.__dict__:
            # the sensors' readings array as it is; the Readings made only if read
            se.sample_rd(now, pl, mon)
            self._readings = None
            self._lazy_readings = True
            est.step_rd(se._RD, self.u_prev, ground, calibrate, taking_off)
        else:
            r = se.sample(now, pl, mon)
            self.readings = r
            est.step(r, self.u_prev, on_ground=ground, calibrate=calibrate,
                     taking_off=taking_off)
        if self.link is not None:
            for data in self.link.poll(now):
                self._deliver(now, data)
        sp = self.jitter.current(self.clock_offset + (1.0 + self.clock_drift) * now)
        self.setpoint = sp
        if sp.status in _APPLIED and sp.seq != self._last_seq:
            self._last_seq = sp.seq
            self._last_valid = now
            if sp.flags:
                self._flags(now, sp.flags, sp.z_r)
        s = est.s
        lv = self._last_valid
        # the watchdog only counts commands of this flight (or streaming when it started)
        tto = m.t_takeoff
        if lv is None or (tto is not None and lv < tto - self._t_level):
            cmd_age = None
        else:
            cmd_age = now - lv
        use_cmd = m.update(now, s[0], s[5], cmd_age)
        hold = self.hold
        if use_cmd and sp.status != _SP_NONE and not _int_and(sp.flags, _HOLD_BIT):
            self.phi_r, self.theta_r = sp.phi_r, sp.theta_r
            if sp.z_r is not None:
                m.follow_altitude(min(self._z_cap, max(0.2, sp.z_r)))
            if hold is not None:
                a = TICK / TRIM_TAU
                tp, tt = self._trim
                self._trim = (tp + a * (sp.phi_r - tp), tt + a * (sp.theta_r - tt))
            self.holding = False
        elif hold is not None and m.motors_on and (
                m.failsafe in _HOLD_TIERS or (use_cmd and sp.status != _SP_NONE)):
            # the watchdog's tiers, or the station's HOLD (stale mocap, an attack): hold the
            # velocity at zero on the drone's own estimate instead of only levelling
            if not self.holding:
                tmax = self.config.modes.failsafe_hold_trim_max
                tp, tt = self._trim
                hold.start(min(tmax, max(-tmax, tp)), min(tmax, max(-tmax, tt)))
                self.holding = True
            self.phi_r, self.theta_r = hold.step(s[IXD], s[IYD])
        else:
            self.phi_r = self.theta_r = 0.0
            self.holding = False
        if m.motors_on:
            il = self.inner
            if type(il) is InnerLoop and type(est) is Estimator:  # the arrays, no tuples
                self.thrust_cmd = il.step_estimate(est, m.z_r, self.phi_r, self.theta_r)
            else:
                self.thrust_cmd = il.step(est.inner, m.z_r, self.phi_r, self.theta_r)
            self.u_prev = il.u
        else:
            self.thrust_cmd = (0.0, 0.0, 0.0, 0.0)
            self.u_prev = (0.0, 0.0, 0.0, 0.0)

    def _flags(self, now: float, flags: CommandFlags, z_r: float | None) -> None:
        """Mode flags of a command taking effect (docs/protocol.md): ESTOP, LAND, TAKEOFF
        (arms and takes off to z_r if given); HOLD is applied per tick (velocity hold on the
        drone's own estimate, as in the watchdog tiers; level attitude without ``failsafe_hold``)."""
        if not _int_and(flags, _MODE_BITS):  # ARM, HOLD, SCENARIO only (the stream's usual)
            return
        z = self.estimator.s[0]
        try:
            if _int_and(flags, _ESTOP_BIT):
                self.modes.estop(now)
            elif _int_and(flags, _LAND_BIT):
                self.modes.land(now, z)
            elif _int_and(flags, _TAKEOFF_BIT):
                alt = z_r if z_r is not None and 0.1 <= z_r <= 3.0 else None
                self.modes.takeoff_on_command(now, z, alt)
        except SafetyError:
            self.operator_rejected += 1

    # -- network input -----------------------------------------------------------------------
    def receive_command(self, now: float, data: bytes) -> bool:
        """Bytes from the drone link at true time ``now``. Never raises on bad input: returns
        False and counts it (``rejected`` and the codec's ``stats``). With a link stage
        configured, the bytes first go through the emulated lossy link."""
        if self.link is not None:
            try:
                self.link.send(now, bytes(data))
            except (TypeError, ValueError, MamboError):
                self.rejected += 1
                return False
            return True
        return self._deliver(now, data)

    def _deliver(self, now: float, data: bytes) -> bool:
        try:
            cmd = self.codec.decode(data)
            if _int_and(cmd.flags, _ESTOP_BIT) and self.modes.mode != _CRASHED:
                # acted upon at arrival, not at playout (docs/protocol.md)
                self.modes.estop(now)
            self.jitter.push(self.clock_offset + (1.0 + self.clock_drift) * now, cmd)
        except (ProtocolError, SafetyError):
            self.rejected += 1
            return False
        except Exception:  # noqa: BLE001 - network input must never kill the drone
            self.rejected += 1
            return False
        return True

    # -- operator ----------------------------------------------------------------------------
    def operator(self, now: float, op: str, **args: object) -> OperatorReply:
        """Operator request: arm, disarm, takeoff (``z``/``altitude`` m), land, estop, status."""
        try:
            if op == Op.STATUS:
                return OperatorReply(True, self.modes.mode, self._status())
            alt = args.get("z", args.get("altitude"))
            if alt is not None and (isinstance(alt, bool) or not isinstance(alt, (int, float))
                                    or not math.isfinite(alt)):
                raise SafetyError(f"{op}: altitude must be a finite number")
            msg = self.modes.request(now, op, self.estimator.s[0],
                                     None if alt is None else float(alt))
            return OperatorReply(True, msg, self._status())
        except SafetyError as e:
            self.operator_rejected += 1
            return OperatorReply(False, str(e)[:256], self._status())

    def _status(self) -> dict[str, ArgValue]:
        m = self.modes
        pl = self.plant
        return {"mode": m.mode, "armed": m.armed, "failsafe": m.failsafe,
                "crashed": pl.crashed, "z_est": self.estimator.s[0]}

    # -- views -------------------------------------------------------------------------------
    @property
    def readings(self) -> Readings | None:
        """The sensor readings of the last tick (None before the first)."""
        if self._lazy_readings:
            self._readings = self.sensors.readings()
            self._lazy_readings = False
        return self._readings

    @readings.setter
    def readings(self, r: Readings | None) -> None:
        self._readings = r
        self._lazy_readings = False

    @property
    def true_state(self) -> tuple[float, ...]:
        """True 12-state of the plant (x, y, z, phi, theta, psi, xdot, ..., psidot)."""
        return self.plant.state

    @property
    def estimate(self) -> tuple[float, ...]:
        """Onboard estimate in the same 12-state order (x, y, psi integrated)."""
        return self.estimator.state12

    @property
    def mode(self) -> DroneMode:
        return self.modes.mode

    @property
    def crashed(self) -> bool:
        return self.plant.crashed

    @property
    def crash_time(self) -> float | None:
        return self.plant.crash_time

    @property
    def last_command_time(self) -> float | None:
        """True time at which the last valid outer-loop command took effect (watchdog origin)."""
        return self._last_valid

    @property
    def failsafe(self) -> Failsafe:
        return self.modes.failsafe

    def telemetry(self, now: float) -> DroneTelemetry:
        """Drone telemetry (true pose of the emulation, estimates, references, statistics)."""
        e = self.estimator
        m = self.modes
        r = self.readings
        sp = self.setpoint
        return self._telemetry(
            now, self.plant.state, e.s, e.psi, e.b, e.variant, e.spikes_rejected,
            r.temperature if r else None, r.baro if r else None,
            r.z_us if r and r.us_valid else None, m.mode, m.failsafe, m.z_r,
            sp.status if sp else _SP_NONE, self.u_prev[0], self.inner.n_saturated, self.phi_r,
            self.theta_r)

    def _telemetry(self, now: float, s: Sequence[float], es: Sequence[float], psi: float,
                   b: float, variant: str, spikes: int, temperature: float | None,
                   baro: float | None, z_us: float | None, mode: DroneMode, failsafe: Failsafe,
                   z_r: float, sp_status: SetpointStatus, u0: float, saturated: int,
                   phi_r: float, theta_r: float) -> DroneTelemetry:
        """The telemetry message of the values :meth:`telemetry` reads (a fleet member reads
        them from the fleet's arrays: drone_emulator.fleet_members)."""
        jst, cst = self.jitter.stats, self.codec.stats
        if type(jst) is JitterStats and type(cst) is CodecStats:
            link = _link_stats(jst, cst)
        else:
            jb, cd = _JB_KEY, _CODEC_KEY
            link = {jb[k]: float(v) for k, v in jst.as_dict().items()}
            for k, v in cst.as_dict().items():
                link[cd[k]] = v
        link["rejected"] = self.rejected
        if self.link is not None:
            link.update({f"link_{k}": v for k, v in self.link.stats.as_dict().items()})
        pl = self.plant
        nom = self.nominal
        cps, sps = math.cos(psi), math.sin(psi)
        vx, vy = es[3], es[4]
        extra: dict[str, Scalar] = {
            "armed": self.modes.armed, "failsafe": failsafe, "crashed": pl.crashed,
            "crash_time": pl.crash_time, "crash_reason": pl.crash_reason[:200],
            "b_est": b, "temperature": temperature, "baro": baro, "z_us": z_us,
            "filter": variant, "spikes_rejected": spikes, "setpoint": sp_status,
            "zdot_est": es[5], "u_coll": u0 + nom.m * nom.g, "saturated": saturated,
            # set by the real-time shell (drone_emulator.runtime): how far behind its own
            # schedule the emulator ran since the previous sample, ticks it caught up / skipped
            "behind_ms": self.behind_ms, "catchup_ticks": self.catchup_ticks,
            "skipped_ticks": self.skipped_ticks, "commands_in": self.commands_in,
            # the onboard (optical-flow aided) horizontal velocity estimate, world frame: an
            # independent check of the mocap stream at the station (groundstation.detector)
            "vx_est": cps * vx - sps * vy, "vy_est": sps * vx + cps * vy,
        }
        f = self.jitter.in_force
        if f is not None:  # the command in force: seq, its send time (station clock), apply time
            extra["cmd_seq"], extra["cmd_t_send"], extra["cmd_t_apply"] = f[0], f[1], f[2]
            extra["cmd_delay_ms"] = round(f[3], 3)
        codec = self.codec
        # read-only mappings made here (the message keeps a FrozenDict as it is: no second copy)
        return _drone_telemetry(
            self.clock_offset + (1.0 + self.clock_drift) * now, mode, s[0], s[1], s[2], s[3],
            s[4], s[5], es[0], es[1], es[2], psi, phi_r, theta_r, z_r,
            FrozenDict(link), FrozenDict(extra), codec.boot, codec.epoch,
        )


class _Keys(dict[str, str]):
    """``prefix + name`` per statistic name, made once per name (the telemetry's keys)."""

    __slots__ = ("prefix",)

    def __init__(self, prefix: str) -> None:
        super().__init__()
        self.prefix = prefix

    def __missing__(self, k: str) -> str:
        v = self[k] = self.prefix + k
        return v


_JB_KEY = _Keys("jb_")
_CODEC_KEY = _Keys("codec_")


def _link_stats(js: JitterStats, cs: CodecStats) -> dict[str, float]:
    """The telemetry's ``link`` entries of the jitter buffer's and the codec's counters: what
    ``{"jb_" + k: float(v) for k, v in js.as_dict().items()}`` then ``"codec_" + k: v`` for
    ``cs.as_dict()`` make (the same keys, order and values; tests/emulator/test_telemetry_fast.py),
    without the two intermediate dicts (~1.5 us a message, a third of the drones per station
    tick)."""
    link: dict[str, float] = {
        "jb_received": float(js.received), "jb_applied": float(js.applied),
        "jb_recovered": float(js.recovered), "jb_late": float(js.late), "jb_lost": float(js.lost),
        "jb_held": float(js.held), "jb_duplicates": float(js.duplicates),
        "jb_rejected": float(js.rejected), "jb_jitter": float(js.jitter),
        "jb_tick_error_max": float(js.tick_error_max),
    }
    h = js.delay_hist
    n = sum(h.values())
    if n:
        link["jb_delay_ms_mean"] = float(sum((k + 0.5) * v for k, v in h.items()) / n)
        link["jb_delay_ms_min"] = float(min(h))
        link["jb_delay_ms_max"] = float(max(h) + 1)
    link["codec_accepted"] = cs.accepted
    link["codec_malformed"] = cs.malformed
    link["codec_bad_mac"] = cs.bad_mac
    link["codec_replayed"] = cs.replayed
    if cs.fenced:
        link["codec_fenced"] = cs.fenced
    return link


_drone_telemetry = maker(DroneTelemetry, post_init_done=True)
"""``DroneTelemetry(...)`` with ``link`` and ``extra`` already FrozenDicts (which its
``__post_init__`` keeps as they are), without the frozen dataclass's per-field
``object.__setattr__`` (:func:`mambo.frozen.maker`: the same object)."""
