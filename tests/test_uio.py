"""The unknown-input observer (mambo.design.uio, OuterLoop(uio=...)): design, runtime, wiring."""

from __future__ import annotations

import math

import numpy as np
import pytest

from experiments.variants import get_variant, variant_names
from groundstation.config import DroneConfig, defaults
from groundstation.outer_loop import OuterLoop
from groundstation.station import inner_design
from mambo.design.outer_lqr import design_outer
from mambo.design.uio import UIOChannel, design_uio, design_uio_pair
from mambo.errors import ConfigError


@pytest.fixture(scope="module")
def inner():
    return inner_design()


@pytest.mark.parametrize("d", [0, 4, 8])
def test_design_is_stable_and_observes_w(inner, d):
    for axis in ("x", "y"):
        u = design_uio(inner, axis, d)
        assert u.spectral_radius < 1.0
        assert u.L[4] != 0.0
        assert 0 < u.sigma < 0.01
        assert math.copysign(1, u.accel_gain) == (1 if axis == "x" else -1)


def test_bad_arguments(inner):
    with pytest.raises(ConfigError):
        design_uio(inner, "z", 4)
    with pytest.raises(ConfigError):
        design_uio(inner, "x", -1)
    with pytest.raises(ConfigError):
        design_uio(inner, "x", 4, q_w=0.0)


@pytest.mark.parametrize("axis", ["x", "y"])
def test_runtime_estimates_a_constant_acceleration_through_the_delay(inner, axis):
    """Simulate the observer's own model with a constant w and random commands delayed by d:
    the estimate converges to w and the innovation to the noise-free 0."""
    u_d = design_uio(inner, axis, 4)
    ch = UIOChannel(u_d)
    rng = np.random.default_rng(3)
    x = np.zeros(5)
    x[4] = 0.4
    pending = [0.0] * 5  # the plant applies the command sent d + 1 ticks ago
    for _ in range(400):
        u_now = pending.pop(0)
        x = u_d.A @ x + u_d.B * u_now
        ch.step(float(x[2]))
        cmd = float(rng.normal(0, 0.02))
        ch.sent(cmd)
        pending.append(cmd)
    assert ch.w == pytest.approx(0.4, abs=1e-6)
    assert abs(ch.innovation) < 1e-8
    assert ch.compensation == pytest.approx(-0.4 / u_d.accel_gain)


def test_outer_loop_without_uio_is_unchanged(inner):
    """uio=None (the default) gives bit-identical commands; with it the command differs only
    once an acceleration is estimated."""
    outer = design_outer()
    a = OuterLoop(outer, None, tilt_max=0.2)
    b = OuterLoop(outer, None, tilt_max=0.2, uio=None)
    c = OuterLoop(outer, None, tilt_max=0.2, uio=design_uio_pair(inner, 0))
    rng = np.random.default_rng(1)
    for _ in range(50):
        x, y = rng.normal(0, 0.1, 2)
        oa, ob = a.step(x, y, 0.0, 0.0), b.step(x, y, 0.0, 0.0)
        c.step(x, y, 0.0, 0.0)
        assert oa == ob
    assert c.has_uio and not a.has_uio
    assert a.disturbance == (0.0, 0.0)
    assert c.disturbance != (0.0, 0.0)


def test_config_default_off_and_variants():
    assert DroneConfig().uio is False
    assert defaults().drones["1"].uio is False
    assert "inner-model+uio" in variant_names()
    v = get_variant("inner-model+uio")
    assert v.uio and v.inner_model and not v.separated
    assert not get_variant("inner-model").uio
    with pytest.raises(ConfigError):
        get_variant("nope+uio")


def test_ramp_model_tracks_a_linearly_growing_acceleration_and_extrapolates(inner):
    """The integrated-random-walk variant estimates w and its slope; the compensation with
    lead n cancels w extrapolated n ticks on."""
    u_d = design_uio(inner, "x", 4, ramp=True, lead=5, q_w=0.03)
    assert u_d.n == 6 and u_d.spectral_radius < 1.0
    ch = UIOChannel(u_d)
    x = np.zeros(6)
    x[5] = 0.2  # m/s^3
    pending = [0.0] * 5
    for _ in range(600):
        x = u_d.A @ x + u_d.B * pending.pop(0)
        ch.step(float(x[2]))
        ch.compensate()
        ch.sent(0.0)
        pending.append(0.0)
    assert ch.x[5] == pytest.approx(0.2, rel=1e-4)
    assert ch.w == pytest.approx(x[4], rel=1e-4)
    assert ch.comp == pytest.approx(-(x[4] + 5 * u_d.Ts * 0.2) / u_d.accel_gain, rel=1e-4)
    with pytest.raises(ConfigError):
        design_uio(inner, "x", 4, lead=-1)


