"""The members of a batched :class:`drone_emulator.fleet.Fleet`: the single-drone objects
with their per-tick state kept in the fleet's logic array (one column per member).

A member is a :class:`drone_emulator.drone.Drone` (its ``modes`` a
:class:`drone_emulator.modes.FlightModes`, its ``hold`` a
:class:`drone_emulator.inner_loop.VelocityHold`) whose attributes that change every tick
(flight mode, motors, failsafe, z_r, z_target, the mode timers, phi_r, theta_r, the trim,
holding, the hold's integrals, the last command time, t, ticks, thrust_cmd, u_prev, the
setpoint) are properties onto the fleet's arrays: the fleet advances every member's logic in
one compiled pass (:func:`drone_emulator.kernels.member_logic`) and the objects' own methods
(operator requests, received commands, the rare per-member ticks of an event) read and
write the same values. Everything else is the member's own object as a lone drone has it.

The fleet asks a member's jitter buffer only from the instant it may act on
(``JitterBuffer.quiet_until``, refreshed after every ``receive_command`` and every tick that
asked it): bytes pushed into ``member.jitter`` directly, bypassing ``receive_command``, are
seen only once that instant comes (call ``refresh_jitter(member)`` after such a push).

Pure: no I/O, no clock.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from drone_emulator import kernels as kn
from drone_emulator.drone import Drone, _int_and
from drone_emulator.estimator import IB
from drone_emulator.inner_loop import VelocityHold
from drone_emulator.modes import Failsafe, FlightModes
from protocol.jitter_buffer import Setpoint
from protocol.messages import DroneTelemetry
from protocol.vocab import CommandFlags, DroneMode, SetpointStatus

if TYPE_CHECKING:
    from drone_emulator.fleet import Fleet

Arr = npt.NDArray[np.float64]

MODE_CODE = {DroneMode.IDLE: 0, DroneMode.LANDED: 1, DroneMode.CRASHED: 2,
             DroneMode.TAKEOFF: 3, DroneMode.FLIGHT: 4, DroneMode.LANDING: 5}
"""Flight modes as small ints (<= 2: on the ground, as ``drone._ON_GROUND``)."""
MODE_OF = {v: k for k, v in MODE_CODE.items()}
FS_CODE = {Failsafe.NONE: 0, Failsafe.LEVEL: 1, Failsafe.LAND: 2, Failsafe.BATTERY: 3,
           Failsafe.ESTOP: 4}
FS_OF = {v: k for k, v in FS_CODE.items()}
SP_CODE = {SetpointStatus.NONE: 0, SetpointStatus.FRESH: 1, SetpointStatus.RECOVERED: 2,
           SetpointStatus.HELD: 3}
_HOLD_BIT = int(CommandFlags.HOLD)
_ESTOP_BIT = int(CommandFlags.ESTOP)
_SP_NONE = SetpointStatus.NONE
_VARIANTS = ("full", "takeoff", "ground")
"""The estimator's variants by code (``kernels.X_VAR``)."""
_MODE_METHODS = frozenset(n for n in dir(FlightModes) if not n.startswith("__")
                          and callable(getattr(FlightModes, n)))


def _float_row(row: int, doc: str) -> Any:
    def get(self: Any) -> float:
        return float(self._L[row, self._i])

    def put(self: Any, v: float) -> None:
        self._L[row, self._i] = v

    return property(get, put, doc=doc)


def _bool_row(row: int, doc: str) -> Any:
    def get(self: Any) -> bool:
        return bool(self._L[row, self._i] != 0.0)

    def put(self: Any, v: bool) -> None:
        self._L[row, self._i] = 1.0 if v else 0.0

    return property(get, put, doc=doc)


def _opt_row(row: int, doc: str) -> Any:
    def get(self: Any) -> float | None:
        v = float(self._L[row, self._i])
        return None if math.isnan(v) else v

    def put(self: Any, v: float | None) -> None:
        self._L[row, self._i] = math.nan if v is None else v

    return property(get, put, doc=doc)


def _code_row(row: int, code: dict[Any, int], of: dict[int, Any], doc: str) -> Any:
    def get(self: Any) -> Any:
        return of[int(self._L[row, self._i])]

    def put(self: Any, v: Any) -> None:
        self._L[row, self._i] = code[v]

    return property(get, put, doc=doc)


