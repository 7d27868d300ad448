"""Position references of the outer loop: the paper's step scenario, sequences from files,
live go-to targets.

A :class:`Scenario` is a piecewise sequence of points ``(t, x_r, y_r, z_r)`` (t in s from the
scenario start, positions in m). ``kind="step"`` holds each point until the next one (the
paper's Sec. VI references); ``kind="linear"`` interpolates between points (waypoints);
``kind="minjerk"`` joins consecutive points by rest-to-rest minimum-jerk segments
(``s = 10 u^3 - 15 u^4 + 6 u^5``, :mod:`groundstation.formation`), so the reference has a
continuous velocity and acceleration, which :meth:`Scenario.derivatives` gives for the
outer loop's feed-forward (step and linear scenarios give none: zero).
After the last point the last reference is held.

Files:

- CSV, header optional: ``t,x,y[,z]`` one row per point (``#`` comments allowed).
- TOML::

      kind = "step"          # or "linear", "minjerk"
      z = 1.0                # default altitude (optional)
      [[point]]
      t = 0.0
      x = 0.0
      y = 0.0
      # z = 1.0            (optional per point)

:class:`References` is the live reference source of one drone: hold a go-to target, or play
a scenario from a start time; ``at(now)`` gives (x_r, y_r, z_r).
"""

from __future__ import annotations

import bisect
import csv
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

from mambo import paper as _paper
from mambo.errors import ConfigError

KINDS = ("step", "linear", "minjerk")
"""Interpolations between the points of a :class:`Scenario`."""
MAX_FILE_BYTES = 1_000_000
"""Scenario files larger than this (1 MB) are refused."""


class Volume(Protocol):
    """What :meth:`Scenario.check_volume` needs (:class:`groundstation.config.Volume` has it)."""

    def why_outside(self, x: float, y: float, z: float) -> str | None:
        """Why (x, y, z) is outside the volume, or None/'' when inside."""
        ...


def _finite(v: object, key: str) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ConfigError(key, f"must be a number, got {v!r}")
    f = float(v)
    if not math.isfinite(f):
        raise ConfigError(key, f"must be finite, got {v!r}")
    return f


