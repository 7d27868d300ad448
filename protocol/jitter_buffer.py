"""Drone-side playout (jitter) buffer enforcing the constant delay tau of Sec. III (pure).

Command k, sent at ground time s_k, is applied at the drone-clock instant

    t_apply(k) = C(s_k) + tau - d_min,     C(s) = s + offset(s)

where ``offset(s)`` is the lower envelope of (arrival drone time - ground send time),
estimated online by :class:`ClockEstimator` (offset + drift, robust to jitter: the
line below all points that minimises their total distance, i.e. the lower-convex-hull edge
at the mean send time, Moon/Skelly/Towsley 1999). The envelope equals the true clock
offset plus the *smallest* one-way delay seen; ``d_min`` (s) can subtract a known floor.
The total delay seen by the plant is therefore constant, tau + (floor - d_min), which is what
the Smith predictor needs.

The buffer is pure: ``push(now, cmd)`` and ``current(now)`` take the drone clock ``now``
(s) and never read a clock. ``current`` is called at every inner tick (T_s^i = 5 ms), so an
on-time command is applied at the first tick at or after its ``t_apply`` (error < 1 tick).

* late: a packet arriving after ``t_apply + grace`` (or older than the next expected seq)
  is dropped and counted (with ``tau = 0`` and ``grace > 0`` a command is applied on arrival
  if it is at most ``grace`` late: the paper's "no delay" case);
* missing: when the slot of seq k passes without it, k is recovered from the ``history`` of a
  later packet that arrived in time (RFC 2198 style redundancy), else the previous setpoint
  is held (``on_missing="hold"``) or the attitude is levelled (``on_missing="level"``), and
  the returned setpoint is flagged ``SetpointStatus.HELD``;
* duplicates and reordering are handled by sequence number.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

from mambo.errors import ConfigError
from mambo.frozen import maker
from mambo.paper import T_s_i, T_s_o

from .auth import MAX_HISTORY
from .messages import Command
from .vocab import CommandFlags, SetpointStatus

STATUSES = tuple(SetpointStatus)
"""Every Setpoint.status (kept for callers of the tuple; use SetpointStatus)."""
_FRESH, _RECOVERED = SetpointStatus.FRESH, SetpointStatus.RECOVERED
_HELD, _NONE = SetpointStatus.HELD, SetpointStatus.NONE


@dataclass(frozen=True, slots=True)
class Setpoint:
    """The outer-loop setpoint in force at a drone instant."""

    phi_r: float
    """Roll reference (rad)."""
    theta_r: float
    """Pitch reference (rad)."""
    z_r: float | None
    """Altitude reference (m) or None if never given."""
    seq: int
    """Sequence number of the command this setpoint comes from (-1: none yet)."""
    status: SetpointStatus
    """FRESH (received in time) | RECOVERED (from redundancy) | HELD (the slot of the
    next command passed without it: previous setpoint kept) | NONE (nothing received)."""
    t_apply: float
    """Drone-clock instant (s) at which this setpoint was scheduled to take effect."""
    flags: CommandFlags = CommandFlags(0)
    """Mode bits of the command in force (for RECOVERED: those of the packet carrying it)."""
    age: float = 0.0
    """now - t_apply (s): how long this setpoint has been in force."""


_setpoint = maker(Setpoint)
"""``Setpoint(phi_r, ..., age)`` without the frozen dataclass's per-field
``object.__setattr__`` (:func:`mambo.frozen.maker`: the same object, half the cost; several
per command per drone)."""


RESYNC_LATE = 1.0
"""s: a packet arriving this long after its playout instant counts towards a resync
(:class:`JitterBuffer`, ``resync_after``): no link of the profiles delays a command by a
second; a ground station restarted with a new time base does."""

_DONE_MAX = 512
"""Sequence numbers remembered as taken (duplicates of older ones are late anyway)."""


class ClockEstimator:
    """Online estimate of the lower envelope of y = a - s (drone arrival time minus ground
    send time) as a line ``c + skew * s``, over a sliding window of ``window`` s of send time.

    Robust to jitter: only the lowest points matter. Points are reduced to the minimum of
    each ``block`` s of send time (the lower-hull vertices are such minima, up to
    skew * block), and every ``refit`` s the line is refitted as the edge of their lower
    convex hull (Moon, Skelly & Towsley, INFOCOM 1999), with the skew taken as the median
    of the pairwise slopes of the hull vertices at least min_span/2 apart (Theil-Sen, so
    that one short noisy edge cannot dominate) and the intercept making the line touch the
    hull. Between refits, a point below
    the line lowers the intercept at once. The skew is 0 until the window spans
    ``min_span`` s, and is clamped to +-``max_skew``.
    """

    __slots__ = (
        "window", "refit", "min_span", "max_skew", "block", "method", "_blocks", "c", "skew",
        "_last_fit", "n",
    )  # fmt: skip

    def __init__(
        self,
        window: float = 60.0,
        refit: float = 0.5,
        min_span: float = 10.0,
        max_skew: float = 300e-6,
        block: float = 0.25,
        method: str = "theilsen",
    ) -> None:
        if method not in ("theilsen", "lp"):
            raise ConfigError("method", f"must be 'theilsen' or 'lp', got {method!r}")
        self.method = method
        if not (window > 0 and refit > 0 and min_span > 0 and max_skew >= 0 and block > 0):
            raise ConfigError("clock", "window, refit, min_span, block must be > 0, max_skew >= 0")
        self.window, self.refit, self.min_span = window, refit, min_span
        self.max_skew, self.block = max_skew, block
        self._blocks: deque[list[float]] = deque()  # [index, s, y] of the lowest point per block
        self.c: float | None = None
        self.skew = 0.0
        self._last_fit = -math.inf
        self.n = 0
        """Number of observations."""

    @property
    def ready(self) -> bool:
        return self.c is not None

    @property
    def span(self) -> float:
        """Send-time span (s) of the points in the window."""
        b = self._blocks
        return b[-1][1] - b[0][1] if b else 0.0

    def observe(self, s: float, a: float) -> None:
        """One packet: ground send time ``s`` (s), drone arrival time ``a`` (s)."""
        self.n += 1
        y = a - s
        idx = int(s // self.block)
        b = self._blocks
        if not b or idx > b[-1][0]:
            b.append([idx, s, y])
            lo = idx - int(self.window / self.block)
            while b[0][0] < lo:
                b.popleft()
        else:
            for blk in reversed(b):  # reordered packet: its block is near the end
                if blk[0] == idx:
                    if y < blk[2]:
                        blk[1], blk[2] = s, y
                    break
                if blk[0] < idx:
                    break
        if self.c is None:
            self.c, self.skew = y, 0.0
        elif y < self.c + self.skew * s:
            self.c = y - self.skew * s
        if s - self._last_fit >= self.refit:
            self._fit()
            self._last_fit = s

    def _fit(self) -> None:
        pts = sorted((blk[1], blk[2]) for blk in self._blocks)
        if not pts:
            return
        if pts[-1][0] - pts[0][0] < self.min_span or len(pts) < 3:
            self.skew = 0.0
            self.c = min(y for _, y in pts)
            return
        hull: list[tuple[float, float]] = []
        for p in pts:  # lower hull, Andrew's monotone chain
            while len(hull) >= 2:
                (x1, y1), (x2, y2) = hull[-2], hull[-1]
                if (x2 - x1) * (p[1] - y1) - (y2 - y1) * (p[0] - x1) <= 0.0:
                    hull.pop()
                else:
                    break
            hull.append(p)
        if self.method == "lp":
            # the hull edge spanning the mean send time: the line under all points that
            # minimises their summed distance (the LP of Moon et al.)
            smean = sum(x for x, _ in pts) / len(pts)
            skew = 0.0
            for (x1, y1), (x2, y2) in zip(hull, hull[1:], strict=False):
                if x2 > x1 and x1 <= smean <= x2:
                    skew = (y2 - y1) / (x2 - x1)
                    break
        else:
            # The hull's end edges are steep artefacts of the first/last points; its edge slopes
            # increase monotonically, so the vertices joined by edges with |slope| <= max_skew
            # form one run: the floor. Theil-Sen over them: median of their pairwise slopes at
            # least min_span/2 apart (long baselines; one short noisy edge cannot dominate).
            lim = self.max_skew
            keep: set[int] = set()
            for i in range(len(hull) - 1):
                (x1, y1), (x2, y2) = hull[i], hull[i + 1]
                if x2 > x1 and abs(y2 - y1) <= lim * (x2 - x1):
                    keep.update((i, i + 1))
            floor = [hull[i] for i in sorted(keep)]
            slopes = sorted(
                (y2 - y1) / (x2 - x1)
                for i, (x1, y1) in enumerate(floor)
                for x2, y2 in floor[i + 1 :]
                if x2 - x1 >= self.min_span / 2
            )
            if not slopes:
                skew = 0.0
            else:
                m = len(slopes)
                skew = slopes[m // 2] if m % 2 else 0.5 * (slopes[m // 2 - 1] + slopes[m // 2])
        skew = max(-self.max_skew, min(self.max_skew, skew))
        self.skew = skew
        self.c = min(y - skew * x for x, y in pts)

    def offset(self, s: float) -> float:
        """Estimated floor of a - s at ground time ``s`` (s)."""
        if self.c is None:
            raise ConfigError("clock", "no observation yet")
        return self.c + self.skew * s


@dataclass(slots=True)
class JitterStats:
    """Counters of a JitterBuffer (mutable, owned by the buffer)."""

    received: int = 0
    """push calls."""
    applied: int = 0
    """Commands that took effect fresh."""
    recovered: int = 0
    """Commands that took effect from the redundancy of a later packet."""
    late: int = 0
    """Packets dropped because they arrived after t_apply + grace or after a newer command."""
    lost: int = 0
    """Sequence numbers that never took effect (neither fresh nor recovered)."""
    held: int = 0
    """current() calls that returned status "held"."""
    duplicates: int = 0
    """Packets whose seq was already pending or applied."""
    rejected: int = 0
    """Packets inconsistent with the stream (send time vs seq) or beyond the pending limit."""
    jitter: float = 0.0
    """RFC 3550 interarrival jitter estimate (s)."""
    delay_hist: dict[int, int] = field(default_factory=dict)
    """Applied-delay histogram: ms bin (floor of (tick - C(s_k)) in ms) -> count."""
    tick_error_max: float = 0.0
    """Largest (tick time - t_apply) seen for an applied command (s)."""

    def as_dict(self) -> dict[str, float]:
        d: dict[str, float] = {
            "received": self.received,
            "applied": self.applied,
            "recovered": self.recovered,
            "late": self.late,
            "lost": self.lost,
            "held": self.held,
            "duplicates": self.duplicates,
            "rejected": self.rejected,
            "jitter": self.jitter,
            "tick_error_max": self.tick_error_max,
        }
        n = sum(self.delay_hist.values())
        if n:
            d["delay_ms_mean"] = sum((k + 0.5) * v for k, v in self.delay_hist.items()) / n
            d["delay_ms_min"] = float(min(self.delay_hist))
            d["delay_ms_max"] = float(max(self.delay_hist) + 1)
        return d


class JitterBuffer:
    """Constant-delay playout buffer (see module docstring).

    Args:
        tau: target delay (s), e.g. n_tau * T_s^o.
        period: command period T_s^o (s), used to place missing commands.
        grace: tolerance (s) after t_apply within which a packet is still applied (on arrival).
        d_min: known one-way delay floor (s) subtracted from the lower envelope.
        on_missing: "hold" (keep the previous setpoint) or "level" (phi_r = theta_r = 0).
        max_pending: bound on buffered packets (beyond: rejected).
        lead: a command is applied at the first tick with ``now >= t_apply - lead``; the
            default (half an inner tick) applies it at the tick nearest to t_apply, so the
            quantisation error is in [-T_s_i/2, T_s_i/2).
        resync_after: after this many consecutive packets whose send time is inconsistent with
            their seq (rejected), or that arrive more than ``RESYNC_LATE`` after their playout
            instant (late), the buffer resets and follows the new stream (ground restart).
        clock: a ClockEstimator (default one if None).
    """

    def __init__(
        self,
        tau: float,
        period: float = T_s_o,
        grace: float = 0.0,
        *,
        d_min: float = 0.0,
        on_missing: str = "hold",
        max_pending: int = 256,
        resync_after: int = 10,
        lead: float = T_s_i / 2,
        clock: ClockEstimator | None = None,
    ) -> None:
        for name, v in (("tau", tau), ("grace", grace), ("d_min", d_min)):
            if not isinstance(v, int | float) or not math.isfinite(v) or v < 0:
                raise ConfigError(name, f"must be a finite number >= 0, got {v!r}")
        if not isinstance(period, int | float) or not period > 0:
            raise ConfigError("period", f"must be > 0, got {period!r}")
        if on_missing not in ("hold", "level"):
            raise ConfigError("on_missing", f"must be 'hold' or 'level', got {on_missing!r}")
        self.tau, self.period, self.grace, self.d_min = (
            float(tau),
            float(period),
            float(grace),
            float(d_min),
        )
        self.on_missing = on_missing
        self.max_pending = max_pending
        if not isinstance(lead, int | float) or not 0.0 <= lead <= T_s_o:
            raise ConfigError("lead", f"must be in [0, {T_s_o}], got {lead!r}")
        self.lead = float(lead)
        self.resync_after = resync_after
        self._inconsistent = 0
        self._far_late = 0
        """Consecutive packets more than RESYNC_LATE after their playout instant."""
        self.resyncs = 0
        """Number of automatic resets (the ground stream restarted with a new time base)."""
        self.clock = clock if clock is not None else ClockEstimator()
        self.stats = JitterStats()
        self._pending: dict[int, tuple[Command, float]] = {}
        self._next: int | None = None
        self._sp = Setpoint(0.0, 0.0, None, -1, _NONE, -math.inf)
        self.in_force: tuple[int, float, float, float] | None = None
        """(seq, t_send on the sender's clock, drone-clock instant it took effect, applied
        delay in ms on the buffer's clock estimate) of the command in force, None before
        the first one: what lets an outsider check the constant delay."""
        self._ref: tuple[int, float] | None = None  # (seq, t_send) of the last command taken
        self._done: deque[int] = deque(maxlen=_DONE_MAX)
        self._done_set: set[int] = set()
        self._last_arrival: tuple[float, float] | None = None

    # -- helpers ---------------------------------------------------------------------------
    def t_apply(self, t_send: float) -> float:
        """Drone-clock playout instant (s) of a command sent at ground time ``t_send``."""
        return t_send + self.clock.offset(t_send) + self.tau - self.d_min

    def _mark_done(self, seq: int) -> None:
        if len(self._done) == self._done.maxlen:
            self._done_set.discard(self._done[0])
        self._done.append(seq)
        self._done_set.add(seq)

    def _take(self, now: float, seq: int, t_send: float, sp: Setpoint) -> None:
        self._sp = sp
        self._next = seq + 1
        self._ref = (seq, t_send)
        done = self._done  # _mark_done(seq), inlined
        if len(done) == _DONE_MAX:
            self._done_set.discard(done[0])
        done.append(seq)
        self._done_set.add(seq)
        st = self.stats
        err = now - sp.t_apply
        if err > st.tick_error_max:
            st.tick_error_max = err
        delay_ms = (now - (t_send + self.clock.offset(t_send) - self.d_min)) * 1000.0
        self.in_force = (seq, t_send, now, delay_ms)
        b = math.floor(delay_ms)
        h = st.delay_hist
        h[b] = h.get(b, 0) + 1

    def reset(self) -> None:
        """Forget the stream (e.g. the ground station restarted); keeps statistics."""
        self._inconsistent = 0
        self._far_late = 0
        self._pending.clear()
        self._next = None
        self._ref = None
        self._done.clear()
        self._done_set.clear()
        self._last_arrival = None
        self.clock = ClockEstimator(
            self.clock.window,
            self.clock.refit,
            self.clock.min_span,
            self.clock.max_skew,
            self.clock.block,
            self.clock.method,
        )

    @property
    def pending(self) -> int:
        return len(self._pending)

    # -- public API ------------------------------------------------------------------------
    def push(self, now: float, cmd: Command) -> None:
        """A command arrived at drone time ``now`` (s)."""
        st = self.stats
        st.received += 1
        seq, s = cmd.seq, cmd.t_send
        if seq in self._pending or seq in self._done_set:
            st.duplicates += 1
            return
        if self._ref is not None:
            rseq, rs = self._ref
            expect = (seq - rseq) * self.period
            if abs((s - rs) - expect) > 1.0 + 0.01 * abs(expect):
                self._inconsistent += 1
                if self._inconsistent < self.resync_after:
                    st.rejected += 1
                    return
                # persistent: the ground restarted (new seq/time base); follow the new stream
                self.reset()
                self.resyncs += 1
        self._inconsistent = 0
        la = self._last_arrival
        if la is not None:
            dd = (now - la[0]) - (s - la[1])
            st.jitter += (abs(dd) - st.jitter) / 16.0
        self._last_arrival = (now, s)
        clk = self.clock
        clk.observe(s, now)
        if self._next is not None and seq < self._next:
            st.late += 1
            return
        c = clk.c
        if type(clk) is ClockEstimator and c is not None:  # t_apply inlined (the same operations)
            ta = s + (c + clk.skew * s) + self.tau - self.d_min
        else:
            ta = self.t_apply(s)
        if now > ta + self.grace:
            st.late += 1
            if now - ta > RESYNC_LATE:
                # far later than any link delays a packet: the ground's time base changed
                # under a seq / send-time relation that still looked continuous (a restarted
                # station whose idle time before its first command matched the gap between
                # the two starts within the 1 s tolerance above): the clock fitted on the old
                # stream would judge every new packet late; persistent: follow the new stream
                self._far_late += 1
                if self._far_late >= self.resync_after:
                    self.reset()
                    self.resyncs += 1
            else:
                self._far_late = 0
            return
        self._far_late = 0
        if len(self._pending) >= self.max_pending:
            st.rejected += 1
            return
        if self._next is None:
            self._next = seq
        if self._ref is None:
            self._ref = (seq, s)
        self._pending[seq] = (cmd, now)

    def current(self, now: float) -> Setpoint:
        """The setpoint to apply at drone time ``now`` (s); call once per inner tick."""
        k = self._next
        if k is not None:
            p = self._pending.get(k)
            clk = self.clock
            if p is not None and type(clk) is ClockEstimator and clk.c is not None:
                # the common tick: the next command is here and not yet due, so the one in
                # force stays (what the loop below and its tail return: t_apply inlined)
                ts = p[0].t_send
                if ts + (clk.c + clk.skew * ts) + self.tau - self.d_min - self.lead > now:
                    sp = self._sp
                    if sp.status == _NONE:
                        return _setpoint(sp.phi_r, sp.theta_r, sp.z_r, sp.seq, _NONE, sp.t_apply,
                                         sp.flags, 0.0)
                    return _setpoint(sp.phi_r, sp.theta_r, sp.z_r, sp.seq, sp.status, sp.t_apply,
                                     sp.flags, now - sp.t_apply)
        return self._current(now)

    def quiet_until(self) -> float:
        """Drone-clock instant (s) before which :meth:`current` changes nothing and returns
        :meth:`steady` (the next command is here, not yet due); ``-inf`` when the next call
        may take, recover or hold a command (``inf`` while no command is expected). Valid
        until the next ``push``, ``reset`` or ``current`` (a batched caller asks ``current``
        only from that instant on)."""
        k = self._next
        if k is None:
            return math.inf
        p = self._pending.get(k)
        clk = self.clock
        if p is None or type(clk) is not ClockEstimator or clk.c is None:
            return -math.inf
        ts = p[0].t_send
        return ts + (clk.c + clk.skew * ts) + self.tau - self.d_min - self.lead

    def steady(self, now: float) -> Setpoint:
        """What :meth:`current` returns at drone time ``now`` before :meth:`quiet_until`:
        the setpoint in force, aged (no state change)."""
        sp = self._sp
        if sp.status == _NONE:
            return _setpoint(sp.phi_r, sp.theta_r, sp.z_r, sp.seq, _NONE, sp.t_apply, sp.flags, 0.0)
        return _setpoint(sp.phi_r, sp.theta_r, sp.z_r, sp.seq, sp.status, sp.t_apply, sp.flags,
                         now - sp.t_apply)

    @property
    def setpoint_in_force(self) -> Setpoint:
        """The setpoint taken last (status FRESH, RECOVERED or NONE; age 0)."""
        return self._sp

    def _current(self, now: float) -> Setpoint:
        k = self._next
        if k is not None:
            pend = self._pending
            p = pend.get(k)
            clk = self.clock
            c = clk.c
            if p is not None and c is not None and type(clk) is ClockEstimator:
                # the stream's usual tick: command k due, k + 1 here and not yet due; what the
                # walk below does then (take k, stop at k + 1, return it aged), inlined
                q = pend.get(k + 1)
                if q is not None:
                    cmd = p[0]
                    ts = cmd.t_send
                    sk, tau, dm, lead = clk.skew, self.tau, self.d_min, self.lead
                    ta = ts + (c + sk * ts) + tau - dm
                    if ta - lead <= now:
                        ts1 = q[0].t_send
                        if ts1 + (c + sk * ts1) + tau - dm - lead > now:
                            del pend[k]
                            st = self.stats
                            st.applied += 1
                            flags = cmd.flags
                            phi, theta, z = cmd.phi_r, cmd.theta_r, cmd.z_r
                            self._take(now, k, ts, _setpoint(phi, theta, z, k, _FRESH, ta, flags, 0.0))
                            return _setpoint(phi, theta, z, k, _FRESH, ta, flags, now - ta)
        return self._walk(now)

    def _walk(self, now: float) -> Setpoint:
        st = self.stats
        pend = self._pending
        holding = False
        clk = self.clock
        fast = type(clk) is ClockEstimator  # t_apply inlined (the same operations)
        while self._next is not None:
            k = self._next
            p = pend.get(k)
            if p is not None:
                cmd = p[0]
                ts = cmd.t_send
                c = clk.c
                if fast and c is not None:
                    ta = ts + (c + clk.skew * ts) + self.tau - self.d_min
                else:
                    ta = self.t_apply(ts)
                if ta - self.lead > now:
                    break
                del pend[k]
                st.applied += 1
                self._take(
                    now,
                    k,
                    cmd.t_send,
                    _setpoint(cmd.phi_r, cmd.theta_r, cmd.z_r, k, _FRESH, ta, cmd.flags, 0.0),
                )
                continue
            later = sorted(j for j in pend if j > k) if pend else []
            if later:
                j0 = later[0]
                s_k = pend[j0][0].t_send - (j0 - k) * self.period
            elif self._ref is not None:
                s_k = self._ref[1] + (k - self._ref[0]) * self.period
            else:
                break
            ta = self.t_apply(s_k)
            if ta - self.lead > now:
                break
            if ta <= now and later and later[0] - k > MAX_HISTORY + 1:
                # a long gap: skip straight to the first seq that redundancy could still cover
                skip_to = later[0] - MAX_HISTORY
                if self.t_apply(s_k + (skip_to - 1 - k) * self.period) <= now:
                    st.lost += skip_to - k
                    self._next = skip_to
                    continue
            # recovery from a later packet already here (it arrived before now <= ta + lead)
            rec = None
            for j in later:
                if j - k > MAX_HISTORY:
                    break
                cj, arr = pend[j]
                if j - k <= len(cj.history) and arr <= ta + self.grace:
                    rec = cj
                    break
            if rec is not None:
                phi, theta = rec.history[rec.seq - k - 1]
                st.recovered += 1
                self._take(
                    now, k, s_k, _setpoint(phi, theta, rec.z_r, k, _RECOVERED, ta, rec.flags, 0.0)
                )
                continue
            if ta > now:  # k itself may still arrive in time: declared missing only at ta
                break
            if later:
                st.lost += 1
                self._next = k + 1
                continue
            holding = True
            break
        sp = self._sp
        if sp.status == _NONE:
            return _setpoint(sp.phi_r, sp.theta_r, sp.z_r, sp.seq, _NONE, sp.t_apply, sp.flags, 0.0)
        if holding or (
            self._next is not None and self._next not in pend and self._slot_passed(now)
        ):
            st.held += 1
            phi, theta = (sp.phi_r, sp.theta_r) if self.on_missing == "hold" else (0.0, 0.0)
            return _setpoint(
                phi, theta, sp.z_r, sp.seq, _HELD, sp.t_apply, sp.flags, now - sp.t_apply
            )
        return _setpoint(
            sp.phi_r, sp.theta_r, sp.z_r, sp.seq, sp.status, sp.t_apply, sp.flags, now - sp.t_apply
        )

    current_due = _current
    """``current_due(now)``: :meth:`current` without its shortcut for a quiet tick (the same
    result and effects): for a caller that asks only from :meth:`quiet_until` on."""

    def _slot_passed(self, now: float) -> bool:
        if self._ref is None or self._next is None:
            return False
        s_k = self._ref[1] + (self._next - self._ref[0]) * self.period
        return self.t_apply(s_k) <= now