class MemberModes(FlightModes):
    """``FlightModes`` of a fleet member: its per-tick state in the fleet's array. A method
    replaced on the instance (a test's injected failure) makes the member tick in Python."""

    _L: Arr
    _i: int
    mode = _code_row(kn.L_MODE, MODE_CODE, MODE_OF, "Flight mode.")
    motors_on = _bool_row(kn.L_MON, "Motors on.")
    failsafe = _code_row(kn.L_FS, FS_CODE, FS_OF, "Failsafe in force.")
    z_r = _float_row(kn.L_ZR, "Altitude reference in force (m).")
    z_target = _float_row(kn.L_ZT, "Altitude z_r moves to (m).")
    t_takeoff = _opt_row(kn.L_TTO, "Take-off time (s) or None.")
    _settle = _float_row(kn.L_SETTLE, "Take-off settle timer (s).")
    _touch = _float_row(kn.L_TOUCH, "Touchdown timer (s).")
    watchdog_armed = _bool_row(kn.L_WA, "The watchdog counts command ages.")

    def __setattr__(self, name: str, value: Any) -> None:
        if name in _MODE_METHODS:
            self._L[kn.L_CUSTOM, self._i] = 1.0
        object.__setattr__(self, name, value)


class MemberHold(VelocityHold):
    """``VelocityHold`` of a fleet member: the integrals X, Y in the fleet's array."""

    __slots__ = ("_L", "_i")

    def __init__(self, L: Arr, i: int, hold: VelocityHold) -> None:
        self._L = L
        self._i = i
        super().__init__(hold.kp, hold.ki, hold.tilt_max, hold.Ts)
        self.X, self.Y = hold.X, hold.Y

    X = _float_row(kn.L_HX, "Integral of the estimated x velocity (m).")
    Y = _float_row(kn.L_HY, "Integral of the estimated y velocity (m).")


class Member(Drone):
    """A batched fleet member (see the module docstring)."""

    _L: Arr
    _i: int
    _f: Fleet
    _sp_obj: Setpoint | None
    t = _float_row(kn.L_T, "True time of the last tick (s).")
    phi_r = _float_row(kn.L_PHI, "Roll reference of the last tick (rad).")
    theta_r = _float_row(kn.L_TH, "Pitch reference of the last tick (rad).")
    holding = _bool_row(kn.L_HOLDING, "The velocity hold commands phi_r/theta_r.")
    _last_valid = _opt_row(kn.L_LV, "True time of the last valid command (s) or None.")

    @property
    def ticks(self) -> int:
        return int(self._L[kn.L_TICKS, self._i])

    @ticks.setter
    def ticks(self, v: int) -> None:
        self._L[kn.L_TICKS, self._i] = v

    @property
    def _trim(self) -> tuple[float, float]:
        L, i = self._L, self._i
        return (float(L[kn.L_TRP, i]), float(L[kn.L_TRT, i]))

    @_trim.setter
    def _trim(self, v: tuple[float, float]) -> None:
        self._L[kn.L_TRP, self._i], self._L[kn.L_TRT, self._i] = v

    @property
    def thrust_cmd(self) -> tuple[float, float, float, float]:
        a, b, c, d = self._f.thrust_cmd[:, self._i].tolist()
        return (a, b, c, d)

    @thrust_cmd.setter
    def thrust_cmd(self, v: tuple[float, float, float, float]) -> None:
        self._f.thrust_cmd[:, self._i] = v

    @property
    def u_prev(self) -> tuple[float, float, float, float]:
        a, b, c, d = self._f.u_prev[:, self._i].tolist()
        return (a, b, c, d)

    @u_prev.setter
    def u_prev(self, v: tuple[float, float, float, float]) -> None:
        self._f.u_prev[:, self._i] = v

    @property
    def setpoint(self) -> Setpoint | None:
        """The setpoint of the last tick (made on read when the buffer was quiet)."""
        L, i = self._L, self._i
        if L[kn.L_Q, i] != 0.0:
            return self.jitter.steady(float(L[kn.L_DT, i]))
        return self._sp_obj

    @setpoint.setter
    def setpoint(self, v: Setpoint | None) -> None:
        self._sp_obj = v
        self._L[kn.L_Q, self._i] = 0.0

    def telemetry(self, now: float) -> DroneTelemetry:
        """:meth:`Drone.telemetry`, the values read from the fleet's arrays (the same message)."""
        f, L, i = self._f, self._L, self._i
        X = f._X
        es = f.E[:, i].tolist()
        if self.readings is None:  # before the first tick
            temp = baro = z_us = None
        else:
            rd = f._RD[:, i].tolist()
            temp, baro = rd[kn.R_TEMP], rd[kn.R_BARO]
            z_us = rd[kn.R_ZUS] if rd[kn.R_USV] != 0.0 else None
        lc = L[:, i].tolist()
        if lc[kn.L_Q] != 0.0:
            st = self.jitter.setpoint_in_force.status
        else:
            sp = self._sp_obj
            st = sp.status if sp else _SP_NONE
        return self._telemetry(
            now, f.S[0:6, i].tolist(), es, float(X[kn.X_PSI, i]), es[IB],
            _VARIANTS[int(X[kn.X_VAR, i])], int(X[kn.X_SPIKES, i]), temp, baro, z_us,
            MODE_OF[int(lc[kn.L_MODE])], FS_OF[int(lc[kn.L_FS])], lc[kn.L_ZR], st,
            float(f.u_prev[0, i]), f.n_sat[i], lc[kn.L_PHI], lc[kn.L_TH])

    def _deliver(self, now: float, data: bytes) -> bool:
        """:meth:`Drone._deliver`, then when the buffer next acts (a push changes that, never
        its setpoint in force)."""
        try:
            cmd = self.codec.decode(data)
            if _int_and(cmd.flags, _ESTOP_BIT) and self.modes.mode != DroneMode.CRASHED:
                self.modes.estop(now)  # acted upon at arrival, not at playout (docs/protocol.md)
            jb = self.jitter
            try:
                jb.push(self.clock_offset + (1.0 + self.clock_drift) * now, cmd)
            finally:
                if self.link is None:
                    self._L[kn.L_JT, self._i] = jb.quiet_until()
        except Exception:  # noqa: BLE001 - network input must never kill the drone
            self.rejected += 1
            return False
        return True


