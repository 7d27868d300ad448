"""Emulated motion capture (OptiTrack) of one rigid body, on the direct path (Sec. III).

``MocapEmulator(config, rng).sample(now, true_state) -> MocapFrame | None`` is called every
inner tick with the true plant state. Frames are captured on their own grid
``k / rate`` (120 Hz default); the pose at a capture instant is linearly interpolated between
the two ticks around it; it gets sub-millimetre position noise (0.3 mm) and 2 mrad of
attitude noise, and is delivered ``latency`` (5 ms) later. Frames are lost at random
(``loss_prob``) and, "a missing marker" (Sec. VI), the body can drop out for exponential
periods (mean ``dropout_mean``, starting with probability ``dropout_prob`` per frame):
lost frames are not delivered at all (their ``seq`` numbers are skipped).

The frame time ``t`` is the capture time on the clock passed as ``now`` (the caller's
ground/station clock; in the real-time runtime the process monotonic clock).
At most one frame is returned per call (the newest due one; ``dropped_overrun`` counts
frames superseded when the caller polls slower than the frame rate).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence

import numpy as np

from drone_emulator.config import EmulatorConfig, MocapSection
from mambo.frames import euler_to_quat
from protocol.messages import MocapFrame


class MocapEmulator:
    """Pure step object: ``sample(now, true_state)`` every tick."""

    def __init__(self, config: EmulatorConfig | MocapSection, rng: np.random.Generator) -> None:
        mc = config.mocap if isinstance(config, EmulatorConfig) else config
        self.cfg = mc
        self.rng = rng
        self.period = 1.0 / mc.rate
        self.k = 0
        """Index of the next capture instant k * period."""
        self.prev: tuple[float, tuple[float, ...]] | None = None
        self.queue: deque[MocapFrame] = deque()
        self.dropout_until = -math.inf
        self.captured = 0
        self.lost = 0
        self.delivered = 0
        self.dropped_overrun = 0

    def _pose(self, tc: float, now: float, s: Sequence[float]) -> tuple[float, ...]:
        prev = self.prev
        if prev is None or prev[0] >= now:
            return tuple(s[:6])
        t0, s0 = prev
        a = (tc - t0) / (now - t0)
        a = min(1.0, max(0.0, a))
        a0, a1, a2, a3, a4, a5 = s0[:6]
        return (a0 + a * (s[0] - a0), a1 + a * (s[1] - a1), a2 + a * (s[2] - a2),
                a3 + a * (s[3] - a3), a4 + a * (s[4] - a4), a5 + a * (s[5] - a5))

    def _capture(self, now: float, true_state: Sequence[float]) -> None:
        """Every capture instant up to ``now``: draws, losses, dropouts, the frames queued."""
        c = self.cfg
        rng = self.rng
        due = now + 1e-12
        period = self.period
        k = self.k
        while (tc := k * period) <= due:
            k += 1
            self.k = k
            self.captured += 1
            u0, u1, u2 = rng.random(3).tolist()
            if tc < self.dropout_until:
                self.lost += 1
                continue
            if u0 < c.dropout_prob:
                self.dropout_until = tc - c.dropout_mean * math.log(1.0 - u1)
                self.lost += 1
                continue
            if u2 < c.loss_prob:
                self.lost += 1
                continue
            n0, n1, n2, n3, n4, n5 = rng.standard_normal(6).tolist()
            x, y, z, phi, th, psi = self._pose(tc, now, true_state)
            sn, an = c.noise_std, c.angle_noise_std
            q = euler_to_quat(phi + an * n3, th + an * n4, psi + an * n5)
            self.queue.append(MocapFrame(k - 1, tc, x + sn * n0, y + sn * n1,
                                         z + sn * n2, q[0], q[1], q[2], q[3], True))

    def sample(self, now: float, true_state: Sequence[float]) -> MocapFrame | None:
        """Capture every frame instant up to ``now``; return the newest frame due by ``now``."""
        if self.k * self.period <= now + 1e-12:
            self._capture(now, true_state)
        # the state as passed when it is a tuple (immutable: only its first six are read)
        self.prev = (now, true_state if type(true_state) is tuple else tuple(true_state[:6]))
        q = self.queue
        if not q:
            return None
        due = now + 1e-12
        lat = self.cfg.latency
        if q[0].t + lat > due:  # (the same comparison as below, not rearranged: rounding)
            return None
        out = q.popleft()
        while q and q[0].t + lat <= due:
            self.dropped_overrun += 1
            out = q.popleft()
        self.delivered += 1
        return out

    @property
    def stats(self) -> dict[str, int]:
        return {"captured": self.captured, "lost": self.lost, "delivered": self.delivered,
                "dropped_overrun": self.dropped_overrun}
