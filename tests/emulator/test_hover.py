"""Must show: take-off to 1 m and 60 s hover on estimates with every sensor imperfection on;
estimator RMS errors; roll-bias convergence; what the paper's weights do in the emulator.

x/y: the outer loop is absent. The must-show run holds phi_r = theta_r = 0 the whole time
(x/y drift freely; the flight volume is widened to +-500 m for that). A second run adds a
*test-only* weak position hold on the true x/y (``emulator_sim.Sim``), sent as real commands
through codec and jitter buffer. In both, altitude and attitude are controlled by the drone
on its own estimates only.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from emulator_sim import deg, make_sim, report, with_estimator

from drone_emulator.config import EmulatorConfig
from drone_emulator.drone import Drone
from drone_emulator.estimator import kalman_weights
from mambo.design.kalman import STATES, design_kalman


def _report(r) -> str:
    return (f"[{r.design}, {'position hold' if r.hold else 'phi_r=theta_r=0'}] take-off done at t={r.t_flight:.2f} s; 60 s hover: "
            f"max|z-1| = {100 * r.z_err_max:.2f} cm, max attitude = {deg(r.att_max):.2f} deg, "
            f"RMS est. error z = {100 * r.rms['z']:.2f} cm, phi = {deg(r.rms['phi']):.3f} deg, "
            f"theta = {deg(r.rms['theta']):.3f} deg, zdot = {100 * r.rms['zdot']:.2f} cm/s; "
            f"roll bias true {r.b_true:.4f} rad/s est {r.b_est:.4f} rad/s; "
            f"max |phi_hat - phi| = {deg(r.phi_est_err_max):.2f} deg; "
            f"x/y drift {r.xy_drift:.2f} m; spikes rejected {r.spikes_rejected}; "
            f"crashed={r.crashed} {r.crash_reason}")


def test_hover_60s_on_estimates(hover_default):
    r = hover_default
    report(_report(r))
    assert not r.crashed, r.crash_reason
    assert r.z_err_max < 0.05
    assert r.att_max < math.radians(2.0)


def test_hover_60s_with_test_position_hold(hover_held):
    r = hover_held
    report(_report(r))
    assert not r.crashed, r.crash_reason
    assert r.z_err_max < 0.05
    assert r.att_max < math.radians(2.0)
    assert r.xy_drift < 0.5


def test_estimator_rms(hover_default):
    r = hover_default
    report(f"estimator RMS over 60 s hover: z {100 * r.rms['z']:.2f} cm, phi "
          f"{deg(r.rms['phi']):.3f} deg, theta {deg(r.rms['theta']):.3f} deg, zdot "
          f"{100 * r.rms['zdot']:.2f} cm/s")
    assert r.rms["z"] < 0.02
    assert r.rms["phi"] < math.radians(1.0)
    assert r.rms["theta"] < math.radians(1.0)
    assert r.rms["zdot"] < 0.05


def test_roll_bias_converges(hover_default):
    r = hover_default
    report("roll bias (t since flight, true, estimate) rad/s: " + "; ".join(
        f"t={t:.0f} s {bt:.4f}/{be:.4f}" for t, bt, be in r.b_hist[::10]))
    # the injected in-flight bias is 0.02 rad/s (+ temperature drift); converged within 20 s
    late = [(bt, be) for t, bt, be in r.b_hist if t > 20.0]
    assert late
    assert all(abs(be - bt) < 0.002 for bt, be in late), late[:5]
    assert abs(r.b_est - r.b_true) < 0.0015


def _flown_gain(design: str) -> np.ndarray:
    """K_inf (13 x 9) the emulated drone's estimator really flies with ``design``."""
    cfg = with_estimator(EmulatorConfig(), design=design)
    d = Drone(cfg, np.random.default_rng(0))
    K = np.asarray(d.estimator.f_full.K)
    assert np.array_equal(K, design_kalman(*kalman_weights(design)).K)
    return K


