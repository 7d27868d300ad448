"""This project's closed loop against the rotorpy simulator, same simulated time, same run
(issue 14.6): simulated seconds per wall second of each.

    python bench/bench_rotorpy.py [--seconds 45.5] [--repeats 3] [--no-daemon] [--no-rotorpy]

Rows, each run ``--repeats`` times (repeats interleaved: every row once, then again, so that
a change of the machine's load hits every row alike), medians and the spread of the wall time:

- **closed loop** (:func:`experiments.closed_loop.run_case`, the paper case): the station node
  (:class:`groundstation.node.StationNode`: gate, Smith predictor, outer LQR, health, the
  authenticated command codec) -> lossy uplink -> the emulator core (jitter buffer, estimator,
  inner loop, modes, nonlinear plant at 1 kHz RK4 sub-steps) -> emulated mocap at 120 Hz ->
  the station; drone telemetry at 50 Hz; all in virtual time;
- **real daemon** (:func:`experiments.vdaemon.fly_daemon`): the same with the whole
  :class:`groundstation.daemon.Daemon` (asyncio loop, pacer, sealed mocap and telemetry
  bytes, operator requests) in place of the node;
- **emulator core alone**: the same flight's command packets, as the drone received them in
  the closed loop, replayed into a fresh :class:`drone_emulator.drone.Drone` of the same
  seed (no station, no mocap; the trajectory is the closed loop's, checked);
- **plant alone**: the same flight's rotor thrusts replayed into a fresh
  :class:`drone_emulator.plant.Plant` (checked likewise);
- **rotorpy** (optional, ``pip install -e '.[bench]'``): its stock ``Multirotor`` (Crazyflie
  parameters, ``solve_ivp`` RK45 per step) with its stock ``SE3Control``, through its
  ``Environment.run`` (IMU, mocap and null estimator as it builds them), hovering at 1 m and
  flying a 1 m circle at 0.2 Hz, at its default 100 Hz and at 200 Hz (this project's inner
  rate); and its plant alone (``Multirotor.step`` at 200 Hz at hover motor speeds).

Not a test: figures depend on the machine and its load (recorded per row).
"""

from __future__ import annotations

import argparse
import contextlib
import importlib.util
import math
import os
import statistics
import sys
import time
import warnings
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from drone_emulator.drone import Drone  # noqa: E402
from drone_emulator.plant import Plant  # noqa: E402
from experiments.closed_loop import Case, emulator_config, run_case  # noqa: E402
from mambo import paper  # noqa: E402

T_GROUND = 0.5
"""Seconds on the ground before the paper case's take-off (run_case's t_takeoff)."""


def _case(seconds: float) -> Case:
    return Case(t_end=max(1.0, seconds - T_GROUND))


@contextlib.contextmanager
def _recording() -> Iterator[dict[str, object]]:
    """While active, every Drone records the command packets it receives (t, bytes)."""
    rec: dict[str, object] = {"packets": [], "drone": None}
    orig = Drone.receive_command

    def receive(self: Drone, now: float, data: bytes) -> bool:
        rec["drone"] = self
        rec["packets"].append((now, bytes(data)))  # type: ignore[attr-defined]
        return orig(self, now, data)

    Drone.receive_command = receive  # type: ignore[method-assign]
    try:
        yield rec
    finally:
        Drone.receive_command = orig  # type: ignore[method-assign]


def _fresh_drone(case: Case) -> Drone:
    """The closed loop's drone, built as run_case builds it (same seed, same config)."""
    r_drone = np.random.default_rng(np.random.SeedSequence(case.seed).spawn(2)[0])
    return Drone(emulator_config(case), r_drone, clock_offset=case.clock_offset,
                 clock_drift=case.clock_drift)


def _replay_core(case: Case, packets: list[tuple[float, bytes]], t_stop: float) -> Drone:
    """Tick a fresh drone every T_s^i to ``t_stop``, handing it the recorded packets at their
    arrival times (before a tick at the same instant, as the virtual clock orders them)."""
    d = _fresh_drone(case)
    n = int(math.floor(t_stop / paper.T_s_i + 1e-9))
    i, npk = 0, len(packets)
    tick, receive = d.tick, d.receive_command
    for k in range(n + 1):
        t = k * paper.T_s_i
        while i < npk and packets[i][0] <= t:
            receive(packets[i][0], packets[i][1])
            i += 1
        tick(t)
    return d


