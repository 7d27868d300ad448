"""Per-drone core of the ground station (pure: ``now`` in, bytes and telemetry out).

:class:`DroneStation` owns, for one drone: the mocap gate/staleness filter
(:mod:`groundstation.mocap_filter`), the live references (:mod:`groundstation.references`),
the outer loop with the optional filtered Smith predictor (:mod:`groundstation.outer_loop`)
and the command codec of :mod:`protocol.messages`. It never reads a clock, sleeps, logs at
tick rate or touches zenoh/asyncio, so the wall-time daemon (:mod:`groundstation.daemon`)
and the virtual-time harness of ``experiments/`` run the same code.

Station modes (``mode``)::

    idle      nothing is sent (the drone is on the ground or its own watchdog owns it)
    takeoff   ARM|TAKEOFF commands with z_r, outer loop active, until the drone reports
              flying and mocap z >= 0.9 z_r (or takeoff_timeout); refused until the
              station has heard the drone (its boot id and mode)
    flight    ARM commands, outer loop active
    landing   ARM|LAND commands, outer loop holds x, y; until the drone reports landed/idle,
              or mocap z < 0.05 m for 1 s, or land_timeout; then idle
    estop     ESTOP commands for estop_repeat s, then idle

Mocap staleness (tier of :class:`MocapFilter`) while flying: ``fresh``/``hold`` -> outer loop
on the last good position, carried on at its velocity over a dropout
(:meth:`MocapFilter.bridged`); ``level`` -> ARM|HOLD with phi_r = theta_r = 0 (level hover,
integrators frozen); ``land`` -> landing (reason recorded in ``events``).

Every mode transition is one row of :data:`TRANSITIONS` (``(mode, input) -> mode``, in the
style of h11's state table); :meth:`DroneStation._fire` is the only place that changes the
mode, and each change is a :class:`groundstation.events.ModeChanged` event.

Operator requests: :meth:`operator` validates and applies (``takeoff``, ``land``, ``goto``,
``scenario``, ``estop``, ``status``, ``arm``); a refusal raises
:class:`mambo.errors.SafetyError` (unsafe) or :class:`mambo.errors.ConfigError` (bad
argument), both with the reason. A ``scenario`` request is handed a :class:`Scenario` the shell resolved
(the core reads no file); without one only the built-in ``paper`` scenario exists.
"""

from __future__ import annotations

import math
from enum import StrEnum
from typing import TYPE_CHECKING, Any, TypeAlias

from groundstation.config import DroneConfig, fsp_params
from groundstation.events import (
    AttackDetected,
    CommandEncodeFailed,
    Event,
    HealthWarning,
    MocapIngestFailed,
    MocapTierChanged,
    ModeChanged,
    SteppedDown,
)
from groundstation.mocap_filter import Good, MocapFilter, MocapTier
from groundstation.outer_loop import OuterLoop, OuterOutput
from groundstation.references import References, Scenario
from mambo import paper
from mambo.errors import ConfigError, ProtocolError, SafetyError
from mambo.frozen import maker
from protocol.auth import CommandCodec, session_clock
from protocol.messages import Command, DroneTelemetry, FrozenDict, MocapFrame, StationTelemetry
from protocol.vocab import CommandFlags, DroneMode, StationMode

_NO_FLAGS = CommandFlags(0)
_LAND = CommandFlags.ARM | CommandFlags.LAND
_TAKEOFF = CommandFlags.ARM | CommandFlags.TAKEOFF
_LAND_S = _LAND | CommandFlags.SCENARIO
_TAKEOFF_S = _TAKEOFF | CommandFlags.SCENARIO
_ARM_S = CommandFlags.ARM | CommandFlags.SCENARIO
"""The command flags of a tick, made once (an IntFlag operation costs ~1 us)."""
_DM_CRASHED = DroneMode.CRASHED
_DM_LANDING = DroneMode.LANDING
_MT_FRESH = MocapTier.FRESH
_MT_HOLD = MocapTier.HOLD
_MT_LAND = MocapTier.LAND
_MT_NONE = MocapTier.NONE
_SM_ESTOP = StationMode.ESTOP
_SM_FLIGHT = StationMode.FLIGHT
_SM_LANDING = StationMode.LANDING
_SM_TAKEOFF = StationMode.TAKEOFF
_TO_FL = (StationMode.TAKEOFF, StationMode.FLIGHT)
_MT_LEVEL_LAND = (MocapTier.LEVEL, MocapTier.LAND)
_DM_IDLE_LANDED = (DroneMode.IDLE, DroneMode.LANDED)
_ARM = CommandFlags.ARM
_ESTOP = CommandFlags.ESTOP
_WITH_HOLD = {f: f | CommandFlags.HOLD for f in (_NO_FLAGS, _LAND, _TAKEOFF, _LAND_S, _TAKEOFF_S, _ARM_S, _ARM)}
"""Enum members and flag sets the tick uses, bound once (``StationMode.FLIGHT`` is an
attribute lookup on the enum class, ~0.1 us; ``flags | HOLD`` an IntFlag operation, ~1 us)."""
_make_command = maker(Command)
"""``Command(seq, t_send, phi_r, theta_r, z_r, flags, history, epoch)`` without the frozen
``__init__`` (:func:`mambo.frozen.maker`: half its cost, the same object; one per drone per tick)."""


class StationInput(StrEnum):
    """What can move the station's mode (operator requests, observations, timeouts)."""

    TAKEOFF = "takeoff"
    LAND = "land"
    ESTOP = "estop"
    AIRBORNE = "airborne"
    TAKEOFF_TIMEOUT = "takeoff_timeout"
    MOCAP_LOST = "mocap_lost"
    DRONE_DOWN = "drone_down"
    TOUCHDOWN = "touchdown"
    LAND_TIMEOUT = "land_timeout"
    ESTOP_DONE = "estop_done"
    FAIL = "fail"
    TAKEOFF_FAILED = "takeoff_failed"
    DRONE_SILENT = "drone_silent"
    DRONE_LANDING = "drone_landing"
    ATTACK = "attack"
    """The attack detector fired with ``on_attack = "hold"`` (:mod:`groundstation.detector`)."""
    FENCED = "fenced"
    """The drone follows a newer station (a higher epoch): this one steps down."""


