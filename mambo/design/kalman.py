"""Steady-state Kalman filter of Sec. IV (model (5)), weights w_Q, w_R of Sec. VI.

Resolution of the paper's 13 states / 12 w_Q / 9 w_R (implemented exactly as below)
-----------------------------------------------------------------------------------
* Sec. IV says x, y and psi are unobservable and "calculated using numerical integration",
  so psi is **not** a filter state. The printed list's 9th entry ``psi`` stands among the
  rates and is read as the yaw *rate* psidot (the measurement weights follow the same order:
  the three gyro weights are the 4th-6th). Filter states (13)::

      s = [z, phi, theta, xdot, ydot, zdot, phidot, thetadot, psidot, xddot, yddot, zddot, b]

  with ``b`` the roll-rate gyro bias.
* Measurements (9), in the order of the states they observe, with w_R as printed::

      z_us  ultrasound altitude          z                 0.7
      v_x   optical-flow velocity        xdot              300
      v_y   optical-flow velocity        ydot              300
      p     gyro roll rate               phidot + b        5.6e-9
      q     gyro pitch rate              thetadot          6.6e-8
      r     gyro yaw rate                psidot            1.3e-6
      a_x   accelerometer                xddot - g theta   0.0147
      a_y   accelerometer                yddot + g phi     0.0148
      a_z   accelerometer (minus g)      zddot             1.7e-5

  Accelerometer rows are the linearized body-frame specific force: with Z-Y-X Euler
  angles and z up, ``R_WB^T (a + g e3) ~ (xddot - g theta, yddot + g phi, zddot + g)``; the
  runtime subtracts g from the z axis reading.
* w_Q has 12 values: they are mapped in order to the first 11 states ``z .. yddot``, and the
  last (1e-11, unmistakably a bias random walk) to ``b``. ``zddot`` has no printed value:
  **our assumption** is the yddot value 0.05 (override it by passing 13 values).
* Discrete model (5) at T_s^i, inputs ``u = [dU_coll, U_phi, U_theta, U_psi]``:
  rates ``phidot += Ts U_phi/I_x`` (same for theta, psi), angles integrate rates
  (``+ Ts^2/2 U/I``); velocities integrate accelerations (``+ Ts^2/2`` into z);
  accelerations and b are random walks (A = 1).
  **Decision**: zddot is a random walk, *not* driven by dU_coll/m (B_d column 0 is zero).
  zddot is measured directly by the accelerometer with the smallest noise of the vector
  (1.7e-5) so an input-driven prior adds little, while the thrust-to-acceleration map is the
  least reliable part of the model (battery sag, ground effect, hover-thrust mismatch would
  bias z); the three translational channels are treated alike. The filter does use the
  inputs where no direct sensor exists: the torques drive the angular rates.
* Form (predictor/corrector), as implemented by the runtime::

      s_pred[k] = A_d s[k-1] + B_d u[k-1]
      s[k]      = s_pred[k] + K (y[k] - C_d s_pred[k])

  with K = P C^T (C P C^T + R)^-1 and P the a-priori steady-state covariance (DARE, scipy).
  Error dynamics ``e[k] = (I - K C_d) A_d e[k-1]``, same spectrum as ``A_d - K C_d A_d``.
* Take-off variant (``use_ultrasound=False``): without the ultrasound, z **and** zdot are
  undetectable (only their derivative zddot is measured; eigenvalue 1, double). The filter is
  designed on the 11 detectable states; the rows of K for z and zdot are zero (they are pure
  integrations of the corrected zddot, i.e. dead reckoning) and the ultrasound column is
  zero. The detectable part's error dynamics are stable; z, zdot errors drift (poles at 1).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg
from numpy.typing import NDArray

from mambo import paper
from mambo.design import _validate as v
from mambo.errors import ConfigError, DesignError
from mambo.vehicle.params import NOMINAL, VehicleParams

STATES: tuple[str, ...] = (
    "z", "phi", "theta", "xdot", "ydot", "zdot", "phidot", "thetadot", "psidot",
    "xddot", "yddot", "zddot", "b",
)
"""Filter state order (13)."""
MEASUREMENTS: tuple[str, ...] = ("z_us", "v_x", "v_y", "p", "q", "r", "a_x", "a_y", "a_z")
"""Measurement order (9), matching w_R as printed."""
INPUTS: tuple[str, ...] = ("dU_coll", "U_phi", "U_theta", "U_psi")
"""Input order of B_d."""
ZDDOT_ASSUMED_FROM: str = "yddot"
"""zddot gets the w_Q value printed for this state (our assumption)."""
_UNDETECTABLE_NO_US: tuple[str, ...] = ("z", "zdot")


@dataclass(frozen=True, eq=False)
class KalmanDesign:
    """Result of :func:`design_kalman` (steady-state gain K_inf of Sec. IV).

    Attributes
    ----------
    K : ndarray, shape (13, 9)
        Corrector gain (see module docstring for the form).
    A_d, B_d, C_d : ndarray
        Model (5): (13, 13), (13, 4), (9, 13).
    Q, R : ndarray
        diag(w_Q) mapped to the 13 states, diag(w_R).
    P_prior, P_post : ndarray
        Steady-state a-priori / a-posteriori error covariance (NaN rows/cols for
        undetectable states in the take-off variant).
    states, measurements, inputs : tuple of str
    error_poles : ndarray
        Eigenvalues of ``(I - K C_d) A_d``.
    undetectable : tuple of str
        States not estimated (take-off variant: ('z', 'zdot')).
    use_ultrasound : bool
    Ts : float
    """

    K: NDArray[np.float64]
    A_d: NDArray[np.float64]
    B_d: NDArray[np.float64]
    C_d: NDArray[np.float64]
    Q: NDArray[np.float64]
    R: NDArray[np.float64]
    P_prior: NDArray[np.float64]
    P_post: NDArray[np.float64]
    states: tuple[str, ...]
    measurements: tuple[str, ...]
    inputs: tuple[str, ...]
    error_poles: v.Eigenvalues
    undetectable: tuple[str, ...]
    use_ultrasound: bool
    Ts: float

    def __post_init__(self) -> None:
        for f in ("K", "A_d", "B_d", "C_d", "Q", "R", "P_prior", "P_post", "error_poles"):
            getattr(self, f).flags.writeable = False

    @property
    def spectral_radius(self) -> float:
        """max |error pole| over the whole filter (1.0 with undetectable states)."""
        return float(np.max(np.abs(self.error_poles)))

    @property
    def detectable_spectral_radius(self) -> float:
        """max |error pole| of the detectable part (< 1: stable)."""
        keep = [i for i, s in enumerate(self.states) if s not in self.undetectable]
        M = (np.eye(13) - self.K @ self.C_d) @ self.A_d
        return float(np.max(np.abs(np.linalg.eigvals(M[np.ix_(keep, keep)]))))

    def std(self, state: str) -> float:
        """Steady-state a-posteriori error standard deviation of ``state``."""
        i = self.states.index(state)
        return float(np.sqrt(self.P_post[i, i]))


def model(
    Ts: float = paper.T_s_i, params: VehicleParams = NOMINAL
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Discrete filter model (5): ``(A_d, B_d, C_d)`` for :data:`STATES`, :data:`INPUTS`, :data:`MEASUREMENTS`.

    Parameters
    ----------
    Ts : float
        Filter sample time (T_s^i).
    params : VehicleParams
        g, I_x, I_y, I_z are used.
    """
    Ts = v.sample_time(Ts, "Ts")
    if not isinstance(params, VehicleParams):
        raise ConfigError("params", f"must be a VehicleParams, got {type(params).__name__}")
    g, I_x, I_y, I_z = params.g, params.I_x, params.I_y, params.I_z
    ix = {s: i for i, s in enumerate(STATES)}
    A = np.eye(13)
    h = 0.5 * Ts * Ts
    A[ix["z"], ix["zdot"]] = Ts
    A[ix["z"], ix["zddot"]] = h
    A[ix["phi"], ix["phidot"]] = Ts
    A[ix["theta"], ix["thetadot"]] = Ts
    A[ix["xdot"], ix["xddot"]] = Ts
    A[ix["ydot"], ix["yddot"]] = Ts
    A[ix["zdot"], ix["zddot"]] = Ts
    B = np.zeros((13, 4))
    B[ix["phidot"], 1] = Ts / I_x
    B[ix["thetadot"], 2] = Ts / I_y
    B[ix["psidot"], 3] = Ts / I_z
    B[ix["phi"], 1] = h / I_x
    B[ix["theta"], 2] = h / I_y
    C = np.zeros((9, 13))
    C[0, ix["z"]] = 1.0
    C[1, ix["xdot"]] = 1.0
    C[2, ix["ydot"]] = 1.0
    C[3, ix["phidot"]] = 1.0
    C[3, ix["b"]] = 1.0
    C[4, ix["thetadot"]] = 1.0
    C[5, ix["psidot"]] = 1.0
    C[6, ix["xddot"]] = 1.0
    C[6, ix["theta"]] = -g
    C[7, ix["yddot"]] = 1.0
    C[7, ix["phi"]] = g
    C[8, ix["zddot"]] = 1.0
    return A, B, C


