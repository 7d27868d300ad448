"""Inner (6)-(7) and outer (9)-(10) LQR designs: stability with numbers, structure, errors."""

from __future__ import annotations

import numpy as np
import pytest

from mambo import paper
from mambo.design import inner_lqr, outer_lqr
from mambo.errors import ConfigError, DesignError


@pytest.fixture(scope="module")
def inner():
    return inner_lqr.design_inner()


@pytest.fixture(scope="module")
def outer():
    return outer_lqr.design_outer()


def test_inner_closed_loop_stable(inner):
    rho = inner.spectral_radius
    print(f"\ninner loop: spectral radius {rho:.6f}; poles (rad/s) {np.round(np.sort_complex(inner.poles_s), 3)}")
    assert inner.K.shape == (4, 8)
    assert rho < 1
    assert np.all(inner.poles_s.real < 0)
    assert np.allclose(inner.poles_z, np.exp(inner.poles_s * inner.Ts))


def test_inner_gain_decoupled_and_close_to_continuous(inner):
    assert inner_lqr.decoupling_residual(inner.K) < 1e-12
    rel = np.max(np.abs(inner.K - inner.K_continuous)) / np.max(np.abs(inner.K_continuous))
    print(f"\ninner: |K_d - K_c|/|K_c| = {rel:.3f} at Ts = {inner.Ts}")
    assert rel < 0.1
    # discrete gain tends to the continuous one as Ts -> 0 (same Q, R)
    fine = inner_lqr.design_inner(Ts=paper.T_s_i / 50)
    rel_fine = np.max(np.abs(fine.K - fine.K_continuous)) / np.max(np.abs(fine.K_continuous))
    assert rel_fine < rel / 10


def test_attitude_loop_unit_dc_gain_and_resampling(inner):
    fast = inner_lqr.attitude_loop(inner)
    slow = inner_lqr.attitude_loop(inner, paper.T_s_o)
    assert fast.dt == paper.T_s_i and slow.dt == paper.T_s_o
    for sys in (fast, slow):
        dc = np.asarray(sys.dcgain())
        assert np.allclose(dc, np.eye(2), atol=1e-9)
        assert np.max(np.abs(np.linalg.eigvals(sys.A))) < 1
    # lifting: A_slow = A_fast^6
    assert np.allclose(slow.A, np.linalg.matrix_power(fast.A, 6))
    tfs = inner_lqr.attitude_tf(inner, paper.T_s_o)
    assert set(tfs) == {"phi", "theta"}
    for name, tf in tfs.items():
        den = np.asarray(tf.den[0][0])
        assert len(den) == 3, name  # minimal: (angle, rate) block
        assert np.polyval(tf.num[0][0], 1.0) / np.polyval(den, 1.0) == pytest.approx(1.0)
    with pytest.raises(ConfigError) as ei:
        inner_lqr.attitude_loop(inner, 0.012)
    assert ei.value.key == "Ts"


def test_outer_closed_loop_stable_with_integrators(outer):
    rho = outer.spectral_radius
    print(f"\nouter loop (with integrators): spectral radius {rho:.6f}; poles (rad/s) "
          f"{np.round(np.sort_complex(outer.poles_s), 3)}")
    assert outer.K.shape == (2, 6)
    assert rho < 1
    assert np.all(outer.poles_s.real < 0)


def test_outer_decoupled(outer):
    print(f"\nouter decoupling residual {outer.decoupling_residual:.2e}")
    assert outer.is_decoupled
    outer_lqr.check_decoupled(outer)


def test_outer_feedforward_and_pid_equivalent(outer):
    rng = np.random.default_rng(1)
    for _ in range(20):
        x = rng.normal(size=6)
        r = rng.normal(size=2)
        u = outer.control(x, r)
        # eq. (10) literally
        e = np.concatenate([x[:4] - outer.delta * np.concatenate([r, [0, 0]]), x[4:]])
        assert np.allclose(u, -outer.K @ e)
        th = outer.pid_x.output(r[0], x[0], x[2], x[4])
        ph = outer.pid_y.output(r[1], x[1], x[3], x[5])
        assert np.allclose([ph, th], u, atol=1e-12)
    assert np.allclose(outer.N, outer.K[:, :2])
    for pid in (outer.pid_x, outer.pid_y):
        assert pid.kp > 0 and pid.ki > 0 and pid.kd > 0
        assert pid.kff == pytest.approx((paper.delta - 1) * pid.kp)
    assert outer.pid_x.sign == 1 and outer.pid_y.sign == -1