@dataclass(frozen=True, slots=True)
class Scenario:
    """Reference sequence; ``at(t)`` with t in s from the scenario start."""

    points: tuple[tuple[float, float, float, float], ...]
    """(t, x_r, y_r, z_r), t strictly increasing, first t = 0."""
    kind: str = "step"
    name: str = ""
    _ts: tuple[float, ...] = field(default=(), init=False, repr=False, compare=False)
    """The point times, computed once (``at`` bisects them)."""

    def __post_init__(self) -> None:
        if not self.points:
            raise ConfigError("scenario", "needs at least one point")
        if self.kind not in KINDS:
            raise ConfigError("scenario.kind", f"must be one of {', '.join(KINDS)}, got {self.kind!r}")
        ts = [p[0] for p in self.points]
        if ts[0] < 0 or any(b <= a for a, b in zip(ts, ts[1:], strict=False)):
            raise ConfigError("scenario.t", "times must be >= 0 and strictly increasing")
        for i, p in enumerate(self.points):
            for name, v in zip(("t", "x", "y", "z"), p, strict=True):
                _finite(v, f"scenario.point[{i}].{name}")
        object.__setattr__(self, "_ts", tuple(ts))

    @property
    def duration(self) -> float:
        """Time of the last point (s)."""
        return self.points[-1][0]

    def at(self, t: float) -> tuple[float, float, float]:
        """(x_r, y_r, z_r) at t seconds from the start (before the first point: the first)."""
        pts = self.points
        if t <= pts[0][0] or len(pts) == 1:  # (one point, a go-to target: held whatever t)
            return pts[0][1], pts[0][2], pts[0][3]
        i = bisect.bisect_right(self._ts, t) - 1
        p = pts[i]
        if self.kind == "step" or i + 1 >= len(pts):
            return p[1], p[2], p[3]
        q = pts[i + 1]
        a = (t - p[0]) / (q[0] - p[0])
        if self.kind == "minjerk":
            a = a * a * a * (10.0 + a * (-15.0 + 6.0 * a))
        return (p[1] + a * (q[1] - p[1]), p[2] + a * (q[2] - p[2]), p[3] + a * (q[3] - p[3]))

    @property
    def smooth(self) -> bool:
        """The reference has a velocity and an acceleration (``minjerk``)."""
        return self.kind == "minjerk"

    def derivatives(self, t: float) -> tuple[float, float, float, float]:
        """(vx_r, vy_r, ax_r, ay_r) at ``t`` (m/s, m/s^2): those of a ``minjerk`` segment,
        zero for the other kinds and outside the points."""
        pts = self.points
        if self.kind != "minjerk" or t <= pts[0][0] or t >= pts[-1][0]:
            return 0.0, 0.0, 0.0, 0.0
        i = bisect.bisect_right(self._ts, t) - 1
        p, q = pts[i], pts[i + 1]
        T = q[0] - p[0]
        u = (t - p[0]) / T
        ds = 30.0 * u * u * (1.0 - u) ** 2 / T
        dds = 60.0 * u * (1.0 - u) * (1.0 - 2.0 * u) / (T * T)
        dx, dy = q[1] - p[1], q[2] - p[2]
        return ds * dx, ds * dy, dds * dx, dds * dy

    def at_derivatives(self, t: float) -> tuple[tuple[float, float, float], tuple[float, float, float, float]]:
        """``(at(t), derivatives(t))`` with one bisection (the tick of a smooth reference asks
        both at the same t): the same floats, the same expressions."""
        pts = self.points
        if self.kind != "minjerk" or t <= pts[0][0] or len(pts) == 1:
            return self.at(t), self.derivatives(t)
        i = bisect.bisect_right(self._ts, t) - 1
        if i + 1 >= len(pts):  # at or after the last point (or a NaN t): as they are
            return self.at(t), self.derivatives(t)
        p, q = pts[i], pts[i + 1]
        T = q[0] - p[0]
        u = (t - p[0]) / T  # at's a = (t - p[0]) / (q[0] - p[0]), derivatives' u
        a = u * u * u * (10.0 + u * (-15.0 + 6.0 * u))
        ds = 30.0 * u * u * (1.0 - u) ** 2 / T
        dds = 60.0 * u * (1.0 - u) * (1.0 - 2.0 * u) / (T * T)
        dx, dy = q[1] - p[1], q[2] - p[2]
        return ((p[1] + a * (q[1] - p[1]), p[2] + a * (q[2] - p[2]), p[3] + a * (q[3] - p[3])),
                (ds * dx, ds * dy, dds * dx, dds * dy))

    def check_volume(self, volume: Volume) -> None:
        """Raise ConfigError naming the first point outside ``volume`` (a config.Volume)."""
        for i, (_t, x, y, z) in enumerate(self.points):
            why = volume.why_outside(x, y, z)
            if why:
                raise ConfigError(f"scenario.point[{i}]", why)

    # -- constructors --------------------------------------------------------------------

    @classmethod
    def paper(cls, z_r: float = _paper.z_r) -> Scenario:
        """The step scenario of Sec. VI (mambo._paper.SCENARIO_STEPS) at altitude z_r."""
        pts = tuple((t, x, y, z_r) for t, x, y in _paper.SCENARIO_STEPS)
        return cls(pts, "step", "paper")

    @classmethod
    def hold(cls, x: float, y: float, z: float) -> Scenario:
        return cls(((0.0, float(x), float(y), float(z)),), "step", "hold")

    @classmethod
    def from_file(cls, path: str | Path, z_default: float = _paper.z_r) -> Scenario:
        """A scenario from a CSV or TOML file. Every failure (missing, unreadable, too large
        (> 1 MB), not UTF-8, malformed) is a ConfigError naming the file."""
        p = Path(path)
        try:
            if not p.is_file():
                raise ConfigError("scenario", f"no such file: {p}")
            suffix = p.suffix.lower()
            if suffix not in (".toml", ".csv", ".txt"):
                raise ConfigError("scenario", f"{p}: expected a .csv or .toml file")
            with p.open("rb") as fh:
                raw = fh.read(MAX_FILE_BYTES + 1)
            if len(raw) > MAX_FILE_BYTES:
                raise ConfigError("scenario", f"{p}: larger than {MAX_FILE_BYTES} bytes")
            text = raw.decode("utf-8")
            if suffix == ".toml":
                return cls._from_toml(p, text, z_default)
            return cls._from_csv(p, text, z_default)
        except ConfigError:
            raise
        except UnicodeDecodeError:
            raise ConfigError("scenario", f"{p}: not a UTF-8 text file") from None
        except OSError as exc:
            raise ConfigError("scenario", f"cannot read {p}: {exc.strerror or exc}") from None
        except (ValueError, RecursionError, csv.Error) as exc:
            raise ConfigError("scenario", f"{p}: unreadable: {str(exc)[:200]}") from None

    @classmethod
    def named(cls, name: str, z_default: float = _paper.z_r) -> Scenario:
        """``"paper"`` or a file path."""
        if name == "paper":
            return cls.paper(z_default)
        return cls.from_file(name, z_default)

    @classmethod
    def _from_toml(cls, p: Path, text: str, z_default: float) -> Scenario:
        try:
            data = tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(str(p), f"not valid TOML: {exc}") from exc
        for k in data:
            if k not in ("kind", "z", "point", "name"):
                raise ConfigError(f"scenario.{k}", "unknown key (known: kind, z, name, point)")
        z0 = _finite(data.get("z", z_default), "scenario.z")
        raw = data.get("point")
        if not isinstance(raw, list) or not raw:
            raise ConfigError("scenario.point", "needs a list of [[point]] tables")
        pts: list[tuple[float, float, float, float]] = []
        for i, item in enumerate(raw):
            if not isinstance(item, dict):
                raise ConfigError(f"scenario.point[{i}]", "must be a table")
            for k in item:
                if k not in ("t", "x", "y", "z"):
                    raise ConfigError(f"scenario.point[{i}].{k}", "unknown key (known: t, x, y, z)")
            for k in ("t", "x", "y"):
                if k not in item:
                    raise ConfigError(f"scenario.point[{i}].{k}", "missing")
            t, x, y, z = (
                _finite(item.get(k, z0), f"scenario.point[{i}].{k}") for k in ("t", "x", "y", "z")
            )
            pts.append((t, x, y, z))
        kind = data.get("kind", "step")
        return cls(tuple(pts), kind, str(data.get("name", p.stem)))

    @classmethod
    def _from_csv(cls, p: Path, text: str, z_default: float) -> Scenario:
        pts: list[tuple[float, float, float, float]] = []
        rows = [r for r in csv.reader(text.splitlines()) if r and not r[0].lstrip().startswith("#")]
        if rows and rows[0] and rows[0][0].strip().lower() == "t":
            rows = rows[1:]
        for i, row in enumerate(rows):
            cells = [c.strip() for c in row]
            if len(cells) not in (3, 4):
                raise ConfigError(f"{p.name}:row {i + 1}", "expected t,x,y[,z]")
            try:
                vals = [float(c) for c in cells]
            except ValueError as exc:
                raise ConfigError(f"{p.name}:row {i + 1}", f"not a number: {exc}") from exc
            if len(vals) == 3:
                vals.append(z_default)
            t, x, y, z = (_finite(v, f"{p.name}:row {i + 1}") for v in vals)
            pts.append((t, x, y, z))
        if not pts:
            raise ConfigError(p.name, "no points")
        return cls(tuple(pts), "step", p.stem)