_M, _I = StationMode, StationInput
TRANSITIONS: dict[tuple[StationMode, StationInput], StationMode] = {
    # operator
    (_M.IDLE, _I.TAKEOFF): _M.TAKEOFF,
    (_M.LANDING, _I.TAKEOFF): _M.TAKEOFF,
    (_M.ESTOP, _I.TAKEOFF): _M.TAKEOFF,
    (_M.TAKEOFF, _I.LAND): _M.LANDING,
    (_M.FLIGHT, _I.LAND): _M.LANDING,
    **{(m, _I.ESTOP): _M.ESTOP for m in StationMode},
    # observations and timeouts
    (_M.TAKEOFF, _I.AIRBORNE): _M.FLIGHT,
    (_M.TAKEOFF, _I.TAKEOFF_FAILED): _M.LANDING,
    (_M.TAKEOFF, _I.MOCAP_LOST): _M.LANDING,
    (_M.FLIGHT, _I.MOCAP_LOST): _M.LANDING,
    (_M.TAKEOFF, _I.DRONE_SILENT): _M.LANDING,
    (_M.FLIGHT, _I.DRONE_SILENT): _M.LANDING,
    # the drone's own word: its failsafe landing, a landing or a crash of its own
    (_M.FLIGHT, _I.DRONE_LANDING): _M.LANDING,
    (_M.TAKEOFF, _I.DRONE_DOWN): _M.IDLE,
    (_M.FLIGHT, _I.DRONE_DOWN): _M.IDLE,
    (_M.LANDING, _I.DRONE_DOWN): _M.IDLE,
    (_M.LANDING, _I.TOUCHDOWN): _M.IDLE,
    (_M.LANDING, _I.LAND_TIMEOUT): _M.IDLE,
    (_M.ESTOP, _I.ESTOP_DONE): _M.IDLE,
    # the shell's internal error around this drone
    (_M.TAKEOFF, _I.FAIL): _M.LANDING,
    (_M.FLIGHT, _I.FAIL): _M.LANDING,
    # the attack detector, on_attack = "hold": level hover, land on the drone's own estimate
    (_M.TAKEOFF, _I.ATTACK): _M.LANDING,
    (_M.FLIGHT, _I.ATTACK): _M.LANDING,
    # a newer station (higher epoch) flies the drone: this one steps down, sends nothing more
    **{(m, _I.FENCED): _M.IDLE for m in StationMode if m != _M.IDLE},
}
"""Every station mode transition: ``(mode, input) -> new mode``; a pair not in the table
leaves the mode unchanged (the caller checks :func:`allowed` first where that is a refusal)."""
ALARMING = frozenset({_I.MOCAP_LOST, _I.FAIL, _I.TAKEOFF_FAILED, _I.LAND_TIMEOUT, _I.DRONE_SILENT,
                      _I.DRONE_LANDING, _I.ATTACK})
"""Inputs whose transition is a fault (logged as a warning by the shell)."""
del _M, _I

FLYING = frozenset({StationMode.TAKEOFF, StationMode.FLIGHT, StationMode.LANDING})
DRONE_FLYING_MODES = frozenset({DroneMode.FLIGHT})
"""Drone modes (as the drone reports them) that confirm a take-off."""
DRONE_GROUND_MODES = frozenset({DroneMode.IDLE, DroneMode.LANDED, DroneMode.CRASHED})
"""Drone modes (as the drone reports them) that end a landing."""
NAN = math.nan
if TYPE_CHECKING:
    from groundstation.detector import Alarm, AttackDetector
    from groundstation.standby import StationState
    from mambo.design.inner_lqr import InnerDesign
    from mambo.design.outer_lqr import OuterDesign
    from mambo.design.smith_predictor import FSPDesign
    from mambo.design.uio import UIODesign

FspChoice: TypeAlias = "str | FSPDesign | tuple[FSPDesign, FSPDesign] | None"
"""``"auto"`` (from the config), one design (x, mirrored for y), an (x, y) pair, or None."""


def allowed(mode: StationMode, inp: StationInput) -> bool:
    """True when ``inp`` moves the station out of (or back into) ``mode``."""
    return (mode, inp) in TRANSITIONS


COORD_ABS_MAX = 1000.0
"""Any go-to coordinate beyond this (m) is absurd (before the flight-volume check)."""


def _num(args: dict[str, Any], name: str, *, required: bool, default: float | None = None) -> float | None:
    v = args.get(name, None)
    if v is None:
        if required:
            raise ConfigError(name, "missing (a number in m is required)")
        return default
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ConfigError(name, f"must be a number, got {v!r}")
    f = float(v)
    if not math.isfinite(f):
        raise ConfigError(name, f"must be finite, got {v!r}")
    if abs(f) > COORD_ABS_MAX:
        raise ConfigError(name, f"{f:g} m is absurd (|{name}| <= {COORD_ABS_MAX:g} m)")
    return f


