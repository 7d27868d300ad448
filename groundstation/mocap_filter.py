"""Mocap ingest safety: velocity gate on implausible jumps and staleness tiers.

Pure step object: :meth:`MocapFilter.push` takes each frame with its arrival time ``now``
(station clock, s) and the frame's own timestamp ``t_frame`` (mocap clock, s; used only for
differences); :meth:`MocapFilter.tier` classifies the age of the newest *good* frame.

Gate (like motion-capture trackers): a frame is rejected when it moved farther from the last
good frame than ``gate_speed * dt + gate_margin``, when it is not finite or outside the
sanity range ``|x|, |y|, |z| <= protocol.messages.MOCAP_POS_MAX`` (1000 m), when it is not
newer than the last good one (``old``), or when its timestamp runs ahead of its arrival
time by more than ``time_tolerance`` (``future``: its frame-time advance since the last good
frame exceeds the arrival-time advance + ``time_tolerance``). ``dt`` is the frame-time
difference, bounded by the arrival-time difference + ``time_tolerance``, so a frame that
claims a huge dt never widens the gate. The distance uses :func:`math.hypot` (no overflow).

Re-lock: if ``relock_frames`` consecutive rejected frames (jumps, ``old`` or ``future``
ones) are consistent with each other (the same gate and time checks between themselves),
the filter re-locks on them: the object really is there (e.g. the tracker swapped back
after a marker occlusion) or the mocap time base was reset (a restarted server, or a bogus
far-future frame that had been accepted as the very first one).

Bridge (:meth:`MocapFilter.bridged`): the position the outer loop controls on is the newest
good frame carried on at its measured velocity for the part of its age beyond
``bridge_after`` (25 ms), up to ``stale_hold``: a marker dropout while the drone moves
neither freezes that position nor makes it jump when the frames return.

Staleness tiers by age ``a`` of the newest good frame (arrival time)::

    none    no good frame yet                 -> never take off
    fresh   a <= fresh_max                    -> all good; take-off allowed
    hold    fresh_max < a <= stale_hold       -> outer loop holds the last good estimate
    level   stale_hold < a <= stale_land      -> command a level hover (phi_r = theta_r = 0)
    land    a > stale_land                    -> land
"""

from __future__ import annotations

import math
from collections import deque
from enum import StrEnum
from typing import NamedTuple, Protocol

from protocol.messages import MOCAP_POS_MAX

_isfinite = math.isfinite
_tuple_new = tuple.__new__

BRIDGE_AFTER = 0.025
"""Default age (s) of the newest good frame beyond which the outer loop's position is
extrapolated (:meth:`MocapFilter.bridged`): three 120 Hz frames; a frame normally reaches
the station 5-13 ms after capture."""
VELOCITY_BASE = 0.03
"""Time base (s) of the velocity used to bridge a gap (a longer base averages the mocap
noise: 0.3 mm noise over 30 ms -> ~1.5 cm/s)."""


class MocapTier(StrEnum):
    """Staleness of a drone's mocap: what the station may do with it (see the module doc)."""

    NONE = "none"
    """No good frame yet."""
    FRESH = "fresh"
    """Newest good frame younger than ``fresh_max``: fly (take-off needs it)."""
    HOLD = "hold"
    """Up to ``stale_hold``: the outer loop holds on the last good position."""
    LEVEL = "level"
    """Up to ``stale_land``: level hover (HOLD flag), integrators frozen."""
    LAND = "land"
    """Older: the station lands the drone."""


TIERS = tuple(MocapTier)


class Good(NamedTuple):
    t_arrival: float
    t_frame: float
    x: float
    y: float
    z: float


class GateConfig(Protocol):
    """What :meth:`MocapFilter.from_config` reads (:class:`groundstation.config.DroneConfig`
    has it)."""

    @property
    def fresh_max(self) -> float: ...
    @property
    def stale_hold(self) -> float: ...
    @property
    def stale_land(self) -> float: ...
    @property
    def gate_speed(self) -> float: ...
    @property
    def gate_margin(self) -> float: ...
    @property
    def relock_frames(self) -> int: ...