@contextlib.contextmanager
def _thrusts() -> Iterator[list[tuple[float, tuple[float, float, float, float]]]]:
    """While active, every Plant.advance call is recorded (t, thrusts)."""
    out: list[tuple[float, tuple[float, float, float, float]]] = []
    orig = Plant.advance

    def advance(self: Plant, now: float, th: tuple[float, float, float, float]) -> None:
        out.append((now, th))
        orig(self, now, th)

    Plant.advance = advance  # type: ignore[method-assign]
    try:
        yield out
    finally:
        Plant.advance = orig  # type: ignore[method-assign]


def _plant(case: Case) -> Plant:
    r_drone = np.random.default_rng(np.random.SeedSequence(case.seed).spawn(2)[0])
    return Plant(emulator_config(case), r_drone.spawn(4)[0])  # Drone's r_plant


def _replay_plant(case: Case, thrusts: list[tuple[float, tuple[float, float, float, float]]]) -> Plant:
    p = _plant(case)
    advance = p.advance
    for t, th in thrusts:
        advance(t, th)
    return p


def _flown(res: object) -> object:
    if getattr(res, "crashed", True):
        raise RuntimeError(f"the closed loop crashed: {getattr(res, 'crash_reason', '?')}")
    return res


class Row:
    def __init__(self, name: str, what: str, rate: str, sim: float, run: Callable[[], object]) -> None:
        self.name, self.what, self.rate, self.sim, self.run = name, what, rate, sim, run
        self.walls: list[float] = []
        self.cpus: list[float] = []
        self.loads: list[float] = []
        self.note = ""

    def once(self) -> None:
        self.loads.append(os.getloadavg()[0])
        t0, c0 = time.perf_counter(), time.process_time()
        self.run()
        self.walls.append(time.perf_counter() - t0)
        self.cpus.append(time.process_time() - c0)

    def speed(self) -> float:
        return self.sim / statistics.median(self.walls)

    def speed_cpu(self) -> float:
        """Simulated seconds per CPU second of this process (less sensitive to other load)."""
        return self.sim / statistics.median(self.cpus)


