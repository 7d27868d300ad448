"""OuterLoop (eq. 10 + integral + feed-forward + anti-windup + filtered Smith predictor)
closed on the linear outer model (ZOH of x'' = g theta, y'' = -g phi at T_s^o)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from groundstation.config import DroneConfig
from groundstation.outer_loop import OuterLoop, OuterOutput
from groundstation.station import DroneStation, fsp_designs, inner_design
from mambo import paper
from mambo.design.inner_lqr import lifted_channel
from mambo.design.outer_lqr import design_outer
from mambo.design.smith_predictor import design_fsp, for_y_channel
from protocol.auth import CommandCodec

TS = paper.T_s_o
G = paper.g
KEY = bytes(range(32))
T = paper.T_s_o


@pytest.fixture(scope="module")
def design():
    return design_outer()


class Plant:
    """Exact discrete (ZOH) linear outer model with an input delay of d samples."""

    def __init__(self, d: int = 0, x0: float = 0.0, y0: float = 0.0, q: float = 0.0) -> None:
        self.x, self.y, self.vx, self.vy = x0, y0, 0.0, 0.0
        self.buf = [(0.0, 0.0)] * d
        self.q = q  # input disturbance on theta (rad), e.g. a trim error

    def step(self, phi: float, theta: float) -> None:
        self.buf.append((phi, theta))
        phi, theta = self.buf.pop(0)
        ax, ay = G * (theta + self.q), -G * phi
        self.x += TS * self.vx + 0.5 * TS * TS * ax
        self.y += TS * self.vy + 0.5 * TS * TS * ay
        self.vx += TS * ax
        self.vy += TS * ay


def run(loop: OuterLoop, plant: Plant, refs, n: int):
    xs, ys, outs = [], [], []
    for k in range(n):
        xr, yr = refs(k * TS)
        out = loop.step(plant.x, plant.y, xr, yr)
        outs.append(out)
        xs.append(plant.x)
        ys.append(plant.y)
        plant.step(out.phi_r, out.theta_r)
    return xs, ys, outs


def paper_refs(t: float) -> tuple[float, float]:
    # the paper's Sec. VI steps, shifted to start at t = 0
    x, y = 0.0, 0.0
    for ts, xs, ys in paper.SCENARIO_STEPS:
        if t >= ts - 25.0:
            x, y = xs, ys
    return x, y


def test_output_type_and_sign(design):
    loop = OuterLoop(design, tilt_max=0.3)
    out = loop.step(0.0, 0.0, 0.1, 0.1)
    assert isinstance(out, OuterOutput)
    # x_r > x -> pitch forward (theta_r > 0, x'' = g theta); y_r > y -> phi_r < 0 (y'' = -g phi)
    assert out.theta_r > 0 and out.phi_r < 0
    # first tick: velocity 0, integrator 0: u = -K [p - delta r, 0, 0] exactly
    K = design.K
    assert out.theta_r == pytest.approx(-(K[1, 0] * (0 - design.delta * 0.1) + K[1, 1] * (0 - design.delta * 0.1)))
    assert (out.x_pred, out.y_pred) == (0.0, 0.0)


def test_step_zero_steady_state_error(design):
    """Closed loop on the linear model: step on x then y, zero steady-state error even with
    a constant input disturbance (integral action)."""
    loop = OuterLoop(design, tilt_max=0.5)
    plant = Plant(q=0.01)  # 0.01 rad trim error: needs the integrator
    xs, ys, outs = run(loop, plant, lambda t: (-0.8, 0.0) if t < 15 else (-0.8, -0.5), 1200)
    assert abs(xs[499] + 0.8) < 1e-3, xs[499]
    assert abs(xs[-1] + 0.8) < 1e-4 and abs(ys[-1] + 0.5) < 1e-4
    # the trim error is compensated by the integrator: theta_r -> -q
    assert outs[-1].theta_r == pytest.approx(-0.01, abs=1e-5)
    assert all(abs(o.phi_r) <= 0.5 and abs(o.theta_r) <= 0.5 for o in outs)


def test_antiwindup_bounds_tilt_and_overshoot(design):
    tilt = 0.05
    loop = OuterLoop(design, tilt_max=tilt)
    xs, _, outs = run(loop, Plant(), lambda t: (1.5, 0.0), 1500)
    assert max(abs(o.theta_r) for o in outs) <= tilt + 1e-12
    assert max(abs(o.phi_r) for o in outs) <= tilt + 1e-12
    assert any(loop_sat for loop_sat in (abs(o.theta_r) == tilt for o in outs))
    assert abs(xs[-1] - 1.5) < 1e-3

    class NoAW(OuterLoop):
        def _integrate(self, ex, ey, phi, theta, sp, st):  # plain integration
            self._eix += self.Ts * ex
            self._eiy += self.Ts * ey

    naive = NoAW(design, tilt_max=tilt)
    xs_n, _, _ = run(naive, Plant(), lambda t: (1.5, 0.0), 1500)
    over_aw = max(xs) - 1.5
    over_naive = max(xs_n) - 1.5
    assert over_aw < over_naive, (over_aw, over_naive)
    assert over_aw < 0.5 * over_naive


@pytest.mark.parametrize("d,alpha", [(4, 0.7), (8, 0.9)])
def test_fsp_delayed_loop_equals_undelayed(design, d, alpha):
    """With the exact delay-d linear plant, the FSP-compensated loop is the undelayed loop
    shifted by d samples: x_fsp[k + d] == x_0[k]."""
    n = 700
    ref = paper_refs
    loop0 = OuterLoop(design, tilt_max=0.3)
    x0, y0, o0 = run(loop0, Plant(0), ref, n)
    loopd = OuterLoop(design, design_fsp(d, alpha), tilt_max=0.3)
    xd, yd, od = run(loopd, Plant(d), ref, n + d)
    err = max(max(abs(xd[k + d] - x0[k]), abs(yd[k + d] - y0[k])) for k in range(n))
    assert err < 1e-6, err
    # the commands are the same too, and the prediction is the undelayed position
    assert max(abs(od[k].theta_r - o0[k].theta_r) for k in range(n)) < 1e-6
    assert max(abs(od[k].x_pred - x0[k]) for k in range(n)) < 1e-6


def test_fsp_rejects_input_disturbance(design):
    loop = OuterLoop(design, design_fsp(4, 0.7), tilt_max=0.3)
    xs, _, _ = run(loop, Plant(4, q=0.01), lambda t: (0.3, 0.0), 2000)
    assert abs(xs[-1] - 0.3) < 1e-3


def test_override_keeps_predictor_consistent(design):
    loop = OuterLoop(design, design_fsp(4, 0.7), tilt_max=0.3)
    plant = Plant(4)
    for k in range(100):
        if 40 <= k < 50:
            out = loop.override(plant.x, plant.y, 0.0, 0.0)
            assert (out.phi_r, out.theta_r) == (0.0, 0.0)
            assert loop.frozen == (True, True)
        else:
            out = loop.step(plant.x, plant.y, 0.5, 0.0)
        plant.step(out.phi_r, out.theta_r)
    # predictor still tracks the nominal plant exactly: x_pred[k] == x[k + d]
    xs = []
    preds = []
    for _ in range(200):
        out = loop.step(plant.x, plant.y, 0.5, 0.0)
        preds.append(out.x_pred)
        xs.append(plant.x)
        plant.step(out.phi_r, out.theta_r)
    assert max(abs(preds[k] - xs[k + 4]) for k in range(190)) < 1e-6


def test_bad_arguments(design):
    with pytest.raises(ValueError, match="tilt_max"):
        OuterLoop(design, tilt_max=0.0)
    with pytest.raises(ValueError, match="tilt_max"):
        OuterLoop(design, tilt_max=math.nan)
    loop = OuterLoop(design, tilt_max=0.2)
    out = loop.step(math.nan, 0.0, 0.0, 0.0)
    assert math.isfinite(out.phi_r) and math.isfinite(out.theta_r)


def test_bumpless_reset_off_origin(design):
    """Law (10) is not translation invariant; reset(x, y, x_ref, y_ref) starts the
    integrators so that the drone at rest at its reference gets zero tilt and stays."""
    loop = OuterLoop(design, tilt_max=0.3)
    out = loop.step(0.7, -0.4, 0.7, -0.4)
    assert abs(out.theta_r) > 0.05  # plain start: a bump of -K_p (1 - delta) r
    loop.reset(0.7, -0.4, 0.7, -0.4)
    plant = Plant(x0=0.7, y0=-0.4)
    xs, ys, outs = run(loop, plant, lambda t: (0.7, -0.4), 200)
    assert max(abs(o.phi_r) + abs(o.theta_r) for o in outs) < 1e-12
    assert max(abs(x - 0.7) for x in xs) < 1e-12


# ---------------------------------------------------- commit after send, per-channel FSP


class _DelayedDI:
    """ZOH double integrator with a d-sample input delay; holds the last command when one
    is missing (the drone's jitter buffer, on_missing = "hold")."""

    def __init__(self, d: int) -> None:
        self.x = self.vx = 0.0
        self.buf = [0.0] * d
        self.u = 0.0

    def step(self, u: float | None) -> None:
        self.buf.append(u)
        v = self.buf.pop(0)
        if v is not None:
            self.u = v
        a = paper.g * self.u
        self.x += T * self.vx + 0.5 * T * T * a
        self.vx += T * a


def test_commit_after_send_keeps_the_prediction_exact(design):
    """A command that is never sent (failed encode): with commit-after-send the predictor
    assumes the held command, exactly what the drone applies: x_pred[k] == x[k + d]."""
    d = 4
    for commit_unsent, exact in ((False, True), (True, False)):
        loop = OuterLoop(design, design_fsp(d, 0.7), tilt_max=0.3)
        plant = _DelayedDI(d)
        xs, preds = [], []
        for k in range(300):
            out = loop.step(plant.x, 0.0, 0.5, 0.0, commit=False)
            sent = k not in (40, 41, 90)
            if sent or commit_unsent:
                loop.sent(out.phi_r, out.theta_r)
            xs.append(plant.x)
            preds.append(out.x_pred)
            plant.step(out.theta_r if sent else None)
        err = max(abs(preds[k] - xs[k + d]) for k in range(295))
        assert (err < 1e-9) == exact, (commit_unsent, err)


class _Lifted:
    """Exact lifted channel (inner loop closed, lifted to T_s^o) with a d-sample input delay."""

    def __init__(self, abc, d: int) -> None:
        self.A, self.B, self.C = abc
        self.s = np.zeros((4, 1))
        self.buf = [0.0] * d

    @property
    def pos(self) -> float:
        return float((self.C @ self.s)[0, 0])

    def step(self, u: float) -> None:
        self.buf.append(u)
        self.s = self.A @ self.s + self.B * self.buf.pop(0)


def _refs(k: int) -> tuple[float, float]:
    t = k * T
    return (-0.8 if t >= 1.0 else 0.0), (-0.5 if t >= 6.0 else 0.0)


def _run(loop: OuterLoop, inner, d: int, n: int):
    px, py = _Lifted(lifted_channel(inner, "x", T), d), _Lifted(lifted_channel(inner, "y", T), d)
    xs, ys, outs = [], [], []
    for k in range(n):
        out = loop.step(px.pos, py.pos, *_refs(k))
        xs.append(px.pos)
        ys.append(py.pos)
        outs.append(out)
        px.step(out.theta_r)
        py.step(out.phi_r)
    return xs, ys, outs


@pytest.mark.parametrize("scale", [1.0, 100.0])
def test_inner_loop_fsp_smith_principle_on_both_channels(design, scale):
    d, n = 4, 500
    cfg = DroneConfig().replace(n_tau=d, fsp_model="inner_loop", inner_attitude_weight_scale=scale)
    fx, fy = fsp_designs(cfg, T)
    assert fx.nominal.gain_sign == 1 and fy.nominal.gain_sign == -1
    inner = inner_design(scale)
    x0, y0, o0 = _run(OuterLoop(design, tilt_max=0.1), inner, 0, n)
    xd, yd, od = _run(OuterLoop(design, fx, tilt_max=0.1, fsp_y=fy), inner, d, n + d)
    # Smith principle: the prediction is the undelayed closed-loop position, on x and y
    assert max(abs(od[k].x_pred - x0[k]) for k in range(n)) < 1e-6
    assert max(abs(od[k].y_pred - y0[k]) for k in range(n)) < 1e-6
    assert max(abs(xd[k + d] - x0[k]) + abs(yd[k + d] - y0[k]) for k in range(n)) < 1e-6
    assert min(y0) < -0.4 and min(x0) < -0.7  # both channels really moved
    # the station builds the same loop from its config ("auto")
    st = DroneStation(cfg, CommandCodec("1", KEY), design)
    assert isinstance(st.fsp, tuple) and st.fsp[1].S_num == fy.S_num


def test_outer_loop_fsp_y_and_station_fsp_forms(design):
    fx = design_fsp(4, 0.7)
    with pytest.raises(ValueError, match="gain_sign -1"):
        OuterLoop(design, fx, tilt_max=0.1, fsp_y=fx)
    with pytest.raises(ValueError, match="needs fsp"):
        OuterLoop(design, None, tilt_max=0.1, fsp_y=for_y_channel(fx))
    with pytest.raises(ValueError, match="d=8"):
        OuterLoop(design, fx, tilt_max=0.1, fsp_y=for_y_channel(design_fsp(8, 0.9)))
    # one design (mirrored for y), a pair, None, auto: same default predictor as before
    c = DroneConfig(n_tau=4)
    one = DroneStation(c, CommandCodec("1", KEY), design, fsp=fx)
    pair = DroneStation(c, CommandCodec("1", KEY), design, fsp=(fx, for_y_channel(fx)))
    auto = DroneStation(c, CommandCodec("1", KEY), design)
    none = DroneStation(c, CommandCodec("1", KEY), design, fsp=None)
    assert not none.loop.has_fsp and fsp_designs(c.replace(n_tau=0), T) is None
    outs = [s.loop.step(0.1, 0.2, 0.5, -0.5) for s in (one, pair, auto)]
    outs += [s.loop.step(0.12, 0.18, 0.5, -0.5) for s in (one, pair, auto)]
    assert outs[0] == outs[1] == outs[2] and outs[3] == outs[4] == outs[5]
    with pytest.raises(ValueError, match="auto"):
        DroneStation(c, CommandCodec("1", KEY), design, fsp="on")
