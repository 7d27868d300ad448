"""Unknown-input observer of the ground station (the paper's future work, Sec. VII).

The outer loop (10) with the filtered Smith predictor (Sec. V-C) rejects a *step* input
disturbance through its integrators (F_r(1) = 1), but slowly: wind gusts on the 63 g drone
are not steps. This module designs an observer of the unknown horizontal acceleration
``w`` (wind, drag error, thrust/mass error) from what the station has: the mocap position
and the commands it sent, which reach the drone exactly ``d`` outer samples later (the
jitter buffer, Sec. III). The station then cancels ``w`` in the outer loop
(:class:`groundstation.outer_loop.OuterLoop`, ``uio=...``).

Model, per channel (theta_r -> x shown; phi_r -> y has the opposite gain sign), sampled at
T_s^o, with the inner attitude loop closed (as :func:`mambo.design.inner_lqr.lifted_channel`),
the rotor drag of the nominal vehicle and the unknown acceleration as an extra state::

    xi = [angle, rate, p, v, w]

    xi[k+1] = A xi[k] + B u[k-1-d] + G eta[k]          (the drone applies u[k-1-d] over
    y[k]    = C xi[k] + nu[k]                            [t_k, t_{k+1}): d samples of delay)

    continuous:  angle'' = inner loop(angle, rate; u)   (the designed K_i at T_s^i)
                 p'      = v
                 v'      = s g angle - (c/m) v + w       (s = +1 for x, -1 for y)
                 w'      = 0 (+ noise)                   (random-walk disturbance)

A, B are the exact ZOH at T_s^i of that model lifted to T_s^o (u and w held over the
outer period), C = [0, 0, 1, 0, 0]. The observer is the steady-state Kalman filter of this
model in the same form as the onboard filter (``mambo.design.kalman``)::

    xi^-[k] = A xi[k-1] + B u[k-1-d]            (prediction: uses the command sent d+1 ticks ago)
    r[k]    = y[k] - C xi^-[k]                  (innovation; the attack detector's residual)
    xi[k]   = xi^-[k] + L r[k],   L = P C^T (C P C^T + R)^-1

with P the a-priori DARE solution for Q = diag(0, 0, 0, q_v^2, q_w^2), R = r_v^2. Error
dynamics e[k] = (I - L C) A e[k-1]. The innovation variance ``S = C P C^T + R`` is the
nominal residual variance (the detector's design value).

Compensation (the station, per tick)::

    u[k] = u_fsp[k] - w_hat[k] / (s g)          (saturated to +-tilt_max as before)

where ``u_fsp`` is the command of law (10) on the Smith prediction; the predictor is fed
``u - (-w_hat / (s g))``, i.e. only the part of the command that should move the drone:
the compensation cancels the disturbance, it does not move the nominal plant.

Options (off by default; docs/resilience.md, section 1, for what they measured):

* ``ramp=True``: w is an integrated random walk, xi = [angle, rate, p, v, w, w_dot],
  w[k+1] = w[k] + T_s w_dot[k], w_dot a random walk of per-sample std q_w / T_s; with
  ``lead = n`` the compensation cancels the disturbance extrapolated n ticks on,
  ``-(w + n T_s w_dot) / (s g)``: the disturbance *when the command acts* (d + 1 ticks of
  delay plus the attitude lag), not the one seen now;
* ``predict=True``: the controller acts on the observer's own state propagated through the
  d commands in flight (:meth:`UIOChannel.ahead`: position and velocity at k + d, the
  disturbance included) instead of the filtered Smith predictor's position;
* ``comp_lead = T``: the compensation c becomes c + T dc/dt (backward difference), an
  inversion of the attitude loop's slow pole.

Observability: (A, C) with the w state is observable because w enters v, v enters p (the
double integrator with the disturbance at its input); the drag makes the pair detectable
even without it. :func:`design_uio` checks the spectral radius of (I - L C) A < 1.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg
from numpy.typing import NDArray

from mambo import paper
from mambo.design import _validate as v
from mambo.design.outer_lqr import OuterDesign
from mambo.errors import ConfigError, DesignError
from mambo.vehicle.params import NOMINAL, VehicleParams

STATES = ("angle", "rate", "p", "v", "w")
"""State order of the observer model (per channel)."""
STATES_RAMP = ("angle", "rate", "p", "v", "w", "w_dot")
"""State order with the integrated-random-walk disturbance (``ramp=True``)."""


@dataclass(frozen=True, eq=False)
class UIODesign:
    """Result of :func:`design_uio` (one channel).

    Attributes
    ----------
    axis : str
        ``'x'`` (theta_r -> x) or ``'y'`` (phi_r -> y).
    d : int
        Delay in outer samples (the predictor's, tau = d T_s^o).
    Ts : float
        Outer sample time (s).
    A : ndarray, shape (5, 5)
    B : ndarray, shape (5,)
        Command input (rad -> states), gain sign included.
    C : ndarray, shape (5,)
        Selects the position.
    L : ndarray, shape (5,)
        Steady-state Kalman gain (filter form).
    S : float
        Innovation variance C P C^T + R (m^2).
    accel_gain : float
        s g: acceleration per rad of a held command in steady state (m/s^2/rad).
    q_v, q_w, r_v : float
        The noise weights used.
    spectral_radius : float
        Of the error dynamics (I - L C) A.
    """

    axis: str
    d: int
    Ts: float
    A: NDArray[np.float64]
    B: NDArray[np.float64]
    C: NDArray[np.float64]
    L: NDArray[np.float64]
    S: float
    accel_gain: float
    q_v: float
    q_w: float
    r_v: float
    spectral_radius: float
    ramp: bool = False
    """The disturbance model is an integrated random walk (states w, w_dot: a gust's
    slope is estimated, ``STATES_RAMP``) instead of a random walk (``STATES``)."""
    predict: bool = False
    """The station uses the observer as its predictor: the controller acts on the
    observer's state propagated through the ``d`` commands in flight (w included), and the
    compensation cancels the disturbance predicted for when it arrives (d + 1 ticks on)."""
    lead: int = 0
    """Ticks ahead at which the compensation's disturbance is extrapolated (ramp model)."""
    comp_lead: float = 0.0
    """Time constant (s) of the lead on the compensation, c + comp_lead dc/dt: the inner
    attitude loop's slow pole (the angle follows the reference with that lag)."""
    w_pole: float = 1.0
    """Pole of the disturbance model, w[k+1] = w_pole w[k] + noise: 1 is the random walk,
    exp(-T_s / T_w) a first-order Gauss-Markov process of correlation time T_w (the
    Dryden gust through the drag, :func:`design_lqg`)."""
    fb: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """State feedback of the compensation on the observer's state predicted to when the
    command acts (:meth:`UIOChannel.ahead_state`): gains on (angle, rate, w); the
    compensation is then ``-(fb . [angle, rate, w])`` instead of ``-w / (s g)``
    (:func:`design_lqg`). (0, 0, 0): the plain cancellation."""

    @property
    def n(self) -> int:
        """Number of states (5, or 6 with the ramp model)."""
        return int(self.A.shape[0])

    @property
    def sigma(self) -> float:
        """Nominal innovation standard deviation (m)."""
        return math.sqrt(self.S)

    def pole_abs(self) -> NDArray[np.float64]:
        """|eigenvalues| of the error dynamics (I - L C) A."""
        E = (np.eye(self.n) - np.outer(self.L, self.C)) @ self.A
        return np.sort(np.abs(np.linalg.eigvals(E)))[::-1]


def channel_model(
    inner: object, axis: str = "x", Ts: float = paper.T_s_o, params: VehicleParams = NOMINAL,
    drag: float | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """(A, B, E) of the lifted channel [angle, rate, p, v] with drag; E is the input of the
    unknown acceleration w (held over the outer period).

    Parameters
    ----------
    inner : mambo.design.inner_lqr.InnerDesign
    axis : {'x', 'y'}
    Ts : float
        Outer sample time, an integer multiple of ``inner.Ts``.
    params : VehicleParams
        Nominal vehicle (m, g, I); ``drag`` defaults to ``params.drag``.
    drag : float, optional
        Linear horizontal drag coefficient (N s/m) assumed by the model; 0 for none.
    """
    from mambo.design.inner_lqr import InnerDesign
    from mambo.vehicle.linear import INNER_STATES, hover_model, zoh

    if not isinstance(inner, InnerDesign):
        raise ConfigError("inner", f"must be an InnerDesign, got {type(inner).__name__}")
    if axis not in ("x", "y"):
        raise ConfigError("axis", f"must be 'x' or 'y', got {axis!r}")
    Ts = v.sample_time(Ts, "Ts")
    ratio = Ts / inner.Ts
    n = int(round(ratio))
    if n < 1 or abs(ratio - n) > 1e-9:
        raise ConfigError("Ts", f"must be an integer multiple of the inner Ts={inner.Ts}, got {Ts}")
    c = params.drag if drag is None else float(drag)
    if not (math.isfinite(c) and c >= 0.0):
        raise ConfigError("drag", f"must be >= 0, got {drag!r}")
    A12, B12 = hover_model(inner.params)
    if axis == "x":
        idx = [4, 10, 0, 6]
        ui, ang, rate = 2, INNER_STATES.index("theta"), INNER_STATES.index("thetadot")
    else:
        idx = [3, 9, 1, 7]
        ui, ang, rate = 1, INNER_STATES.index("phi"), INNER_STATES.index("phidot")
    A4 = A12[np.ix_(idx, idx)].copy()
    A4[3, 3] -= c / params.m
    Bu = B12[idx, ui : ui + 1]
    Ew = np.array([[0.0], [0.0], [0.0], [1.0]])
    Ad, Bd = zoh(A4, np.hstack([Bu, Ew]), inner.Ts)
    k = np.zeros((1, 4))
    k[0, 0] = inner.K[ui, ang]
    k[0, 1] = inner.K[ui, rate]
    Acl = Ad - Bd[:, :1] @ k
    Br = Bd[:, :1] * inner.K[ui, ang]
    Bw = Bd[:, 1:]
    An = np.eye(4)
    Bn = np.zeros((4, 1))
    En = np.zeros((4, 1))
    for _ in range(n):
        Bn = Acl @ Bn + Br
        En = Acl @ En + Bw
        An = Acl @ An
    return An, Bn[:, 0], En[:, 0]


def design_uio(
    inner: object,
    axis: str = "x",
    d: int = 4,
    Ts: float = paper.T_s_o,
    *,
    q_w: float = 0.3,
    q_v: float = 0.01,
    r_v: float = 5e-4,
    params: VehicleParams = NOMINAL,
    drag: float | None = None,
    ramp: bool = False,
    predict: bool = False,
    lead: int = 0,
    comp_lead: float = 0.0,
    w_pole: float = 1.0,
) -> UIODesign:
    """Design the unknown-input observer of one channel (module docstring for the equations).

    Parameters
    ----------
    inner : mambo.design.inner_lqr.InnerDesign
        The drone's inner LQR (the station models the closed attitude loop).
    axis : {'x', 'y'}
    d : int
        Delay in outer samples the commands take to reach the drone (the predictor's).
    Ts : float
        Outer sample time T_s^o (s).
    q_w : float
        Standard deviation of the per-sample increment of the unknown acceleration
        (m/s^2): the random-walk model of w (with ``ramp``: of its slope, m/s^3 per sample
        times T_s). Dryden gusts of sigma_g m/s rms, time constant L/V, through the drag
        c/m give increments of about (c/m) sigma_g sqrt(2 T_s V/L) ~ 0.08 m/s^2 for 1 m/s
        rms.
    q_v : float
        Process noise on the velocity (m/s per sample): unmodelled dynamics.
    r_v : float
        Position measurement noise (m): mocap noise plus the frame age the model ignores.
    params : VehicleParams
        Nominal vehicle; its ``drag`` is modelled unless ``drag`` is given.
    drag : float, optional
    ramp : bool
        Model w as an integrated random walk (w' = w_dot, w_dot a random walk).
    predict : bool
        The station's outer loop uses the observer as its predictor (:class:`UIODesign`).
    lead : int
        Ticks of extrapolation of the compensated disturbance (ramp model only).
    comp_lead : float
        Lead time constant on the compensation (s).
    w_pole : float
        Pole of the disturbance model in (0, 1]: 1 the random walk (default), exp(-T_s/T_w)
        a Gauss-Markov disturbance of correlation time T_w (then ``q_w`` is its per-sample
        innovation std, sigma_w sqrt(1 - w_pole^2) for a stationary std sigma_w).

    Returns
    -------
    UIODesign

    Raises
    ------
    ConfigError
        Bad argument.
    DesignError
        The observer's error dynamics are not stable (cannot happen for positive weights).
    """
    if isinstance(d, bool) or not isinstance(d, (int, np.integer)) or d < 0:
        raise ConfigError("d", f"must be an int >= 0, got {d!r}")
    if isinstance(lead, bool) or not isinstance(lead, (int, np.integer)) or lead < 0:
        raise ConfigError("lead", f"must be an int >= 0, got {lead!r}")
    q_w = v.positive_float(q_w, "q_w")
    q_v = v.positive_float(q_v, "q_v")
    r_v = v.positive_float(r_v, "r_v")
    A4, B4, E4 = channel_model(inner, axis, Ts, params, drag)
    n = 6 if ramp else 5
    A = np.zeros((n, n))
    A[:4, :4] = A4
    A[:4, 4] = E4
    w_pole = float(w_pole)
    if not (math.isfinite(w_pole) and 0.0 < w_pole <= 1.0):
        raise ConfigError("w_pole", f"must be in (0, 1], got {w_pole!r}")
    A[4, 4] = w_pole
    if ramp:
        A[4, 5] = float(Ts)
        A[5, 5] = 1.0
    B = np.zeros(n)
    B[:4] = B4
    C = np.zeros(n)
    C[2] = 1.0
    qd = [0.0, 0.0, 0.0, q_v**2] + ([0.0, (q_w / float(Ts)) ** 2] if ramp else [q_w**2])
    Q = np.diag(qd)
    R = np.array([[r_v**2]])
    Cm = C[None, :]
    P = scipy.linalg.solve_discrete_are(A.T, Cm.T, Q, R)
    S = float((Cm @ P @ Cm.T + R)[0, 0])
    L = (P @ Cm.T / S)[:, 0]
    E = (np.eye(n) - np.outer(L, C)) @ A
    rho = float(np.max(np.abs(np.linalg.eigvals(E))))
    if not rho < 1.0:
        raise DesignError(f"unknown-input observer not stable (spectral radius {rho:.6g})")
    sign = 1.0 if axis == "x" else -1.0
    return UIODesign(axis=axis, d=int(d), Ts=float(Ts), A=A, B=B, C=C, L=L, S=S,
                     accel_gain=sign * params.g, q_v=q_v, q_w=q_w, r_v=r_v,
                     spectral_radius=rho, ramp=bool(ramp), predict=bool(predict),
                     lead=int(lead) if ramp else 0, comp_lead=v.positive_float(comp_lead, "comp_lead")
                     if comp_lead else 0.0, w_pole=w_pole)


def design_uio_pair(inner: object, d: int, Ts: float = paper.T_s_o, **kw: float) -> tuple[UIODesign, UIODesign]:
    """The (x, y) observers of a drone (same weights)."""
    return design_uio(inner, "x", d, Ts, **kw), design_uio(inner, "y", d, Ts, **kw)  # type: ignore[arg-type]


class UIOChannel:
    """Runtime of one channel's observer (pure floats; the filter form of the module docstring).

    ``step(y, have_y)`` once per outer tick with the measured position (``have_y=False``:
    predict only, e.g. a dropped frame), *then* ``sent(u)`` with the command really sent at
    this tick (the total, compensation included). The command reaches the model ``d + 1``
    ticks later, as it reaches the plant.
    """

    __slots__ = ("A", "B", "L", "x", "_u", "_i", "innovation", "predicted", "inv_gain", "n",
                 "ramp", "lead", "Ts", "_kl", "_c_raw", "comp", "fb")

    def __init__(self, design: UIODesign, p0: float = 0.0) -> None:
        if not isinstance(design, UIODesign):
            raise ConfigError("uio", f"must be a UIODesign, got {type(design).__name__}")
        self.n = design.n
        self.A = [[float(a) for a in row] for row in design.A]
        self.B = [float(b) for b in design.B]
        self.L = [float(x) for x in design.L]
        self.inv_gain = 1.0 / design.accel_gain
        self.ramp = design.ramp
        self.lead = design.lead
        self.Ts = design.Ts
        self._kl = design.comp_lead / design.Ts
        self.fb = tuple(float(k) for k in design.fb) if any(design.fb) else None
        self._c_raw = 0.0
        self.comp = 0.0
        """The compensation of the last :meth:`compensate` (rad)."""
        self._u = [0.0] * (design.d + 1)
        self._i = 0
        self.x = [0.0] * self.n
        self.innovation = 0.0
        self.predicted = 0.0
        self.reset(p0)

    def reset(self, p0: float = 0.0) -> None:
        """At rest at position p0, no disturbance, no commands in flight."""
        self.x = [0.0] * self.n
        self.x[2] = float(p0)
        self._u = [0.0] * len(self._u)
        self._i = 0
        self.innovation = 0.0
        self.predicted = float(p0)
        self._c_raw = 0.0
        self.comp = 0.0

    @property
    def w(self) -> float:
        """Estimated unknown acceleration (m/s^2)."""
        return self.x[4]

    @property
    def compensation(self) -> float:
        """The command that cancels the estimate: -w / (s g) (rad); with the ramp model the
        disturbance extrapolated ``lead`` ticks on."""
        w = self.x[4]
        if self.ramp and self.lead:
            w += self.lead * self.Ts * self.x[5]
        return -w * self.inv_gain

    def compensate(self) -> float:
        """This tick's compensation (once per tick, after :meth:`step`): :attr:`compensation`
        with the lead ``comp_lead`` (a backward difference); with state feedback ``fb``
        (:func:`design_lqg`): ``-(k_a angle + k_r rate + k_w w)`` of :meth:`ahead_state`."""
        if self.fb is not None:
            xa = self.ahead_state()
            k = self.fb
            self.comp = -(k[0] * xa[0] + k[1] * xa[1] + k[2] * xa[4])
            return self.comp
        c = self.compensation
        out = c + self._kl * (c - self._c_raw) if self._kl else c
        self._c_raw = c
        self.comp = out
        return out

    def _advance(self, x: list[float], u: float) -> list[float]:
        A, B, n = self.A, self.B, self.n
        return [sum(A[i][j] * x[j] for j in range(n)) + B[i] * u for i in range(n)]

    def step(self, y: float, have_y: bool = True) -> float:
        """Predict with the command that reaches the plant now, correct with y; the innovation."""
        u = self._u[self._i]  # the oldest: sent d + 1 ticks ago
        xp = self._advance(self.x, u)
        self.predicted = xp[2]
        if have_y and math.isfinite(y):
            r = y - xp[2]
            L = self.L
            self.x = [xp[i] + L[i] * r for i in range(self.n)]
            self.innovation = r
        else:
            self.x = xp
            self.innovation = math.nan
        return self.innovation

    def ahead_state(self) -> list[float]:
        """The whole state the model expects when the command sent now starts acting (as
        :meth:`ahead`)."""
        x = self.x
        m = len(self._u)
        for j in range(1, m):
            x = self._advance(x, self._u[(self._i + j) % m])
        return x

    def ahead(self) -> tuple[float, float]:
        """(position, velocity) the model expects when the command sent now starts acting:
        the current estimate propagated through the d commands in flight (after :meth:`step`,
        before :meth:`sent`); the disturbance estimate is part of the state."""
        x = self.x
        m = len(self._u)
        for j in range(1, m):
            x = self._advance(x, self._u[(self._i + j) % m])
        return x[2], x[3]

    def sent(self, u: float) -> None:
        """Record the command sent at this tick (it acts d + 1 steps from now)."""
        self._u[self._i] = float(u) if math.isfinite(u) else 0.0
        self._i = (self._i + 1) % len(self._u)


@dataclass(frozen=True, eq=False)
class LQGDesign:
    """Result of :func:`design_lqg`: the outer law's gains and the two observers.

    Attributes
    ----------
    K : ndarray, shape (2, 6)
        Gain of law (10) on ``[x - delta x_r, y - delta y_r, xdot, ydot, e_ix, e_iy]``
        (rows phi_r, theta_r), as :attr:`mambo.design.outer_lqr.OuterDesign.K`.
    uio : (UIODesign, UIODesign)
        The (x, y) observers: Gauss-Markov disturbance, ``predict=True`` and the state
        feedback ``fb`` on (angle, rate, w).
    K_full : ndarray, shape (6,)
        The x channel's LQR gain on [angle, rate, p, v, w, e_i].
    poles : ndarray
        Closed-loop eigenvalues of the x channel's state feedback (z-plane).
    rho, q_i, q_vel, gust_tc, gust_sigma : float
        The weights and the disturbance model used.
    """

    K: NDArray[np.float64]
    uio: tuple[UIODesign, UIODesign]
    K_full: NDArray[np.float64]
    poles: NDArray[np.complex128]
    rho: float
    q_i: float
    q_vel: float
    gust_tc: float
    gust_sigma: float
    delta: float = paper.delta
    """Reference weight of law (10), ``p - delta r`` (the paper's 0.5 leaves half of a step
    to the integrator)."""


def design_lqg(
    inner: object,
    d: int,
    Ts: float = paper.T_s_o,
    *,
    rho: float = 0.1,
    q_i: float = 1.0,
    q_vel: float = 0.0,
    gust_tc: float = 2.0,
    gust_sigma: float = 1.0,
    q_v: float = 0.01,
    r_v: float = 5e-4,
    delta: float = paper.delta,
    params: VehicleParams = NOMINAL,
) -> LQGDesign:
    """An outer loop designed on the cascade: LQG through the delay (issue 15, gusts).

    Law (10) with the paper's gains acts on position and velocity only; on the real cascade
    (the inner attitude loop's slow pole at -3.6 rad/s) that leaves a mode of damping 0.15
    at 3 rad/s which gusts excite. Here the whole channel state is fed back, predicted to
    when the command acts. Per channel (x shown), at T_s^o, the lifted model of
    :func:`channel_model` with the unknown acceleration as a Gauss-Markov state and the
    integrator of (10)::

        z = [angle, rate, p, v, w, e_i]
        z[k+1] = A z[k] + B u[k-1-d],   w[k+1] = a w[k] + eta[k],   e_i[k+1] = e_i[k] - T_s p[k]
        a = exp(-T_s / T_w),   std(eta) = (c/m) sigma_g sqrt(1 - a^2)

    (T_w = L/V and sigma_g the Dryden gust's correlation time and rms; c/m the drag per
    mass turns wind into acceleration). The LQR minimises

        J = sum_k  p[k]^2 + q_vel v[k]^2 + q_i e_i[k]^2 + rho u[k]^2

    (scipy's DARE; the w mode is uncontrollable but stable, so (A, B) is stabilisable),
    u = -K_full z. The observer (:func:`design_uio` with ``w_pole = a``) estimates
    [angle, rate, p, v, w] from mocap and the commands sent; :meth:`UIOChannel.ahead_state`
    predicts it through the d commands in flight. The command is split over the station's
    existing hooks:

        law (10):       -(k_p (p_hat - delta r) + k_v v_hat + k_e e_i)       (K, predict=True)
        compensation:   -(k_a angle_hat + k_r rate_hat + k_w w_hat)          (UIODesign.fb)

    i.e. u = -K_full z_hat[k + d | k] with the reference through delta as in (10). This is
    the H2-optimal (LQG) controller of the linear model with the gust's spectrum known,
    except for the split of the integrator and the reference.

    Parameters
    ----------
    inner : mambo.design.inner_lqr.InnerDesign
    d : int
        Delay in outer samples.
    Ts : float
        Outer sample time (s).
    rho : float
        Weight on the command (rad^-2 relative to m^2): smaller = stiffer, more tilt.
    q_i, q_vel : float
        Weights on the integrator (m^2 s^2) and the velocity (s^2).
    gust_tc, gust_sigma : float
        Correlation time (s) and rms (m/s) of the gust the design expects.
    q_v, r_v : float
        Observer: velocity process noise (m/s per sample), position noise (m).
    delta : float
        Reference weight of law (10) (``p - delta r``), in (0, 1].
    params : VehicleParams

    Returns
    -------
    LQGDesign
    """
    rho = v.positive_float(rho, "rho")
    q_i = v.positive_float(q_i, "q_i")
    if not (math.isfinite(q_vel) and q_vel >= 0.0):
        raise ConfigError("q_vel", f"must be >= 0, got {q_vel!r}")
    gust_tc = v.positive_float(gust_tc, "gust_tc")
    gust_sigma = v.positive_float(gust_sigma, "gust_sigma")
    delta = v.positive_float(delta, "delta")
    Ts = v.sample_time(Ts, "Ts")
    a = math.exp(-Ts / gust_tc)
    q_w = (params.drag / params.m) * gust_sigma * math.sqrt(1.0 - a * a)
    K_rows = np.zeros((2, 6))
    obs = []
    K_x = np.zeros(6)
    poles = np.zeros(6, dtype=complex)
    for axis in ("x", "y"):
        A4, B4, E4 = channel_model(inner, axis, Ts, params)
        A = np.zeros((6, 6))
        A[:4, :4] = A4
        A[:4, 4] = E4
        A[4, 4] = a
        A[5, 2] = -Ts
        A[5, 5] = 1.0
        B = np.zeros((6, 1))
        B[:4, 0] = B4
        Q = np.diag([0.0, 0.0, 1.0, q_vel, 0.0, q_i])
        R = np.array([[rho]])
        X = scipy.linalg.solve_discrete_are(A, B, Q, R)
        K = np.linalg.solve(R + B.T @ X @ B, B.T @ X @ A)[0]
        ev = np.linalg.eigvals(A - np.outer(B[:, 0], K))
        if not float(np.max(np.abs(ev))) < 1.0:
            raise DesignError(f"LQG state feedback not stable on {axis}")
        u = design_uio(inner, axis, d, Ts, q_w=q_w, q_v=q_v, r_v=r_v, params=params, predict=True, w_pole=a)
        obs.append(UIODesign(**{**{f: getattr(u, f) for f in u.__dataclass_fields__},
                                "fb": (float(K[0]), float(K[1]), float(K[4]))}))
        if axis == "x":
            K_rows[1, 0], K_rows[1, 2], K_rows[1, 4] = K[2], K[3], K[5]
            K_x, poles = K, ev
        else:
            K_rows[0, 1], K_rows[0, 3], K_rows[0, 5] = K[2], K[3], K[5]
    return LQGDesign(K=K_rows, uio=(obs[0], obs[1]), K_full=K_x, poles=poles, rho=rho, q_i=q_i, q_vel=q_vel,
                     gust_tc=gust_tc, gust_sigma=gust_sigma, delta=delta)


def outer_with_lqg(outer: OuterDesign, lqg: LQGDesign) -> OuterDesignLQG:
    """The outer design ``outer`` (:class:`mambo.design.outer_lqr.OuterDesign`) with law
    (10)'s gain replaced by ``lqg.K`` and the observers attached (``.uio``: the station's
    outer loop uses them instead of the default observer of ``drones.<id>.uio``; the attack
    detector keeps its own default observer). The other fields (poles, PID form) stay
    those of ``outer``."""
    if not isinstance(outer, OuterDesign):
        raise ConfigError("outer", f"must be an OuterDesign, got {type(outer).__name__}")
    fields = {f: getattr(outer, f) for f in outer.__dataclass_fields__}
    fields["K"] = np.array(lqg.K, dtype=float)
    fields["delta"] = lqg.delta
    return OuterDesignLQG(**fields, uio=lqg.uio)



@dataclass(frozen=True, eq=False)
class OuterDesignLQG(OuterDesign):
    """An :class:`~mambo.design.outer_lqr.OuterDesign` carrying the observers of
    :func:`design_lqg` (``uio``), made by :func:`outer_with_lqg`."""

    uio: tuple[UIODesign, UIODesign] | None = None


def lqg_gust_frontier(
    inner: object,
    d: int,
    rhos: tuple[float, ...] = (1.0, 0.3, 0.1, 0.03, 0.01, 0.003),
    Ts: float = paper.T_s_o,
    *,
    gust_tc: float = 2.0,
    gust_sigma: float = 1.0,
    r_v: float = 5e-4,
    params: VehicleParams = NOMINAL,
) -> list[tuple[float, float, float]]:
    """The best hover a linear station can do in Dryden gusts: the LQG frontier.

    One channel (x), the lifted model of :func:`channel_model` with the command delayed by
    ``d + 1`` samples (a delay line in the state), the gust's wind as a Gauss-Markov state
    (``w = (c/m) wind``, correlation time ``gust_tc``, rms ``gust_sigma``) and mocap noise
    ``r_v``. For each weight rho the H2-optimal controller (Kalman filter + LQR minimising
    E[p^2] + rho E[u^2], the separation principle) is closed on the model and the stationary
    covariance solved from the discrete Lyapunov equation
    ``S = A_cl S A_cl^T + G_cl W G_cl^T``. No linear controller with the same information
    has a smaller position rms for that command rms: the pairs (u_rms, p_rms) are a lower
    bound for any design (law (10), the observer's cancellation, :func:`design_lqg`).

    Parameters
    ----------
    inner : mambo.design.inner_lqr.InnerDesign
    d : int
        Delay in outer samples.
    rhos : tuple of float
        Command weights to evaluate.
    Ts : float
    gust_tc, gust_sigma : float
        Correlation time (s) and rms (m/s) of the gust.
    r_v : float
        Position noise (m).
    params : VehicleParams

    Returns
    -------
    list of (rho, p_rms, u_rms)
        Position rms (m) and command rms (rad) of the optimum, per rho.
    """
    A4, B4, E4 = channel_model(inner, "x", Ts, params)
    cm = params.drag / params.m
    a = math.exp(-Ts / gust_tc)
    b = gust_sigma * math.sqrt(1.0 - a * a)
    nd = int(d) + 1
    n = 5 + nd
    A = np.zeros((n, n))
    A[:4, :4] = A4
    A[:4, 4] = E4 * cm
    A[4, 4] = a
    A[:4, 5 + int(d)] = B4
    B = np.zeros((n, 1))
    B[5, 0] = 1.0
    for j in range(1, nd):
        A[5 + j, 5 + j - 1] = 1.0
    G = np.zeros((n, 1))
    G[4, 0] = b
    C = np.zeros((1, n))
    C[0, 2] = 1.0
    V = np.array([[r_v * r_v]])
    P = scipy.linalg.solve_discrete_are(A.T, C.T, G @ G.T + 1e-12 * np.eye(n), V)
    L = P @ C.T @ np.linalg.inv(C @ P @ C.T + V)
    out = []
    Q = np.zeros((n, n))
    Q[2, 2] = 1.0
    for rho in rhos:
        R = np.array([[float(rho)]])
        X = scipy.linalg.solve_discrete_are(A, B, Q, R)
        K = np.linalg.solve(R + B.T @ X @ B, B.T @ X @ A)
        # x+ = A x - B K xh;  xh+ = A xh - B K xh + L C A (x - xh)  (filter form, y = C x)
        Acl = np.block([[A, -B @ K], [L @ C @ A, A - B @ K - L @ C @ A]])
        Gw = np.vstack([G, L @ C @ G])
        Gv = np.vstack([np.zeros((n, 1)), L])
        S = scipy.linalg.solve_discrete_lyapunov(Acl, Gw @ Gw.T + Gv @ V @ Gv.T)
        out.append((float(rho), math.sqrt(S[2, 2]), math.sqrt(float((K @ S[n:, n:] @ K.T)[0, 0]))))
    return out
