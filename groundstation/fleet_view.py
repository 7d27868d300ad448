"""The fleet view: one row per drone from the station's ``status`` replies, the worst first.

Pure (no I/O): :func:`fleet_rows` turns what ``groundstation status --drone all`` got back
(drone id -> the reply's data dict, or the one-line error for a drone that gave none) into
:class:`FleetRow` s sorted worst first; :func:`render` formats them as an aligned table and
:meth:`FleetRow.as_dict` as the ``--json`` rows (a contract, docs/groundstation.md).

Severity, worst first: ``failed`` (no status: no reply, refused, not served) > ``alarm``
(crashed, estop, a take-off failure, health warnings, the drone silent or never heard,
mocap at the ``level``/``land`` tier, authentication problems, stepped down) >
``degraded`` (landing, mocap ``hold`` or ``none``, position error > :data:`POS_ERR_WARN` in
flight) > ``ok``. Within one severity: larger position error, then larger link loss, then
the id.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

POS_ERR_WARN = 0.3
"""Position error (m, |p - r| in 3-D) above which a flying drone's row is ``degraded``."""

SILENT_S = 1.0
"""Age (s) of a drone's last telemetry above which its row is an ``alarm``."""

FLYING = ("takeoff", "flight", "landing")
"""Station modes in which the position error is shown (a drone on the ground has none)."""


class Severity(enum.IntEnum):
    """How bad a drone's row is (the sort key, worst first)."""

    OK = 0
    DEGRADED = 1
    ALARM = 2
    FAILED = 3


@dataclass(frozen=True, slots=True)
class FleetRow:
    """One drone of the fleet view."""

    drone: str
    severity: Severity
    mode: str
    """The station's mode for this drone, or ``-`` without a status."""
    drone_mode: str
    """The mode the drone reports, or ``-``."""
    mocap: str
    """The mocap tier (``fresh``, ``hold``, ``level``, ``land``, ``none``) or ``-``."""
    pos_err: float | None
    """Distance between the measured position and the reference (m), in flight modes only."""
    loss: float | None
    """The link's raw command loss over the station's window (fraction 0..1), if known."""
    late_ms: float | None
    """The station's tick lateness p99 over its recent window (ms; station-wide)."""
    alarms: str
    """Why the row is not ``ok`` ("; "-joined), or ``""``."""

    def as_dict(self) -> dict[str, Any]:
        """The ``--json`` row (keys as the dataclass fields, severity as its name)."""
        return {"drone": self.drone, "severity": self.severity.name.lower(), "mode": self.mode,
                "drone_mode": self.drone_mode, "mocap": self.mocap, "pos_err_m": self.pos_err,
                "loss": self.loss, "late_p99_ms": self.late_ms, "alarms": self.alarms}


def _num(v: Any) -> float | None:
    if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v):
        return float(v)
    return None


def pos_error(data: Mapping[str, Any]) -> float | None:
    """|p - r| (m) from a status dict's x, y, z and x_ref, y_ref, z_ref, or None."""
    vals = [_num(data.get(k)) for k in ("x", "y", "z", "x_ref", "y_ref", "z_ref")]
    nums = [v for v in vals if v is not None]
    if len(nums) != 6:
        return None
    return math.dist(nums[:3], nums[3:])


