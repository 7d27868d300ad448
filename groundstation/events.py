"""Typed events of the station core (what happened, for the shell to log and record).

The pure core (:class:`groundstation.station.DroneStation`, :class:`groundstation.node.StationNode`)
never logs: it returns these dataclasses from each tick. The shell chooses the log level by
event type (:func:`groundstation.daemon.level_of`) and records every event on
``/mambo/events``. Times are on the station's ``now`` clock (s).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any


@dataclass(frozen=True, slots=True)
class ModeChanged:
    """The station's mode for a drone changed."""

    t: float
    drone: str
    old: str
    """Previous :class:`protocol.vocab.StationMode`."""
    new: str
    """New :class:`protocol.vocab.StationMode`."""
    reason: str
    """Why (e.g. ``operator``, ``mocap lost``, ``airborne``)."""
    alarming: bool = False
    """True when the change is forced by a fault (mocap lost, internal error, timeout)."""


@dataclass(frozen=True, slots=True)
class MocapTierChanged:
    """The staleness tier of a drone's mocap changed (:class:`groundstation.mocap_filter.MocapTier`)."""

    t: float
    drone: str
    old: str
    new: str


@dataclass(frozen=True, slots=True)
class CommandEncodeFailed:
    """A command could not be encoded: nothing was sent this tick (counted)."""

    t: float
    drone: str
    error: str


@dataclass(frozen=True, slots=True)
class MocapIngestFailed:
    """Ingesting a mocap frame raised (the first of a series; counted as rejected-invalid)."""

    t: float
    drone: str
    error: str


@dataclass(frozen=True, slots=True)
class BadInput:
    """Undecodable or unauthenticated remote input (throttled: one event per ``interval``
    per kind, with the counts since the last one)."""

    t: float
    drone: str
    kind: str
    """``mocap``, ``telemetry`` or ``request``."""
    count: int
    """How many of this kind since the previous BadInput event of the same kind."""
    total: int
    """How many of this kind in all."""
    error: str
    """The newest error (our own decoder's message; never sent back to a remote peer)."""


@dataclass(frozen=True, slots=True)
class HealthWarning:
    t: float
    drone: str
    """Drone id, or ``station`` for loop-wide warnings."""
    warning: str
    detail: str


@dataclass(frozen=True, slots=True)
class HealthCleared:
    t: float
    drone: str
    warning: str


@dataclass(frozen=True, slots=True)
class OperatorHandled:
    """An operator request was answered (accepted or refused)."""

    t: float
    drone: str
    op: str
    ok: bool
    code: str
    """``ok``, ``refused``, ``bad_request``, ``auth``, ``unknown_drone``."""
    message: str


@dataclass(frozen=True, slots=True)
class InternalError:
    """An unexpected exception in one drone's ingest or tick (counted; the first one of
    each drone carries the traceback text for the log)."""

    t: float
    drone: str
    where: str
    error: str
    traceback: str = ""


@dataclass(frozen=True, slots=True)
class AttackDetected:
    """The attack detector (:mod:`groundstation.detector`) raised an alarm (once per kind
    per flight)."""

    t: float
    drone: str
    kind: str
    """``residual``, ``drift``, ``frozen``, ``sequence``, ``replay``, ``delay`` or ``mac``."""
    statistic: float
    threshold: float
    detail: str
    response: str
    """``drop``, ``hold`` or ``alert`` (``drones.<id>.on_attack``)."""


@dataclass(frozen=True, slots=True)
class SteppedDown:
    """The drone follows a newer station (its sealed telemetry reports a higher epoch than
    ours): this station stopped sending commands for it and refuses take-off (status field
    ``stepped_down``) until its own epoch is set above that one."""

    t: float
    drone: str
    epoch: int
    """This station's epoch (uint32)."""
    drone_epoch: int
    """The higher epoch the drone follows."""
    mode: str
    """The station's mode when it stepped down (it is idle afterwards)."""


@dataclass(frozen=True, slots=True)
class SeparationAlarm:
    """Two flying drones are predicted to come closer than ``station.min_separation`` within
    the guard's horizon (1 s): both now hold where they are (a go-to or scenario afterwards is checked again)."""

    t: float
    drone: str
    other: str
    """The drone it came too close to."""
    distance: float
    """Measured distance (m) now."""
    closest: float = math.nan
    """Closest approach (m) predicted within the guard's horizon, each drone along its own
    reference (:meth:`groundstation.node.StationCore._predicted`)."""


Event = (
    ModeChanged | MocapTierChanged | CommandEncodeFailed | MocapIngestFailed | BadInput
    | HealthWarning | HealthCleared | OperatorHandled | InternalError | AttackDetected
    | SteppedDown | SeparationAlarm
)


def event_name(ev: Event) -> str:
    """Stable name of an event type for logs and recordings (``mode_changed``, ...)."""
    return _NAMES[type(ev)]


def event_fields(ev: Event) -> dict[str, Any]:
    """The event's fields without ``t`` (for structured logs and the recording)."""
    d = asdict(ev)
    d.pop("t", None)
    d.pop("traceback", None)
    return d


_NAMES: dict[type, str] = {
    ModeChanged: "mode",
    MocapTierChanged: "mocap",
    CommandEncodeFailed: "encode_error",
    MocapIngestFailed: "mocap_error",
    BadInput: "bad_input",
    HealthWarning: "health",
    HealthCleared: "health_ok",
    OperatorHandled: "operator",
    InternalError: "drone_error",
    AttackDetected: "attack",
    SteppedDown: "stepped_down",
    SeparationAlarm: "separation",
}
