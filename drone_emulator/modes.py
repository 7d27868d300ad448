"""Flight modes and the tiered command watchdog of the emulated drone.

Every mode change is a row of :data:`TRANSITIONS`, ``(mode, event) -> mode``, applied by
the one method ``FlightModes._fire``; a request whose row is missing is refused (or is a
no-op with a message, e.g. ``already landing``). Modes (``FlightModes.mode``, the
:class:`protocol.vocab.DroneMode` values sent in ``DroneTelemetry.mode``)::

    idle --arm--> idle(armed) --takeoff--> takeoff --(at altitude 0.5 s)--> flight
    takeoff/flight --land / watchdog / battery--> landing --(touchdown)--> landed
    landed --arm, takeoff--> takeoff ...         any --estop--> motors off
    any --(plant crash)--> crashed (terminal)

- **take-off**: z_r ramps from the current estimate to ``modes.takeoff_altitude`` (1 m) at
  ``climb_rate`` (0.5 m/s); complete when z_r has reached it and, for 0.5 s, either
  |z_hat - z_r| < ``takeoff_tolerance`` or the climb has settled (|zdot_hat| < 0.05 m/s;
  without integral action a mass/thrust mismatch leaves a steady offset).
- **landing**: z_r ramps down at ``descent_rate`` (0.3 m/s) and keeps going below the
  ground; *touchdown* is declared when the estimate stops following (z_r < z_hat - 0.1 m and
  |zdot_hat| < 0.1 m/s for 0.2 s, PX4-style land detector), then the motors stop. The ground
  is met at about the descent rate (the touchdown impulse is what stops the estimate):
  the documented bound is ``modes.touchdown_speed`` = 0.5 m/s, well below the crash speed.
- **watchdog** (Crazyflie/PX4-like, two tiers), armed once the first valid outer-loop
  command of the flight has arrived (a drone flown without an outer loop just hovers level):
  no valid command for ``t_level`` (0.5 s) -> ``failsafe = "level"``: altitude held, and
  the drone (``Drone``) holds its estimated velocity at zero (``failsafe_hold``, the onboard
  PI ``drone_emulator.inner_loop.VelocityHold``) or, with the hold off, phi_r = theta_r = 0;
  commands coming back clear it. ``t_land`` (2 s) more -> ``failsafe = "land"``: controlled
  landing as above with the same hold (not cancelled by returning commands).
- **battery**: after ``flight_time_limit`` (120 s, Sec. II-A) of flight -> landing.
- **estop**: motors off at once, whatever the height (the plant may then crash).
"""

from __future__ import annotations

import enum
from typing import Protocol

from mambo.errors import SafetyError
from protocol.vocab import DroneMode


class ModeSettings(Protocol):
    """What the mode logic reads of its configuration (``EmulatorConfig.modes``)."""

    @property
    def takeoff_altitude(self) -> float: ...  # m
    @property
    def climb_rate(self) -> float: ...  # m/s
    @property
    def takeoff_tolerance(self) -> float: ...  # m
    @property
    def descent_rate(self) -> float: ...  # m/s
    @property
    def t_level(self) -> float: ...  # s
    @property
    def t_land(self) -> float: ...  # s
    @property
    def flight_time_limit(self) -> float: ...  # s


class ModeEvent(enum.StrEnum):
    """What can change the flight mode."""

    ARM = "arm"
    """Operator: arm on the ground (the mode does not change; ``armed`` does)."""
    DISARM = "disarm"
    """Operator: disarm on the ground."""
    TAKEOFF = "takeoff"
    """Operator request or TAKEOFF command flag: climb to the take-off altitude."""
    LAND = "land"
    """Operator request or LAND command flag."""
    ESTOP = "estop"
    """Operator request or ESTOP command flag: motors off at once."""
    CLIMBED = "climbed"
    """Take-off altitude reached (or the climb settled) for 0.5 s."""
    WATCHDOG = "watchdog"
    """No valid outer-loop command for t_level + t_land."""
    BATTERY = "battery"
    """flight_time_limit of flight reached."""
    TOUCHDOWN = "touchdown"
    """Land detector fired, or the landing backstop (z_r below LANDED_ZR)."""
    CRASH = "crash"
    """The plant crashed (terminal)."""
    AIRBORNE = "airborne"
    """The emulation starts in the air (``plant.z0 > 0``): hovering in flight mode."""


