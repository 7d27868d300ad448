"""Cost per station tick of the unknown-input observer and the attack detector (microseconds).

    .venv/bin/python bench/bench_detector.py

Two measurements (median of 5 repetitions of 3000 ticks; not a test, no pass/fail):

1. the parts alone: the observer pair (``UIOChannel.step`` + ``sent`` on x and y, what
   ``OuterLoop(uio=...)`` adds) and the detector (``AttackDetector.step`` with the frame's
   quaternion + ``sent``, plus ``link`` at the telemetry rate, 50 Hz = 5/3 per tick), on
   synthetic hover data;
2. the whole ``DroneStation.tick`` in flight on synthetic hover mocap with each part off/on
   (what the station really pays, encode and filter included).

Times are this process's CPU time (``time.process_time``), not wall time, so that a busy
machine (other processes on the cores) inflates them less; cache and frequency effects
remain (docs/resilience.md gives the load at the time of its figures).
"""

from __future__ import annotations

import math
import statistics
import time

import numpy as np

from groundstation.config import DroneConfig
from groundstation.detector import AttackDetector
from groundstation.station import DroneStation, inner_design, uio_designs
from mambo.design.uio import UIOChannel, design_uio_pair
from protocol.auth import CommandCodec
from protocol.messages import MocapFrame
from protocol.vocab import StationMode

N = 3000
REPEAT = 5


def _noise(n: int) -> np.ndarray:
    return np.random.default_rng(1).normal(0.0, 3e-4, (n, 4))


def bench_observer(n: int = N) -> float:
    ux, uy = design_uio_pair(inner_design(), 4)
    cx, cy = UIOChannel(ux), UIOChannel(uy)
    z = _noise(n)
    t0 = time.process_time()
    for k in range(n):
        cx.step(float(z[k, 0]))
        cy.step(float(z[k, 1]))
        cx.sent(0.001)
        cy.sent(-0.001)
    return (time.process_time() - t0) / n * 1e6


def bench_detector_alone(n: int = N, watermark: float = 0.015) -> float:
    det = AttackDetector(uio_designs(DroneConfig(), 4, 0.03), np.random.default_rng(2), tau_ms=120.0,
                         watermark=watermark)
    det.reset(0.0, 0.0)
    z = _noise(n)
    link = {"jb_late": 0.0, "codec_bad_mac": 0.0}
    t = 0.0
    t_tel = 0.0
    t0 = time.process_time()
    for k in range(n):
        t += 0.03
        a = float(z[k, 3]) * 5.0
        q = (math.cos(a), 0.5 * a, 0.5 * a, 0.0)
        det.step(t, (float(z[k, 0]), float(z[k, 1]), 1.0 + float(z[k, 2])), True, k + 1, q)
        e = det.watermark()
        det.sent(0.001 + e[0], -0.001 + e[1], e)
        while t_tel <= t:  # telemetry at 50 Hz
            t_tel += 0.02
            det.link(t, link, {"cmd_t_send": t - 0.12, "cmd_delay_ms": 120.0, "vx_est": 0.0, "vy_est": 0.0})
    return (time.process_time() - t0) / n * 1e6


def station(lqg: bool = False, **kw: object) -> DroneStation:
    """A station in flight; ``lqg``: the outer design of ``--variant inner-model+lqg``
    (its observers with their state feedback, :func:`mambo.design.uio.design_lqg`)."""
    cfg = DroneConfig(**kw)  # type: ignore[arg-type]
    if lqg:
        from experiments.variants import designs, get_variant

        _, outer, fsp = designs(get_variant("inner-model+lqg"), cfg.n_tau, "fsp")
        st = DroneStation(cfg, CommandCodec(cfg.id, b"k" * 32, 2), outer, fsp)
    else:
        st = DroneStation(cfg, CommandCodec(cfg.id, b"k" * 32, 2))
    st.mode = StationMode.FLIGHT
    st.refs.goto(0.0, 0.0, 1.0)
    return st


def bench_station(st: DroneStation, n: int = N) -> float:
    z = _noise(n)
    t = 0.0
    t0 = time.process_time()
    for k in range(n):
        t += 0.03
        st.drone_t_rx = t
        st.on_mocap(t, MocapFrame(k + 1, t, z[k, 0], z[k, 1], 1.0 + z[k, 2], 1.0, 0.0, 0.0, 0.0))
        st.tick(t)
    return (time.process_time() - t0) / n * 1e6


def main() -> None:
    print("| part alone | us per tick (median) |\n|---|---|")
    print(f"| observer pair (x, y) | {statistics.median(bench_observer() for _ in range(REPEAT)):.1f} |")
    print(f"| detector, no watermark | {statistics.median(bench_detector_alone(watermark=0.0) for _ in range(REPEAT)):.1f} |")
    print(f"| detector + watermark 15 mrad | {statistics.median(bench_detector_alone() for _ in range(REPEAT)):.1f} |")
    rows = {"baseline (fsp)": {}, "uio": {"uio": True}, "detector": {"detector": True},
            "detector + watermark": {"detector": True, "watermark": 0.015},
            "uio + detector + watermark": {"uio": True, "detector": True, "watermark": 0.015},
            "lqg (+lqg observers)": {"uio": True, "lqg": True},
            "lqg + detector + watermark": {"uio": True, "lqg": True, "detector": True, "watermark": 0.015}}
    base = None
    print("\n| DroneStation.tick | us per tick (median) | vs baseline |\n|---|---|---|")
    for name, kw in rows.items():
        us = statistics.median(bench_station(station(**kw)) for _ in range(REPEAT))
        base = base or us
        print(f"| {name} | {us:.1f} | +{us - base:.1f} |")


if __name__ == "__main__":
    main()