class DroneStation:
    """Outer loop, mocap safety and modes for one drone.

    Parameters
    ----------
    config : DroneConfig
    codec : CommandCodec
        Encoder of the drone's authenticated commands.
    design : OuterDesign
        From :func:`mambo.design.outer_lqr.design_outer` (default: computed).
    fsp : "auto" | FSPDesign | (FSPDesign, FSPDesign) | None
        ``"auto"``: from the config (:func:`fsp_designs`: n_tau, fsp, alpha, fsp_model,
        inner_attitude_weight_scale); one FSPDesign: the theta_r -> x design, mirrored for
        y (``for_y_channel``); a pair: (x design, y design) used as they are.
    initial_seq : int
        Sequence number before the first command (the first one sent is ``initial_seq + 1``).
        The daemon passes ``protocol.messages.initial_seq(time.time())`` so that a restarted
        station continues above the seqs the drone's replay window has seen; virtual time 0.
    t0 : float
        Start of the session on the ``now`` clock: commands carry ``t_send =
        session_clock(now, t0)`` (compact on the wire however long the host is up).
    """

    takeoff_timeout = 15.0
    """A take-off that has not reached 0.9 z_r (mocap) with the drone in flight by then fails."""
    land_timeout = 20.0
    estop_repeat = 1.0
    silent_timeout = 2.0
    """Drone telemetry silent this long (s) while taking off or flying: the station lands the
    drone through the protocol (the drone's own watchdog lands it if commands stop too)."""
    reject_window = 1.5
    """After this long (s) of take-off commands, a drone that rejected them (bad MAC,
    malformed, replayed) and accepted none fails the take-off at once."""
    REJECT_COUNTERS = ("codec_bad_mac", "codec_malformed", "codec_replayed")
    """The drone's link statistics that count commands it refused."""
    gap_periods = 2.0
    """A tick more than this many outer periods after the previous one ends a *gap* (the
    station itself stalled: a loaded host, SIGSTOP, a swapped-out process). After a gap
    the predictor and the derivative memory restart from the first fresh mocap frame
    (:meth:`OuterLoop.resync`; hold until then) and, for ``stale_land`` s, stale mocap
    or silent drone telemetry are the station's own fault, not the drone's: no landing for
    them unless they are still stale after that grace (as long as the station would have
    waited for a frame without the stall; the drone holds in place meanwhile, HOLD). A
    0.25 s grace (``stale_hold``) landed the drone when zenoh delivered nothing for ~1 s
    after a 2 s SIGSTOP (1 run in 2-4 of tests/station/test_faults.py)."""

    def __init__(
        self,
        config: DroneConfig,
        codec: CommandCodec,
        design: OuterDesign | None = None,
        fsp: FspChoice = "auto",
        *,
        initial_seq: int = 0,
        t0: float = 0.0,
        epoch: int = 0,
    ) -> None:
        self.config = config
        self.drone_id = config.id
        self.codec = codec
        self._epoch = 0
        self.stepped_down = 0
        """0, or the higher epoch the drone was seen to follow: this station stepped down
        (sends no command, refuses take-off) until its own epoch is set above it."""
        self.drone_epoch = 0
        """The station epoch the drone last reported following (its sealed telemetry)."""
        self.epoch = epoch
        self.silent_timeout = config.drone_silent
        if design is None:
            from mambo.design.outer_lqr import design_outer

            design = design_outer()
        self.design = design
        if isinstance(fsp, str):
            if fsp != "auto":
                raise ValueError(f"fsp must be 'auto', an FSPDesign, a pair of them or None, got {fsp!r}")
            fsp = fsp_designs(config, float(getattr(design, "Ts", paper.T_s_o)))
        fsp_x: FSPDesign | None
        fsp_y: FSPDesign | None
        if isinstance(fsp, tuple):
            fsp_x, fsp_y = fsp
        else:
            fsp_x, fsp_y = fsp, None
        self.fsp = fsp
        """What drives the predictor: None, one FSPDesign (x, mirrored for y) or (x, y)."""
        # an outer design may bring its own observers (mambo.design.uio.design_lqg); the
        # attack detector below always uses the default ones
        uio = (getattr(design, "uio", None) or uio_designs(config, fsp_x.d if fsp_x is not None else config.n_tau,
                                                           float(getattr(design, "Ts", paper.T_s_o)))) \
            if config.uio else None
        self.loop = OuterLoop(design, fsp_x, tilt_max=config.tilt_max, fsp_y=fsp_y, uio=uio)
        self.detector: AttackDetector | None = None
        """The attack detector (``drones.<id>.detector``), None when off."""
        self.attack_hold = False
        """Latched by an alarm with ``on_attack = "hold"``: level commands until idle."""
        if config.detector:
            import numpy as np

            from groundstation.detector import AttackDetector

            d_uio = fsp_x.d if fsp_x is not None else config.n_tau
            Ts_o = float(getattr(design, "Ts", paper.T_s_o))
            # the watermark is secret: OS entropy (the lab replaces detector.rng for a seed)
            self.detector = AttackDetector(uio_designs(config, d_uio, Ts_o), np.random.default_rng(),
                                           tau_ms=1e3 * config.n_tau * Ts_o, watermark=config.watermark)
        self.t0 = float(t0)
        self.filter = MocapFilter.from_config(config)
        self.refs = References(0.0, 0.0, config.z_r)
        self.mode = StationMode.IDLE
        self.mode_since = 0.0
        self.reason = ""
        """Why the station is in its mode (e.g. 'operator', 'mocap lost')."""
        self.failure = ""
        """The last fault that forced a mode change (a failed take-off, a silent drone, lost
        mocap...), kept until the next confirmed take-off: what ``status`` reports as
        ``failure`` after the station is back in idle."""
        self.seq = int(initial_seq) & 0xFFFFFFFF
        self.sent = 0
        self.ticks = 0
        self.tier = MocapTier.NONE
        self.flags = CommandFlags(0)
        self.out = OuterOutput(0.0, 0.0, NAN, NAN)
        self.events: list[Event] = []
        """Typed events since the shell last took them (:meth:`take_events`)."""
        self.drone_mode = ""
        self.drone_t_rx = -math.inf
        self.drone_link: dict[str, Any] = {}
        self.drone_rejected = 0
        self.drone_pos = (NAN, NAN, NAN)
        self.drone_extra: dict[str, Any] = {}
        self.crashed = False
        """Latched when the drone reports ``crashed``: take-off is refused until ``reset``."""
        self.crash_reason = ""
        self._link0: dict[str, float] = {}
        self._link0_of: object = None
        self._link0_tuple: tuple[tuple[str, float], ...] = ()
        """The drone's link counters when the take-off started (what it did with our commands since)."""
        self._low_since: float | None = None
        self._rej_link: object = None
        self._rej_link0: object = None
        self._rej_result = False
        """:meth:`_rejecting` of the read-only ``drone_link`` ``_rej_link`` against ``_link0``
        ``_rej_link0`` (a take-off asks every tick; the drone's telemetry changes it less often)."""
        self._last_frame: object = None
        self.encode_errors = 0
        self.mocap_errors = 0
        """Frames whose ingest raised (counted as rejected-invalid; the first one is logged)."""
        self.period = float(getattr(design, "Ts", paper.T_s_o))
        self.track_of: Scenario | None = None
        """The scenario (a formation move, a go-to is not one) the tracking figures below are
        of: reset when another one starts."""
        self.track_err_max = 0.0
        """Worst 3-D distance (m) between the measured position and the playing scenario's
        reference at the same instant (the formation error), over the ticks in flight on
        fresh mocap since that scenario started."""
        self._track_sum2 = 0.0
        self._track_n = 0
        self.gaps = 0
        """Gaps in ticks seen (see ``gap_periods``)."""
        self.last_gap = 0.0
        """Length (s) of the last gap."""
        self._last_tick: float | None = None
        self._gap_at = -math.inf
        self._resync = False
        self.tel_values: TelValues | None = None
        """The last tick's telemetry values (:func:`telemetry_of`), None before the first."""

    @property
    def epoch(self) -> int:
        """This station's epoch, the fencing token in every command (uint32). Settable (a
        standby taking over: :func:`protocol.auth.station_epoch`); an epoch above the one
        that made this station step down makes it active again."""
        return self._epoch

    @epoch.setter
    def epoch(self, value: int) -> None:
        if type(value) is not int or not 0 <= value <= 0xFFFFFFFF:
            raise ValueError(f"epoch must be an int in 0 .. 2^32-1, got {value!r}")
        self._epoch = value
        if self.stepped_down and value > self.stepped_down:
            self.stepped_down = 0

    def _fenced(self, now: float, drone_epoch: int) -> None:
        """The drone follows ``drone_epoch`` > ours: step down (once per higher epoch)."""
        if drone_epoch <= self.stepped_down:
            return
        self.stepped_down = drone_epoch
        was = self.mode
        self._fire(now, StationInput.FENCED, f"drone follows a newer station (epoch {drone_epoch} > ours {self._epoch})")
        self.events.append(SteppedDown(now, self.drone_id, self._epoch, drone_epoch, str(was)))

    # -- inputs ----------------------------------------------------------------------------

    def on_mocap(self, now: float, frame: MocapFrame) -> bool:
        """Ingest one mocap frame received at ``now``; True when accepted by the gate."""
        self._last_frame = frame
        det = self.detector
        if det is not None:
            try:
                self._attack_events(now, det.frame(now, int(frame.seq), frame.x, frame.y, frame.z))
            except (AttributeError, TypeError, ValueError):
                pass  # the gate below counts a malformed frame
            if det.attacked and self.config.on_attack == "drop":
                self.filter.rejected += 1
                return False
        try:
            t: object
            if type(frame) is MocapFrame:  # the usual case: its fields without getattr
                valid, t = frame.valid, frame.t
            else:
                valid, t = getattr(frame, "valid", True), getattr(frame, "t", None)
            if not valid:
                self.filter.rejected += 1
                self.filter.rejected_invalid += 1
                return False
            return self.filter.push(now, t, frame.x, frame.y, frame.z)
        except (AttributeError, TypeError):
            self.filter.rejected += 1
            self.filter.rejected_invalid += 1
            return False
        except Exception as exc:  # noqa: BLE001 - bad remote input is counted, never fatal
            self.filter.rejected += 1
            self.filter.rejected_invalid += 1
            self.mocap_errors += 1
            if self.mocap_errors == 1:
                self.events.append(MocapIngestFailed(now, self.drone_id, f"{type(exc).__name__}: {exc}"[:200]))
            return False

    def on_drone_telemetry(self, now: float, tel: object) -> bool:
        """Ingest drone telemetry (a DroneTelemetry); False (counted) if unusable."""
        if not isinstance(tel, DroneTelemetry):
            self.drone_rejected += 1
            return False
        if tel.boot != self.codec.boot:  # the drone (re)started: our MACs must cover its boot id
            self.codec.boot = tel.boot
        self.drone_epoch = tel.epoch
        if tel.epoch > self._epoch:
            self._fenced(now, tel.epoch)
        self.drone_mode = tel.mode
        self.drone_t_rx = now
        link = tel.link  # read-only (a FrozenDict): kept as it is, so that the health checks
        # can tell by identity that it is the same as at their previous tick
        self.drone_link = link if type(link) is FrozenDict else dict(link)
        self.drone_extra = dict(tel.extra)
        self.drone_pos = (tel.x, tel.y, tel.z)
        if self.detector is not None and self.mode in FLYING:
            extra = self.drone_extra
            ts = extra.get("cmd_t_send")
            if isinstance(ts, (int, float)) and self.t0:  # the command's session clock -> ours
                extra = {**extra, "cmd_t_send": float(ts) + self.t0}
            self._attack_events(now, self.detector.link(now, self.drone_link, extra))
        if tel.mode == DroneMode.CRASHED and not self.crashed:
            self.crashed = True
            why = tel.extra.get("crash_reason")
            self.crash_reason = str(why)[:120] if why else "reported by the drone"
        return True

    # -- operator ----------------------------------------------------------------------------

    def flying(self) -> bool:
        return self.mode in FLYING

    def operator(
        self, now: float, op: str, args: dict[str, Any] | None = None, *, scenario: Scenario | None = None
    ) -> tuple[str, dict[str, Any]]:
        """Validate and apply an operator request; returns (message, data).

        ``scenario``: for ``op = "scenario"``, the scenario the shell resolved from the
        request (``args`` are then not looked at); without it only ``paper`` (built in).
        Raises SafetyError (refused as unsafe) or ConfigError (bad argument), with the reason.
        """
        args = dict(args or {})
        if op == "status":
            return "ok", self.status(now)
        if op == "arm":
            return "nothing to do: the drone is armed by take-off", {}
        if op == "takeoff":
            _reject_unknown(args, ("z",))
            z = _num(args, "z", required=False, default=self.config.z_r)
            assert z is not None
            zlo, zhi = self.config.volume.z
            if not (zlo <= z <= zhi):
                raise SafetyError(f"take-off refused: z={z:g} m is outside the flight volume [{zlo:g}, {zhi:g}] m")
            if not allowed(self.mode, StationInput.TAKEOFF):
                raise SafetyError(f"take-off refused: drone {self.drone_id} is already in {self.mode}")
            if self.stepped_down:
                raise SafetyError(
                    f"take-off refused: drone {self.drone_id} follows a newer station (epoch "
                    f"{self.stepped_down} > ours {self._epoch}); this station stepped down")
            if self.crashed or self.drone_mode == DroneMode.CRASHED:
                raise SafetyError(
                    f"take-off refused: drone {self.drone_id} crashed ({self.crash_reason or 'reported by the drone'}); "
                    f"check it, then `groundstation reset --drone {self.drone_id}`")
            if self.drone_mode == DroneMode.LANDING and now - self.drone_t_rx <= self.silent_timeout:
                # one truth: the drone's own landing (watchdog, battery, or ours) runs to its
                # touchdown; a take-off now would be an unplanned touch-and-go
                fs = self.drone_extra.get("failsafe")
                doing = f"its own failsafe landing ({fs})" if fs and fs not in ("none", "") else "landing"
                raise SafetyError(f"take-off refused: drone {self.drone_id} reports {doing}; "
                                  "wait until it reports landed")
            tier = self.filter.tier(now)
            if tier != MocapTier.FRESH:
                age = self.filter.age(now)
                detail = "no mocap frame received" if tier == MocapTier.NONE else f"last good frame {age:.2f} s old"
                raise SafetyError(f"take-off refused: no fresh mocap for drone {self.drone_id} ({detail})")
            if self.drone_t_rx == -math.inf:
                # the drone binds every command to its boot id, which only its telemetry tells:
                # before it, our commands would be refused; and a station restarted mid-flight
                # must not order a take-off while the drone runs its own failsafe landing
                raise SafetyError(f"take-off refused: no telemetry from drone {self.drone_id} yet "
                                  "(is it powered and on the link, with the right key?)")
            g = self.filter.last
            assert g is not None
            why = self.config.volume.why_outside(g.x, g.y, z)
            if why:
                raise SafetyError(f"take-off refused: drone is at ({g.x:.2f}, {g.y:.2f}): {why}")
            self.loop.reset(g.x, g.y, g.x, g.y)  # bumpless: zero tilt at rest
            if self.detector is not None:
                self.detector.reset(g.x, g.y)
            self.attack_hold = False
            self.refs.goto(g.x, g.y, z)
            self._link0 = self._link_counters()
            self._fire(now, StationInput.TAKEOFF, "operator")
            return f"taking off to z={z:g} m at ({g.x:.2f}, {g.y:.2f})", {"x": g.x, "y": g.y, "z": z}
        if op == "land":
            _reject_unknown(args, ())
            if self.mode == StationMode.LANDING:
                return "already landing", {}
            if not allowed(self.mode, StationInput.LAND):
                return f"not flying (mode {self.mode}); nothing to do", {}
            self._fire(now, StationInput.LAND, "operator")
            return "landing", {}
        if op == "estop":
            _reject_unknown(args, ())
            self._fire(now, StationInput.ESTOP, "operator")
            return "emergency stop: motors cut", {}
        if op == "reset":
            _reject_unknown(args, ())
            if self.mode in FLYING:
                raise SafetyError(f"reset refused: drone {self.drone_id} is in {self.mode}")
            if self.drone_mode == DroneMode.CRASHED:
                raise SafetyError(f"reset refused: drone {self.drone_id} still reports crashed "
                                  "(restart or repair it first)")
            was = self.crashed
            self.crashed, self.crash_reason = False, ""
            return ("crash acknowledged: take-off allowed again" if was else "nothing to reset"), {}
        if op == "goto":
            _reject_unknown(args, ("x", "y", "z"))
            x = _num(args, "x", required=True)
            y = _num(args, "y", required=True)
            z_cur = self.refs.at(now)[2]
            z = _num(args, "z", required=False, default=z_cur)
            assert x is not None and y is not None and z is not None
            why = self.config.volume.why_outside(x, y, z)
            if why:
                raise SafetyError(f"go-to refused: {why}")
            if self.mode not in (StationMode.TAKEOFF, StationMode.FLIGHT):
                raise SafetyError(f"go-to refused: drone {self.drone_id} is not flying (mode {self.mode}); take off first")
            self.refs.goto(x, y, z)
            return f"going to ({x:g}, {y:g}, {z:g})", {"x": x, "y": y, "z": z}
        if op == "scenario":
            if scenario is None:
                _reject_unknown(args, ("name",))
                name = args.get("name") or self.config.scenario
                if name != "paper":
                    raise ConfigError("name", f"unknown scenario {name!r} (built in: paper)")
                scenario = Scenario.paper(self.config.z_r)
            sc = scenario
            try:
                sc.check_volume(self.config.volume)
            except ConfigError as exc:
                raise SafetyError(f"scenario refused: {exc}") from None
            if self.mode not in (StationMode.TAKEOFF, StationMode.FLIGHT):
                raise SafetyError(f"scenario refused: drone {self.drone_id} is not flying (mode {self.mode}); take off first")
            self.refs.play(sc, now)
            return f"scenario {sc.name!r} started ({sc.duration:g} s of references)", {
                "name": sc.name,
                "duration": sc.duration,
            }
        raise ConfigError("op", f"unknown operation {op!r}")

    def status(self, now: float) -> dict[str, Any]:
        g = self.filter.last
        xr, yr, zr = self.refs.at(now)
        return {
            "drone": self.drone_id,
            "mode": str(self.mode),
            "reason": self.reason,
            "drone_mode": str(self.drone_mode) or "unknown",
            "drone_seen_s": _r(now - self.drone_t_rx) if math.isfinite(self.drone_t_rx) else None,
            "mocap": str(self.filter.tier(now)),
            "mocap_age_s": _r(self.filter.age(now)) if g is not None else None,
            "mocap_rate_hz": _r(self.filter.rate(now)),
            "mocap_rejected": self.filter.rejected,
            "x": _r(g.x) if g else None,
            "y": _r(g.y) if g else None,
            "z": _r(g.z) if g else None,
            "x_ref": _r(xr),
            "y_ref": _r(yr),
            "z_ref": _r(zr),
            "scenario": self.refs.playing,
            "fsp": bool(self.loop.has_fsp),
            "n_tau": self.config.n_tau,
            "seq": self.seq,
            "sent": self.sent,
            "epoch": self._epoch,
            "drone_epoch": self.drone_epoch,
            "drone_boot": self.codec.boot,
            "stepped_down": self.stepped_down or None,
            "crashed": self.crashed,
            "failure": self.failure or None,
            "stalls": self.gaps,
            "last_stall_s": _r(self.last_gap) if self.gaps else None,
            "drone_behind_ms": self.drone_extra.get("behind_ms"),
            "drone_catchup_max_ms": self.drone_extra.get("catchup_max_ms"),
            **self.track_status(),
            **self.drone_link_status(),
        }

    def _link_counters(self) -> dict[str, float]:
        out: dict[str, float] = {}
        for k, v in self.drone_link.items():
            if isinstance(v, (int, float)) and not isinstance(v, bool):
                out[k] = float(v)
        return out

    def _since_takeoff(self, key: str, counters: dict[str, float] | None = None) -> float:
        """How much one of the drone's link counters grew since the take-off started
        (``counters``: :meth:`_link_counters` already read)."""
        now_v = (self._link_counters() if counters is None else counters).get(key)
        if now_v is None:
            return 0.0
        return now_v - self._link0.get(key, 0.0)

    def drone_link_status(self) -> dict[str, Any]:
        """What the drone says it did with our commands (its link statistics), for status."""
        c = self._link_counters()
        names = {"codec_accepted": "drone_accepted", "codec_bad_mac": "drone_bad_mac",
                 "codec_replayed": "drone_replayed", "codec_malformed": "drone_malformed",
                 "jb_lost": "drone_lost", "jb_late": "drone_late", "jb_delay_ms_mean": "drone_delay_ms",
                 "codec_fenced": "drone_fenced"}
        return {out: (int(c[k]) if k != "jb_delay_ms_mean" else _r(c[k])) for k, out in names.items() if k in c}

    def takeoff_failure(self) -> str:
        """Why a take-off did not leave the ground, from what the drone and mocap say."""
        refused = sum(self._since_takeoff(k) for k in self.REJECT_COUNTERS)
        accepted = self._since_takeoff("codec_accepted")
        bad_mac = self._since_takeoff("codec_bad_mac")
        if not math.isfinite(self.drone_t_rx):
            return "no telemetry from the drone and mocap shows no climb: is the emulator/drone up and connected?"
        if refused > 0 and accepted == 0:
            if bad_mac > 0:
                return (f"the drone rejects our commands ({int(bad_mac)} bad MACs, none accepted): "
                        "key mismatch? (MAMBO_DRONE_KEY / key_file on both sides)")
            return f"the drone rejects our commands ({int(refused)} refused, none accepted)"
        if accepted == 0:
            return "the drone accepted none of our commands (are they reaching it? check the link)"
        g = self.filter.last
        z = f"{g.z:.2f} m" if g is not None else "unknown"
        return (f"not airborne after {self.takeoff_timeout:g} s: drone reports {self.drone_mode or 'nothing'}, "
                f"mocap z = {z}")

    # -- the tick ---------------------------------------------------------------------------

    def fail(self, now: float, reason: str) -> None:
        """An internal error of the shell around this station: a flying drone lands."""
        self._fire(now, StationInput.FAIL, reason)

    def _fire(self, now: float, inp: StationInput, reason: str) -> None:
        """Apply ``inp`` through :data:`TRANSITIONS` (the only place the mode changes); a
        pair not in the table changes nothing. A self-transition (estop while in estop)
        restarts the mode's timer."""
        new = TRANSITIONS.get((self.mode, inp))
        if new is None:
            return
        if new != self.mode:
            self.events.append(ModeChanged(now, self.drone_id, self.mode, new, reason, inp in ALARMING))
        if inp in ALARMING or inp == StationInput.DRONE_DOWN and "crash" in reason:
            self.failure = reason
        elif inp == StationInput.AIRBORNE:
            self.failure = ""
        self.mode = new
        self.mode_since = now
        self.reason = reason
        self._low_since = None

    def _attack_events(self, now: float, alarms: list[Alarm]) -> None:
        """Report the detector's new alarms and apply ``on_attack``."""
        for a in alarms:
            resp = self.config.on_attack
            self.events.append(AttackDetected(now, self.drone_id, a.kind, a.statistic, a.threshold,
                                              a.detail, resp))
            if resp == "hold" and self.mode in (StationMode.TAKEOFF, StationMode.FLIGHT):
                self.attack_hold = True
                self._fire(now, StationInput.ATTACK, f"attack detected ({a.kind}): {a.detail}")

    def take_events(self) -> list[Event]:
        """The events since the previous call (the shell logs and records them)."""
        ev = self.events
        self.events = []
        return ev

    def tick(self, now: float, frame: MocapFrame | None = None, *, late: float = 0.0) -> tuple[bytes | None, StationTelemetry]:
        """One outer tick at ``now`` (s). ``frame``: newest mocap frame if not yet ingested
        with :meth:`on_mocap` (a frame already seen is ignored). ``late``: lateness of this
        tick (s), for telemetry. Returns (command bytes or None, station telemetry):
        :meth:`step`, then :meth:`telemetry`."""
        data = self.step(now, frame, late=late)
        return data, self.telemetry()

    def telemetry(self) -> StationTelemetry:
        """The station telemetry of the last tick (:meth:`step`), built now from the values
        that tick recorded (:func:`telemetry_of`): the same object :meth:`tick` returns."""
        vals = self.tel_values
        if vals is None:
            raise RuntimeError("no tick yet: no station telemetry")
        return telemetry_of(vals)

    def step(self, now: float, frame: MocapFrame | None = None, *, late: float = 0.0) -> bytes | None:
        """:meth:`tick` without building the telemetry: the command bytes (or None); the
        tick's telemetry values are kept as :attr:`tel_values` (a tuple, cheap), so that a
        fleet whose telemetry is not due this tick pays nothing for it."""
        self.ticks += 1
        last, self._last_tick = self._last_tick, now
        if last is not None and now - last > self.gap_periods * self.period:
            self._after_gap(now, now - last)
        if frame is not None and frame is not self._last_frame:
            self.on_mocap(now, frame)
        f = self.filter
        tier = f.tier(now)
        if tier != self.tier:
            self.events.append(MocapTierChanged(now, self.drone_id, self.tier, tier))
            if tier in _MT_LEVEL_LAND and self.mode in FLYING:
                # past the bridge: the drone moves on its own (HOLD) while the position we
                # control on is frozen; fresh frames restart the predictor as after a stall
                self._resync = True
            self.tier = tier
        self._advance_mode(now, tier)
        det = self.detector
        if det is not None:
            lf = self._last_frame
            xyz = (lf.x, lf.y, lf.z) if isinstance(lf, MocapFrame) else None
            seq = int(lf.seq) if isinstance(lf, MocapFrame) else None
            q = (lf.qw, lf.qx, lf.qy, lf.qz) if isinstance(lf, MocapFrame) else None
            self._attack_events(now, det.step(now, xyz, self.mode == _SM_FLIGHT, seq, q))
        # a smooth reference (a trajectory) is previewed by the delay the predictor looks ahead,
        # with its velocity and acceleration as feed-forward; step and linear ones are not
        refs = self.refs
        sc = refs.scenario
        smooth = sc.smooth
        t_ref = now + self.config.n_tau * self.period if smooth else now
        ff: tuple[float, float, float, float] | None = None
        if smooth:  # (refs.at(t_ref), refs.derivatives(t_ref)) with one bisection
            (xr, yr, zr), ff = sc.at_derivatives(refs.elapsed(t_ref))
        else:
            xr, yr, zr = refs.at(t_ref)
        g = f.last
        playing = sc.name  # refs.playing
        if smooth or playing != "hold":  # a step/linear reference is at now already
            self._track(now, g, tier, None if smooth else (xr, yr, zr))
        data: bytes | None = None
        flags = _NO_FLAGS
        mode = self.mode
        if mode in FLYING and g is not None:
            scen = playing not in ("hold", "")
            if mode == _SM_LANDING:
                flags = _LAND_S if scen else _LAND
            elif mode == _SM_TAKEOFF:
                flags = _TAKEOFF_S if scen else _TAKEOFF
            else:
                flags = _ARM_S if scen else _ARM
            # the predictor records the command only once it is really encoded (a failed
            # encode sends nothing: the drone keeps its previous command, so does the FSP)
            wm = (0.0, 0.0)
            if self.attack_hold:  # an attack with on_attack = "hold": level, land on its own estimate
                out = self.loop.override(g.x, g.y, 0.0, 0.0, commit=False)
                flags = _WITH_HOLD[flags]
            elif tier == _MT_FRESH or (tier == _MT_HOLD and not self._resync):
                if self._resync:  # the first fresh frame after a gap of ours or of mocap's
                    self._resync = False
                    self.loop.resync(g.x, g.y)
                bx, by = f.bridged(now)  # carried over a marker dropout, not frozen
                out = self.loop.step(bx, by, xr, yr, commit=False, ff=ff)
                if det is not None and det.wm > 0.0:
                    wm = det.watermark()
                    tm = self.config.tilt_max
                    out = out._replace(phi_r=max(-tm, min(tm, out.phi_r + wm[0])),
                                       theta_r=max(-tm, min(tm, out.theta_r + wm[1])))
            else:  # level hover on stale mocap
                out = self.loop.override(g.x, g.y, 0.0, 0.0, commit=False)
                flags = _WITH_HOLD[flags]
            data = self._encode(now, out.phi_r, out.theta_r, zr, flags)
            if data is not None:
                self.loop.sent(out.phi_r, out.theta_r)
                if det is not None:
                    det.sent(out.phi_r, out.theta_r, wm)
            self.out = out
        elif self.mode == _SM_ESTOP:
            flags = _ESTOP
            data = self._encode(now, 0.0, 0.0, None, flags)
            self.out = OuterOutput(0.0, 0.0, NAN, NAN)
        else:
            self.out = OuterOutput(NAN, NAN, NAN, NAN)
        self.flags = flags
        lp = self.loop
        self.tel_values = (now, g, xr, yr, zr, self.out, self.seq, late, self.mode, tier,
                           f.age(now) if g else None, f.rate(now), f.rejected, flags, data is not None,
                           lp.integrators, lp.saturated, lp.has_fsp, self.drone_mode)
        return data

    def _track(self, now: float, g: Good | None, tier: MocapTier,
               ref: tuple[float, float, float] | None) -> None:
        """Formation (tracking) error of this tick against the playing scenario (``ref``:
        its reference at ``now``, when the caller has it)."""
        sc = self.refs.scenario
        if sc is not self.track_of:
            self.track_of = sc
            self.track_err_max, self._track_sum2, self._track_n = 0.0, 0.0, 0
        if g is None or tier != _MT_FRESH or self.mode != _SM_FLIGHT:
            return
        xr, yr, zr = self.refs.at(now) if ref is None else ref
        e = math.sqrt((g.x - xr) ** 2 + (g.y - yr) ** 2 + (g.z - zr) ** 2)
        if e > self.track_err_max:
            self.track_err_max = e
        self._track_sum2 += e * e
        self._track_n += 1

    def track_status(self) -> dict[str, Any]:
        """The formation error of the last scenario flown (``status``)."""
        if self.track_of is None:
            return {"track_scenario": None, "track_err_max_m": None, "track_err_rms_m": None, "track_ticks": 0}
        n = self._track_n
        return {"track_scenario": self.track_of.name, "track_err_max_m": _r(self.track_err_max) if n else None,
                "track_err_rms_m": _r(math.sqrt(self._track_sum2 / n)) if n else None, "track_ticks": n}

    def _after_gap(self, now: float, gap: float) -> None:
        """The previous tick was ``gap`` s ago (see ``gap_periods``)."""
        self.gaps += 1
        self.last_gap = gap
        self._gap_at = now
        if self.mode in FLYING:
            self._resync = True
            self.events.append(HealthWarning(
                now, self.drone_id, "stall",
                f"no tick for {gap:.2f} s (the station stalled): the predictor restarts from fresh "
                f"mocap, holding until then; landing only if mocap is still stale after "
                f"{self.filter.stale_land:g} s"))

    def in_gap_grace(self, now: float) -> bool:
        """True for ``stale_land`` s after a gap of the station's own ticks."""
        return now - self._gap_at <= self.filter.stale_land

    def _encode(self, now: float, phi: float, theta: float, zr: float | None, flags: CommandFlags) -> bytes | None:
        """Encode the next command; seq and counters advance only when it succeeds. Nothing
        once this station stepped down (a newer one flies the drone)."""
        if self.stepped_down:
            return None
        seq = (self.seq + 1) & 0xFFFFFFFF
        try:
            t = now - self.t0  # session_clock(now, t0), inline
            data = self.codec.encode(_make_command(seq, t if t > 0.0 else 0.0, phi, theta, zr, flags, (),
                                                   self._epoch))
        except ProtocolError as exc:  # never fatal: counted and reported
            self.encode_errors += 1
            self.events.append(CommandEncodeFailed(now, self.drone_id, str(exc)))
            return None
        self.seq = seq
        self.sent += 1
        return data

    def _advance_mode(self, now: float, tier: MocapTier) -> None:
        m = self.mode
        age = now - self.mode_since
        dm = self.drone_mode
        g = self.filter.last
        I = StationInput
        if m not in FLYING:
            self._resync = False
        if m in _TO_FL:
            # our own stall made the inputs look stale (in_gap_grace(now), inline)
            grace = now - self._gap_at <= self.filter.stale_land
            if tier == _MT_NONE or (tier == _MT_LAND and not grace):
                self._fire(now, I.MOCAP_LOST, "mocap lost")
                return
            silent = now - self.drone_t_rx
            if math.isfinite(silent) and silent > self.silent_timeout and not grace:
                self._fire(now, I.DRONE_SILENT, f"no drone telemetry for {silent:.1f} s: landing it "
                           "(commands say LAND; its own watchdog lands it if they do not reach it)")
                return
            if dm == _DM_CRASHED:
                self._fire(now, I.DRONE_DOWN, f"drone crashed ({self.crash_reason})")
                return
        if m == _SM_TAKEOFF:
            # (take-off needs the drone heard once: its telemetry says when it is airborne)
            up = g is not None and g.z >= 0.9 * self.refs.at(now)[2] and tier == _MT_FRESH
            if up and dm in DRONE_FLYING_MODES:
                self._fire(now, I.AIRBORNE, "airborne")
            elif age > self.reject_window and self._rejecting():
                self._fire(now, I.TAKEOFF_FAILED, "take-off failed: " + self.takeoff_failure())
            elif age > self.takeoff_timeout:
                self._fire(now, I.TAKEOFF_FAILED, "take-off failed: " + self.takeoff_failure())
        elif m == _SM_FLIGHT:
            if dm == _DM_LANDING:
                fs = self.drone_extra.get("failsafe")
                self._fire(now, I.DRONE_LANDING, f"the drone is landing on its own{f' (failsafe {fs})' if fs else ''}")
            elif dm in _DM_IDLE_LANDED:
                self._fire(now, I.DRONE_DOWN, f"the drone reports {dm}: it landed on its own")
        elif m == _SM_LANDING:
            if age > 0.5 and dm in DRONE_GROUND_MODES:
                self._fire(now, I.DRONE_DOWN, f"drone {dm}")
                return
            # touchdown seen by mocap: 1 s on the ground (a drone whose own land detector is
            # slower finishes its landing without us: its watchdog never cancels a landing)
            if g is not None and g.z < 0.05 and tier == _MT_FRESH:
                if self._low_since is None:
                    self._low_since = now
                elif now - self._low_since > 1.0:
                    self._fire(now, I.TOUCHDOWN, "touched down")
                    return
            else:
                self._low_since = None
            if age > self.land_timeout:
                silent = now - self.drone_t_rx
                if math.isfinite(silent) and silent > self.silent_timeout:
                    self._fire(now, I.LAND_TIMEOUT, f"drone lost: no telemetry for {silent:.0f} s")
                else:
                    self._fire(now, I.LAND_TIMEOUT, "landing timeout")
        elif m == _SM_ESTOP and age > self.estop_repeat:
            self._fire(now, I.ESTOP_DONE, "after estop")

    def _rejecting(self) -> bool:
        """The drone refused our take-off commands and accepted none of them."""
        link = self.drone_link
        if link is self._rej_link and self._link0 is self._rej_link0:  # as at the previous tick
            return self._rej_result
        c = self._link_counters()  # once per tick, not once per counter
        refused = sum(self._since_takeoff(k, c) for k in self.REJECT_COUNTERS)
        r = refused >= 5 and self._since_takeoff("codec_accepted", c) == 0
        if type(link) is FrozenDict:  # read-only: the same answer as long as it and _link0 stay
            self._rej_link, self._rej_link0, self._rej_result = link, self._link0, r
        return r

    # -- mirrored state (a standby station, groundstation.standby) ---------------------------

    def snapshot(self, now: float, station: str, epoch: int = 0) -> StationState:
        """This drone's control state at ``now`` as typed, immutable state (pure)."""
        from groundstation.standby import MAX_POINTS, RefState, StationState

        sc = self.refs.scenario
        pts = sc.points if len(sc.points) <= MAX_POINTS else ((0.0, *self.refs.at(now)),)
        refs = RefState(sc.name if len(sc.points) <= MAX_POINTS else "hold", sc.kind, pts,
                        self.refs.elapsed(now) if len(sc.points) <= MAX_POINTS else 0.0)
        return StationState(
            drone=self.drone_id, station=station, epoch=int(epoch), seq=self.seq,
            t_send=session_clock(now, self.t0), mode=self.mode, mode_age=now - self.mode_since,
            reason=self.reason[:256], failure=self.failure[:256], refs=refs, loop=self.loop.snapshot(),
            attack_hold=self.attack_hold, crashed=self.crashed, crash_reason=self.crash_reason[:256],
            redundancy=int(self.codec.history), link0=self._link0_items(),
        )

    def _link0_items(self) -> tuple[tuple[str, float], ...]:
        """``_link0`` as the snapshot carries it (sorted, at most 64), made once per
        take-off (``_link0`` is only ever replaced, never changed in place)."""
        if self._link0_of is not self._link0:
            self._link0_of = self._link0
            self._link0_tuple = tuple(sorted(self._link0.items()))[:64]
        return self._link0_tuple

    def restore(self, now: float, st: StationState, age: float = 0.0, *, seq_jump: int = 0) -> None:
        """Fly on from ``st`` (another station's snapshot, ``age`` s old at ``now``): mode and
        its timer, references and scenario progress, the outer loop's memory, the seq (plus
        ``seq_jump``) and the session clock of ``t_send`` continue; the live inputs (mocap
        filter, the drone's view) are this station's own. A snapshot older than the stall
        bound (``gap_periods``) restarts the predictor and the derivative memory from the
        first fresh mocap frame, as after a stall of our own (integrators kept). ValueError
        (nothing changed) when the state does not fit this station's configuration."""
        if st.drone != self.drone_id:
            raise ValueError(f"state of drone {st.drone!r} restored into drone {self.drone_id!r}")
        sc = Scenario(st.refs.points, st.refs.kind, st.refs.name)  # ConfigError is a ValueError
        self.loop.restore(st.loop)
        age = max(0.0, float(age))
        self.refs.play(sc, now - (st.refs.elapsed + age))
        if self.mode != st.mode:
            self.events.append(ModeChanged(now, self.drone_id, self.mode, st.mode, "taken over", False))
        self.mode = st.mode
        self.mode_since = now - (st.mode_age + age)
        self.reason, self.failure = st.reason, st.failure
        self.seq = (st.seq + int(seq_jump)) & 0xFFFFFFFF
        self.t0 = now - (st.t_send + age)
        self.attack_hold, self.crashed, self.crash_reason = st.attack_hold, st.crashed, st.crash_reason
        self.codec.history = st.redundancy
        self._link0 = dict(st.link0)
        self._low_since = None
        self._last_tick = None
        self._resync = self.mode in FLYING and age > self.gap_periods * self.period


