"""Onboard state estimator of Sec. IV: steady-state Kalman filter with gain K_inf.

It sees only sensor readings (:class:`drone_emulator.sensors.Readings`) and the drone's own
commands, never the true state.

Filter (13 states, 9 measurements, order of :mod:`mambo.design.kalman`)::

    s = [z, phi, theta, xdot, ydot, zdot, phidot, thetadot, psidot, xddot, yddot, zddot, b]
    y = [z_us, v_x, v_y, p, q, r, a_x, a_y, a_z - g]

    s_pred[k] = A_d s[k-1] + B_d u[k-1]            u = [dU_coll, U_phi, U_theta, U_psi]
    s[k]      = s_pred[k] + K (y[k] - C_d s_pred[k])

exactly the predictor/corrector form documented by :func:`mambo.design.kalman.design_kalman`.
A measurement that is not available on a tick (ultrasound invalid / out of range / dropped /
rejected as a spike, optical flow invalid) contributes a zero innovation: its column of
K_inf is not used on that tick (the steady-state gain is kept, as on the Mambo).

Around the filter (Sec. IV):

- **Roll-rate bias** ``b`` is a filter state (p = phidot + b).
- **Yaw-rate temperature correction**: ``r_corr = r - c_T (T - T_0)`` with ``c_T`` =
  ``estimator.yaw_temp_coeff`` and ``T_0`` the temperature at the gyro calibration.
- **Gyro calibration on the ground** (what the Mambo firmware does at power-on): while the
  drone is idle on the ground before its first take-off the gyro readings are averaged and
  subtracted from then on.
  Biases that appear in flight (heating, Sec. IV) are not removed by it.
- **x, y, psi by numerical integration** of the estimated xdot, ydot, psidot (forward Euler,
  Sec. IV: unobservable).
- **Take-off variant** (``use_ultrasound=False`` design, z and zdot dead-reckoned from
  zddot) while taking off below ``estimator.switch_height``; then the full filter.
- **Spike rejection**: each ultrasound update is judged once (the verdict is kept while the
  200 Hz reader sees it held): it is dropped if its innovation exceeds
  ``estimator.spike_threshold`` (0.08 m: 16 sigma of the sonar noise, several times the
  altitude estimation error). Re-synchronisation: when ``estimator.resync_updates`` (5) of
  the last 10 rejected updates agree with the newest within ``resync_tolerance`` (3 cm),
  the reading is accepted again (a consistent offset means the estimate, not the sensor,
  is wrong; random false echoes do not agree with each other).
- **Ground clamp**: on the ground (idle/landed, motors off) z, zdot, zddot, xdot, ydot,
  xddot, yddot are held at 0: the drone knows it is resting.

The 13-state mat-vec products run as generated straight-line float code (zeros skipped):
about 3x faster than numpy for these sizes (see ``bench/bench_emulator.py``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Protocol, cast

import numpy as np
import numpy.typing as npt

from drone_emulator import kernels as kn
from drone_emulator.config import EstimatorSection
from drone_emulator.sensors import Readings
from mambo import paper
from mambo.design import kalman

_FLOW_AIDED_Q_CHANGES: dict[str, float] = {
    "phi": 1e-7, "theta": 1e-7, "xdot": 1e-4, "ydot": 1e-4, "xddot": 1e-3, "yddot": 1e-3,
    "b": 1e-8,
}
FLOW_AIDED_W_Q: tuple[float, ...] = tuple(
    _FLOW_AIDED_Q_CHANGES.get(name, w)
    for name, w in zip(kalman.STATES, kalman.process_weights(paper.w_Q), strict=True)
)
"""13 process weights of the ``flow-aided`` alternative (state order of STATES): the paper's
w_Q as mapped to the 13 states by :func:`mambo.design.kalman.process_weights` (so zddot
keeps the assumed 0.05), with only these changed: phi, theta 1e-10 -> 1e-7 (attitude may be
corrected by the accelerometer), xdot, ydot 1 / 0.1 -> 1e-4 and xddot, yddot 5e-3 / 0.05 ->
1e-3 (horizontal motion is smooth, so a_x, a_y carry the tilt), b 1e-11 -> 1e-8 (the roll
bias can be learnt within ~10 s)."""
_FLOW_AIDED_R_CHANGES: dict[str, float] = {"v_x": 0.01, "v_y": 0.01}
FLOW_AIDED_W_R: tuple[float, ...] = tuple(
    _FLOW_AIDED_R_CHANGES.get(name, w)
    for name, w in zip(kalman.MEASUREMENTS, paper.w_R, strict=True)
)
"""9 measurement weights of ``flow-aided``: optical flow 300 -> 0.01 (m/s)^2 (the emulated
flow noise is 0.05 m/s plus a 5 % scale error), the others as in the paper."""

KALMAN_WEIGHTS: dict[str, tuple[tuple[float, ...], tuple[float, ...]]] = {
    "paper": (paper.w_Q, paper.w_R),
    "flow-aided": (FLOW_AIDED_W_Q, FLOW_AIDED_W_R),
}
"""Named (w_Q, w_R) sets for :func:`mambo.design.kalman.design_kalman`."""


def kalman_weights(name: str) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """(w_Q, w_R) of a named estimator design (``estimator.design``)."""
    return KALMAN_WEIGHTS[name]


STATES = ("z", "phi", "theta", "xdot", "ydot", "zdot", "phidot", "thetadot", "psidot",
          "xddot", "yddot", "zddot", "b")
IZ, IPHI, ITH, IXD, IYD, IZD, IPD, ITD, IPSD, IXDD, IYDD, IZDD, IB = range(13)
_VARIANT_NAMES = ("full", "takeoff", "ground")


class Affine(Protocol):
    """A function made by :func:`compile_affine`: ``f(x, u=None) -> tuple``."""

    def __call__(self, x: Sequence[float], u: Sequence[float] | None = None, /
                 ) -> tuple[float, ...]: ...


class KalmanGains(Protocol):
    """What the filter reads of a design (:class:`mambo.design.kalman.KalmanDesign`)."""

    @property
    def K(self) -> npt.ArrayLike: ...  # 13x9
    @property
    def A_d(self) -> npt.ArrayLike: ...  # 13x13
    @property
    def B_d(self) -> npt.ArrayLike: ...  # 13x4
    @property
    def C_d(self) -> npt.ArrayLike: ...  # 9x13


def compile_affine(M: npt.ArrayLike, name: str, extra: npt.NDArray[np.float64] | None = None
                   ) -> Affine:
    """Straight-line Python for ``out = M @ x (+ extra @ u)``: returns f(x, u) -> tuple.

    Exact-zero entries are skipped; coefficients are written with ``repr`` so the result is
    bit-identical to the float arithmetic order given here (deterministic).
    """
    M = np.asarray(M, dtype=float)
    rows = []
    for i in range(M.shape[0]):
        terms = [f"{float(M[i, j])!r}*x[{j}]" for j in range(M.shape[1]) if M[i, j] != 0.0]
        if extra is not None:
            terms += [f"{float(extra[i, j])!r}*u[{j}]" for j in range(extra.shape[1])
                      if extra[i, j] != 0.0]
        rows.append(" + ".join(terms) if terms else "0.0")
    src = f"def {name}(x, u=None):\n    return (" + ", ".join(rows) + ",)\n"
    ns: dict[str, object] = {}
    exec(compile(src, f"<{name}>", "exec"), ns)  # noqa: S102 - generated from matrices only
    return cast(Affine, ns[name])


class _Compiled:
    """A KalmanDesign turned into three straight-line functions."""

    def __init__(self, design: KalmanGains) -> None:
        K = np.asarray(design.K, dtype=float)
        A = np.asarray(design.A_d, dtype=float)
        B = np.asarray(design.B_d, dtype=float)
        C = np.asarray(design.C_d, dtype=float)
        if K.shape != (13, 9) or A.shape != (13, 13) or B.shape != (13, 4) or C.shape != (9, 13):
            raise ValueError("Kalman design must have K 13x9, A_d 13x13, B_d 13x4, C_d 9x13")
        self.predict = compile_affine(A, "kf_predict", B)
        self.output = compile_affine(C, "kf_output")
        self.gain = compile_affine(K, "kf_gain")
        self.K = K


_TABLES: dict[tuple[int, int], tuple[KalmanGains, KalmanGains, tuple[npt.NDArray[np.int64], npt.NDArray[np.int64], npt.NDArray[np.float64]]]] = {}


def _tables(full: KalmanGains, takeoff: KalmanGains) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64], npt.NDArray[np.float64]]:
    """:func:`drone_emulator.kernels.kalman_tables` of (full, take-off), made once per pair
    of design objects (a fleet's drones share them: ``drone._designs`` is cached)."""
    key = (id(full), id(takeoff))
    hit = _TABLES.get(key)
    if hit is not None and hit[0] is full and hit[1] is takeoff:
        return hit[2]
    t = kn.kalman_tables([
        (np.asarray(d.A_d, float), np.asarray(d.B_d, float), np.asarray(d.C_d, float),
         np.asarray(d.K, float)) for d in (full, takeoff)])
    if len(_TABLES) > 32:
        _TABLES.clear()
    _TABLES[key] = (full, takeoff, t)
    return t


class Estimator:
    """Steady-state Kalman filter of Sec. IV plus integration of x, y, psi.

    Parameters
    ----------
    full, takeoff : KalmanGains
        ``design_kalman(use_ultrasound=True)`` and ``(use_ultrasound=False)`` (or any object
        with ``K``, ``A_d``, ``B_d``, ``C_d`` of the same shapes).
    cfg : EstimatorSection
    g : float
        Gravity used to remove g from the z accelerometer (nominal model).
    period : float
        Filter period (T_s^i).

    The update is :func:`drone_emulator.kernels.estimator_step`: compiled, the operations of
    the Python filter it replaced (kept as the reference in tests/emulator/test_kernels.py)
    and of the straight-line maps of :func:`compile_affine`, bit for bit. The state lives in
    one-column arrays; the attributes read and write them.
    """

    def __init__(self, full: KalmanGains, takeoff: KalmanGains | None, cfg: EstimatorSection,
                 g: float, period: float) -> None:
        self._full = full
        self._takeoff = takeoff
        self._f_full: _Compiled | None = None
        self._f_to: _Compiled | None = None
        self.cfg = cfg
        self.g = g
        self.Ts = period
        self._tables = _tables(full, takeoff if takeoff is not None else full)
        self._EP = np.array([g, cfg.switch_height, cfg.yaw_temp_coeff, cfg.spike_threshold,
                             cfg.resync_updates, cfg.resync_tolerance, period,
                             1.0 if cfg.takeoff_variant else 0.0])
        self._E = np.zeros((13, 1))
        self._X = np.zeros((kn.NX, 1))
        self._X[kn.X_T0, 0] = math.nan
        self._X[kn.X_VAR, 0] = 2.0
        self._REJ = np.zeros((2 * cfg.resync_updates, 1))
        self._RD = np.zeros((kn.NR, 1))
        self._UP = np.zeros((4, 1))
        self._FL = np.zeros((3, 1))
        self._s: tuple[float, ...] | None = None
        self._reject_since: float | None = None
        self._tail = (*self._tables, self._EP)
        """PTR, IDX, CF, EP: the last arguments of kn.estimator_step (never rebound)."""

    @property
    def f_full(self) -> _Compiled:
        """The full design as straight-line Python functions (made on first use)."""
        if self._f_full is None:
            self._f_full = _Compiled(self._full)
        return self._f_full

    @property
    def f_to(self) -> _Compiled:
        """The take-off design as straight-line Python functions (made on first use)."""
        if self._takeoff is None:
            return self.f_full
        if self._f_to is None:
            self._f_to = _Compiled(self._takeoff)
        return self._f_to

    # -- the state, as Python values ---------------------------------------------------------
    @property
    def s(self) -> tuple[float, ...]:
        """The 13 filter states (order of :data:`STATES`)."""
        st = self._s
        if st is None:
            st = self._s = tuple(self._E[:, 0].tolist())
        return st

    @s.setter
    def s(self, v: Sequence[float]) -> None:
        self._E[:, 0] = v
        self._s = None

    @property
    def x(self) -> float:
        """x (m), integrated."""
        return float(self._X[kn.X_X, 0])

    @x.setter
    def x(self, v: float) -> None:
        self._X[kn.X_X, 0] = v

    @property
    def y(self) -> float:
        """y (m), integrated."""
        return float(self._X[kn.X_Y, 0])

    @y.setter
    def y(self, v: float) -> None:
        self._X[kn.X_Y, 0] = v

    @property
    def psi(self) -> float:
        """psi (rad), integrated."""
        return float(self._X[kn.X_PSI, 0])

    @psi.setter
    def psi(self, v: float) -> None:
        self._X[kn.X_PSI, 0] = v

    @property
    def variant(self) -> str:
        """The filter used at the last step: ``full``, ``takeoff`` or ``ground``."""
        return _VARIANT_NAMES[int(self._X[kn.X_VAR, 0])]

    @property
    def gyro_offset(self) -> tuple[float, float, float]:
        a, b, c = self._X[kn.X_GO0:kn.X_GO2 + 1, 0].tolist()
        return (a, b, c)

    @property
    def T0(self) -> float | None:
        v = float(self._X[kn.X_T0, 0])
        return None if math.isnan(v) else v

    @property
    def spikes_rejected(self) -> int:
        return int(self._X[kn.X_SPIKES, 0])

    @property
    def resyncs(self) -> int:
        return int(self._X[kn.X_RESYNCS, 0])

    @property
    def last_innovation_z(self) -> float:
        return float(self._X[kn.X_INNOV, 0])

    @property
    def _us_ok(self) -> bool:
        return bool(self._X[kn.X_USOK, 0])

    @property
    def _rejected(self) -> list[float]:
        nk, hd, n = int(self._X[kn.X_NREJ, 0]), int(self._X[kn.X_REJHEAD, 0]), self._REJ.shape[0]
        return [float(self._REJ[(hd + q) % n, 0]) for q in range(nk)]

    # ------------------------------------------------------------------------------------
    def step(self, r: Readings, u_prev: tuple[float, float, float, float], *,
             on_ground: bool, calibrate: bool, taking_off: bool) -> None:
        """One 5 ms update from the readings and the previous tick's command."""
        a, g = r.accel, r.gyro
        self._RD[:, 0] = (a[0], a[1], a[2], g[0], g[1], g[2], r.temperature, r.z_us,
                          r.us_valid, r.us_new, r.vx_of, r.vy_of, r.flow_valid, r.flow_new,
                          r.baro)
        self.step_rd(self._RD, u_prev, on_ground, calibrate, taking_off)

    def step_rd(self, RD: npt.NDArray[np.float64], u_prev: tuple[float, float, float, float],
                on_ground: bool, calibrate: bool, taking_off: bool) -> None:
        """:meth:`step` from a readings array (NR, 1) (``drone_emulator.kernels.R_*``, as
        :class:`drone_emulator.sensors.Sensors` leaves it)."""
        self._UP[:, 0] = u_prev
        F = self._FL
        F[0, 0] = on_ground
        F[1, 0] = calibrate
        F[2, 0] = taking_off
        self._s = None
        PTR, IDX, CF = self._tables
        kn.estimator_step(self._E, self._X, self._REJ, RD, self._UP, F, *self._tail)

    # ------------------------------------------------------------------------------------
    @property
    def b(self) -> float:
        """Estimated roll-rate gyro bias (rad/s), on top of the ground calibration."""
        return self.s[IB]

    @property
    def state12(self) -> tuple[float, ...]:
        """Estimate in the plant's 12-state order (x, y, z, phi, theta, psi, rates...)."""
        s = self.s
        return (self.x, self.y, s[IZ], s[IPHI], s[ITH], self.psi, s[IXD], s[IYD], s[IZD],
                s[IPD], s[ITD], s[IPSD])

    @property
    def inner(self) -> tuple[float, ...]:
        """x_i of eq. (6): [z, phi, theta, psi, zdot, phidot, thetadot, psidot]."""
        s = self.s
        return (s[IZ], s[IPHI], s[ITH], self.psi, s[IZD], s[IPD], s[ITD], s[IPSD])
