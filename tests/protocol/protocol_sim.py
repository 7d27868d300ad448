"""Virtual-time simulation harness for jitter-buffer tests (ground clock vs drone clock)."""

from __future__ import annotations

import math

import numpy as np

from mambo.paper import T_s_i, T_s_o
from protocol.auth import CommandCodec
from protocol.jitter_buffer import JitterBuffer
from protocol.link import LinkConfig, LinkModel
from protocol.messages import Command


def phi_of(k: int) -> float:
    return 0.4 * math.sin(0.05 * k)


def theta_of(k: int) -> float:
    return 0.3 * math.cos(0.031 * k)


def simulate(
    jb: JitterBuffer,
    link_cfg: LinkConfig,
    *,
    duration: float = 60.0,
    offset: float = 5.3,
    drift: float = 100e-6,
    history: int = 2,
    seed: int = 1,
    seq0: int = 1000,
    tick_phase: float = 0.0021,
):
    """Ground sends a command every T_s_o (ground clock s = k T); the link delays it in ground
    time; the drone clock is a = offset + (1 + drift) g. The drone pushes arrivals and calls
    current() every T_s_i of drone time. Returns (sends, arrivals, applied) where applied maps
    seq -> (tick drone time, status, phi_r, theta_r)."""
    rng = np.random.default_rng(seed)
    link = LinkModel(link_cfg, rng)
    key = b"k" * 32
    enc = CommandCodec("d1", key, history=history)
    dec = CommandCodec("d1", key)
    n = int(duration / T_s_o)
    sends = {}
    for k in range(n):
        s = k * T_s_o
        seq = seq0 + k
        sends[seq] = s
        link.send(s, enc.encode(Command(seq, s, phi_of(k), theta_of(k), 1.0)))
    to_drone = lambda g: offset + (1.0 + drift) * g  # noqa: E731
    arrivals = [(to_drone(t), p) for t, p in link.poll_timed(math.inf)]
    arrivals.sort(key=lambda x: x[0])
    applied: dict[int, tuple[float, str, float, float]] = {}
    i = 0
    t = to_drone(0.0) + tick_phase
    end = to_drone(duration + 2.0)
    last_seq = None
    arrived: dict[int, float] = {}
    while t < end:
        while i < len(arrivals) and arrivals[i][0] <= t:
            a, p = arrivals[i]
            i += 1
            try:
                cmd = dec.decode(p, check_replay=False)
            except Exception:
                continue
            arrived.setdefault(cmd.seq, a)
            jb.push(a, cmd)
        sp = jb.current(t)
        if sp.seq != last_seq and sp.status in ("fresh", "recovered"):
            applied[sp.seq] = (t, sp.status, sp.phi_r, sp.theta_r)
            last_seq = sp.seq
        t += T_s_i
    return sends, arrived, applied, to_drone
