"""Link benchmark: overload table of a link profile (paper Sec. II-A) and model throughput.

python bench/bench_link.py [--profile bluetooth] [--duration 60] [--seed 5]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from mambo.paper import T_s_i, T_s_o
from protocol.auth import CommandCodec
from protocol.link import LinkConfig, LinkModel, overload_experiment
from protocol.messages import Command


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--profile", default="bluetooth")
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--seed", type=int, default=5)
    ap.add_argument("--plot", help="write a PNG figure here")
    a = ap.parse_args()
    cfg = LinkConfig.profile(a.profile)
    codec = CommandCodec("d1", b"k" * 32, history=2)
    for k in range(3):
        pkt = codec.encode(Command(10**6 + k, 1000.0 + k * T_s_o, 0.5, -0.5, 1.0))
    print(f"profile {a.profile}: {cfg}")
    print(
        f"{'payload':>8s} {'period':>7s} {'offered':>10s} {'loss':>7s} {'p50':>9s} {'p95':>9s} {'max':>9s}"
    )
    for size in (400, 200, 100, len(pkt), 20):
        for period in (T_s_i, 0.010, T_s_o):
            r = overload_experiment(cfg, size, period, a.duration, np.random.default_rng(a.seed))
            print(f"{size:6d} B {period * 1e3:5.0f}ms {r['offered_bps'] / 1e3:7.1f}kb/s {100 * r['loss']:6.1f}% "
                  f"{r['delay_p50'] * 1e3:7.1f}ms {r['delay_p95'] * 1e3:7.1f}ms {r['delay_max'] * 1e3:7.1f}ms")  # fmt: skip
    if a.plot:
        plot(cfg, a.plot, a.duration, a.seed, len(pkt))
    link = LinkModel(cfg.replace(duplicate=0.01, reorder=0.01), np.random.default_rng(0))
    n = 200_000
    t0 = time.perf_counter()
    for k in range(n):
        link.send(k * 0.03, pkt)
        link.poll(k * 0.03)
    dt = time.perf_counter() - t0
    print(f"LinkModel: {n / dt:,.0f} packets/s ({dt / n * 1e6:.2f} us per send+poll)")


def plot(cfg: LinkConfig, path: str, duration: float, seed: int, cmd_bytes: int) -> None:
    import os

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    periods = np.array([0.005, 0.0075, 0.010, 0.015, 0.020, 0.030, 0.040, 0.050])
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 4))
    for size in (400, 200, 100, cmd_bytes):
        rs = [
            overload_experiment(cfg, size, p, duration, np.random.default_rng(seed))
            for p in periods
        ]
        label = f"{size} B" + (" (command)" if size == cmd_bytes else "")
        ax1.plot(periods * 1e3, [100 * r["loss"] for r in rs], "o-", label=label)
        ax2.plot(periods * 1e3, [1e3 * r["delay_p50"] for r in rs], "o-", label=label)
    for ax in (ax1, ax2):
        ax.axvline(T_s_i * 1e3, color="grey", ls=":")
        ax.axvline(T_s_o * 1e3, color="grey", ls="--")
        ax.set_xlabel("send period (ms)")
        ax.grid(True, alpha=0.3)
    ax1.set_ylabel("loss (%)")
    ax2.set_ylabel("median one-way delay (ms)")
    ax2.set_yscale("log")
    ax1.legend()
    fig.suptitle(
        f"emulated link '{cfg.rate_bps / 1e3:.0f} kbit/s, {cfg.overhead_bytes} B overhead, queue {cfg.queue_limit}'"
    )
    fig.tight_layout()
    os.makedirs(os.path.dirname(path) or ".", exist_ok=True)
    fig.savefig(path, dpi=120)
    print(f"figure written to {path}")


if __name__ == "__main__":
    main()
