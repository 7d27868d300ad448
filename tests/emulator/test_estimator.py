"""Estimator: spike-train rejection, take-off variant hand-over, it never reads the truth."""

from __future__ import annotations

import inspect

from emulator_sim import make_sim, report

import drone_emulator.estimator as est_mod


def _inject(sim, fn):
    """Wrap the drone's sensors so ``fn(readings, true_state)`` may edit each sample."""
    sens = sim.drone.sensors
    orig = sens.sample

    def sample(now, plant, motors_on):
        r = orig(now, plant, motors_on)
        fn(r, plant.state)
        return r

    sens.sample = sample


def _z_error_during(sim, seconds):
    d = sim.drone
    worst = 0.0
    for _ in range(int(seconds / 0.005)):
        sim.step()
        worst = max(worst, abs(d.estimate[2] - d.true_state[2]))
    return worst


def test_spike_train_random_echoes():
    sim = make_sim(seed=5)
    sim.takeoff()
    sim.run_for(5.0)
    d = sim.drone
    before = _z_error_during(sim, 2.0)
    n0 = d.estimator.spikes_rejected
    d.sensors.us_spike = 0.5  # half of all ultrasound updates are false echoes, for 5 s
    during = _z_error_during(sim, 5.0)
    d.sensors.us_spike = 0.0
    after = _z_error_during(sim, 2.0)
    n = d.estimator.spikes_rejected - n0
    report(f"random spike train (50 % of updates for 5 s): {n} rejected; max |z_hat - z| "
          f"before {100 * before:.2f} cm, during {100 * during:.2f} cm, after {100 * after:.2f} cm")
    assert n > 40
    assert during < 0.03


def test_spike_train_near_the_estimate():
    """False echoes 20 cm above the truth (inside the 25 cm innovation gate) on every other
    update: the jump gate rejects them."""
    sim = make_sim(seed=6)
    sim.takeoff()
    sim.run_for(5.0)
    state = {"on": False, "k": 0}

    def spike(r, s):
        if state["on"] and r.us_new:
            state["k"] += 1
            if state["k"] % 2 == 0:
                r.z_us = s[2] + 0.20
                r.us_valid = True
                sens = sim.drone.sensors
                sens.us_val = r.z_us  # held by the sensor until its next update
        elif state["on"] and state["k"] % 2 == 0:
            r.z_us = sim.drone.sensors.us_val

    _inject(sim, spike)
    base = _z_error_during(sim, 1.0)
    state["on"] = True
    during = _z_error_during(sim, 5.0)
    report(f"spikes of +20 cm on every other update for 5 s: max |z_hat - z| "
          f"{100 * during:.2f} cm (before {100 * base:.2f} cm)")
    assert during < 0.03


def test_takeoff_variant_then_full_filter():
    sim = make_sim(seed=2)
    d = sim.drone
    sim.run_for(2.0)
    d.operator(sim.t, "arm")
    d.operator(sim.t, "takeoff")
    variants = []
    while d.mode == "takeoff":
        sim.step()
        variants.append((d.estimator.variant, d.estimate[2]))
    names = [v for v, _ in variants]
    assert names[0] == "takeoff"
    assert "full" in names
    first_full = names.index("full")
    assert all(n == "takeoff" for n in names[:first_full])
    assert variants[first_full][1] >= d.config.estimator.switch_height - 0.01


def test_estimator_never_reads_true_state():
    """Structural: the estimator module knows nothing of the plant; its step takes only the
    sensor readings, the previous command and the drone's own mode flags."""
    src = inspect.getsource(est_mod)
    assert "plant" not in src.replace("the plant's", "")
    params = list(inspect.signature(est_mod.Estimator.step).parameters)
    assert params == ["self", "r", "u_prev", "on_ground", "calibrate", "taking_off"]


def test_yaw_temperature_correction():
    """Sec. IV: the yaw-rate bias follows the temperature; the correction term removes it."""

    from emulator_sim import with_estimator

    from drone_emulator.config import EmulatorConfig

    out = {}
    for name, coeff in (("corrected", None), ("uncorrected", 0.0)):
        cfg = EmulatorConfig()
        if coeff is not None:
            cfg = with_estimator(cfg, yaw_temp_coeff=coeff)
        cfg = cfg.replace(plant=cfg.plant.replace(x_range=(-500.0, 500.0), y_range=(-500.0, 500.0)))
        sim = make_sim(cfg, seed=7, hold=False)
        t_fl = sim.takeoff()
        sim.run_for(40.0)
        d = sim.drone
        out[name] = abs(d.estimate[5] - d.true_state[5])
        assert d.mode == "flight" and sim.t > t_fl
    report(f"yaw estimate error after 40 s: with temperature correction {out['corrected']:.4f} rad, "
          f"without {out['uncorrected']:.4f} rad")
    assert out["corrected"] < 0.3 * out["uncorrected"]


def test_flow_aided_weights_built_from_the_paper_unchanged():
    """The flow-aided weights are the paper's (as mapped to 13 states by mambo.design.kalman)
    with only the documented entries overridden: identical to the tuples once retyped here."""
    from mambo import paper
    from mambo.design import kalman

    old_q = (1e-4, 1e-7, 1e-7, 1e-4, 1e-4, 5e-2, 1e-5, 1e-3, 1.5e-4, 1e-3, 1e-3, 5e-2, 1e-8)
    old_r = (0.7, 0.01, 0.01) + tuple(paper.w_R[3:])
    assert est_mod.FLOW_AIDED_W_Q == old_q and est_mod.FLOW_AIDED_W_R == old_r
    assert all(type(w) is float for w in est_mod.FLOW_AIDED_W_Q + est_mod.FLOW_AIDED_W_R)
    mapped = kalman.process_weights(paper.w_Q)
    changed = {n for n, a, b in zip(kalman.STATES, mapped, est_mod.FLOW_AIDED_W_Q, strict=True)
               if a != b}
    assert changed == {"phi", "theta", "xdot", "ydot", "xddot", "yddot", "b"}
    changed_r = {n for n, a, b in zip(kalman.MEASUREMENTS, paper.w_R, est_mod.FLOW_AIDED_W_R,
                                      strict=True) if a != b}
    assert changed_r == {"v_x", "v_y"}
    assert est_mod.kalman_weights("flow-aided") == (old_q, old_r)
