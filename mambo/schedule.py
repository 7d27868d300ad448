"""The one deadline schedule of every periodic loop (pure: ``now`` in, deadlines out).

Periodic loops pace themselves on absolute deadlines ``t_k = t_0 + k T`` (integer k, no
accumulated rounding). A loop asks :meth:`DeadlineSchedule.next_deadline` when to wake up and
tells :meth:`DeadlineSchedule.wake` when it did; a wake-up one or more periods late skips
the missed deadlines (counted, never run in a burst, never accumulated). Three drivers use
it:

* the ground station's pacer (:class:`groundstation.pacing.Pacer`, 30 ms, wall or virtual
  clock);
* the emulator's 5 ms scheduler (:mod:`drone_emulator.runtime`);
* the virtual-time event heap (:meth:`experiments.vtime.VirtualClock.every`), where no
  deadline is ever missed.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class Wake:
    """What one wake-up of a periodic loop means."""

    k: int
    """Index of the deadline this wake-up serves (deadline = t0 + k period)."""
    deadline: float
    """The deadline served (s, on the loop's clock): the newest one not in the future."""
    late: float
    """Wake-up time minus ``deadline`` (s), in [0, period) unless woken early (< 0)."""
    missed: int
    """Deadlines skipped since the previous wake-up (0 when on time)."""


class DeadlineSchedule:
    """Absolute deadlines ``t0 + k period``; see the module docstring.

    Parameters
    ----------
    period : float
        Loop period (s), > 0.
    t0 : float
        Time of deadline 0 (s, on the loop's clock).
    """

    __slots__ = ("period", "t0", "k", "missed")

    def __init__(self, period: float, t0: float = 0.0) -> None:
        if not period > 0.0:
            raise ValueError(f"period must be > 0 s, got {period!r}")
        self.period = float(period)
        self.t0 = float(t0)
        self.k = 0
        """Index of the next deadline to serve."""
        self.missed = 0
        """Deadlines skipped in total."""

    def next_deadline(self) -> float:
        """When the loop should wake up next (s)."""
        return self.t0 + self.k * self.period

    def wake(self, now: float) -> Wake:
        """The loop woke up at ``now`` for its next deadline: skip the deadlines missed
        (``now`` a whole period or more past them) and advance past the one served."""
        k = self.k
        deadline = self.t0 + k * self.period
        late = now - deadline
        missed = 0
        if late >= self.period:
            missed = int(late // self.period)
            k += missed
            deadline = self.t0 + k * self.period
            late = now - deadline
            self.missed += missed
        self.k = k + 1
        return Wake(k, deadline, late, missed)