def refresh_jitter(d: Member) -> None:
    """Member ``d``'s jitter-buffer rows: the instant before which it stays quiet (``-inf``
    with a link stage, whose deliveries are polled every tick) and the setpoint in force
    (what it then returns)."""
    L, i = d._L, d._i
    jb = d.jitter
    L[kn.L_JT, i] = jb.quiet_until() if d.link is None else -math.inf
    set_rows(L, i, kn.L_IPHI, jb.setpoint_in_force)


def set_rows(L: Arr, i: int, r0: int, sp: Setpoint) -> None:
    """Setpoint ``sp`` into the six rows from ``r0`` (phi_r, theta_r, z_r, has z_r, status
    code, HOLD flag) of column ``i``."""
    z = sp.z_r
    L[r0, i] = sp.phi_r
    L[r0 + 1, i] = sp.theta_r
    L[r0 + 2, i] = 0.0 if z is None else z
    L[r0 + 3, i] = 0.0 if z is None else 1.0
    L[r0 + 4, i] = SP_CODE[sp.status]
    L[r0 + 5, i] = 1.0 if _int_and(sp.flags, _HOLD_BIT) else 0.0


_DRONE_ROWS = {"t": kn.L_T, "phi_r": kn.L_PHI, "theta_r": kn.L_TH}
_MODE_ROWS = {"z_r": kn.L_ZR, "z_target": kn.L_ZT, "_settle": kn.L_SETTLE, "_touch": kn.L_TOUCH}


def adopt(fleet: Fleet, i: int, d: Drone, L: Arr) -> Member:
    """Make drone ``d`` (built as a lone drone) member ``i`` of ``fleet``: its per-tick state
    moved into column ``i`` of ``L``, the same values."""
    dd = d.__dict__
    m = d.modes
    md = m.__dict__
    for k, r in _DRONE_ROWS.items():
        L[r, i] = dd.pop(k)
    L[kn.L_TICKS, i] = dd.pop("ticks")
    L[kn.L_HOLDING, i] = 1.0 if dd.pop("holding") else 0.0
    lv = dd.pop("_last_valid")
    L[kn.L_LV, i] = math.nan if lv is None else lv
    L[kn.L_TRP, i], L[kn.L_TRT, i] = dd.pop("_trim")
    dd.pop("thrust_cmd")
    dd.pop("u_prev")
    sp = dd.pop("setpoint")
    for k, r in _MODE_ROWS.items():
        L[r, i] = md.pop(k)
    L[kn.L_MODE, i] = MODE_CODE[md.pop("mode")]
    L[kn.L_FS, i] = FS_CODE[md.pop("failsafe")]
    L[kn.L_MON, i] = 1.0 if md.pop("motors_on") else 0.0
    L[kn.L_WA, i] = 1.0 if md.pop("watchdog_armed") else 0.0
    tto = md.pop("t_takeoff")
    L[kn.L_TTO, i] = math.nan if tto is None else tto
    md["_L"], md["_i"] = L, i
    m.__class__ = MemberModes
    dd["_L"], dd["_i"], dd["_f"], dd["_sp_obj"] = L, i, fleet, sp
    L[kn.L_Q, i] = 0.0
    d.__class__ = Member
    member: Member = d  # type: ignore[assignment]
    if d.hold is not None:
        d.hold = MemberHold(L, i, d.hold)
    refresh_jitter(member)
    return member
