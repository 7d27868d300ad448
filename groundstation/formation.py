"""Fleet coordination (pure core): formations, minimum-jerk transitions, the separation guard.

A :class:`FleetScenario` is a list of timed formation steps (``grid -> circle -> line ->
grid``). :func:`plan` turns it into a :class:`FleetPlan` for ``n`` drones starting at known
positions:

1. each step's formation gives ``n`` slots (:func:`grid`, :func:`circle`, :func:`line`);
2. drones are assigned to slots by minimising the sum of squared distances from where each
   drone is (``scipy.optimize.linear_sum_assignment``);
3. every drone moves from its slot to its next one on a straight line with the *same*
   minimum-jerk time law ``s(t) = 10 u^3 - 15 u^4 + 6 u^5``, ``u = (t - t_k) / T_k``
   (rest to rest), with ``T_k`` the shortest duration that keeps every drone's peak speed
   ``15/8 d / T`` <= ``v_max`` and peak acceleration ``10/sqrt(3) d / T^2`` <= ``a_max``
   (``a_max`` defaults to a fraction of ``g tan(tilt_max)``, the acceleration the outer
   loop's tilt limit allows).

Steps 2 and 3 together are the CAPT scheme (Turpin, Michael, Kumar, "CAPT: Concurrent
assignment and planning of trajectories for multiple robots", IJRR 2014): with the
minimum-sum-of-squares assignment and synchronised straight-line motions, two drones whose
starts and goals are at least ``2 sqrt(2) R`` apart never come closer than ``2 R``.
:func:`check_plan` does not rely on that: since all drones of a transition share ``s(t)``,
the difference of two drones' positions is affine in ``s``, and its minimum over ``[0, 1]``
is computed exactly for every pair.

The separation guard: :func:`check_plan` refuses a plan, :func:`check_goto` a go-to, that
brings two drones within ``min_separation``; :class:`SeparationMonitor` flags measured
positions that are too close (the station then holds both drones).

Pure: no I/O, no clock; arrays in, arrays out. Units: m, s.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from enum import StrEnum
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from groundstation.references import Scenario
from mambo import paper
from mambo.errors import ConfigError

Array = npt.NDArray[np.float64]

_PEAK_V = 15.0 / 8.0
"""Peak speed of a rest-to-rest minimum-jerk move of length d in time T: 15/8 d / T."""
_PEAK_A = 10.0 / math.sqrt(3.0)
"""Peak acceleration of the same move: 10 / sqrt(3) d / T^2."""
MAX_FILE_BYTES = 1_000_000
"""Fleet scenario files larger than this (1 MB) are refused."""


class Shape(StrEnum):
    """Formations a fleet scenario step can name."""

    GRID = "grid"
    CIRCLE = "circle"
    LINE = "line"


# ============================================================================================
# formations
# ============================================================================================


def grid(n: int, spacing: float, center: tuple[float, float] = (0.0, 0.0)) -> Array:
    """``n`` slots (n, 2) on a square-ish grid of ``ceil(sqrt(n))`` columns, ``spacing``
    m apart, centred on ``center``; row-major from the lowest (x, y)."""
    _check_n(n)
    cols = math.ceil(math.sqrt(n))
    rows = math.ceil(n / cols)
    i = np.arange(n)
    xy = np.stack([(i % cols) - (cols - 1) / 2.0, (i // cols) - (rows - 1) / 2.0], axis=1)
    return np.asarray(xy * spacing + np.asarray(center, dtype=float), dtype=float)


def circle(n: int, radius: float, center: tuple[float, float] = (0.0, 0.0)) -> Array:
    """``n`` slots (n, 2) evenly spaced on a circle of ``radius`` m (the first at angle 0)."""
    _check_n(n)
    a = 2.0 * math.pi * np.arange(n) / n
    return np.asarray(np.stack([np.cos(a), np.sin(a)], axis=1) * radius
                      + np.asarray(center, dtype=float), dtype=float)


def line(n: int, spacing: float, center: tuple[float, float] = (0.0, 0.0),
         heading: float = 0.0, rows: int = 1) -> Array:
    """``n`` slots (n, 2) on ``rows`` parallel lines (ranks) through ``center`` at ``heading``
    rad from the x axis, ``spacing`` m apart along and across."""
    _check_n(n)
    if type(rows) is not int or rows < 1:
        raise ConfigError("rows", f"must be an int >= 1, got {rows!r}")
    per = math.ceil(n / rows)
    i = np.arange(n)
    along = ((i % per) - (per - 1) / 2.0) * spacing
    across = ((i // per) - (math.ceil(n / per) - 1) / 2.0) * spacing
    d = np.array([math.cos(heading), math.sin(heading)])
    nrm = np.array([-d[1], d[0]])
    return np.asarray(along[:, None] * d[None, :] + across[:, None] * nrm[None, :]
                      + np.asarray(center, dtype=float), dtype=float)


def _check_n(n: int) -> None:
    if type(n) is not int or n < 1:
        raise ConfigError("fleet.n", f"must be an int >= 1, got {n!r}")


# ============================================================================================
# limits and the minimum-jerk law
# ============================================================================================


@dataclass(frozen=True, slots=True)
class Limits:
    """Motion limits of a formation transition."""

    v_max: float = 0.5
    """Peak horizontal speed of any drone (m/s)."""
    a_max: float = 0.5 * paper.g * math.tan(0.1)
    """Peak acceleration of any drone (m/s^2): by default half of what the station's default
    tilt limit (0.1 rad) can produce, ``g tan(tilt_max)``, so the outer loop keeps headroom to
    reject disturbances while it tracks."""

    def __post_init__(self) -> None:
        for name in ("v_max", "a_max"):
            v = getattr(self, name)
            if not (isinstance(v, float | int) and math.isfinite(v) and v > 0):
                raise ConfigError(f"limits.{name}", f"must be a finite number > 0, got {v!r}")

    @classmethod
    def from_tilt(cls, tilt_max: float, v_max: float = 0.5, fraction: float = 0.5) -> Limits:
        """Limits whose acceleration is ``fraction`` of what ``tilt_max`` (rad) allows."""
        return cls(v_max=v_max, a_max=fraction * paper.g * math.tan(tilt_max))


def min_jerk_duration(distance: float | Array, limits: Limits) -> float:
    """Shortest duration (s) of a rest-to-rest minimum-jerk move of ``distance`` m (or of
    several moves sharing one duration: the largest governs) within ``limits``."""
    d = float(np.max(np.abs(distance))) if np.size(distance) else 0.0
    if d == 0.0:
        return 0.0
    return max(_PEAK_V * d / limits.v_max, math.sqrt(_PEAK_A * d / limits.a_max))


def min_jerk_s(u: float | Array) -> Array:
    """Minimum-jerk time law ``s(u) = 10 u^3 - 15 u^4 + 6 u^5`` on ``u`` clipped to [0, 1]."""
    u = np.clip(np.asarray(u, dtype=float), 0.0, 1.0)
    return np.asarray(u**3 * (10.0 + u * (-15.0 + 6.0 * u)), dtype=float)


def min_jerk_ds(u: float | Array) -> Array:
    """``ds/du = 30 u^2 (1 - u)^2`` (0 outside [0, 1])."""
    u = np.asarray(u, dtype=float)
    inside = (u > 0.0) & (u < 1.0)
    return np.where(inside, 30.0 * u**2 * (1.0 - u) ** 2, 0.0)


# ============================================================================================
# fleet scenarios
# ============================================================================================


@dataclass(frozen=True, slots=True)
class Step:
    """One timed formation of a fleet scenario."""

    t: float
    """Time (s from the scenario start) at which the fleet starts moving to this formation."""
    shape: Shape
    spacing: float = 0.8
    """Slot spacing of a grid or a line (m)."""
    radius: float = 1.5
    """Radius of a circle (m)."""
    center: tuple[float, float] = (0.0, 0.0)
    """Centre of the formation (m)."""
    heading: float = 0.0
    """Direction of a line (rad from the x axis)."""
    rows: int = 1
    """Ranks of a line (a line of 100 drones in 4 ranks of 25)."""
    z: float = paper.z_r
    """Altitude of every slot (m)."""

    def slots(self, n: int) -> Array:
        """The (n, 3) slot positions of this formation for ``n`` drones."""
        if self.shape is Shape.GRID:
            xy = grid(n, self.spacing, self.center)
        elif self.shape is Shape.CIRCLE:
            xy = circle(n, self.radius, self.center)
        else:
            xy = line(n, self.spacing, self.center, self.heading, self.rows)
        return np.column_stack([xy, np.full(n, self.z)])


@dataclass(frozen=True, slots=True)
class FleetScenario:
    """Timed formation steps; the first at t = 0."""

    steps: tuple[Step, ...]
    name: str = ""

    def __post_init__(self) -> None:
        if not self.steps:
            raise ConfigError("fleet_scenario", "needs at least one step")
        ts = [s.t for s in self.steps]
        if ts[0] != 0.0 or any(b <= a for a, b in zip(ts, ts[1:], strict=False)):
            raise ConfigError("fleet_scenario.step.t",
                              f"times must start at 0 and increase strictly, got {ts}")

    @classmethod
    def tour(cls, spacing: float = 0.8, radius: float = 1.5, z: float = paper.z_r,
             dwell: float = 12.0, rows: int = 1, line_spacing: float | None = None) -> FleetScenario:
        """The formation tour: grid -> circle -> line (``rows`` ranks, ``line_spacing``
        apart, default ``spacing``) -> grid, ``dwell`` s apart."""
        ls = spacing if line_spacing is None else line_spacing
        return cls((Step(0.0, Shape.GRID, spacing=spacing, z=z),
                    Step(dwell, Shape.CIRCLE, radius=radius, z=z),
                    Step(2 * dwell, Shape.LINE, spacing=ls, rows=rows, z=z),
                    Step(3 * dwell, Shape.GRID, spacing=spacing, z=z)), name="tour")

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any], name: str = "") -> FleetScenario:
        """From a parsed TOML table::

            spacing = 0.8        # defaults for every step (optional)
            radius = 1.5
            z = 1.0
            [[step]]
            t = 0
            formation = "grid"
            [[step]]
            t = 12
            formation = "circle"
            radius = 2.0         # per-step override
        """
        allowed_top = {"name", "spacing", "radius", "z", "center", "rows", "step"}
        allowed_step = {"t", "formation", "spacing", "radius", "z", "center", "heading", "rows"}
        for k in data:
            if k not in allowed_top:
                raise ConfigError(k, f"unknown key (expected one of {sorted(allowed_top)})")
        defaults = {k: data[k] for k in ("spacing", "radius", "z", "center", "rows") if k in data}
        raw = data.get("step")
        if not isinstance(raw, list) or not raw:
            raise ConfigError("step", "needs at least one [[step]] table")
        steps = []
        for i, s in enumerate(raw):
            key = f"step[{i}]"
            if not isinstance(s, Mapping):
                raise ConfigError(key, "must be a table")
            for k in s:
                if k not in allowed_step:
                    raise ConfigError(f"{key}.{k}",
                                      f"unknown key (expected one of {sorted(allowed_step)})")
            merged = {**defaults, **s}
            shape = merged.get("formation")
            if shape not in set(Shape):
                raise ConfigError(f"{key}.formation",
                                  f"must be one of {[s.value for s in Shape]}, got {shape!r}")
            center = merged.get("center", (0.0, 0.0))
            if not (isinstance(center, Sequence) and len(center) == 2):
                raise ConfigError(f"{key}.center", f"must be [x, y], got {center!r}")
            spacing = _positive(merged.get("spacing", 0.8), f"{key}.spacing")
            radius = _positive(merged.get("radius", 1.5), f"{key}.radius")
            steps.append(Step(
                t=_number(merged.get("t"), f"{key}.t"), shape=Shape(shape),
                spacing=spacing, radius=radius,
                center=(_number(center[0], f"{key}.center"), _number(center[1], f"{key}.center")),
                heading=_number(merged.get("heading", 0.0), f"{key}.heading"),
                rows=_count(merged.get("rows", 1), f"{key}.rows"),
                z=_number(merged.get("z", paper.z_r), f"{key}.z"),
            ))
        nm = data.get("name", name)
        return cls(tuple(steps), name=str(nm))

    @classmethod
    def from_file(cls, path: str | Path) -> FleetScenario:
        p = Path(path)
        try:
            if p.stat().st_size > MAX_FILE_BYTES:
                raise ConfigError(str(p), f"larger than {MAX_FILE_BYTES} bytes")
            data = tomllib.loads(p.read_text(encoding="utf-8"))
        except OSError as e:
            raise ConfigError(str(p), f"cannot read: {e.strerror or e}") from None
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
            raise ConfigError(str(p), f"not valid TOML: {e}") from None
        return cls.from_mapping(data, name=p.stem)


def _number(v: object, key: str) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(float(v)):
        raise ConfigError(key, f"must be a finite number, got {v!r}")
    return float(v)


def _count(v: object, key: str) -> int:
    if type(v) is not int or v < 1:
        raise ConfigError(key, f"must be an int >= 1, got {v!r}")
    return v


def _positive(v: object, key: str) -> float:
    f = _number(v, key)
    if f <= 0:
        raise ConfigError(key, f"must be > 0, got {v!r}")
    return f


# ============================================================================================
# plans
# ============================================================================================


@dataclass(frozen=True, slots=True)
class Transition:
    """All drones move from ``start`` to ``goal`` with one minimum-jerk law over
    ``[t0, t0 + duration]``."""

    t0: float
    duration: float
    start: Array = field(repr=False)
    """(n, 3) start positions (m)."""
    goal: Array = field(repr=False)
    """(n, 3) goal positions (m)."""

    def s(self, t: float) -> float:
        if self.duration <= 0.0:
            return 1.0 if t >= self.t0 else 0.0
        return float(min_jerk_s((t - self.t0) / self.duration))


@dataclass(frozen=True, slots=True)
class FleetPlan:
    """Per-drone reference trajectories of a fleet scenario (from :func:`plan`)."""

    transitions: tuple[Transition, ...]
    order: tuple[tuple[int, ...], ...]
    """``order[k][i]``: the slot of step k that drone i flies to."""
    limits: Limits

    @property
    def n(self) -> int:
        return int(self.transitions[0].start.shape[0])

    @property
    def end(self) -> float:
        """Time (s) at which the last transition ends."""
        last = self.transitions[-1]
        return last.t0 + last.duration

    def _transition(self, t: float) -> Transition:
        cur = self.transitions[0]
        for tr in self.transitions:
            if tr.t0 <= t:
                cur = tr
            else:
                break
        return cur

    def at(self, t: float) -> Array:
        """(n, 3) references (m) at ``t`` s from the scenario start (before the start: the
        starting positions; after the end: the last formation)."""
        tr = self._transition(t)
        s = tr.s(t)
        return np.asarray(tr.start + s * (tr.goal - tr.start), dtype=float)

    def velocity(self, t: float) -> Array:
        """(n, 3) reference velocities (m/s) at ``t``."""
        tr = self._transition(t)
        if tr.duration <= 0.0:
            return np.zeros_like(tr.start)
        ds = float(min_jerk_ds((t - tr.t0) / tr.duration)) / tr.duration
        return np.asarray(ds * (tr.goal - tr.start), dtype=float)


def plan(scenario: FleetScenario, start: npt.ArrayLike, limits: Limits | None = None) -> FleetPlan:
    """The plan of ``scenario`` for drones at ``start`` (n, 3) (m).

    Raises :class:`ConfigError` naming the step when a transition cannot be flown within
    ``limits`` before the next step begins.
    """
    lim = limits or Limits()
    from scipy.optimize import linear_sum_assignment

    pos = np.array(start, dtype=float)
    if pos.ndim != 2 or pos.shape[1] != 3 or pos.shape[0] < 1:
        raise ConfigError("start", f"must be an (n, 3) array of positions, got {pos.shape}")
    n = pos.shape[0]
    transitions: list[Transition] = []
    order: list[tuple[int, ...]] = []
    steps = scenario.steps
    for k, step in enumerate(steps):
        slots = step.slots(n)
        cost = ((pos[:, None, :] - slots[None, :, :]) ** 2).sum(axis=2)
        rows, cols = linear_sum_assignment(cost)
        assign = np.empty(n, dtype=int)
        assign[rows] = cols
        goal = slots[assign]
        dist = np.linalg.norm(goal - pos, axis=1)
        duration = min_jerk_duration(dist, lim)
        if k + 1 < len(steps) and step.t + duration > steps[k + 1].t + 1e-9:
            raise ConfigError(
                f"step[{k}]",
                f"the move to the {step.shape} needs {duration:.1f} s within the limits "
                f"(v_max {lim.v_max} m/s, a_max {lim.a_max:.2f} m/s^2) but step[{k + 1}] "
                f"starts {steps[k + 1].t - step.t:.1f} s later")
        transitions.append(Transition(step.t, duration, pos.copy(), goal.copy()))
        order.append(tuple(int(a) for a in assign))
        pos = goal
    return FleetPlan(tuple(transitions), tuple(order), lim)


# ============================================================================================
# the separation guard
# ============================================================================================


@dataclass(frozen=True, slots=True)
class Conflict:
    """Two drones closer than the separation."""

    i: int
    j: int
    distance: float
    """Closest distance (m)."""
    t: float
    """When (s: scenario time for a plan, the go-to's elapsed time for a go-to)."""

    def describe(self, ids: Sequence[str] | None = None) -> str:
        a, b = (ids[self.i], ids[self.j]) if ids is not None else (self.i, self.j)
        return f"{a} and {b} come within {self.distance:.2f} m at t = {self.t:.1f} s"


def _closest_on_affine(a: Array, b: Array) -> tuple[Array, Array]:
    """For differences ``d(s) = a + s (b - a)``, s in [0, 1] (arrays (..., 3)): the minimum
    norm and the s at which it occurs."""
    w = b - a
    ww = (w * w).sum(axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        s = np.where(ww > 0, -(a * w).sum(axis=-1) / np.where(ww > 0, ww, 1.0), 0.0)
    s = np.clip(s, 0.0, 1.0)
    d = np.linalg.norm(a + s[..., None] * w, axis=-1)
    return d, s


def check_plan(fp: FleetPlan, min_separation: float) -> list[Conflict]:
    """Every pair of drones that comes within ``min_separation`` (m) in ``fp``: the
    closest approach per pair, exact (the differences are affine in the shared s). Sorted
    by distance, closest first. Empty when the plan is safe."""
    n = fp.n
    iu, ju = np.triu_indices(n, k=1)
    best: dict[tuple[int, int], Conflict] = {}
    for tr in fp.transitions:
        a = tr.start[iu] - tr.start[ju]
        b = tr.goal[iu] - tr.goal[ju]
        d, s = _closest_on_affine(a, b)
        for m in np.flatnonzero(d < min_separation):
            key = (int(iu[m]), int(ju[m]))
            # the time at which the shared law reaches s (bisection on the monotone law)
            t = tr.t0 + _u_of_s(float(s[m])) * tr.duration
            c = Conflict(key[0], key[1], float(d[m]), t)
            if key not in best or c.distance < best[key].distance:
                best[key] = c
    return sorted(best.values(), key=lambda c: c.distance)


def _u_of_s(s: float) -> float:
    lo, hi = 0.0, 1.0
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        if float(min_jerk_s(mid)) < s:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def check_goto(refs: npt.ArrayLike, goals: npt.ArrayLike, drone: int, target: npt.ArrayLike,
               min_separation: float) -> list[Conflict]:
    """Would sending drone ``drone`` from its reference to ``target`` (m) bring it within
    ``min_separation`` of another drone? ``refs`` (n, 3): every drone's current reference;
    ``goals`` (n, 3): where each is going (its own reference when it holds). The others'
    moves are taken as straight lines from ref to goal at any relative timing: the check is
    the segment-to-segment distance, conservative. Closest first; empty when safe."""
    r = np.asarray(refs, dtype=float)
    g = np.asarray(goals, dtype=float)
    p0, p1 = r[drone], np.asarray(target, dtype=float)
    out = []
    for j in range(r.shape[0]):
        if j == drone:
            continue
        d = segment_distance(p0, p1, r[j], g[j])
        if d < min_separation:
            out.append(Conflict(drone, j, d, 0.0))
    return sorted(out, key=lambda c: c.distance)


def path_distance(a: Sequence[Sequence[float]], b: Sequence[Sequence[float]]) -> float:
    """Closest distance (m) between two polylines given by their corner points (one point:
    a degenerate polyline), at any relative timing."""
    pa = [np.asarray(p, dtype=float) for p in a]
    pb = [np.asarray(p, dtype=float) for p in b]
    sa = list(zip(pa, pa[1:], strict=False)) or [(pa[0], pa[0])]
    sb = list(zip(pb, pb[1:], strict=False)) or [(pb[0], pb[0])]
    return min(segment_distance(p0, p1, q0, q1) for p0, p1 in sa for q0, q1 in sb)


def segment_distance(p0: Array, p1: Array, q0: Array, q1: Array) -> float:
    """Closest distance (m) between segments [p0, p1] and [q0, q1] in 3-D."""
    u, v, w = p1 - p0, q1 - q0, p0 - q0
    a, b, c, d, e = u @ u, u @ v, v @ v, u @ w, v @ w
    den = a * c - b * b
    candidates = []
    if den > 1e-12:
        s = float(np.clip((b * e - c * d) / den, 0.0, 1.0))
        t = float(np.clip((a * e - b * d) / den if c > 0 else 0.0, 0.0, 1.0))
        candidates.append(np.linalg.norm(w + s * u - t * v))
    # endpoints against the other segment
    for pt, q, qv in ((p0, q0, v), (p1, q0, v)):
        tt = float(np.clip(((pt - q) @ qv) / (qv @ qv), 0.0, 1.0)) if qv @ qv > 0 else 0.0
        candidates.append(np.linalg.norm(pt - (q + tt * qv)))
    for qt in (q0, q1):
        ss = float(np.clip(((qt - p0) @ u) / a, 0.0, 1.0)) if a > 0 else 0.0
        candidates.append(np.linalg.norm(qt - (p0 + ss * u)))
    return float(min(candidates))


class SeparationMonitor:
    """Measured-position guard: ``step(positions, valid)`` returns the indices of drones that
    are closer than ``min_separation`` to another (valid) drone; a pair stays flagged until
    it is ``min_separation + hysteresis`` apart. Pure state; O(n^2) numpy per call (100
    drones: ~0.1 ms)."""

    __slots__ = ("min_separation", "hysteresis", "_flagged")

    def __init__(self, min_separation: float, hysteresis: float = 0.1) -> None:
        if not (math.isfinite(min_separation) and min_separation > 0):
            raise ConfigError("min_separation", f"must be > 0 m, got {min_separation!r}")
        self.min_separation = float(min_separation)
        self.hysteresis = float(hysteresis)
        self._flagged: set[tuple[int, int]] = set()

    def step(self, positions: npt.ArrayLike, valid: npt.ArrayLike | None = None,
             velocities: npt.ArrayLike | None = None, horizon: float = 0.0) -> set[int]:
        """Flag the pairs closer than ``min_separation`` now or, with ``velocities`` (n, 3)
        (m/s), at any time within ``horizon`` s on a straight-line extrapolation (so that two
        drones closing fast are held while they can still stop)."""
        p = np.asarray(positions, dtype=float)
        n = p.shape[0]
        ok = np.ones(n, dtype=bool) if valid is None else np.asarray(valid, dtype=bool)
        dp = p[:, None, :] - p[None, :, :]
        d = np.linalg.norm(dp, axis=2)
        if velocities is not None and horizon > 0.0:
            v = np.asarray(velocities, dtype=float)
            dv = (v[:, None, :] - v[None, :, :]) * horizon
            closest, _ = _closest_on_affine(dp, dp + dv)
            d = np.minimum(d, closest)
        both = ok[:, None] & ok[None, :]
        iu, ju = np.triu_indices(n, k=1)
        close = both[iu, ju] & (d[iu, ju] < self.min_separation)
        release = d[iu, ju] > self.min_separation + self.hysteresis
        flagged = {(int(iu[m]), int(ju[m])) for m in np.flatnonzero(close)}
        for pair in self._flagged:
            i, j = pair
            m = i * n - i * (i + 1) // 2 + (j - i - 1)  # index of (i, j) in triu order
            if not (both[i, j] and release[m]):
                flagged.add(pair)
        self._flagged = flagged
        return {k for pair in flagged for k in pair}

    def step_paths(self, paths: npt.ArrayLike, valid: npt.ArrayLike | None = None) -> set[int]:
        """Flag the pairs whose predicted paths come closer than ``min_separation``.

        ``paths`` (n, k, 3), m: every drone's predicted position at the same k instants from
        now (``paths[:, 0]`` is where each is measured now), taken as straight between the
        instants: the closest approach of two drones is exact for such paths. Pairs whose
        bounding boxes are ``min_separation + hysteresis`` apart are not compared instant by
        instant (most pairs of a fleet); a flagged pair is released, as in :meth:`step`,
        once it is ``min_separation + hysteresis`` apart. 100 drones, k = 11: ~0.1 ms."""
        p = np.asarray(paths, dtype=float)
        n = p.shape[0]
        ok = np.ones(n, dtype=bool) if valid is None else np.asarray(valid, dtype=bool)
        far = self.min_separation + self.hysteresis
        lo, hi = p.min(axis=1), p.max(axis=1)
        # squared distance of the bounding boxes, axis by axis, gap2 = (g_0^2 + g_1^2) + g_2^2:
        # the first axis for every pair, the others only for the pairs whose first-axis gap is
        # below `far` (a pair at g_0 >= far has g_0^2 >= far^2, rounding being monotone, and
        # gap2 >= g_0^2: never near; most pairs of a fleet), the same floats for the rest
        def axis_gap(ax: int, i: Any = slice(None), j: Any = slice(None)) -> Any:
            lo_a, hi_a = lo[:, ax], hi[:, ax]
            if isinstance(i, slice):
                gap = np.maximum(lo_a[None, :] - hi_a[:, None], lo_a[:, None] - hi_a[None, :])
            else:
                gap = np.maximum(lo_a[j] - hi_a[i], lo_a[i] - hi_a[j])
            np.maximum(gap, 0.0, out=gap)
            return gap

        g0 = axis_gap(0)
        ci, cj = np.nonzero(g0 < far)  # row-major: the order of np.nonzero(np.triu(near, k=1))
        keep = (ci < cj) & ok[ci] & ok[cj]
        ci, cj = ci[keep], cj[keep]
        gap2 = g0[ci, cj] * g0[ci, cj]
        for ax in range(1, p.shape[2]):
            g = axis_gap(ax, ci, cj)
            gap2 += g * g
        m = gap2 < far * far
        iu, ju = ci[m], cj[m]  # the valid pairs i < j whose boxes are nearer than far
        d = np.full(len(iu), np.inf)
        if len(iu):
            rel = p[iu] - p[ju]  # (m, k, 3)
            if p.shape[1] > 1:
                seg, _ = _closest_on_affine(rel[:, :-1], rel[:, 1:])
                d = seg.min(axis=1)
            else:
                d = np.linalg.norm(rel[:, 0], axis=1)
        dist = {(int(a), int(b)): float(x) for a, b, x in zip(iu, ju, d, strict=True)}
        flagged = {pair for pair, x in dist.items() if x < self.min_separation}
        for pair in self._flagged:
            if ok[pair[0]] and ok[pair[1]] and dist.get(pair, math.inf) <= far:
                flagged.add(pair)
        self._flagged = flagged
        return {k for pair in flagged for k in pair}

    def distance(self, paths: npt.ArrayLike, i: int, j: int) -> float:
        """Closest predicted approach (m) of drones ``i`` and ``j`` on ``paths`` (as in
        :meth:`step_paths`)."""
        p = np.asarray(paths, dtype=float)
        rel = p[i] - p[j]
        if len(rel) < 2:
            return float(np.linalg.norm(rel[0]))
        seg, _ = _closest_on_affine(rel[:-1], rel[1:])
        return float(seg.min())

    @property
    def pairs(self) -> frozenset[tuple[int, int]]:
        """The pairs flagged by the last :meth:`step` or :meth:`step_paths`."""
        return frozenset(self._flagged)


# ============================================================================================
# per-drone scenarios of a plan (the station's formation command)
# ============================================================================================


def plan_points(start: npt.ArrayLike, goals: npt.ArrayLike, limits: Limits | None = None) -> FleetPlan:
    """A one-transition plan taking drone ``i`` from ``start[i]`` to ``goals[i]`` ((n, 3), m)
    with the shared minimum-jerk law (no assignment: each drone to its own point)."""
    lim = limits or Limits()
    a = np.array(start, dtype=float)
    b = np.array(goals, dtype=float)
    if a.ndim != 2 or a.shape[1] != 3 or a.shape[0] < 1 or b.shape != a.shape:
        raise ConfigError("points", f"need one (x, y, z) per drone: got {b.shape} for {a.shape[0]} drones")
    if not np.all(np.isfinite(b)):
        raise ConfigError("points", "must be finite")
    duration = min_jerk_duration(np.linalg.norm(b - a, axis=1), lim)
    return FleetPlan((Transition(0.0, duration, a.copy(), b.copy()),), (tuple(range(a.shape[0])),), lim)


def plan_scenarios(fp: FleetPlan, ids: Sequence[str], name: str = "formation") -> dict[str, Scenario]:
    """Each drone's part of ``fp`` as a ``minjerk`` :class:`groundstation.references.Scenario`
    (drone id -> scenario, ``ids`` in the plan's drone order), all from t = 0: the points are
    the starts and ends of its transitions, so every drone plays the plan's own law (same
    ``s(t)``), with its velocity and acceleration."""
    if len(ids) != fp.n:
        raise ConfigError("ids", f"{len(ids)} ids for a plan of {fp.n} drones")
    out: dict[str, Scenario] = {}
    for i, did in enumerate(ids):
        pts: list[tuple[float, float, float, float]] = []
        for tr in fp.transitions:
            for t, p in ((tr.t0, tr.start[i]), (tr.t0 + tr.duration, tr.goal[i])):
                q = (float(t), float(p[0]), float(p[1]), float(p[2]))
                if not pts or q[0] > pts[-1][0] + 1e-9:
                    pts.append(q)
        out[did] = Scenario(tuple(pts), kind="minjerk", name=name[:64])
    return out


def sample_scenario(sc: Scenario, t: npt.ArrayLike) -> Array:
    """``sc.at(t)`` for an array of times (s from the scenario start): (len(t), 3), the same
    values as :meth:`groundstation.references.Scenario.at` element by element."""
    tt = np.asarray(t, dtype=float)
    pts = np.asarray(sc.points, dtype=float)
    ts, xyz = pts[:, 0], pts[:, 1:]
    i = np.clip(np.searchsorted(ts, tt, side="right") - 1, 0, len(ts) - 1)
    out = xyz[i].copy()
    if sc.kind == "step" or len(ts) < 2:
        return np.asarray(out, dtype=float)
    inner = (tt > ts[0]) & (i + 1 < len(ts))
    j = i[inner]
    a = (tt[inner] - ts[j]) / (ts[j + 1] - ts[j])
    if sc.kind == "minjerk":
        a = a * a * a * (10.0 + a * (-15.0 + 6.0 * a))
    out[inner] = xyz[j] + a[:, None] * (xyz[j + 1] - xyz[j])
    return np.asarray(out, dtype=float)


def polyline_segment_distance(pts: npt.ArrayLike, q0: npt.ArrayLike, q1: npt.ArrayLike) -> float:
    """Closest distance (m) between the polyline through ``pts`` (k, 3) and the segment
    [q0, q1], at any relative timing: :func:`segment_distance` over every segment of the
    polyline at once (a single point: a degenerate segment)."""
    p = np.asarray(pts, dtype=float)
    p0, p1 = (p[:-1], p[1:]) if len(p) > 1 else (p, p)
    a0, b0 = np.asarray(q0, dtype=float), np.asarray(q1, dtype=float)
    u, v, w = p1 - p0, b0 - a0, p0 - a0
    a = (u * u).sum(axis=1)
    b = u @ v
    c = float(v @ v)
    d = (u * w).sum(axis=1)
    e = w @ v
    den = a * c - b * b
    ok = den > 1e-12
    safe = np.where(ok, den, 1.0)
    s = np.clip((b * e - c * d) / safe, 0.0, 1.0)
    t = np.clip((a * e - b * d) / safe, 0.0, 1.0) if c > 0 else np.zeros_like(a)
    cands = [np.where(ok, np.linalg.norm(w + s[:, None] * u - t[:, None] * v, axis=1), np.inf)]
    for pt in (p0, p1):
        tt = np.clip(((pt - a0) @ v) / c, 0.0, 1.0) if c > 0 else np.zeros(len(pt))
        cands.append(np.linalg.norm(pt - (a0 + tt[:, None] * v), axis=1))
    for qt in (a0, b0):
        ss = np.where(a > 0, np.clip(((qt - p0) * u).sum(axis=1) / np.where(a > 0, a, 1.0), 0.0, 1.0), 0.0)
        cands.append(np.linalg.norm(qt - (p0 + ss[:, None] * u), axis=1))
    return float(np.min(np.stack(cands)))