def test_paper_weights_do_not_learn_the_roll_bias(hover_paper):
    """The paper's w_Q/w_R as mapped by mambo.design.kalman: the rows of K_inf for phi, theta
    and the bias b are ~0 (largest entries 2.6e-5, 5.7e-7, 1.0e-6; docs/paper-reproduction.md),
    so phi is the open-loop integral of the gyro and b is not learnt; the flow-aided default's
    rows are not (5.2e-3, 3.0e-3, 1.0e-3). With phi_r = 0 the unlearnt bias integrates into
    the roll estimate, the true roll follows it, and the drone leaves the flight volume."""
    r = hover_paper
    report(_report(r))
    report(f"[paper] b after {r.b_hist[-1][0]:.0f} s of flight: {r.b_est:.4f} of "
          f"{r.b_true:.4f} rad/s; roll estimate error up to {deg(r.phi_est_err_max):.1f} deg")
    # the mechanism: the gain rows of phi, theta and b
    paper_K, flow_K = _flown_gain("paper"), _flown_gain("flow-aided")
    rows = {s: (float(np.abs(paper_K[STATES.index(s)]).max()),
                float(np.abs(flow_K[STATES.index(s)]).max())) for s in ("phi", "theta", "b")}
    report("max |K_inf row| paper / flow-aided: " + ", ".join(
        f"{s} {p:.2e} / {f:.2e}" for s, (p, f) in rows.items()))
    assert rows["phi"][0] < 3e-5 and rows["theta"][0] < 1e-6 and rows["b"][0] < 1.1e-6
    assert rows["phi"][1] > 5e-3 and rows["theta"][1] > 2.5e-3 and rows["b"][1] > 9e-4
    assert all(f > 100.0 * p for p, f in rows.values()), rows
    # its consequence: b stays at ~0 (0.15 % of the true bias after 45 s) ...
    assert abs(r.b_est) < 0.01 * abs(r.b_true), (r.b_est, r.b_true)
    # ... the roll estimate error is the open-loop integral of the unlearnt bias ...
    h = r.b_hist
    drift = sum(0.5 * (t1 - t0) * ((bt0 - be0) + (bt1 - be1))
                for (t0, bt0, be0), (t1, bt1, be1) in zip(h, h[1:], strict=False))
    report(f"[paper] integral of (b - b_hat) over the flight {deg(drift):.1f} deg, "
           f"max roll estimate error {deg(r.phi_est_err_max):.1f} deg")
    assert drift > math.radians(30.0)
    assert r.phi_est_err_max == pytest.approx(drift, rel=0.1)
    # the inner loop holds phi_hat at phi_r = 0, so the true roll is that estimate error
    assert r.att_max == pytest.approx(r.phi_est_err_max, rel=0.05)
    # ... and the drone escapes (the flow-aided default hovers: test_hover_60s_on_estimates)
    assert r.crashed and r.crash_reason.startswith("left the flight volume"), r.crash_reason


def test_hover_without_bias_paper_weights_hold_altitude():
    """With an ideal gyro (no in-flight bias, no temperature drift) the paper's filter holds
    altitude and attitude: the failure above is the bias, not the altitude channel."""

    cfg = EmulatorConfig()
    gy = cfg.sensors.gyro.replace(roll_bias=0.0, temp_coeff=(0.0, 0.0, 0.0), bias_walk=0.0)
    cfg = cfg.replace(sensors=cfg.sensors.replace(gyro=gy),
                      estimator=cfg.estimator.replace(design="paper"))
    sim = make_sim(cfg, seed=3)
    t_fl = sim.takeoff()
    zmax = att = 0.0
    while sim.t < t_fl + 20.0:
        sim.step()
        s = sim.drone.true_state
        zmax = max(zmax, abs(s[2] - 1))
        att = max(att, abs(s[3]), abs(s[4]))
    report(f"[paper, unbiased gyro] 20 s hover: max|z-1| {100 * zmax:.2f} cm, attitude "
          f"{deg(att):.2f} deg")
    assert zmax < 0.05 and att < math.radians(2.0)


def test_hover_other_seeds():
    """The must-show hover (phi_r = theta_r = 0) for six more seeds: worst case reported."""
    from emulator_sim import hover_run

    rows = [hover_run("flow-aided", seed=s) for s in range(2, 8)]
    z = max(r.z_err_max for r in rows)
    a = max(r.att_max for r in rows)
    b = max(abs(r.b_est - r.b_true) for r in rows)
    report(f"[flow-aided, seeds 2-7] 60 s hover worst case: max|z-1| {100 * z:.2f} cm, attitude "
           f"{deg(a):.2f} deg, final |b_hat - b| {b:.4f} rad/s")
    assert not any(r.crashed for r in rows)
    assert z < 0.05 and a < math.radians(2.0) and b < 0.0015