def fsp_designs(config: DroneConfig, Ts: float) -> tuple[FSPDesign, FSPDesign] | None:
    """The (x, y) filtered Smith predictor designs of a drone from its config, or None when
    off (:func:`groundstation.config.fsp_params` decides on/off and alpha).

    ``fsp_model = "double_integrator"``: the paper's (11) on x, mirrored for y
    (``for_y_channel``). ``"inner_loop"``: the inner LQR of the drone (Q_i with the phi,
    theta weights times ``inner_attitude_weight_scale``, R_i) closed around the double
    integrator, per channel with :func:`nominal_from_inner` (its y model carries gain_sign
    -1 itself)."""
    params = fsp_params(config)
    if params is None:
        return None
    d, alpha = params
    from mambo.design.smith_predictor import design_fsp, for_y_channel, nominal_from_inner

    if config.fsp_model == "inner_loop":
        inner = inner_design(config.inner_attitude_weight_scale)
        return (
            design_fsp(d, alpha, Ts, nominal=nominal_from_inner(inner, "x", Ts)),
            design_fsp(d, alpha, Ts, nominal=nominal_from_inner(inner, "y", Ts)),
        )
    fx = design_fsp(d, alpha, Ts)
    return fx, for_y_channel(fx)


def uio_designs(config: DroneConfig, d: int, Ts: float) -> tuple[UIODesign, UIODesign]:
    """The (x, y) unknown-input observers of a drone (:mod:`mambo.design.uio`): its inner
    loop as ``inner_attitude_weight_scale`` describes it, the delay ``d`` the predictor
    assumes (the config's n_tau without a predictor)."""
    from mambo.design.uio import design_uio_pair

    return design_uio_pair(inner_design(config.inner_attitude_weight_scale), d, Ts)


