"""The LQR gains of the designs on :mod:`scipy.linalg` alone.

:func:`dlqr` and :func:`lqr` do the very operations python-control (0.10) does in
``control.dlqr`` / ``control.lqr`` with its ``scipy`` method (the one it takes without
slycot, as here): the gains are bit for bit those of control, and the paper reproduction
(``mambo-lab experiment paper --json``) is byte-identical. What they spare is the import:
``import control`` pulls in scipy.signal and scipy.stats, 1.2 s of CPU (1.5 s wall at load
2.7) of every station and emulator start, where scipy.linalg costs 0.3 s.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg
from numpy.typing import NDArray


def _matrices(*ms: object) -> list[NDArray[np.float64]]:
    return [np.array(m, ndmin=2, dtype=float) for m in ms]


def dlqr(A: object, B: object, Q: object, R: object) -> NDArray[np.float64]:
    """Discrete LQR gain ``K`` (u = -K x) of x[k+1] = A x[k] + B u[k] with weights Q, R.

    As ``control.dlqr(A, B, Q, R)[0]``: the stabilizing solution X of the discrete algebraic
    Riccati equation (cross term S = 0), then ``K = (B' X B + R)^-1 (B' X A + S')``.
    """
    a, b, q, r = _matrices(A, B, Q, R)
    s = np.zeros((q.shape[0], r.shape[1]))
    x = scipy.linalg.solve_discrete_are(a, b, q, r, e=None, s=s)
    return np.asarray(scipy.linalg.solve(b.T @ x @ b + r, b.T @ x @ a + s.T), dtype=float)


def lqr(A: object, B: object, Q: object, R: object) -> NDArray[np.float64]:
    """Continuous LQR gain ``K`` of dx/dt = A x + B u with weights Q, R.

    As ``control.lqr(A, B, Q, R)[0]``: the stabilizing solution X of the continuous algebraic
    Riccati equation, then ``K = R^-1 B' X``.
    """
    a, b, q, r = _matrices(A, B, Q, R)
    x = scipy.linalg.solve_continuous_are(a, b, q, r)
    return np.asarray(np.linalg.solve(r, b.T @ x), dtype=float)
