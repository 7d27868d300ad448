"""Virtual-time helpers shared by the emulator tests (imported by conftest and tests)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from drone_emulator.config import EmulatorConfig
from drone_emulator.drone import TICK, Drone
from protocol.auth import CommandCodec
from protocol.messages import Command

FIGURES: list[str] = []
"""Figures reported by the tests, printed in the pytest terminal summary (conftest.py)."""


def report(text: str) -> None:
    """Print a figure and keep it for the end-of-run summary."""
    print("\n" + text)
    FIGURES.append(text)


@dataclass
class Sim:
    """A drone in virtual time plus an optional test-only position hold.

    The position hold (``hold=True``) is **test scaffolding, not the paper's outer loop**: a
    weak PD on the *true* x/y (kp = 0.1 rad/m, kd = 0.15 rad/(m/s)) sent every 30 ms as real
    authenticated commands through the drone's codec and jitter buffer (tau from config).
    It only keeps the drone inside the flight volume; altitude and attitude are the drone's
    own business (estimates only).
    """

    drone: Drone
    hold: bool = True
    k: int = 0
    seq: int = 0
    cut_commands_at: float | None = None
    log: list = field(default_factory=list)
    record: bool = False

    def __post_init__(self) -> None:
        self.codec = CommandCodec(self.drone.id, self.drone.key)

    @property
    def t(self) -> float:
        return self.k * TICK

    def step(self) -> float:
        self.k += 1
        t = self.k * TICK
        d = self.drone
        d.tick(t)
        if self.hold and self.k % 6 == 0 and (self.cut_commands_at is None or t < self.cut_commands_at):
            s = d.true_state
            self.seq += 1
            th = max(-0.3, min(0.3, -(0.1 * s[0] + 0.15 * s[6])))
            ph = max(-0.3, min(0.3, 0.1 * s[1] + 0.15 * s[7]))
            d.receive_command(t, self.codec.encode(Command(self.seq, t, ph, th)))
        if self.record:
            self.log.append((t, d.true_state, d.estimate, d.estimator.b, d.mode, d.failsafe,
                             d.phi_r, d.theta_r, d.modes.z_r))
        return t

    def run_for(self, dt: float) -> None:
        n = int(round(dt / TICK))
        for _ in range(n):
            self.step()

    def run_until(self, cond, timeout: float) -> bool:
        t_end = self.t + timeout
        while self.t < t_end:
            self.step()
            if cond():
                return True
        return False

    def takeoff(self, idle: float = 2.0) -> float:
        """Idle (gyro calibration), arm, take off; returns the time flight mode was reached."""
        self.run_for(idle)
        assert self.drone.operator(self.t, "arm").ok
        assert self.drone.operator(self.t, "takeoff").ok
        assert self.run_until(lambda: self.drone.mode == "flight", 15.0), self.drone.mode
        return self.t


def make_sim(cfg: EmulatorConfig | None = None, seed: int = 1, **kw) -> Sim:
    cfg = cfg or EmulatorConfig()
    return Sim(Drone(cfg, np.random.default_rng(seed)), **kw)


def with_estimator(cfg: EmulatorConfig, **kw) -> EmulatorConfig:
    return cfg.replace(estimator=cfg.estimator.replace(**kw))


def deg(x: float) -> float:
    return math.degrees(x)


@dataclass
class HoverResult:
    design: str
    t_flight: float
    z_err_max: float
    att_max: float
    rms: dict
    b_true: float
    b_est: float
    b_hist: list
    crashed: bool
    crash_reason: str
    phi_est_err_max: float
    xy_drift: float
    hold: bool
    spikes_rejected: int


def hover_run(design: str, seed: int = 1, duration: float = 60.0, hold: bool = False) -> HoverResult:
    """Take-off to 1 m on estimates with every sensor imperfection on, then hover.

    ``hold=False``: phi_r = theta_r = 0 throughout (no outer loop at all); the flight volume
    is widened to +-500 m because x/y drift freely. ``hold=True``: the test-only position
    hold of :class:`Sim` on the true x/y, default flight volume."""
    cfg = with_estimator(EmulatorConfig(), design=design)
    if not hold:
        cfg = cfg.replace(plant=cfg.plant.replace(x_range=(-500.0, 500.0), y_range=(-500.0, 500.0)))
    sim = make_sim(cfg, seed=seed, hold=hold)
    d = sim.drone
    t_fl = sim.takeoff()
    zmax = att = phimax = 0.0
    err = []
    b_hist = []
    while sim.t < t_fl + duration and not d.crashed:
        sim.step()
        s, e = d.true_state, d.estimate
        zmax = max(zmax, abs(s[2] - 1.0))
        att = max(att, abs(s[3]), abs(s[4]))
        phimax = max(phimax, abs(e[3] - s[3]))
        err.append((e[2] - s[2], e[3] - s[3], e[4] - s[4], e[8] - s[8]))
        if sim.k % 200 == 0:
            b_true = d.sensors.gyro_bias()[0] - d.estimator.gyro_offset[0]
            b_hist.append((sim.t - t_fl, b_true, d.estimator.b))
    E = np.asarray(err)
    rms = dict(zip(("z", "phi", "theta", "zdot"), np.sqrt((E ** 2).mean(axis=0)).tolist(), strict=True))
    s = d.true_state
    return HoverResult(design, t_fl, zmax, att, rms, b_hist[-1][1] if b_hist else math.nan,
                       d.estimator.b, b_hist, d.crashed, d.plant.crash_reason, phimax,
                       math.hypot(s[0], s[1]), hold, d.estimator.spikes_rejected)


