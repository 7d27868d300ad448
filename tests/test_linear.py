"""Linear models (3), (4), (6), (8), (9) and the ZOH discretization."""

from __future__ import annotations

import numpy as np
import pytest

from mambo import paper
from mambo.errors import ConfigError
from mambo.vehicle import linear
from mambo.vehicle.params import NOMINAL


def test_hover_model_structure_eq3():
    A, B = linear.hover_model()
    assert A.shape == (12, 12) and B.shape == (12, 4)
    i = linear.HOVER_STATES.index
    assert A[i("xdot"), i("theta")] == paper.g
    assert A[i("ydot"), i("phi")] == -paper.g
    assert B[i("zdot"), 0] == pytest.approx(1 / paper.m)
    assert B[i("phidot"), 1] == pytest.approx(1 / paper.I_x)
    assert B[i("thetadot"), 2] == pytest.approx(1 / paper.I_y)
    assert B[i("psidot"), 3] == pytest.approx(1 / paper.I_z)
    assert np.count_nonzero(A) == 6 + 2 and np.count_nonzero(B) == 4


def test_hover_model_matches_nonlinear_finite_differences():
    import mambo.vehicle.dynamics as dyn
    A, B = linear.hover_model()
    x0 = np.array(dyn.hover_state(0.3, -0.2, 1.0))
    u0 = np.array([NOMINAL.hover_thrust, 0.0, 0.0, 0.0])
    h = 1e-6
    f = lambda x, u: np.array(dyn.derivatives(tuple(x), tuple(u)))  # noqa: E731
    An = np.column_stack([(f(x0 + h * e, u0) - f(x0 - h * e, u0)) / (2 * h) for e in np.eye(12)])
    Bn = np.column_stack([(f(x0, u0 + h * e) - f(x0, u0 - h * e)) / (2 * h) for e in np.eye(4)])
    err_a, err_b = np.max(np.abs(A - An)), np.max(np.abs(B - Bn) / np.maximum(1, np.abs(B)))
    print(f"\nmax|A - A_fd| = {err_a:.2e}, max rel|B - B_fd| = {err_b:.2e}")
    assert err_a < 1e-6 and err_b < 1e-6


def test_submodels_are_slices_of_hover_model():
    A, B = linear.hover_model()
    Ai, Bi = linear.inner_model()
    idx = [linear.HOVER_STATES.index(s) for s in linear.INNER_STATES]
    assert np.array_equal(Ai, A[np.ix_(idx, idx)]) and np.array_equal(Bi, B[idx])
    Ao, Bo = linear.outer_model()
    assert Ao.shape == (4, 4) and Bo.tolist() == [[0, 0], [0, 0], [0, paper.g], [-paper.g, 0]]


def test_outer_augmented_exactly_as_printed_eq9():
    A, B, Br = linear.outer_augmented()
    g = paper.g
    A_p = [[0, 0, 1, 0, 0, 0], [0, 0, 0, 1, 0, 0], [0] * 6, [0] * 6, [-1, 0, 0, 0, 0, 0], [0, -1, 0, 0, 0, 0]]
    B_p = [[0, 0], [0, 0], [0, g], [-g, 0], [0, 0], [0, 0]]
    Br_p = [[0, 0]] * 4 + [[1, 0], [0, 1]]
    assert A.tolist() == A_p and B.tolist() == B_p and Br.tolist() == Br_p


def test_zoh_double_integrator():
    Ts = paper.T_s_o
    Ad, Bd = linear.zoh([[0, 1], [0, 0]], [[0], [1]], Ts)
    assert np.allclose(Ad, [[1, Ts], [0, 1]], atol=1e-15)
    assert np.allclose(Bd, [[Ts**2 / 2], [Ts]], atol=1e-15)


@pytest.mark.parametrize("Ts", [0, -0.1, float("nan"), "x"])
def test_zoh_bad_ts_names_argument(Ts):
    with pytest.raises(ConfigError) as ei:
        linear.zoh(np.eye(2), np.ones((2, 1)), Ts)
    assert ei.value.key == "Ts"


def test_zoh_bad_shapes():
    with pytest.raises(ConfigError) as ei:
        linear.zoh(np.ones((2, 3)), np.ones((2, 1)), 0.01)
    assert ei.value.key == "A"
    with pytest.raises(ConfigError) as ei:
        linear.zoh(np.eye(2), np.ones((3, 1)), 0.01)
    assert ei.value.key == "B"


def test_params_type_checked():
    with pytest.raises(ConfigError) as ei:
        linear.hover_model(params={"m": 1})
    assert ei.value.key == "params"


@pytest.mark.parametrize("model", ["hover_model", "inner_model", "outer_model", "outer_augmented"])
@pytest.mark.parametrize("Ts", [paper.T_s_i, paper.T_s_o, 0.12])
def test_zoh_is_python_controls_c2d_bit_for_bit(model, Ts):
    """zoh (scipy.linalg.expm of the augmented matrix, so that the shells do not import
    python-control at start-up) gives python-control's c2d(..., "zoh") to the last bit."""
    import control

    A, B = getattr(linear, model)()[:2]
    n, m = B.shape
    ref = control.c2d(control.ss(A, B, np.zeros((1, n)), np.zeros((1, m))), Ts, method="zoh")
    Ad, Bd = linear.zoh(A, B, Ts)
    assert np.array_equal(Ad, ref.A) and np.array_equal(Bd, ref.B)


def test_the_shells_do_not_import_python_control():
    """The station's and the emulator's processes start without python-control (1.2-1.6 s of
    CPU per start); the designs they run give control's gains (tests/test_design_lqr.py)."""
    import subprocess
    import sys

    code = ("import sys, groundstation.cli, groundstation.daemon, drone_emulator.cli, "
            "drone_emulator.runtime, drone_emulator.fleet_runtime; "
            "from mambo.design import inner_lqr, outer_lqr; inner_lqr.design_inner(); outer_lqr.design_outer(); "
            "print(sorted(m for m in sys.modules if m == 'control' or m.startswith('scipy.signal')))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stdout.strip() == "[]", r.stdout
