"""Tracking metrics of the paper experiment (Sec. VI), computed from sampled trajectories.

All metrics are computed per axis from ``t_from`` (default 25 s, the first step) on:

- IAE = integral |r - y| dt (m s), ISE = integral (r - y)^2 dt (m^2 s);
- overshoot (%) of the *first* step of the axis (x at 25 s, y at 30 s): the largest excursion
  beyond the new reference, in the direction of the step, before the axis' next step, in
  percent of the step size;
- settling time (s) of that step: time after the step until |y - r| stays within 5 % of the
  step size until the next step of the axis; ``None`` if it never settles;
- steady-state error (m): mean |r - y| over the last ``ss_window`` seconds of the run.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from mambo import paper


@dataclass(frozen=True, slots=True)
class AxisMetrics:
    """Tracking metrics of one axis."""

    iae: float
    """Integral of absolute error from t_from (m s)."""
    ise: float
    """Integral of squared error from t_from (m^2 s)."""
    overshoot_pct: float
    """Overshoot of the first step (% of step size); 0 if none."""
    settling_s: float | None
    """5 % settling time of the first step (s), None if it does not settle."""
    ss_error: float
    """Mean |r - y| over the final window (m)."""


def _steps(t: np.ndarray, r: np.ndarray, t_from: float) -> list[int]:
    idx = np.nonzero(np.abs(np.diff(r)) > 1e-9)[0] + 1
    return [int(i) for i in idx if t[i] >= t_from - 1e-9]


FIRST_STEP = paper.SCENARIO_STEPS[1][0]
"""Time of the first reference step of Sec. VI (25 s): metrics start here."""


def axis_metrics(t: ArrayLike, y: ArrayLike, r: ArrayLike, *, t_from: float = FIRST_STEP,
                 band: float = 0.05, ss_window: float = 3.0) -> AxisMetrics:
    """Metrics of one axis; ``t``, ``y``, ``r`` are equally long 1-D sequences."""
    t = np.asarray(t, float)
    y = np.asarray(y, float)
    r = np.asarray(r, float)
    if not (t.shape == y.shape == r.shape) or t.ndim != 1 or len(t) < 2:
        raise ValueError("t, y, r must be 1-D sequences of equal length >= 2")
    m = t >= t_from
    e = r - y
    dt = np.diff(t, append=t[-1])
    iae = float(np.sum(np.abs(e[m]) * dt[m]))
    ise = float(np.sum(e[m] ** 2 * dt[m]))
    steps = _steps(t, r, t_from)
    overshoot, settling = 0.0, None
    if steps:
        i0 = steps[0]
        i1 = steps[1] if len(steps) > 1 else len(t)
        size = r[i0] - r[i0 - 1]
        seg_y, seg_r = y[i0:i1], r[i0:i1]
        beyond = (seg_y - seg_r) * np.sign(size)
        overshoot = float(max(0.0, np.max(beyond)) / abs(size) * 100.0)
        outside = np.nonzero(np.abs(seg_y - seg_r) > band * abs(size))[0]
        if len(outside) == 0:
            settling = 0.0
        elif outside[-1] < len(seg_y) - 1:
            settling = float(t[i0 + outside[-1] + 1] - t[i0])
    w = t >= t[-1] - ss_window
    ss = float(np.mean(np.abs(e[w])))
    return AxisMetrics(iae, ise, overshoot, settling, ss)