def _rotorpy_rows(seconds: float) -> list[Row]:
    warnings.filterwarnings("ignore")
    from rotorpy.controllers.quadrotor_control import SE3Control
    from rotorpy.environments import Environment
    from rotorpy.trajectories.circular_traj import ThreeDCircularTraj
    from rotorpy.trajectories.hover_traj import HoverTraj
    from rotorpy.vehicles.crazyflie_params import quad_params
    from rotorpy.vehicles.multirotor import Multirotor

    last: dict[int, dict] = {}

    def env_run(traj: Callable[[], object], rate: int) -> Callable[[], object]:
        def run() -> object:
            env = Environment(vehicle=Multirotor(quad_params), controller=SE3Control(quad_params),
                              trajectory=traj(), sim_rate=rate)
            res = env.run(t_final=seconds, use_mocap=False, terminate=False, plot=False)
            if "TIMEOUT" not in str(res["exit"]):
                raise RuntimeError(f"rotorpy flight ended early: {res['exit']}")
            last[rate] = res
            return res
        return run

    def hover() -> object:
        return HoverTraj(x0=np.array([0.0, 0.0, 1.0]))

    def circle() -> object:
        return ThreeDCircularTraj(center=np.array([0.0, 0.0, 1.0]), radius=np.array([1.0, 1.0, 0.0]),
                                  freq=np.array([0.2, 0.2, 0.0]))

    def plant_alone() -> object:
        # the 200 Hz hover flight's motor-speed commands replayed into a fresh Multirotor
        # (as this project's plant-alone row); checked against that flight's end state
        res = last[200]
        v = Multirotor(quad_params)
        state = {k: np.array(x) for k, x in v.initial_state.items()}
        cmds = res["control"]["cmd_motor_speeds"]
        dt = 1.0 / 200
        step = v.step
        for k in range(len(res["time"]) - 1):
            state["wind"] = np.zeros(3)
            state = step(state, {"cmd_motor_speeds": cmds[k]}, dt)
        same = bool(np.allclose(state["x"], res["state"]["x"][-1], atol=1e-9))
        rows[-1].note = "same trajectory" if same else "TRAJECTORY DIFFERS"
        return state

    se3 = "stock Multirotor (Crazyflie) + SE3Control, Environment.run"
    rows = [
        Row("rotorpy, hover", se3 + ", hover at 1 m", "100 Hz", seconds, env_run(hover, 100)),
        Row("rotorpy, circle", se3 + ", 1 m circle at 0.2 Hz", "100 Hz", seconds, env_run(circle, 100)),
        Row("rotorpy, hover", se3 + ", hover at 1 m", "200 Hz", seconds, env_run(hover, 200)),
        Row("rotorpy plant alone", "Multirotor.step (solve_ivp RK45), the 200 Hz hover's commands "
            "replayed", "200 Hz", seconds, plant_alone),
    ]
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=paper.SCENARIO_END + T_GROUND,
                    help="simulated seconds per run (default: the paper case, 45.5)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--no-daemon", action="store_true", help="leave out the real-daemon row")
    ap.add_argument("--no-rotorpy", action="store_true", help="leave out rotorpy")
    a = ap.parse_args(argv)
    load0 = os.getloadavg()
    case = _case(a.seconds)
    sim = case.t_end + T_GROUND
    # one untimed recording run: the packets the drone received, its final state
    with _recording() as rec:
        run_case(case)
    packets: list[tuple[float, bytes]] = rec["packets"]  # type: ignore[assignment]
    ref_state = rec["drone"].true_state  # type: ignore[union-attr]
    with _thrusts() as thrusts:
        core_state = _replay_core(case, packets, sim).true_state
    plant_state = _replay_plant(case, thrusts).state
    rows = [
        Row("closed loop", "experiments.closed_loop.run_case (paper case: StationNode + link + Drone + mocap)",
            "5 ms / 30 ms", sim, lambda: _flown(run_case(case))),
    ]
    if not a.no_daemon:
        from experiments.vdaemon import Step, fly_daemon

        steps = [Step(T_GROUND, "takeoff"), Step(min(3.0, 0.5 * sim), "scenario", {"name": "paper"})]

        def daemon_flight() -> object:
            res = fly_daemon(steps, sim)
            bad = [f"{op}: {rep.message}" for _t, op, rep in res.replies if not rep.ok]
            low = sim >= 6.0 and max(res.trace["z"], default=0.0) < 0.5  # climbing takes ~3 s
            if bad or res.crashed or low:
                raise RuntimeError(f"the daemon's flight did not fly: {bad or 'crashed or on the ground'}")
            return res

        rows.append(Row("closed loop, real daemon", "experiments.vdaemon.fly_daemon (Daemon + asyncio + "
                        "sealed bytes + Drone + mocap)", "5 ms / 30 ms", sim, daemon_flight))
    rows += [
        Row("emulator core alone", "Drone.tick + receive_command, the closed loop's packets replayed",
            "5 ms", sim, lambda: _replay_core(case, packets, sim)),
        Row("plant alone", "Plant.advance (RK4, 1 kHz sub-steps), the closed loop's thrusts replayed",
            "5 ms", sim, lambda: _replay_plant(case, thrusts)),
    ]
    rows[-2].note = "same trajectory" if core_state == ref_state else "TRAJECTORY DIFFERS"
    rows[-1].note = "same trajectory" if plant_state == ref_state else "TRAJECTORY DIFFERS"
    missing = ""
    if a.no_rotorpy:
        missing = "rotorpy: left out (--no-rotorpy)"
    elif importlib.util.find_spec("rotorpy") is None:
        missing = "rotorpy: not installed (pip install -e '.[bench]'): its rows are left out"
    else:
        rows += _rotorpy_rows(sim)
    for _ in range(a.repeats):
        for r in rows:
            r.once()
    load1 = os.getloadavg()
    from importlib import metadata

    try:
        rp = f"rotorpy {metadata.version('rotorpy')}"
    except metadata.PackageNotFoundError:
        rp = "rotorpy not installed"
    print(f"{sim:.1f} simulated s per run, {a.repeats} repeats (interleaved), {os.cpu_count()} CPUs; "
          f"load average {load0[0]:.2f} before, {load1[0]:.2f} after; numpy {np.__version__}, {rp}")
    print()
    print("| simulator | what runs | rate | wall median (s) | wall min-max (s) | speed (x real time) | "
          "CPU median (s) | speed per CPU s | load1 median | note |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r.name} | {r.what} | {r.rate} | {statistics.median(r.walls):.3f} | "
              f"{min(r.walls):.3f}-{max(r.walls):.3f} | **{r.speed():.1f}x** | "
              f"{statistics.median(r.cpus):.3f} | {r.speed_cpu():.1f}x | "
              f"{statistics.median(r.loads):.2f} | {r.note} |")
    print()
    if missing:
        print(missing)
    else:
        loop = rows[0].speed()
        rp100 = next(r for r in rows if r.name == "rotorpy, hover" and r.rate == "100 Hz").speed()
        rp200 = next(r for r in rows if r.name == "rotorpy, hover" and r.rate == "200 Hz").speed()
        print(f"closed loop vs rotorpy hover (same run): {loop / rp100:.1f}x its speed at 100 Hz, "
              f"{loop / rp200:.1f}x at 200 Hz (wall medians)")
    print(f"goal (issue 14.6): the whole closed loop >= 100x real time: "
          f"{'met' if rows[0].speed() >= 100 else 'not met'} ({rows[0].speed():.1f}x)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
