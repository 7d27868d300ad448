"""Scenario resolution for the daemon (the shell reads files; the core never does).

A ``scenario`` operator request names its scenario in one of three ways:

* ``{"name": "paper"}`` (or no name: the drone's configured ``scenario``): built in;
* ``{"name": "<name>"}``: a file ``<name>.toml`` / ``<name>.csv`` (or ``<name>`` itself) in
  the station's scenario directory (``station.scenario_dir``); a name is a plain file
  name, never a path, so a remote caller cannot make the station read anything else;
* ``{"points": [t0, x0, y0, z0, t1, ...], "kind": "step" | "linear" | "minjerk", "name": label}``: the
  points travel in the request (the CLI sends a local file this way).

A failure is a :class:`ScenarioError` with a reason code and a fixed message for the remote
caller; what went wrong inside a file goes only to the station's own log (``detail``).
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

from groundstation.references import KINDS, Scenario
from mambo.errors import ConfigError

_NAME = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.-]{0,63}$")
SUFFIXES = (".toml", ".csv")
MAX_INLINE_POINTS = 16
"""Points one request can carry (an OperatorRequest list holds at most 64 numbers)."""


class ScenarioError(Exception):
    """A scenario request that cannot be served: ``code`` and ``message`` go back to the
    caller, ``detail`` (file errors) only into the station's log."""

    def __init__(self, code: str, message: str, detail: str = "") -> None:
        super().__init__(message)
        self.code = code
        self.message = message
        self.detail = detail


class ScenarioLibrary:
    """The scenarios a station can fly: ``paper``, the files of ``directory``, inline points."""

    def __init__(self, directory: str | Path | None = None) -> None:
        self.directory = Path(directory) if directory else None

    def names(self) -> list[str]:
        """Every scenario name this station knows (``paper`` first)."""
        out = ["paper"]
        if self.directory is not None and self.directory.is_dir():
            out += sorted({p.stem for p in self.directory.iterdir() if p.suffix in SUFFIXES and p.is_file()})
        return out

    def resolve(self, args: dict[str, Any], default: str, z_r: float) -> Scenario:
        """The scenario a request asks for (see the module docstring)."""
        unknown = set(args) - {"name", "points", "kind"}
        if unknown:
            raise ScenarioError("bad_request", f"unexpected argument {sorted(unknown)[0]!r} "
                                "(expected: name, or points and kind)")
        if "points" in args:
            return self._inline(args, z_r)
        name = args.get("name") or default
        if not isinstance(name, str):
            raise ScenarioError("bad_request", "scenario name must be a string")
        if name == "paper":
            return Scenario.paper(z_r)
        if not _NAME.match(name):
            raise ScenarioError("bad_request", "scenario name must be a plain name (letters, digits, "
                                "'_', '-', '.'; no path): send the points instead")
        path = self._find(name)
        if path is None:
            raise ScenarioError("bad_request", f"unknown scenario {name!r} (this station has: "
                                f"{', '.join(self.names())})")
        try:
            return Scenario.from_file(path, z_r)
        except ConfigError as exc:
            raise ScenarioError("bad_request", f"scenario {name!r} cannot be used (see the ground-station log)",
                                str(exc)) from None

    def _find(self, name: str) -> Path | None:
        d = self.directory
        if d is None:
            return None
        for cand in (d / f"{name}.toml", d / f"{name}.csv", d / name):
            if cand.suffix in SUFFIXES and cand.is_file():
                return cand
        return None

    @staticmethod
    def _inline(args: dict[str, Any], z_r: float) -> Scenario:
        pts = args.get("points")
        if not isinstance(pts, (list, tuple)) or not pts or len(pts) % 4 or len(pts) > 4 * MAX_INLINE_POINTS:
            raise ScenarioError("bad_request", "points must be a flat list t, x, y, z, t, x, y, z, ... "
                                f"of at most {MAX_INLINE_POINTS} points")
        kind = args.get("kind", "step")
        label = args.get("name") or "inline"
        if kind not in KINDS or not isinstance(label, str):
            raise ScenarioError("bad_request", f"kind must be one of {', '.join(KINDS)} and name a string")
        try:
            quads = tuple(
                (float(pts[i]), float(pts[i + 1]), float(pts[i + 2]), float(pts[i + 3]))
                for i in range(0, len(pts), 4)
            )
            return Scenario(quads, kind, label[:64])
        except (ConfigError, TypeError, ValueError) as exc:
            raise ScenarioError("bad_request", f"bad points: {exc}"[:200]) from None


def scenario_points(sc: Scenario) -> dict[str, Any]:
    """Request arguments that carry ``sc`` inline (the CLI's way to send a local file)."""
    flat: list[float] = []
    for p in sc.points:
        flat.extend(p)
    return {"points": flat, "kind": sc.kind, "name": sc.name[:64]}