class References:
    """Live reference of one drone: a held go-to target or a scenario playing from ``t0``."""

    __slots__ = ("_scenario", "_t0", "_origin")

    def __init__(self, x: float = 0.0, y: float = 0.0, z: float = _paper.z_r) -> None:
        self._scenario = Scenario.hold(x, y, z)
        self._t0 = 0.0
        self._origin = (0.0, 0.0)

    def goto(self, x: float, y: float, z: float) -> None:
        """Hold the target (x, y, z) from now on."""
        self._scenario = Scenario.hold(x, y, z)
        self._t0 = 0.0

    def play(self, scenario: Scenario, now: float) -> None:
        """Play ``scenario`` with its t = 0 at ``now``."""
        self._scenario = scenario
        self._t0 = now

    @property
    def scenario(self) -> Scenario:
        return self._scenario

    @property
    def playing(self) -> str:
        """Name of the running scenario ('hold' for a go-to target)."""
        return self._scenario.name

    def elapsed(self, now: float) -> float:
        return now - self._t0

    def done(self, now: float) -> bool:
        return now - self._t0 >= self._scenario.duration

    def at(self, now: float) -> tuple[float, float, float]:
        return self._scenario.at(now - self._t0)

    def derivatives(self, now: float) -> tuple[float, float, float, float]:
        """(vx_r, vy_r, ax_r, ay_r) of the playing scenario at ``now`` (zero unless it is
        smooth, :attr:`Scenario.smooth`)."""
        return self._scenario.derivatives(now - self._t0)
