"""Input validation shared by the design modules (thin layer over numpy).

Every check raises :class:`mambo.errors.ConfigError` naming the offending argument, or
:class:`mambo.errors.DesignError` for a pair that cannot be stabilized.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TypeAlias

import numpy as np
from numpy.typing import NDArray

from mambo.errors import ConfigError, DesignError

Eigenvalues: TypeAlias = NDArray[np.inexact]
"""What :func:`numpy.linalg.eigvals` returns: float64 when every eigenvalue is real, else
complex128."""

_SYM_TOL = 1e-9


def sample_time(Ts: object, name: str = "Ts") -> float:
    """Validate a sample time: finite float > 0."""
    if isinstance(Ts, bool) or not isinstance(Ts, (int, float, np.floating)):
        raise ConfigError(name, f"must be a number (s), got {Ts!r}")
    Ts = float(Ts)
    if not math.isfinite(Ts) or Ts <= 0:
        raise ConfigError(name, f"must be finite and > 0 (s), got {Ts!r}")
    return Ts


def positive_float(v: object, name: str) -> float:
    """Validate a finite float > 0."""
    if isinstance(v, bool) or not isinstance(v, (int, float, np.floating)):
        raise ConfigError(name, f"must be a number, got {v!r}")
    v = float(v)
    if not math.isfinite(v) or v <= 0:
        raise ConfigError(name, f"must be finite and > 0, got {v!r}")
    return v


def weight(W: object, n: int, name: str, *, definite: bool) -> NDArray[np.float64]:
    """Validate an LQR/Kalman weight and return it as an ``n x n`` float matrix.

    Parameters
    ----------
    W
        Either the diagonal (sequence of ``n`` numbers, as printed in Sec. VI of the paper)
        or a full ``n x n`` matrix.
    n
        Required dimension.
    name
        Argument name used in error messages.
    definite
        ``True``: W must be symmetric positive definite (R matrices); ``False``: symmetric
        positive semidefinite (Q matrices).
    """
    try:
        arr: NDArray[np.float64] = np.array(W, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ConfigError(name, f"must be numeric, got {W!r}") from exc
    if arr.ndim == 1:
        if arr.shape[0] != n:
            raise ConfigError(name, f"diagonal must have {n} entries, got {arr.shape[0]}")
        arr = np.diag(arr)
    elif arr.ndim != 2 or arr.shape != (n, n):
        raise ConfigError(name, f"must be a length-{n} diagonal or a {n}x{n} matrix, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ConfigError(name, "must be finite")
    scale = max(1.0, float(np.max(np.abs(arr))))
    if not np.allclose(arr, arr.T, atol=_SYM_TOL * scale, rtol=0.0):
        raise ConfigError(name, "must be symmetric")
    arr = 0.5 * (arr + arr.T)
    eig = np.linalg.eigvalsh(arr)
    if definite:
        if eig.min() <= 0:
            raise ConfigError(name, f"must be positive definite (min eigenvalue {eig.min():.3g})")
    elif eig.min() < -_SYM_TOL * scale:
        raise ConfigError(name, f"must be positive semidefinite (min eigenvalue {eig.min():.3g})")
    return arr


def vector(v: object, n: int, name: str, *, positive: bool = True) -> tuple[float, ...]:
    """Validate a length-``n`` vector of finite (optionally > 0) numbers."""
    if isinstance(v, (str, bytes)) or not isinstance(v, Sequence | np.ndarray):
        raise ConfigError(name, f"must be a sequence of {n} numbers, got {v!r}")
    try:
        out = tuple(float(x) for x in v)
    except (TypeError, ValueError) as exc:
        raise ConfigError(name, f"must be numeric, got {v!r}") from exc
    if len(out) != n:
        raise ConfigError(name, f"must have {n} entries, got {len(out)}")
    for i, x in enumerate(out):
        if not math.isfinite(x) or (positive and x <= 0):
            raise ConfigError(name, f"entry {i} must be finite{' and > 0' if positive else ''}, got {x!r}")
    return out


def stabilizable(
    A: NDArray[np.float64], B: NDArray[np.float64], *, discrete: bool, what: str
) -> None:
    """PBH test: raise DesignError if an unstable mode of ``A`` is not controllable by ``B``."""
    n = A.shape[0]
    for lam in np.linalg.eigvals(A):
        unstable = abs(lam) >= 1 - 1e-12 if discrete else lam.real >= -1e-12
        if not unstable:
            continue
        M = np.hstack([lam * np.eye(n) - A, B.astype(complex)])
        if np.linalg.matrix_rank(M, tol=1e-9 * max(1.0, float(np.linalg.norm(M)))) < n:
            raise DesignError(f"{what}: pair (A, B) is not stabilizable (mode {lam:.6g} uncontrollable)")


def detectable(
    A: NDArray[np.float64], C: NDArray[np.float64], *, discrete: bool = True
) -> list[complex]:
    """PBH test; return the list of unstable modes of ``A`` not observable through ``C``."""
    n = A.shape[0]
    bad: list[complex] = []
    for lam in np.linalg.eigvals(A):
        unstable = abs(lam) >= 1 - 1e-12 if discrete else lam.real >= -1e-12
        if not unstable:
            continue
        M = np.vstack([lam * np.eye(n) - A, C.astype(complex)])
        if np.linalg.matrix_rank(M, tol=1e-9 * max(1.0, float(np.linalg.norm(M)))) < n:
            bad.append(complex(lam))
    return bad