def test_ahead_propagates_the_commands_in_flight(inner):
    """ahead() = the model's state d ticks on, driven by the d commands already sent."""
    u_d = design_uio(inner, "x", 3)
    ch = UIOChannel(u_d)
    rng = np.random.default_rng(5)
    for _ in range(20):
        ch.step(float(rng.normal(0, 1e-3)))
        ch.sent(float(rng.normal(0, 0.02)))
    ch.step(0.0)
    x = np.array(ch.x)
    m = len(ch._u)
    for j in range(1, m):
        x = u_d.A @ x + u_d.B * ch._u[(ch._i + j) % m]
    p, v = ch.ahead()
    assert p == pytest.approx(x[2]) and v == pytest.approx(x[3])


def test_observer_as_predictor_is_wired(inner):
    outer = design_outer()
    c = OuterLoop(outer, None, tilt_max=0.2, uio=design_uio_pair(inner, 0, predict=True))  # type: ignore[arg-type]
    out = c.step(0.01, -0.02, 0.0, 0.0)
    assert (out.x_pred, out.y_pred) == pytest.approx((0.01 * c._ox.L[2], -0.02 * c._oy.L[2]))


def test_gauss_markov_disturbance_model(inner):
    u = design_uio(inner, "x", 4, w_pole=0.985, q_w=0.05)
    assert u.A[4, 4] == pytest.approx(0.985) and u.spectral_radius < 1.0
    for bad in (0.0, 1.5, math.nan):
        with pytest.raises(ConfigError):
            design_uio(inner, "x", 4, w_pole=bad)


@pytest.mark.parametrize("d", [0, 4, 8])
def test_lqg_design_is_stable_and_split_over_the_hooks(inner, d):
    """design_lqg: a stabilising state feedback on [angle, rate, p, v, w, e_i]; law (10)'s
    gains are its (p, v, e_i) part (x row theta_r, y row phi_r, decoupled), the observers
    carry the (angle, rate, w) part and predict through the delay."""
    from mambo.design.uio import design_lqg

    g = design_lqg(inner, d)
    assert np.max(np.abs(g.poles)) < 1.0
    k = g.K_full
    assert g.K[1, 0] == pytest.approx(k[2]) and g.K[1, 2] == pytest.approx(k[3]) and g.K[1, 4] == pytest.approx(k[5])
    assert g.K[1, [1, 3, 5]].tolist() == [0.0, 0.0, 0.0] and g.K[0, [0, 2, 4]].tolist() == [0.0, 0.0, 0.0]
    # the y channel mirrors x (phi_r -> -y), up to the roll and pitch inner loops' small difference
    assert g.K[0, 1] == pytest.approx(-k[2], rel=5e-2)
    ux, uy = g.uio
    assert ux.predict and uy.predict and ux.d == d and uy.d == d
    assert ux.fb == pytest.approx((k[0], k[1], k[4]))
    assert uy.fb[0] == pytest.approx(ux.fb[0], rel=5e-2) and uy.fb[2] == pytest.approx(-ux.fb[2], rel=5e-2)
    assert ux.A[4, 4] == pytest.approx(math.exp(-0.03 / g.gust_tc))
    with pytest.raises(ConfigError):
        design_lqg(inner, d, rho=0.0)


def test_lqg_compensation_is_the_state_feedback_on_the_predicted_state(inner):
    from mambo.design.uio import design_lqg

    ux = design_lqg(inner, 4).uio[0]
    ch = UIOChannel(ux)
    rng = np.random.default_rng(2)
    for _ in range(30):
        ch.step(float(rng.normal(0, 1e-3)))
        ch.sent(float(rng.normal(0, 0.02)))
    ch.step(0.001)
    xa = ch.ahead_state()
    assert ch.ahead() == pytest.approx((xa[2], xa[3]))
    k = ux.fb
    assert ch.compensate() == pytest.approx(-(k[0] * xa[0] + k[1] * xa[1] + k[2] * xa[4]))


def test_lqg_variant_brings_its_observers_to_the_station():
    """``<v>+lqg``: the outer design carries the observers; the station's outer loop uses
    them, the attack detector keeps the default observer."""
    from experiments.variants import designs
    from groundstation.station import DroneStation
    from mambo.design.uio import OuterDesignLQG
    from protocol.auth import CommandCodec

    v = get_variant("inner-model+lqg")
    assert v.lqg and v.uio and "inner-model+lqg" in variant_names()
    _, outer, fsp = designs(v, 4, "fsp")
    assert isinstance(outer, OuterDesignLQG) and outer.uio is not None
    assert outer.delta != 0.5 or outer.K[1, 0] != design_outer().K[1, 0]
    cfg = DroneConfig(uio=True, detector=True)
    st = DroneStation(cfg, CommandCodec("1", bytes(range(32))), outer, fsp)
    assert st.loop._ox is not None and st.loop._ox.fb is not None
    assert st.detector is not None and st.detector._cx.obs.fb is None
    # the recommended variant and the plain observer are untouched
    _, o2, _ = designs(get_variant("inner-model+uio"), 4, "fsp")
    assert not isinstance(o2, OuterDesignLQG)