def inner_design(attitude_weight_scale: float = 1.0) -> InnerDesign:
    """The drone's inner LQR as the station models it: ``design_inner(Q=diag(Q_i with
    Q_i(phi), Q_i(theta) times attitude_weight_scale), R=diag(R_i))``."""
    import numpy as np

    from mambo.design.inner_lqr import design_inner

    q = list(paper.Q_i)
    q[1] *= attitude_weight_scale
    q[2] *= attitude_weight_scale
    return design_inner(Q=np.diag(q), R=np.diag(paper.R_i))


def _reject_unknown(args: dict[str, Any], allowed: tuple[str, ...]) -> None:
    for k in args:
        if k not in allowed:
            raise ConfigError(str(k), f"unexpected argument (expected: {', '.join(allowed) or 'none'})")


def _r(v: float, nd: int = 4) -> float | None:
    return round(v, nd) if math.isfinite(v) else None


def _j(v: Any) -> Any:
    """JSON-safe scalar: NaN/inf -> None."""
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


TelValues: TypeAlias = "tuple[Any, ...]"
"""What one tick records for its telemetry (:attr:`DroneStation.tel_values`): (now, good
frame or None, x_ref, y_ref, z_ref, OuterOutput, seq, late (s), mode, mocap tier, mocap age
(s) or None, mocap rate (Hz), rejected frames, flags, sent, (e_ix, e_iy), (sat phi, sat
theta), has FSP, drone mode)."""


