"""The typed vocabulary of the wire protocol: command flags, operator operations, modes.

``StrEnum`` members are ``str`` (they compare equal to, hash like and encode on the wire as
their value), ``CommandFlags`` members are ``int``; so the wire format does not depend on
whether a sender uses the enums or plain values, and receivers get the enums back where
the protocol validates the value (``Command.flags``, ``OperatorRequest.op``).
"""

from __future__ import annotations

import enum


class CommandFlags(enum.IntFlag):
    """Mode bits of ``Command.flags`` (an uint8 on the wire; other bits must be 0)."""

    ARM = 0x01
    """Motors armed (idle spin allowed)."""
    TAKEOFF = 0x02
    """Take-off requested / in progress: the drone follows z_r upward."""
    LAND = 0x04
    """Land: the drone descends and disarms on touchdown; phi_r, theta_r still applied."""
    HOLD = 0x08
    """Hold: ignore phi_r, theta_r and hover in place on the drone's own estimate (the
    emulator holds its velocity at zero, as in its watchdog tiers; level without
    ``failsafe_hold``)."""
    ESTOP = 0x10
    """Emergency stop: cut the motors immediately (acted upon at arrival, not at playout)."""
    SCENARIO = 0x20
    """Informational: the command belongs to a scripted scenario run."""


FLAGS_ALL = CommandFlags(0x3F)
"""Every defined flag; a command with any other bit set is malformed."""


class Op(enum.StrEnum):
    """``OperatorRequest.op``: what an operator asks the station (or a drone) to do."""

    ARM = "arm"
    TAKEOFF = "takeoff"
    LAND = "land"
    GOTO = "goto"
    SCENARIO = "scenario"
    ESTOP = "estop"
    STATUS = "status"
    RESET = "reset"
    """Acknowledge a crash (the station refuses take-off after one until this)."""
    FORMATION = "formation"
    """Fleet: move several drones into a formation on one clock (all or none;
    :mod:`groundstation.fleet_ops`)."""
    FLEET_STATUS = "fleet_status"
    """Fleet: one reply with a status row for every drone the station serves."""


class DroneMode(enum.StrEnum):
    """``DroneTelemetry.mode``: the flight modes the drone (emulator) reports."""

    IDLE = "idle"
    """On the ground, motors off (armed or not: see ``extra["armed"]``)."""
    TAKEOFF = "takeoff"
    """Climbing to the take-off altitude."""
    FLIGHT = "flight"
    """Airborne, following the outer-loop commands."""
    LANDING = "landing"
    """Descending until touchdown."""
    LANDED = "landed"
    """On the ground after a flight or an emergency stop, motors off."""
    CRASHED = "crashed"
    """The plant hit the ground too hard or left its volume (terminal)."""


class StationMode(enum.StrEnum):
    """``StationTelemetry.mode``: the ground station's per-drone mode."""

    IDLE = "idle"
    TAKEOFF = "takeoff"
    FLIGHT = "flight"
    LANDING = "landing"
    ESTOP = "estop"


class SetpointStatus(enum.StrEnum):
    """``protocol.jitter_buffer.Setpoint.status``: where the setpoint in force comes from."""

    FRESH = "fresh"
    """The command of this slot, received in time."""
    RECOVERED = "recovered"
    """The command of this slot, recovered from the redundancy of a later packet."""
    HELD = "held"
    """The slot passed without its command: the previous setpoint is kept (or levelled)."""
    NONE = "none"
    """Nothing received yet."""