class MocapFilter:
    """Velocity gate + staleness for one rigid body."""

    __slots__ = (
        "fresh_max", "stale_hold", "stale_land", "gate_speed", "gate_margin", "relock_frames",
        "rate_window", "last", "accepted", "rejected", "rejected_jump", "rejected_invalid",
        "rejected_old", "rejected_future", "relocks", "time_tolerance", "_cand", "_arrivals",
        "bridge_after", "_recent",
    )

    def __init__(
        self,
        *,
        fresh_max: float = 0.1,
        stale_hold: float = 0.25,
        stale_land: float = 1.5,
        gate_speed: float = 4.0,
        gate_margin: float = 0.03,
        relock_frames: int = 15,
        rate_window: float = 1.0,
        time_tolerance: float = 0.1,
        bridge_after: float = BRIDGE_AFTER,
    ) -> None:
        self.fresh_max = fresh_max
        self.stale_hold = stale_hold
        self.stale_land = stale_land
        self.gate_speed = gate_speed
        self.gate_margin = gate_margin
        self.relock_frames = relock_frames
        self.rate_window = rate_window
        self.time_tolerance = time_tolerance
        """How far (s) a frame's timestamp may run ahead of its arrival (relative to the last
        good frame): latency jitter of the mocap path."""
        self.last: Good | None = None
        self.accepted = 0
        self.rejected = 0
        self.rejected_jump = 0
        self.rejected_invalid = 0
        self.rejected_old = 0
        self.rejected_future = 0
        self.relocks = 0
        self._cand: list[tuple[Good, str]] = []
        self._arrivals: deque[float] = deque()
        self.bridge_after = bridge_after
        """Age (s) of the newest good frame beyond which :meth:`bridged` extrapolates it."""
        self._recent: deque[Good] = deque()
        """Good frames of the last VELOCITY_BASE + a little (for :meth:`velocity`)."""

    @classmethod
    def from_config(cls, d: GateConfig) -> MocapFilter:
        """From a :class:`groundstation.config.DroneConfig`."""
        return cls(
            fresh_max=d.fresh_max,
            stale_hold=d.stale_hold,
            stale_land=d.stale_land,
            gate_speed=d.gate_speed,
            gate_margin=d.gate_margin,
            relock_frames=d.relock_frames,
        )

    def _check(self, a: Good, b: Good) -> str:
        """'' when b is consistent with a, else why not: 'old', 'future' or 'jump'."""
        dt = b.t_frame - a.t_frame
        if not dt > 0:
            return "old"
        da = b.t_arrival - a.t_arrival
        if dt > da + self.time_tolerance:
            return "future"
        dt = min(dt, max(da, 0.0) + self.time_tolerance)
        dist = math.hypot(b.x - a.x, b.y - a.y, b.z - a.z)
        return "" if dist <= self.gate_speed * dt + self.gate_margin else "jump"

    def _gate_ok(self, a: Good, b: Good) -> bool:
        return self._check(a, b) == ""

    def push(
        self, now: float, t_frame: float | None, x: float, y: float, z: float
    ) -> bool:
        """Offer a frame; True when accepted as good. Never raises on any float input."""
        if t_frame is None:
            t_frame = now
        m = MOCAP_POS_MAX
        if type(now) is float and type(t_frame) is float and type(x) is float and type(y) is float \
                and type(z) is float:
            # the common case, decoded floats (a chained comparison is False for nan and inf)
            if not (_isfinite(now) and _isfinite(t_frame) and -m <= x <= m and -m <= y <= m
                    and -m <= z <= m):
                self.rejected += 1
                self.rejected_invalid += 1
                return False
            g = _tuple_new(Good, (now, t_frame, x, y, z))  # Good(...) without its __new__ frame
            last = self.last
            if last is not None and not self._cand:
                # the common case, a frame following the last good one: _check inline
                dt = t_frame - last.t_frame
                if dt > 0:
                    da = now - last.t_arrival
                    tol = self.time_tolerance
                    if not dt > da + tol:
                        lim = (da if da > 0.0 else 0.0) + tol
                        if dt > lim:
                            dt = lim
                        if math.hypot(x - last.x, y - last.y, z - last.z) <= self.gate_speed * dt + self.gate_margin:
                            return self._accept(g)
        else:
            try:
                ok = all(
                    isinstance(v, (int, float)) and math.isfinite(v) for v in (now, t_frame, x, y, z)
                ) and abs(x) <= m and abs(y) <= m and abs(z) <= m
            except (OverflowError, TypeError, ValueError):  # e.g. an int too large for a float
                ok = False
            if not ok:
                self.rejected += 1
                self.rejected_invalid += 1
                return False
            g = Good(float(now), float(t_frame), float(x), float(y), float(z))
        last = self.last
        if last is None:
            return self._accept(g)
        why = self._check(last, g)
        if not why:
            if self._cand:
                self._cand.clear()
            return self._accept(g)
        self.rejected += 1
        self._count(why, +1)
        # keep it as a re-lock candidate (a chain of mutually consistent rejected frames)
        if self._cand and self._check(self._cand[-1][0], g):
            self._cand.clear()
        self._cand.append((g, why))
        if len(self._cand) >= self.relock_frames:
            self._cand.clear()
            self.relocks += 1
            self.rejected -= 1
            self._count(why, -1)
            return self._accept(g)
        return False

    def _count(self, why: str, n: int) -> None:
        if why == "old":
            self.rejected_old += n
        elif why == "future":
            self.rejected_future += n
        else:
            self.rejected_jump += n

    def _accept(self, g: Good) -> bool:
        last = self.last
        t_frame, t_arrival = g.t_frame, g.t_arrival
        if last is not None and t_frame < last.t_frame:
            self._recent.clear()  # a re-lock onto an older time base: no velocity across it
        self.last = g
        rec = self._recent
        rec.append(g)
        base = t_frame - VELOCITY_BASE
        while len(rec) > 2 and rec[1].t_frame <= base:
            rec.popleft()
        self.accepted += 1
        arr = self._arrivals
        arr.append(t_arrival)
        old = t_arrival - self.rate_window
        while arr and arr[0] < old:
            arr.popleft()
        return True

    def velocity(self) -> tuple[float, float]:
        """Horizontal velocity (m/s) of the newest good frame: the difference to the newest
        good frame at least :data:`VELOCITY_BASE` older (0 without one), bounded by the
        gate speed."""
        rec, last = self._recent, self.last
        if last is None or len(rec) < 2 or rec[0].t_frame > last.t_frame - VELOCITY_BASE:
            return 0.0, 0.0
        a = rec[0]
        dt = last.t_frame - a.t_frame
        vx, vy = (last.x - a.x) / dt, (last.y - a.y) / dt
        sp = math.hypot(vx, vy)
        if sp > self.gate_speed:
            vx, vy = vx * self.gate_speed / sp, vy * self.gate_speed / sp
        return vx, vy

    def bridged(self, now: float) -> tuple[float, float]:
        """Horizontal position (m) to control on at ``now``: the newest good frame, carried
        on at its velocity (:meth:`velocity`) for the part of its age beyond
        ``bridge_after`` (at most up to ``stale_hold``). A marker dropout while the drone
        moves then neither freezes the position the outer loop sees nor makes it jump when
        the frames return (the jump would reach the controller's derivative term through
        the predictor's filter: a saturated, wrong-sign transient)."""
        g = self.last
        if g is None:
            return math.nan, math.nan
        extra = min(now - g.t_arrival, self.stale_hold) - self.bridge_after
        if extra <= 0.0:
            return g.x, g.y
        vx, vy = self.velocity()
        return g.x + vx * extra, g.y + vy * extra

    def age(self, now: float) -> float:
        """Age (s) of the newest good frame; inf when none."""
        return math.inf if self.last is None else now - self.last.t_arrival

    def tier(self, now: float) -> MocapTier:
        """The :class:`MocapTier` at ``now`` (see module doc)."""
        if self.last is None:
            return MocapTier.NONE
        a = now - self.last.t_arrival
        if a <= self.fresh_max:
            return MocapTier.FRESH
        if a <= self.stale_hold:
            return MocapTier.HOLD
        if a <= self.stale_land:
            return MocapTier.LEVEL
        return MocapTier.LAND

    def fresh(self, now: float) -> bool:
        return self.tier(now) == MocapTier.FRESH

    def rate(self, now: float) -> float:
        """Good frames per second over the last ``rate_window`` seconds (Hz)."""
        arr = self._arrivals
        while arr and arr[0] < now - self.rate_window:
            arr.popleft()
        return len(arr) / self.rate_window
