"""Benchmark of the drone emulator core (virtual time, one process, one core).

    python bench/bench_emulator.py [--seconds 20] [--drones 10]

Reports the cost of one ``Drone.tick`` (us, hovering with every sensor imperfection on),
its parts (plant RK4 sub-steps, sensors, estimator, inner loop), the virtual-time speed
factor (simulated s per wall s) for one drone and for N drones ticked in turn, and the
13-state Kalman update as generated straight-line floats vs numpy mat-vec.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from drone_emulator.config import EmulatorConfig  # noqa: E402
from drone_emulator.drone import TICK, Drone  # noqa: E402


def _hovering(seed: int) -> Drone:
    # phi_r = theta_r = 0 without an outer loop: x/y drift, so the flight volume is widened
    cfg = EmulatorConfig.from_dict({"plant": {"x_range": [-500, 500], "y_range": [-500, 500]}})
    d = Drone(cfg, np.random.default_rng(seed))
    k = 0
    for k in range(1, 401):
        d.tick(k * TICK)
    d.operator(k * TICK, "arm")
    d.operator(k * TICK, "takeoff")
    while d.mode != "flight":
        k += 1
        d.tick(k * TICK)
    d._bench_k = k  # type: ignore[attr-defined]
    return d


def check_flying(d: Drone) -> None:
    if d.mode != "flight":
        raise SystemExit(f"benchmark drone left flight mode ({d.mode}): figures invalid")


def bench_tick(seconds: float) -> dict:
    d = _hovering(1)
    k = d._bench_k  # type: ignore[attr-defined]
    n = int(seconds / TICK)
    per = []
    t_all = time.perf_counter()
    c_all = time.thread_time()
    for _ in range(n):
        k += 1
        t0 = time.perf_counter()
        d.tick(k * TICK)
        per.append(time.perf_counter() - t0)
    cpu = time.thread_time() - c_all
    wall = time.perf_counter() - t_all
    check_flying(d)
    per.sort()
    return {"ticks": n, "mean_us": 1e6 * wall / n, "median_us": 1e6 * statistics.median(per),
            "p99_us": 1e6 * per[int(0.99 * n)], "speed_factor": seconds / wall,
            "cpu_speed_factor": seconds / cpu, "median_speed_factor": TICK / statistics.median(per),
            "mode": d.mode}



def bench_parts(n: int = 4000) -> dict:
    d = _hovering(2)
    k = d._bench_k  # type: ignore[attr-defined]
    out = {}
    pl, se, es, il = d.plant, d.sensors, d.estimator, d.inner
    t_pl = t_se = t_es = t_il = 0.0
    for _ in range(n):
        k += 1
        t = k * TICK
        a = time.perf_counter()
        pl.advance(t, d.thrust_cmd)
        b = time.perf_counter()
        r = se.sample(t, pl, True)
        c = time.perf_counter()
        es.step(r, d.u_prev, on_ground=False, calibrate=False, taking_off=False)
        e = time.perf_counter()
        d.thrust_cmd = il.step(es.inner, 1.0, 0.0, 0.0)
        d.u_prev = il.u
        f = time.perf_counter()
        t_pl += b - a
        t_se += c - b
        t_es += e - c
        t_il += f - e
    for name, v in (("plant_us", t_pl), ("sensors_us", t_se), ("estimator_us", t_es), ("inner_us", t_il)):
        out[name] = 1e6 * v / n
    return out


def bench_kalman(n: int = 20000) -> dict:
    d = _hovering(3)
    f = d.estimator.f_full
    K = d.kalman_design.K
    A, B, C = d.kalman_design.A_d, d.kalman_design.B_d, d.kalman_design.C_d
    x = d.estimator.s
    u = d.u_prev
    y = (1.0, 0.0, 0.0, 0.01, 0.0, 0.0, 0.0, 0.0, 0.0)
    t0 = time.perf_counter()
    for _ in range(n):
        sp = f.predict(x, u)
        yh = f.output(sp)
        f.gain(tuple(a - b for a, b in zip(y, yh, strict=True)))
    t_gen = (time.perf_counter() - t0) / n
    xa, ua, ya = np.array(x), np.array(u), np.array(y)
    t0 = time.perf_counter()
    for _ in range(n):
        sp = A @ xa + B @ ua
        (sp + K @ (ya - C @ sp)).tolist()
    t_np = (time.perf_counter() - t0) / n
    return {"kalman_generated_us": 1e6 * t_gen, "kalman_numpy_us": 1e6 * t_np}


def bench_fleet(n_drones: int, seconds: float) -> dict:
    drones = [_hovering(10 + i) for i in range(n_drones)]
    k0 = max(d._bench_k for d in drones)  # type: ignore[attr-defined]
    n = int(seconds / TICK)
    t0 = time.perf_counter()
    for j in range(1, n + 1):
        t = (k0 + j) * TICK
        for d in drones:
            d.tick(t)
    wall = time.perf_counter() - t0
    for d in drones:
        check_flying(d)
    return {"drones": n_drones, "speed_factor": seconds / wall,
            "us_per_drone_tick": 1e6 * wall / (n * n_drones),
            "max_realtime_drones": int(TICK / (wall / (n * n_drones)))}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=20.0, help="simulated seconds per run")
    ap.add_argument("--drones", type=int, default=10, help="drones in the fleet run")
    a = ap.parse_args(argv)
    r = bench_tick(a.seconds)
    print(f"Drone.tick (hover, all imperfections): mean {r['mean_us']:.1f} us, median "
          f"{r['median_us']:.1f} us, p99 {r['p99_us']:.1f} us over {r['ticks']} ticks; "
          f"virtual-time speed factor {r['speed_factor']:.1f}x real time (wall; thread CPU "
          f"{r['cpu_speed_factor']:.1f}x, median tick {r['median_speed_factor']:.1f}x; mode "
          f"{r['mode']}; load {os.getloadavg()[0]:.2f})")
    p = bench_parts()
    print("  parts: " + ", ".join(f"{k} {v:.1f}" for k, v in p.items()))
    kb = bench_kalman()
    print(f"  13-state Kalman update: generated floats {kb['kalman_generated_us']:.2f} us vs numpy "
          f"{kb['kalman_numpy_us']:.2f} us")
    fl = bench_fleet(a.drones, min(a.seconds, 5.0))
    print(f"fleet of {fl['drones']} drones: {fl['us_per_drone_tick']:.1f} us per drone-tick, speed "
          f"factor {fl['speed_factor']:.2f}x; at most {fl['max_realtime_drones']} drones in real "
          f"time on one core")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
