"""Cost per station tick of the unknown-input observer and the attack detector (microseconds).

    .venv/bin/python bench/bench_resilience.py

Times DroneStation.tick in flight on synthetic hover mocap with the observer and the
detector off, each alone and both (median of 5 repetitions of 3000 ticks). Not a test.
"""

from __future__ import annotations

import statistics
import time

import numpy as np

from groundstation.config import DroneConfig
from groundstation.station import DroneStation
from protocol.auth import CommandCodec
from protocol.messages import MocapFrame
from protocol.vocab import StationMode


def station(**kw: object) -> DroneStation:
    cfg = DroneConfig(**kw)  # type: ignore[arg-type]
    st = DroneStation(cfg, CommandCodec(cfg.id, b"k" * 32, 2))
    st.mode = StationMode.FLIGHT
    st.refs.goto(0.0, 0.0, 1.0)
    return st


def bench(st: DroneStation, n: int = 3000) -> float:
    rng = np.random.default_rng(1)
    noise = rng.normal(0.0, 3e-4, (n, 3))
    t = 0.0
    t0 = time.perf_counter()
    for k in range(n):
        t += 0.03
        st.drone_t_rx = t
        st.on_mocap(t, MocapFrame(k + 1, t, noise[k, 0], noise[k, 1], 1.0 + noise[k, 2], 1.0, 0.0, 0.0, 0.0))
        st.tick(t)
    return (time.perf_counter() - t0) / n * 1e6


def main() -> None:
    rows = {"baseline (fsp)": {}, "uio": {"uio": True}, "detector": {"detector": True},
            "detector + watermark": {"detector": True, "watermark": 0.004},
            "uio + detector + watermark": {"uio": True, "detector": True, "watermark": 0.004}}
    base = None
    print("| configuration | us per tick (median) | vs baseline |\n|---|---|---|")
    for name, kw in rows.items():
        us = statistics.median(bench(station(**kw)) for _ in range(5))
        base = base or us
        print(f"| {name} | {us:.1f} | +{us - base:.1f} |")


if __name__ == "__main__":
    main()
