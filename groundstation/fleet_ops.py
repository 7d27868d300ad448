"""Operator requests about the whole fleet: ``fleet_status`` and ``formation`` (issue 14).

Both arrive like every operator request, on one drone's queryable ``<prefix>/<id>/ctl``,
authenticated with that drone's key and bound to the station's epoch
(:meth:`groundstation.node.StationNode.open_request`); the daemon hands them here
(``Daemon._apply``). The wire format of both lives in this module, for the station and the
CLI alike (:mod:`groundstation.commands.operator`): reply data and request arguments are
mappings of at most ``MAX_MAP`` (96) entries whose values are scalars (strings <= 256
characters) or lists of at most 64 finite floats (:mod:`protocol.schema`), so both are
packed in columns.

**fleet_status** ``{"offset": k}`` (optional): one reply with one row for every drone the
station serves, from ``offset`` on, at most :data:`STATUS_PAGE` rows (and ``next``: the
offset of the next page, or None). A row is what the fleet view shows
(:mod:`groundstation.fleet_view`): station mode, drone mode, mocap tier, position and
reference, link loss, drone silence, crash, failure, health warnings, authentication hint,
stepped down; the station's lateness p99 and recording error once. Columns: ``ids.K``
(comma-joined ids), ``x.K y.K z.K xr.K yr.K zr.K loss.K seen.K code.K txt.K`` (64 floats
each), ``voc`` (the mode/tier names the codes index), ``txt<i>`` (deduplicated alarm texts,
as many as fit; a row whose text did not fit keeps its flags). 256 drones with 32-character
ids fit in one reply of < 60 kB (``tests/station/test_formation.py``).

**formation**: one request moves several drones on one clock, all or none. Arguments:
``ids.K`` (comma-joined, every drone of the move, served by this station); either timed
steps (a :class:`groundstation.formation.FleetScenario`, one step for a plain formation:
lists ``t``, ``spacing``, ``radius``, ``heading``, ``rows``, ``cx``, ``cy`` and optional
``z``, one value per step, and ``shape``: comma-joined ``grid|circle|line``; ``rel``: the
centres are offsets from the drones' centroid now; no ``z``: the drones' mean reference
altitude now) or ``pts.K`` (x, y, z per drone, in id order: each drone to its own point);
``speed`` (m/s) and ``accel`` (m/s^2) limits (optional); ``name``. And ``auth.K``: for every
drone of the move, the hex :data:`TAG_HEX`-character tag :func:`member_tag` of the request
without its ``auth`` entries under that drone's key: the key of the drone whose queryable
got the request authenticates the request; the tags prove that whoever sent it holds the
key of every drone it moves (a per-drone key is that drone's authority).

The station plans it (:func:`groundstation.formation.plan` / :func:`plan_points`, from every
drone's reference now), turns it into one ``minjerk`` scenario per drone
(:func:`groundstation.formation.plan_scenarios`), checks it: every drone flying, every
scenario inside its flight volume, the exact pairwise closest approach of the plan
(:func:`groundstation.formation.check_plan`) and the timed guard against the drones outside
the move (:meth:`groundstation.node.StationCore.guard_scenarios` with all of them at once:
a swap that is safe only as a whole passes), then starts every scenario at the same ``now``.
Any refusal refuses the whole request, with the reason of the first drone that refuses.
"""

from __future__ import annotations

import hmac
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from groundstation.references import Scenario
from mambo.errors import ConfigError, MamboError
from protocol.auth import mac
from protocol.ids import check_drone_id
from protocol.messages import OperatorReply, OperatorRequest
from protocol.schema import MAX_LIST, MAX_MAP, MAX_STR
from protocol.vocab import Op, StationMode
from protocol.wire import encode_message

if TYPE_CHECKING:
    from groundstation.daemon import Daemon
    from groundstation.node import StationNode