def test_outer_integrator_discretization_matches_runtime(outer):
    A, B, Br = outer.A_d, outer.B_d, outer.B_r_d
    x = np.array([0.1, -0.2, 0.3, 0.05, 0.7, -0.4])
    r = np.array([-0.8, 0.5])
    nxt = A @ x + B @ np.zeros(2) + Br @ r
    assert nxt[4] == pytest.approx(x[4] + outer.Ts * (r[0] - x[0]))
    assert nxt[5] == pytest.approx(x[5] + outer.Ts * (r[1] - x[1]))


def test_cascade_and_time_scale_separation(inner, outer):
    from mambo.design.report import cascade_spectral_radius

    ch = inner_lqr.channel_poles(inner)
    slow_att = min(np.min(np.abs(ch["phi"])), np.min(np.abs(ch["theta"])))
    fast_out = np.max(np.abs(outer.poles_s))
    rx = cascade_spectral_radius(inner, outer, "x")
    ry = cascade_spectral_radius(inner, outer, "y")
    print(f"\nseparation: slowest attitude pole {slow_att:.3f} rad/s, fastest outer pole "
          f"{fast_out:.3f} rad/s, ratio {slow_att / fast_out:.2f}; cascade rho x {rx:.6f} y {ry:.6f}")
    assert rx < 1 and ry < 1


@pytest.mark.parametrize(
    "kwargs,key",
    [
        ({"Q": [1, 2, 3]}, "Q"),
        ({"Q": [1, 0.5, 0.5, 0.001, 0.1, 0.04, 0.04, -0.01]}, "Q"),
        ({"Q": np.triu(np.ones((8, 8)))}, "Q"),
        ({"R": [0.66, 1e4, 1e4, 0]}, "R"),
        ({"R": np.ones((3, 3))}, "R"),
        ({"Ts": 0.0}, "Ts"),
    ],
)
def test_inner_bad_inputs_name_argument(kwargs, key):
    with pytest.raises(ConfigError) as ei:
        inner_lqr.design_inner(**kwargs)
    assert ei.value.key == key
    assert key in str(ei.value)


@pytest.mark.parametrize(
    "kwargs,key",
    [
        ({"Q": np.eye(5)}, "Q"),
        ({"R": [5000, -1]}, "R"),
        ({"delta": 0.0}, "delta"),
        ({"delta": "half"}, "delta"),
        ({"Ts": -1}, "Ts"),
    ],
)
def test_outer_bad_inputs_name_argument(kwargs, key):
    with pytest.raises(ConfigError) as ei:
        outer_lqr.design_outer(**kwargs)
    assert ei.value.key == key


def test_non_stabilizable_pair_is_design_error():
    from mambo.design._validate import stabilizable

    A = np.array([[1.1, 0.0], [0.0, 0.5]])
    B = np.array([[0.0], [1.0]])
    with pytest.raises(DesignError):
        stabilizable(A, B, discrete=True, what="test")
    # the outer model with the theta_r input removed cannot be stabilized
    Ad, Bd, _ = outer_lqr.discrete_augmented(paper.T_s_o)
    with pytest.raises(DesignError, match="not stabilizable"):
        stabilizable(Ad, Bd[:, :1], discrete=True, what="outer")


def test_gains_are_python_controls_bit_for_bit(inner, outer):
    """The designs' gains (mambo.design._riccati on scipy.linalg, so that the shells do not
    import python-control at start-up) are python-control's dlqr / lqr to the last bit."""
    import control

    from mambo.vehicle.linear import inner_model, outer_augmented, zoh

    A, B = inner_model()[:2]
    Ad, Bd = zoh(A, B, paper.T_s_i)
    K_ref = control.dlqr(Ad, Bd, inner.Q, inner.R)[0]
    assert np.array_equal(inner.K, K_ref)
    assert np.array_equal(inner.K_continuous, control.lqr(A, B, inner.Q, inner.R)[0])
    assert np.array_equal(outer.K, control.dlqr(outer.A_d, outer.B_d, outer.Q, outer.R)[0])
    Ao, Bo = outer_augmented()[:2]
    assert np.array_equal(outer.K_continuous, control.lqr(Ao, Bo, outer.Q, outer.R)[0])