def row(drone: str, reply: Mapping[str, Any] | str) -> FleetRow:
    """The row of one drone: ``reply`` is its status data, or the error text if none came."""
    if isinstance(reply, str):
        return FleetRow(drone, Severity.FAILED, "-", "-", "-", None, None, None, reply)
    d = reply
    mode = str(d.get("mode", "-"))
    tier = str(d.get("mocap", "-"))
    alarm: list[str] = []
    degraded: list[str] = []
    if d.get("crashed"):
        alarm.append("crashed")
    if mode == "estop":
        alarm.append("estop")
    if d.get("failure"):
        alarm.append(str(d["failure"]))
    warnings = d.get("warnings")
    if warnings and warnings != "none":
        alarm.append(str(warnings))
    auth = d.get("auth")
    if auth and auth != "ok":
        alarm.append(str(auth))
    if d.get("stepped_down"):
        alarm.append(f"stepped down (epoch {d['stepped_down']})")
    if d.get("recording_error"):
        alarm.append(f"recording: {d['recording_error']}")
    seen = _num(d.get("drone_seen_s"))
    if "drone_seen_s" in d and d.get("drone_seen_s") is None:
        alarm.append("no telemetry from the drone yet")
    elif seen is not None and seen > SILENT_S:
        alarm.append(f"drone silent {seen:.1f} s")
    if tier in ("level", "land"):
        alarm.append(f"mocap {tier}")
    elif tier in ("hold", "none"):
        degraded.append(f"mocap {tier}")
    if mode == "landing":
        degraded.append("landing")
    err = pos_error(d) if mode in FLYING else None
    if mode == "flight" and err is not None and err > POS_ERR_WARN:
        degraded.append(f"position error {err:.2f} m")
    sev = Severity.ALARM if alarm else Severity.DEGRADED if degraded else Severity.OK
    return FleetRow(drone, sev, mode, str(d.get("drone_mode", "-")), tier, err, _num(d.get("loss_rate")),
                    _num(d.get("late_p99_recent_ms")), "; ".join(alarm + degraded))


def fleet_rows(replies: Mapping[str, Mapping[str, Any] | str]) -> list[FleetRow]:
    """Every drone's row, the worst first (severity, position error, loss, id)."""
    rows = [row(did, rep) for did, rep in replies.items()]
    rows.sort(key=lambda r: (-r.severity, -(r.pos_err or 0.0), -(r.loss or 0.0), r.drone))
    return rows


COLUMNS = (("drone", ""), ("state", ""), ("mode", ""), ("drone mode", ""), ("mocap", ""),
           ("pos err", "m"), ("loss", "%"), ("late p99", "ms"), ("alarms", ""))
"""The table's columns: (name, unit)."""


def _cell(v: float | None, fmt: str) -> str:
    return "-" if v is None else format(v, fmt)


def cells(r: FleetRow) -> list[str]:
    """The formatted cells of one row (the columns of :data:`COLUMNS`)."""
    return [r.drone, r.severity.name.lower(), r.mode, r.drone_mode, r.mocap, _cell(r.pos_err, ".3f"),
            _cell(None if r.loss is None else 100 * r.loss, ".1f"), _cell(r.late_ms, ".2f"), r.alarms or "-"]


def summary(rows: Iterable[FleetRow]) -> str:
    """``N drones: a ok, b degraded, ...`` (the counts per severity, worst first)."""
    rs = list(rows)
    counts = {s: sum(1 for r in rs if r.severity == s) for s in sorted(Severity, reverse=True)}
    parts = [f"{n} {s.name.lower()}" for s, n in counts.items() if n]
    return f"{len(rs)} drone{'s' if len(rs) != 1 else ''}: {', '.join(parts) or 'none'}"


def render(rows: Iterable[FleetRow]) -> str:
    """The view as plain text: a summary line, then aligned columns (units under the
    names), the worst first as given."""
    rs = list(rows)
    body = [cells(r) for r in rs]
    heads = [n for n, _ in COLUMNS]
    units = [u for _, u in COLUMNS]
    widths = [max(len(h), len(u), *(len(b[i]) for b in body)) for i, (h, u) in enumerate(zip(heads, units, strict=True))]
    fmt = "  ".join(f"{{:<{w}}}" if i in (0, 1, 2, 3, 4, 8) else f"{{:>{w}}}" for i, w in enumerate(widths))
    lines = [summary(rs), fmt.format(*heads).rstrip(), fmt.format(*units).rstrip()]
    lines += [fmt.format(*b).rstrip() for b in body]
    return "\n".join(lines)