STATUS_PAGE = 256
"""Most rows in one ``fleet_status`` reply (a station serving more answers in pages)."""
REPLY_BYTES = 60_000
"""Budget (bytes) of one ``fleet_status`` reply, below the wire's 64 KiB limit."""
FLEET_DOMAIN = b"mambo-opfleet-v1"
"""MAC personalisation of the per-drone tags of a ``formation`` request (not the domain of
a plain operator request: a tag is worth nothing as one)."""
TAG_HEX = 16
"""Hex characters of one tag (the 8-byte MAC)."""

# ============================================================================================
# columns
# ============================================================================================


def join_chunks(items: Sequence[str], key: str, sep: str = ",") -> dict[str, str]:
    """``items`` joined by ``sep`` into strings of at most MAX_STR characters:
    ``{key.0: ..., key.1: ...}`` (an item never spans two)."""
    out: dict[str, str] = {}
    cur = ""
    for it in items:
        if len(it) > MAX_STR:
            raise ConfigError(key, f"item longer than {MAX_STR} characters")
        cand = it if not cur else cur + sep + it
        if len(cand) > MAX_STR:
            out[f"{key}.{len(out)}"] = cur
            cand = it
        cur = cand
    if cur or items:
        out[f"{key}.{len(out)}"] = cur
    return out


def split_chunks(data: Mapping[str, Any], key: str, sep: str = ",") -> list[str]:
    """The items of :func:`join_chunks` back (``[]`` when ``key.0`` is absent)."""
    out: list[str] = []
    i = 0
    while f"{key}.{i}" in data:
        v = data[f"{key}.{i}"]
        if not isinstance(v, str):
            raise ConfigError(f"{key}.{i}", "must be a string")
        if v:
            out += v.split(sep)
        i += 1
    return out


def float_chunks(vals: Sequence[float], key: str, per: int = MAX_LIST) -> dict[str, list[float]]:
    """``vals`` in lists of at most ``per`` floats: ``{key.0: [...], key.1: [...]}``."""
    return {f"{key}.{k}": [float(v) for v in vals[i:i + per]]
            for k, i in enumerate(range(0, len(vals), per))}


def read_floats(data: Mapping[str, Any], key: str) -> list[float]:
    """The values of :func:`float_chunks` back."""
    out: list[float] = []
    i = 0
    while f"{key}.{i}" in data:
        v = data[f"{key}.{i}"]
        if not isinstance(v, (list, tuple)):
            raise ConfigError(f"{key}.{i}", "must be a list of numbers")
        out += [float(x) for x in v]
        i += 1
    return out


def _chunks(n: int, per: int = MAX_LIST) -> int:
    return (n + per - 1) // per


# ============================================================================================
# fleet_status
# ============================================================================================

NOPOS, NOLOSS, NOSEEN, CRASHED, FAIL, WARN, AUTH, STEPPED = (1 << k for k in range(8))
"""Flags of a row's ``code`` (above its three 6-bit vocabulary indices)."""
_COLUMNS = ("x", "y", "z", "xr", "yr", "zr", "loss", "seen", "code", "txt")
_META = 10
"""Entries of a reply besides its columns, ids and texts (by, code, n, total, offset, next,
late_p99_recent_ms, recording_error, voc, and one spare)."""
_SEP = "\x1e"
"""Separator of a row text's parts (failure, warnings, auth, stepped-down epoch)."""


@dataclass(frozen=True, slots=True)
class StatusRow:
    """One drone in a ``fleet_status`` reply (what the fleet view needs)."""

    drone: str
    mode: str
    drone_mode: str
    mocap: str
    pos: tuple[float, float, float] | None
    """Newest good mocap position (m), None before any."""
    ref: tuple[float, float, float]
    """Reference now (m)."""
    loss: float | None
    """Raw command loss over the health window (0..1), None until measurable."""
    seen: float | None
    """Seconds since the drone's last telemetry, None if never heard."""
    crashed: bool = False
    failure: str = ""
    warnings: str = ""
    auth: str = ""
    """The authentication hint ('' when fine)."""
    stepped_down: int = 0
    """The newer epoch the drone follows (0: none)."""