def telemetry_of(v: TelValues) -> StationTelemetry:
    """The :class:`StationTelemetry` of one tick's recorded values (:attr:`DroneStation.tel_values`)."""
    (now, g, xr, yr, zr, out, seq, late, mode, tier, age, rate, rejected, flags, sent,
     integ, sat, fsp, drone_mode) = v
    return StationTelemetry(
        t=now,
        x=g.x if g else NAN,
        y=g.y if g else NAN,
        z=g.z if g else NAN,
        x_ref=xr,
        y_ref=yr,
        z_ref=zr,
        x_pred=out.x_pred,
        y_pred=out.y_pred,
        phi_r=out.phi_r,
        theta_r=out.theta_r,
        seq=seq,
        late_ms=late * 1e3,
        mode=str(mode),
        extra=FrozenDict({  # what StationTelemetry makes of a dict (scalar values)
            "mocap": str(tier),
            "mocap_age_ms": _r(age * 1e3) if age is not None else None,
            "mocap_rate": _r(rate),
            "rejected": rejected,
            "flags": int(flags),
            "sent": sent,
            "e_ix": _r(integ[0]),
            "e_iy": _r(integ[1]),
            "sat": bool(sat[0] or sat[1]),
            "fsp": fsp,
            "drone_mode": str(drone_mode),
        }),
    )


