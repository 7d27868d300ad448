"""The compiled kernels (drone_emulator.kernels) against the Python forms they replace,
bit for bit on random inputs (numba compiles without fast-math; libm's sin/cos/exp)."""

from __future__ import annotations

import numpy as np

from drone_emulator import kernels as kn
from drone_emulator.config import EmulatorConfig
from drone_emulator.plant import Plant, _rk4
from mambo.vehicle.dynamics import derivatives


def _states(n: int, seed: int = 0) -> list[tuple[float, ...]]:
    r = np.random.default_rng(seed)
    scale = np.array([3, 3, 2, 0.8, 0.8, 3.1, 2, 2, 1, 4, 4, 2])
    return [tuple((scale * r.standard_normal(12)).tolist()) for _ in range(n)]


def test_derivatives_and_rk4_are_the_python_ones_bit_for_bit() -> None:
    p = EmulatorConfig().true_vehicle
    r = np.random.default_rng(1)
    k = np.empty(12)
    out = np.empty(12)
    w = np.empty((5, 12))
    for s in _states(300):
        u = tuple((np.array([0.6, 1e-3, 1e-3, 1e-4]) * r.standard_normal(4)).tolist())
        f = tuple((0.01 * r.standard_normal(3)).tolist())
        kn.derivatives(np.array(s), k, *u, p.m, p.g, p.I_x, p.I_y, p.I_z, *f)
        assert tuple(k.tolist()) == derivatives(s, u, p, f)  # type: ignore[arg-type]
        kn.rk4(np.array(s), out, w, *u, 0.001, p.m, p.g, p.I_x, p.I_y, p.I_z, *f)
        assert tuple(out.tolist()) == _rk4(s, u, 0.001, p, f)  # type: ignore[arg-type]


def test_drag_is_the_plants_python_drag() -> None:
    cfg = EmulatorConfig.from_dict({"wind": {"mean": [0.3, -0.2, 0.05]}})
    pl = Plant(cfg, np.random.default_rng(0))
    pl.gust = (0.1, 0.05, -0.02)
    w = tuple(a + b for a, b in zip(pl.wind, pl.gust, strict=True))
    for s in _states(200, 2):
        got = kn.drag_force(np.array(s), *w, pl._drag, pl._drag_z)
        assert got == pl._drag_force(s)  # type: ignore[arg-type]