def status_row(node: StationNode, now: float) -> StatusRow:
    """The row of one node now (reads its state only)."""
    st = node.station
    g = st.filter.last
    seen = now - st.drone_t_rx if math.isfinite(st.drone_t_rx) else None
    return StatusRow(
        node.id, str(st.mode), str(st.drone_mode) or "unknown", str(st.filter.tier(now)),
        (g.x, g.y, g.z) if g is not None else None, st.refs.at(now), node.health.loss_rate, seen,
        bool(st.crashed), str(st.failure or ""), "; ".join(node.health.active.values()),
        node.auth_hint(), int(st.stepped_down or 0))


def _word(s: str) -> str:
    return s.replace(",", ";")[:32] or "-"


def pack_status(rows: Sequence[StatusRow], *, total: int, offset: int = 0,
                station: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The reply data of ``fleet_status`` for ``rows`` (the first of the page at ``offset``
    of ``total``): as many rows as fit (at most STATUS_PAGE, MAX_MAP entries, REPLY_BYTES),
    ``next`` the offset after the last one sent (None when it was the last)."""
    rows = list(rows[:STATUS_PAGE])
    ids: dict[str, str] = {}
    while rows:
        ids = join_chunks([r.drone for r in rows], "ids")
        if _META + len(ids) + len(_COLUMNS) * _chunks(len(rows)) <= MAX_MAP:
            break
        rows = rows[:-1]
    voc: list[str] = []

    def idx(s: str) -> int:
        w = _word(s)
        if w not in voc:
            if len(voc) >= 63 or len(",".join([*voc, w])) > MAX_STR:
                return 63  # '?'
            voc.append(w)
        return voc.index(w)

    cols: dict[str, list[float]] = {c: [] for c in _COLUMNS}
    texts: list[str] = []
    left = MAX_MAP - _META - len(ids) - len(_COLUMNS) * _chunks(len(rows))
    size = sum(len(v) + 8 for v in ids.values()) + 9 * len(_COLUMNS) * len(rows) + 800
    for r in rows:
        flags = 0
        p = r.pos
        if p is None:
            flags |= NOPOS
            p = (0.0, 0.0, 0.0)
        flags |= (NOLOSS if r.loss is None else 0) | (NOSEEN if r.seen is None else 0)
        flags |= ((CRASHED if r.crashed else 0) | (FAIL if r.failure else 0) | (WARN if r.warnings else 0)
                  | (AUTH if r.auth else 0) | (STEPPED if r.stepped_down else 0))
        code = idx(r.mode) | idx(r.mocap) << 6 | idx(r.drone_mode) << 12 | flags << 18
        text = ""
        if r.failure or r.warnings or r.auth or r.stepped_down:
            text = _SEP.join((r.failure, r.warnings, r.auth, str(r.stepped_down or "")))[:MAX_STR]
        t = 0
        if text:
            if text in texts:
                t = texts.index(text) + 1
            elif left > 0 and size + len(text) + 12 <= REPLY_BYTES:
                texts.append(text)
                left -= 1
                size += len(text) + 12
                t = len(texts)
        for c, v in zip(_COLUMNS, (p[0], p[1], p[2], r.ref[0], r.ref[1], r.ref[2],
                                   r.loss or 0.0, r.seen or 0.0, float(code), float(t)), strict=True):
            cols[c].append(float(v) if math.isfinite(v) else 0.0)
    st = dict(station or {})
    nxt = offset + len(rows)
    out: dict[str, Any] = {"by": "groundstation", "code": "ok", "n": len(rows), "total": int(total),
                           "offset": int(offset), "next": nxt if nxt < total else None,
                           "late_p99_recent_ms": st.get("late_p99_recent_ms"),
                           "recording_error": st.get("recording_error") or None,
                           "voc": ",".join(voc)}
    out.update(ids)
    for c in _COLUMNS:
        out.update(float_chunks(cols[c], c))
    for i, text in enumerate(texts):
        out[f"txt{i + 1}"] = text
    return out


def unpack_status(data: Mapping[str, Any]) -> dict[str, dict[str, Any]]:
    """The rows of a ``fleet_status`` reply as status-like dicts (drone id -> the keys the
    fleet view reads from a ``status`` reply: mode, drone_mode, mocap, x..z, x_ref..z_ref,
    drone_seen_s, loss_rate, crashed, failure, warnings, auth, stepped_down,
    late_p99_recent_ms, recording_error), in the station's order. ConfigError when the data
    do not have the shape."""
    ids = split_chunks(data, "ids")
    cols = {c: read_floats(data, c) for c in _COLUMNS}
    if any(len(v) != len(ids) for v in cols.values()):
        raise ConfigError("fleet_status", f"columns of {sorted({len(v) for v in cols.values()})} rows "
                          f"for {len(ids)} ids")
    voc_s = data.get("voc", "")
    voc = voc_s.split(",") if isinstance(voc_s, str) and voc_s else []

    def word(i: int) -> str:
        return voc[i] if 0 <= i < len(voc) else "?"

    late = data.get("late_p99_recent_ms")
    rec = data.get("recording_error")
    out: dict[str, dict[str, Any]] = {}
    for k, did in enumerate(ids):
        code = int(cols["code"][k])
        flags = code >> 18
        t = int(cols["txt"][k])
        text = data.get(f"txt{t}") if t > 0 else None
        parts = (text.split(_SEP) + ["", "", "", ""])[:4] if isinstance(text, str) else ["", "", "", ""]
        missing = "(not in this reply: ask status --drone " + did + ")"
        pos = not flags & NOPOS
        d: dict[str, Any] = {
            "drone": did, "mode": word(code & 63), "mocap": word(code >> 6 & 63),
            "drone_mode": word(code >> 12 & 63),
            "x": cols["x"][k] if pos else None, "y": cols["y"][k] if pos else None,
            "z": cols["z"][k] if pos else None,
            "x_ref": cols["xr"][k], "y_ref": cols["yr"][k], "z_ref": cols["zr"][k],
            "drone_seen_s": None if flags & NOSEEN else cols["seen"][k],
            "crashed": bool(flags & CRASHED),
            "failure": (parts[0] or missing) if flags & FAIL else None,
            "warnings": (parts[1] or missing) if flags & WARN else "none",
            "auth": (parts[2] or missing) if flags & AUTH else "ok",
            "stepped_down": (int(parts[3]) if parts[3].isdigit() else "?") if flags & STEPPED else None,
            "late_p99_recent_ms": late,
        }
        if not flags & NOLOSS:
            d["loss_rate"] = cols["loss"][k]
        if rec:
            d["recording_error"] = rec
        out[did] = d
    return out


def fleet_status(daemon: Daemon, now: float, req: OperatorRequest) -> OperatorReply:
    """The ``fleet_status`` reply: every served drone's row from ``offset`` on."""
    off = req.args.get("offset", 0)
    if isinstance(off, bool) or not isinstance(off, int) or off < 0:
        return OperatorReply(False, "fleet_status: offset must be an int >= 0",
                             {"by": "groundstation", "code": "bad_request"})
    unknown = set(req.args) - {"offset"}
    if unknown:
        return OperatorReply(False, f"fleet_status: unexpected argument {sorted(unknown)[0]!r}"[:256],
                             {"by": "groundstation", "code": "bad_request"})
    nodes = list(daemon.nodes.values())
    stats = getattr(daemon.transport, "input_stats", None)
    rows = []
    for n in nodes[off:off + STATUS_PAGE]:
        if stats is not None:
            n.upstream = stats(n.id)  # what the transport refused (the authentication hint)
        rows.append(status_row(n, now))
    station = dict(daemon.pacer.recent_stats())
    err = getattr(daemon.recorder, "error", None)
    station["recording_error"] = f"{type(err).__name__}: {err}"[:200] if err is not None else daemon.recording_error
    data = pack_status(rows, total=len(nodes), offset=off, station=station)
    return OperatorReply(True, f"{data['n']} of {len(nodes)} drones", data)


# ============================================================================================
# formation
# ============================================================================================


def request_body(req: OperatorRequest) -> bytes:
    """What the per-drone tags of a formation request cover: the request without its
    ``auth.*`` entries (same seq, time, bind and expiry), as encoded on the wire."""
    args = {k: v for k, v in req.args.items() if not k.startswith("auth.")}
    return encode_message(OperatorRequest(req.seq, req.t, req.op, args, req.bind, req.expires))


def member_tag(key: bytes, drone: str, body: bytes) -> str:
    """The hex tag of ``drone`` (its key) over a formation request's ``body``."""
    return mac(key, FLEET_DOMAIN, check_drone_id(drone).encode(), body).hex()


def sign_formation(req: OperatorRequest, keys: Mapping[str, bytes], ids: Sequence[str]) -> OperatorRequest:
    """``req`` with the ``auth.*`` tags of every drone of ``ids`` (CLI side)."""
    body = request_body(req)
    tags = join_chunks([member_tag(keys[d], d, body) for d in ids], "auth", sep="")
    # join_chunks with sep="" never splits a tag (256 = 16 x 16)
    return OperatorRequest(req.seq, req.t, req.op, {**dict(req.args), **tags}, req.bind, req.expires)


def formation_args(ids: Sequence[str], *, steps: Sequence[Mapping[str, Any]] = (),
                   points: Sequence[Sequence[float]] = (), relative: bool = True,
                   speed: float | None = None, accel: float | None = None,
                   name: str = "formation") -> dict[str, Any]:
    """The arguments of a formation request (without the tags). ``steps``: dicts with ``t``,
    ``shape`` and optionally ``spacing``, ``radius``, ``heading``, ``rows``, ``center``
    ``(x, y)`` and ``z`` (a ``z`` in one step needs it in all); ``points``: one (x, y, z) per
    drone instead; ``relative``: the centres are offsets from the drones' centroid."""
    if bool(steps) == bool(points):
        raise ConfigError("formation", "give either steps or one point per drone")
    if len(steps) > MAX_LIST:
        raise ConfigError("formation", f"at most {MAX_LIST} steps")
    out: dict[str, Any] = dict(join_chunks(list(ids), "ids"))
    if steps:
        out["shape"] = ",".join(str(s["shape"]) for s in steps)
        out["t"] = [float(s["t"]) for s in steps]
        for k, default in (("spacing", 0.8), ("radius", 1.5), ("heading", 0.0), ("rows", 1.0)):
            out[k] = [float(s.get(k, default)) for s in steps]
        out["cx"] = [float(s.get("center", (0.0, 0.0))[0]) for s in steps]
        out["cy"] = [float(s.get("center", (0.0, 0.0))[1]) for s in steps]
        zs = [s.get("z") for s in steps]
        if any(z is not None for z in zs):
            if any(z is None for z in zs):
                raise ConfigError("z", "give z in every step or in none")
            out["z"] = [float(z) for z in zs]  # type: ignore[arg-type]
        out["rel"] = bool(relative)
    else:
        if len(points) != len(ids):
            raise ConfigError("points", f"{len(points)} points for {len(ids)} drones")
        flat = [float(v) for p in points for v in p]
        if len(flat) != 3 * len(ids):
            raise ConfigError("points", "each point is x, y, z")
        out.update(float_chunks(flat, "pts", per=MAX_LIST - MAX_LIST % 3))
    if speed is not None:
        out["speed"] = float(speed)
    if accel is not None:
        out["accel"] = float(accel)
    out["name"] = name[:64]
    return out


class Refused(Exception):
    """A formation refused: ``code`` and ``message`` go back to the caller."""

    def __init__(self, code: str, message: str) -> None:
        super().__init__(message)
        self.code = code
        self.message = message


def _floats(args: Mapping[str, Any], key: str, n: int, default: float | None = None) -> list[float]:
    v = args.get(key)
    if v is None and default is not None:
        return [default] * n
    if not isinstance(v, (list, tuple)) or len(v) != n:
        raise Refused("bad_request", f"formation: {key} must be a list of {n} numbers (one per step)")
    return [float(x) for x in v]


def resolve_formation(daemon: Daemon, node: StationNode, now: float,
                      req: OperatorRequest) -> tuple[list[str], dict[str, Scenario], float]:
    """Check and plan a formation request: (ids, drone id -> scenario, duration), or raise
    :class:`Refused` naming the first reason (nothing is changed)."""
    from groundstation import formation as fm

    args = req.args
    known = {"shape", "t", "spacing", "radius", "heading", "rows", "cx", "cy", "z", "rel", "speed", "accel",
             "name"}
    for k in args:
        if k.split(".")[0] not in ("ids", "pts", "auth") and k not in known:
            raise Refused("bad_request", f"formation: unexpected argument {k!r}"[:256])
    try:
        ids = split_chunks(args, "ids")
        tags = "".join(split_chunks(args, "auth", sep="\x00"))
    except ConfigError as exc:
        raise Refused("bad_request", f"formation: {exc}"[:256]) from None
    if not ids:
        raise Refused("bad_request", "formation: no drones named (ids)")
    if len(set(ids)) != len(ids):
        raise Refused("bad_request", "formation: a drone is named twice")
    nodes = daemon.nodes
    for did in ids:
        if did not in nodes:
            raise Refused("unknown_drone", f"formation refused: drone {did[:64]!r} is not served by this ground "
                          f"station (serves: {', '.join(nodes)})"[:256])
    # every drone's authority: its tag over the request
    if len(tags) != TAG_HEX * len(ids):
        raise Refused("auth", "formation refused: authentication failed (a tag per drone is needed)")
    body = request_body(req)
    keys = daemon._keys
    for i, did in enumerate(ids):
        if not hmac.compare_digest(tags[TAG_HEX * i:TAG_HEX * (i + 1)], member_tag(keys[did], did, body)):
            raise Refused("auth", f"formation refused: authentication failed for drone {did} (wrong key?)")
    if daemon.stopping:
        raise Refused("refused", "formation refused: the ground station is shutting down")
    for did in ids:
        st = nodes[did].station
        if st.mode != StationMode.FLIGHT:
            raise Refused("refused", f"formation refused: drone {did} is not flying (mode {st.mode})")
    start = [nodes[did].station.refs.at(now) for did in ids]
    n = len(ids)
    tilt = min(nodes[did].config.tilt_max for did in ids)
    try:
        speed = args.get("speed", 0.5)
        lim = fm.Limits.from_tilt(tilt, v_max=float(speed))  # type: ignore[arg-type]
        if "accel" in args:
            lim = fm.Limits(v_max=lim.v_max, a_max=float(args["accel"]))  # type: ignore[arg-type]
        if any(k.startswith("pts.") for k in args):
            flat = read_floats(args, "pts")
            if len(flat) != 3 * n:
                raise Refused("bad_request", f"formation: {len(flat)} point coordinates for {n} drones")
            plan = fm.plan_points(start, [flat[3 * i:3 * i + 3] for i in range(n)], lim)
        else:
            shapes = args.get("shape")
            if not isinstance(shapes, str) or not shapes:
                raise Refused("bad_request", "formation: shape (grid, circle or line per step) or pts needed")
            names = shapes.split(",")
            k = len(names)
            ts = _floats(args, "t", k)
            sp, rad, hd, rows = (_floats(args, key, k, d) for key, d in
                                 (("spacing", 0.8), ("radius", 1.5), ("heading", 0.0), ("rows", 1.0)))
            cx, cy = _floats(args, "cx", k, 0.0), _floats(args, "cy", k, 0.0)
            if args.get("rel", False):
                mx = sum(p[0] for p in start) / n
                my = sum(p[1] for p in start) / n
                cx, cy = [c + mx for c in cx], [c + my for c in cy]
            zs = _floats(args, "z", k) if "z" in args else [sum(p[2] for p in start) / n] * k
            steps = []
            for j in range(k):
                if names[j] not in set(fm.Shape):
                    raise Refused("bad_request", f"formation: unknown shape {names[j][:32]!r} (grid, circle, line)")
                if rows[j] != int(rows[j]) or rows[j] < 1:
                    raise Refused("bad_request", "formation: rows must be whole numbers >= 1")
                if min(sp[j], rad[j]) <= 0:
                    raise Refused("bad_request", "formation: spacing and radius must be > 0")
                steps.append(fm.Step(ts[j], fm.Shape(names[j]), spacing=sp[j], radius=rad[j], center=(cx[j], cy[j]),
                                     heading=hd[j], rows=int(rows[j]), z=zs[j]))
            plan = fm.plan(fm.FleetScenario(tuple(steps)), start, lim)
    except ConfigError as exc:
        raise Refused("bad_request", f"formation refused: {exc}"[:256]) from None
    except (TypeError, ValueError) as exc:
        raise Refused("bad_request", f"formation: bad argument ({exc})"[:256]) from None
    label = args.get("name") if isinstance(args.get("name"), str) else "formation"
    scenarios = fm.plan_scenarios(plan, ids, str(label) or "formation")
    for did in ids:
        try:
            scenarios[did].check_volume(nodes[did].config.volume)
        except ConfigError as exc:
            raise Refused("refused", f"formation refused: drone {did}: {exc}"[:256]) from None
    core = daemon.core
    sep = core.plan_separation
    if sep > 0:
        bad = fm.check_plan(plan, sep)
        if bad:
            raise Refused("refused", f"formation refused: {bad[0].describe(ids)} "
                          f"({core.separation_why()})"[:256])
        why = daemon.core.guard_scenarios(now, scenarios, with_each_other=False)  # check_plan did
        if why is not None:
            raise Refused("refused", ("formation " + why)[:256])
    return ids, scenarios, plan.end


def apply_formation(daemon: Daemon, node: StationNode, now: float, req: OperatorRequest) -> OperatorReply:
    """Check, plan and start a formation (all or none); the reply."""
    from groundstation.daemon import log_event

    try:
        ids, scenarios, duration = resolve_formation(daemon, node, now, req)
    except Refused as r:
        import logging

        log_event(logging.WARNING, "formation_refused", drone=node.id, code=r.code, reason=r.message)
        return OperatorReply(False, r.message[:256], {"by": "groundstation", "code": r.code})
    nodes = daemon.nodes
    before = {did: (nodes[did].station.refs.scenario, nodes[did].station.refs.elapsed(now)) for did in ids}
    done: list[str] = []
    for did in ids:
        sub = OperatorRequest(req.seq, req.t, Op.SCENARIO, {}, req.bind, req.expires)
        rep = nodes[did].apply_request(now, sub, scenario=scenarios[did], stopping=daemon.stopping)
        if not rep.ok:  # checked above: not expected; undo what started
            for d in done:
                sc, el = before[d]
                nodes[d].station.refs.play(sc, now - el)
            return OperatorReply(False, f"formation refused: drone {did}: {rep.message}"[:256],
                                 {"by": "groundstation", "code": str(rep.data.get("code", "refused"))})
        done.append(did)
    goals = [scenarios[d].points[-1][1:] for d in ids]
    data: dict[str, Any] = {"by": "groundstation", "code": "ok", "n": len(ids), "duration": round(duration, 3)}
    data.update(float_chunks([round(v, 4) for g in goals for v in g], "goal", per=MAX_LIST - MAX_LIST % 3))
    return OperatorReply(True, f"formation started for {len(ids)} drones ({duration:.1f} s)", data)


def apply_fleet_op(daemon: Daemon, node: StationNode, now: float, req: OperatorRequest) -> OperatorReply:
    """Answer a fleet request (``fleet_status`` or ``formation``)."""
    try:
        if req.op == Op.FLEET_STATUS:
            return fleet_status(daemon, now, req)
        return apply_formation(daemon, node, now, req)
    except MamboError as exc:
        return OperatorReply(False, f"{req.op}: {exc}"[:256], {"by": "groundstation", "code": "bad_request"})


__all__ = ["STATUS_PAGE", "StatusRow", "apply_fleet_op", "formation_args",
           "member_tag", "pack_status", "request_body", "sign_formation", "status_row", "unpack_status"]