STATION_FIELDS = (
    "t", "x", "y", "z", "x_ref", "y_ref", "z_ref", "x_pred", "y_pred", "phi_r", "theta_r",
    "seq", "late_ms", "mode",
)  # fmt: skip
DRONE_FIELDS = (
    "t", "x", "y", "z", "mode", "phi", "theta", "psi", "z_est", "phi_est", "theta_est",
    "psi_est", "phi_r", "theta_r", "z_r",
)  # fmt: skip


def station_line(drone_id: str, tel: StationTelemetry) -> dict[str, Any]:
    """The JSON-lines contract of a station sample (see docs/groundstation.md): drone,
    source="station", the StationTelemetry fields, then its ``extra`` entries (not
    overriding them)."""
    d: dict[str, Any] = {"drone": drone_id, "source": "station"}
    for k in STATION_FIELDS:
        d[k] = _j(getattr(tel, k))
    for k, v in tel.extra.items():
        d.setdefault(k, _j(v))
    return d


def drone_line(drone_id: str, tel: DroneTelemetry) -> dict[str, Any]:
    """The JSON-lines contract of a drone sample: drone, source="drone", the DroneTelemetry
    fields, ``link`` (jitter-buffer statistics) and the ``extra`` entries."""
    d: dict[str, Any] = {"drone": drone_id, "source": "drone"}
    for k in DRONE_FIELDS:
        d[k] = _j(getattr(tel, k))
    d["link"] = {k: _j(v) for k, v in tel.link.items()}
    for k, v in tel.extra.items():
        d.setdefault(k, _j(v))
    return d