class Failsafe(enum.StrEnum):
    """``FlightModes.failsafe``: why the outer-loop commands are not (all) applied."""

    NONE = ""
    LEVEL = "level"
    """Watchdog tier 1: attitude levelled, altitude held (cleared by returning commands)."""
    LAND = "land"
    """Watchdog tier 2: controlled landing."""
    BATTERY = "battery"
    """Flight time limit: controlled landing."""
    ESTOP = "estop"
    """Emergency stop."""


MODES = tuple(DroneMode)
LANDED_ZR = -0.5
"""Landing backstop (m): once the ramped z_r is this far below the ground the inner LQR
commands about m g - K_z * 0.5 ~ 0 N of collective, so touchdown is declared even if the
estimate-based detector has not fired (e.g. a bounce on contact)."""

_M, _E = DroneMode, ModeEvent
TRANSITIONS: dict[tuple[DroneMode, ModeEvent], DroneMode] = {
    (_M.IDLE, _E.ARM): _M.IDLE,
    (_M.IDLE, _E.DISARM): _M.IDLE,
    (_M.IDLE, _E.TAKEOFF): _M.TAKEOFF,
    (_M.IDLE, _E.ESTOP): _M.LANDED,
    (_M.IDLE, _E.AIRBORNE): _M.FLIGHT,
    (_M.IDLE, _E.CRASH): _M.CRASHED,
    (_M.TAKEOFF, _E.CLIMBED): _M.FLIGHT,
    (_M.TAKEOFF, _E.LAND): _M.LANDING,
    (_M.TAKEOFF, _E.WATCHDOG): _M.LANDING,
    (_M.TAKEOFF, _E.BATTERY): _M.LANDING,
    (_M.TAKEOFF, _E.ESTOP): _M.LANDED,
    (_M.TAKEOFF, _E.CRASH): _M.CRASHED,
    (_M.FLIGHT, _E.LAND): _M.LANDING,
    (_M.FLIGHT, _E.WATCHDOG): _M.LANDING,
    (_M.FLIGHT, _E.BATTERY): _M.LANDING,
    (_M.FLIGHT, _E.ESTOP): _M.LANDED,
    (_M.FLIGHT, _E.CRASH): _M.CRASHED,
    (_M.LANDING, _E.TOUCHDOWN): _M.LANDED,
    (_M.LANDING, _E.ESTOP): _M.LANDED,
    (_M.LANDING, _E.CRASH): _M.CRASHED,
    (_M.LANDED, _E.ARM): _M.LANDED,
    (_M.LANDED, _E.DISARM): _M.LANDED,
    (_M.LANDED, _E.TAKEOFF): _M.TAKEOFF,
    (_M.LANDED, _E.ESTOP): _M.LANDED,
    (_M.LANDED, _E.CRASH): _M.CRASHED,
    (_M.CRASHED, _E.CRASH): _M.CRASHED,
}
"""Every flight-mode transition: ``(mode, event) -> new mode``. A missing row means the
event is refused in that mode (crashed is terminal)."""

_ON_GROUND = (_M.IDLE, _M.LANDED, _M.CRASHED)
_TAKEOFF, _FLIGHT, _LANDING = _M.TAKEOFF, _M.FLIGHT, _M.LANDING
_FS_NONE, _FS_LEVEL, _FS_LAND, _FS_BATTERY = (Failsafe.NONE, Failsafe.LEVEL, Failsafe.LAND,
                                             Failsafe.BATTERY)
_NO_CMD = (_FS_LEVEL, _FS_LAND, _FS_BATTERY)
"""Members as module constants: an Enum attribute read is ~0.1 us on Python 3.11 and
``update`` runs every tick."""
_FLYING = (_M.TAKEOFF, _M.FLIGHT)
_OPERATOR = {e.value: e for e in (_E.ARM, _E.DISARM, _E.TAKEOFF, _E.LAND, _E.ESTOP)}
"""The events an operator may request by name (``FlightModes.request``)."""