def process_weights(w_Q: object = paper.w_Q) -> tuple[float, ...]:
    """Map w_Q to the 13 states: 12 printed values (module docstring) or 13 explicit ones."""
    if isinstance(w_Q, (str, bytes)) or not hasattr(w_Q, "__len__"):
        raise ConfigError("w_Q", f"must be a sequence of 12 (paper) or 13 numbers, got {w_Q!r}")
    n = len(w_Q)
    if n not in (12, 13):
        raise ConfigError("w_Q", f"must have 12 (as printed) or 13 entries, got {n}")
    w = v.vector(w_Q, n, "w_Q")
    if n == 13:
        return w
    first = list(w[:11])  # z .. yddot
    return tuple(first + [first[STATES.index(ZDDOT_ASSUMED_FROM)], w[11]])


def design_kalman(
    w_Q: object = paper.w_Q,
    w_R: object = paper.w_R,
    Ts: float = paper.T_s_i,
    use_ultrasound: bool = True,
    params: VehicleParams = NOMINAL,
) -> KalmanDesign:
    """Steady-state Kalman gain K_inf of Sec. IV for model (5).

    Parameters
    ----------
    w_Q : sequence of float
        Process-noise variances: 12 values as printed in Sec. VI (mapped as in the module
        docstring) or 13 values, one per state of :data:`STATES`. All > 0.
    w_R : sequence of float
        9 measurement-noise variances, order :data:`MEASUREMENTS`. All > 0.
    Ts : float
        Filter sample time (T_s^i).
    use_ultrasound : bool
        ``False``: take-off variant ignoring the ultrasound (z, zdot then undetectable).
    params : VehicleParams
        Vehicle parameters of the model (g, inertias).

    Raises
    ------
    ConfigError
        Bad argument (named). DesignError: the DARE has no stabilizing solution.
    """
    q = process_weights(w_Q)
    r = v.vector(w_R, 9, "w_R")
    Ts = v.sample_time(Ts, "Ts")
    if not isinstance(use_ultrasound, bool):
        raise ConfigError("use_ultrasound", f"must be a bool, got {use_ultrasound!r}")
    A, B, C = model(Ts, params)
    Q = np.diag(q)
    R = np.diag(r)
    keep = list(range(13))
    meas = list(range(9))
    undetectable: tuple[str, ...] = ()
    if not use_ultrasound:
        meas = meas[1:]
        if not v.detectable(A, C[meas, :]):
            raise DesignError("kalman: expected z to be undetectable without ultrasound")
        undetectable = _UNDETECTABLE_NO_US
        keep = [i for i, s in enumerate(STATES) if s not in undetectable]
    Ar = A[np.ix_(keep, keep)]
    Cr = C[np.ix_(meas, keep)]
    Qr = Q[np.ix_(keep, keep)]
    Rr = R[np.ix_(meas, meas)]
    bad = v.detectable(Ar, Cr)
    if bad:
        raise DesignError(f"kalman: (A_d, C_d) not detectable, modes {bad}")
    try:
        P = scipy.linalg.solve_discrete_are(Ar.T, Cr.T, Qr, Rr)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise DesignError(f"kalman: DARE failed: {exc}") from exc
    S = Cr @ P @ Cr.T + Rr
    Kr = np.linalg.solve(S.T, (P @ Cr.T).T).T
    K = np.zeros((13, 9))
    K[np.ix_(keep, meas)] = Kr
    Pprior = np.full((13, 13), np.nan)
    Pprior[np.ix_(keep, keep)] = P
    Ppost = np.full((13, 13), np.nan)
    Ppost[np.ix_(keep, keep)] = (np.eye(len(keep)) - Kr @ Cr) @ P
    err = np.linalg.eigvals((np.eye(13) - K @ C) @ A)
    return KalmanDesign(
        K=K, A_d=A, B_d=B, C_d=C, Q=Q, R=R, P_prior=Pprior, P_post=Ppost,
        states=STATES, measurements=MEASUREMENTS, inputs=INPUTS, error_poles=err,
        undetectable=undetectable, use_ultrasound=use_ultrasound, Ts=Ts,
    )