class FlightModes:
    """Mode logic. ``update(...)`` every tick; ``request(op)`` (or the method of the same
    name) for operator commands; the other methods for what the drone observes."""

    def __init__(self, cfg: ModeSettings, period: float) -> None:
        self.cfg = cfg
        self.Ts = period
        self.mode = _M.IDLE
        self.armed = False
        self.motors_on = False
        self.failsafe = Failsafe.NONE
        self.z_r = 0.0
        """Altitude reference in force (m)."""
        self.z_target = cfg.takeoff_altitude
        """Altitude z_r moves to (m): take-off altitude, then the commands' z_r."""
        self.t_mode = 0.0
        self.t_takeoff: float | None = None
        self._settle = 0.0
        self._touch = 0.0
        self.watchdog_armed = False
        self.events: list[tuple[float, str]] = []

    # -- the transition table -----------------------------------------------------------
    def allows(self, event: ModeEvent) -> bool:
        """Is there a transition for ``event`` from the current mode?"""
        return (self.mode, event) in TRANSITIONS

    def _fire(self, now: float, event: ModeEvent, why: str = "") -> None:
        """Apply the transition of ``event`` (the only place where ``mode`` changes)."""
        mode = TRANSITIONS.get((self.mode, event))
        if mode is None:
            raise SafetyError(f"{event}: not possible in mode {self.mode}")
        if mode != self.mode:
            self.mode = mode
            self.t_mode = now
            self.events.append((now, mode + (f" ({why})" if why else "")))

    def _refuse_if_crashed(self, what: str) -> None:
        if self.mode == _M.CRASHED:
            raise SafetyError(f"{what}: drone has crashed")

    # -- operator requests ---------------------------------------------------------------
    def request(self, now: float, op: str, z_hat: float = 0.0, altitude: float | None = None) -> str:
        """Apply an operator request by name (arm, disarm, takeoff, land, estop); returns a
        message or raises SafetyError."""
        self._refuse_if_crashed(op)
        event = _OPERATOR.get(op)
        if event is None:
            raise SafetyError(f"unknown operator request {str(op)!r}")
        if event is _E.ARM:
            return self.arm(now)
        if event is _E.DISARM:
            return self.disarm(now)
        if event is _E.TAKEOFF:
            return self.takeoff(now, z_hat, altitude)
        if event is _E.LAND:
            return self.land(now, z_hat)
        return self.estop(now)

    def arm(self, now: float) -> str:
        self._refuse_if_crashed("arm")
        if not self.allows(_E.ARM):
            raise SafetyError(f"arm: not on the ground (mode {self.mode})")
        self.armed = True
        self.events.append((now, "armed"))
        self._fire(now, _E.ARM)
        return "armed"

    def disarm(self, now: float) -> str:
        self._refuse_if_crashed("disarm")
        if not self.allows(_E.DISARM):
            raise SafetyError(f"disarm: in flight (mode {self.mode}); use land or estop")
        self.armed = False
        self.motors_on = False
        self._fire(now, _E.DISARM)
        return "disarmed"

    def takeoff(self, now: float, z_hat: float, altitude: float | None = None) -> str:
        """Climb from the estimate ``z_hat`` (m) to ``altitude`` (m, default
        ``takeoff_altitude``); must be armed and on the ground."""
        self._refuse_if_crashed("takeoff")
        if not self.allows(_E.TAKEOFF):
            if self.mode in _FLYING:
                return f"already {self.mode}"
            raise SafetyError(f"takeoff: mode {self.mode}")
        if not self.armed:
            raise SafetyError("takeoff: not armed")
        if altitude is not None:
            if not 0.1 <= altitude <= 3.0:
                raise SafetyError(f"takeoff: altitude {altitude} m outside [0.1, 3] m")
            self.z_target = float(altitude)
        else:
            self.z_target = self.cfg.takeoff_altitude
        self.z_r = max(0.0, z_hat)
        self.failsafe = Failsafe.NONE
        self.watchdog_armed = False
        self.motors_on = True
        self.t_takeoff = now
        self._settle = 0.0
        self._fire(now, _E.TAKEOFF)
        return "taking off"

    def land(self, now: float, z_hat: float) -> str:
        self._refuse_if_crashed("land")
        if not self.allows(_E.LAND):
            if self.mode == _M.LANDING:
                return "already landing"
            return f"on the ground (mode {self.mode})"
        self._start_landing(now, z_hat, _E.LAND, "operator")
        return "landing"

    def estop(self, now: float) -> str:
        """Motors off at once, whatever the height."""
        self._refuse_if_crashed("estop")
        self.motors_on = False
        self.armed = False
        self.failsafe = Failsafe.ESTOP
        self._fire(now, _E.ESTOP, "estop")
        return "motors stopped"

    # -- what the drone observes or is told by commands ------------------------------------
    def takeoff_on_command(self, now: float, z_hat: float, altitude: float | None) -> str | None:
        """TAKEOFF flag of an outer-loop command: on the ground, arm (no operator ``arm``
        needed) and take off; ignored (None) in any other mode."""
        if not self.allows(_E.TAKEOFF):
            return None
        self.armed = True
        return self.takeoff(now, z_hat, altitude)

    def follow_altitude(self, z: float) -> None:
        """In flight, the altitude target follows a command's z_r (m, already clamped to the
        flight volume by the caller); ignored in the other modes."""
        if self.mode == _M.FLIGHT:
            self.z_target = z

    def start_airborne(self, now: float, z: float) -> None:
        """The emulation starts hovering at altitude ``z`` (m): armed, motors on, flight."""
        self._fire(now, _E.AIRBORNE, "airborne start")
        self.armed = self.motors_on = True
        self.z_r = self.z_target = z
        self.t_takeoff = now

    def crash(self, now: float, reason: str) -> None:
        self.motors_on = False
        self.armed = False
        self._fire(now, _E.CRASH, reason)

    def _start_landing(self, now: float, z_hat: float, event: ModeEvent, why: str) -> None:
        self.z_r = min(self.z_r, z_hat)
        self._touch = 0.0
        self._fire(now, event, why)

    def _touchdown(self, now: float, why: str) -> None:
        self.motors_on = False
        self.armed = False
        self._fire(now, _E.TOUCHDOWN, why)

    # -- per tick ------------------------------------------------------------------------
    def update(self, now: float, z_hat: float, zdot_hat: float, cmd_age: float | None
               ) -> bool:
        """Advance the mode logic; returns True if outer-loop attitude commands may be used.

        ``cmd_age``: time since the last valid outer-loop command (None: none this flight).
        """
        c = self.cfg
        Ts = self.Ts
        mode = self.mode
        if mode in _ON_GROUND:
            return False
        use_cmd = True
        if cmd_age is not None:
            self.watchdog_armed = True
        if self.watchdog_armed and mode in _FLYING:
            age = cmd_age if cmd_age is not None else float("inf")
            if age > c.t_level + c.t_land:
                self.failsafe = _FS_LAND
                self._start_landing(now, z_hat, _E.WATCHDOG, "watchdog: no command")
                mode = self.mode
                use_cmd = False
            elif age > c.t_level:
                if self.failsafe != _FS_LEVEL:
                    self.events.append((now, "failsafe level"))
                self.failsafe = _FS_LEVEL
                use_cmd = False
            elif self.failsafe == _FS_LEVEL:
                self.failsafe = _FS_NONE
                self.events.append((now, "commands back"))
        if mode in _FLYING and self.t_takeoff is not None \
                and now - self.t_takeoff > c.flight_time_limit:
            self.failsafe = _FS_BATTERY
            self._start_landing(now, z_hat, _E.BATTERY, "battery")
            mode = self.mode
        if mode == _TAKEOFF:
            self.z_r = min(self.z_target, self.z_r + c.climb_rate * Ts)
            # complete when at the altitude, or settled (|zdot| small) short of it: the paper's
            # inner loop has no integral action, so a mass/thrust mismatch leaves an offset
            if self.z_r >= self.z_target and (abs(z_hat - self.z_target) < c.takeoff_tolerance
                                               or abs(zdot_hat) < 0.05):
                self._settle += Ts
                if self._settle >= 0.5:
                    self._fire(now, _E.CLIMBED)
            else:
                self._settle = 0.0
        elif mode == _FLIGHT:
            if self.failsafe != _FS_LEVEL:
                # move towards the target altitude (z_r of commands) at the climb rate
                d = self.z_target - self.z_r
                step = c.climb_rate * Ts
                self.z_r += max(-step, min(step, d))
        elif mode == _LANDING:
            if self.failsafe in (_FS_LAND, _FS_BATTERY):
                use_cmd = False
            self.z_r -= c.descent_rate * Ts
            if self.z_r < LANDED_ZR:
                # backstop: z_r this far below the ground means the altitude loop asks for
                # (almost) no thrust, so the drone is on the ground whatever the estimate says
                self._touchdown(now, "touchdown (z_r below ground)")
                return False
            if self.z_r < z_hat - 0.1 and abs(zdot_hat) < 0.1:
                self._touch += Ts
                if self._touch >= 0.2:
                    self._touchdown(now, "touchdown")
                    return False
            else:
                self._touch = 0.0
        return use_cmd and self.failsafe not in _NO_CMD
