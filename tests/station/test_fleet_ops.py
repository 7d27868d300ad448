"""The fleet requests' wire format and the CLI's fleet poll (pure; the real processes are in
tests/station/test_fleet_cli.py): a ``fleet_status`` reply of 256 drones with the longest
ids and texts within the message limits and back to the rows the view reads; pages; the
formation request's per-drone tags (the station re-encodes the request it decoded: the same
bytes); the per-drone points plan (a swap of places safe only as a whole); the fallback of
the fleet view to per-drone polls against a station without the op."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from groundstation.commands.operator import EXIT_OK, EXIT_USAGE, poll_fleet
from groundstation.fleet_ops import (
    STATUS_PAGE,
    StatusRow,
    formation_args,
    member_tag,
    pack_status,
    request_body,
    sign_formation,
    split_chunks,
    unpack_status,
)
from groundstation.fleet_view import Severity, fleet_rows
from groundstation.formation import Limits, check_plan, plan_points, plan_scenarios
from protocol.auth import OperatorCodec, generate_key
from protocol.messages import OperatorReply, OperatorRequest
from protocol.schema import MAX_MAP
from protocol.wire import MAX_MESSAGE_BYTES, decode_message, encode_message


def _row(i: int, **kw: Any) -> StatusRow:
    base: dict[str, Any] = dict(drone=f"{'d' * 28}{i:04d}", mode="flight", drone_mode="flight", mocap="fresh",
                                pos=(0.1 * i, 0.0, 1.0), ref=(0.1 * i, 0.05, 1.0), loss=0.01, seen=0.02)
    base.update(kw)
    return StatusRow(**base)


def test_fleet_status_of_256_drones_fits_one_reply_and_unpacks_to_the_view() -> None:
    rows = [_row(i, warnings=f"mocap rate {i} Hz " * 12, failure=("f" * 200 if i % 3 == 0 else ""))
            for i in range(300)]
    rows[5] = _row(5, pos=None, loss=None, seen=None, crashed=True, auth="12 mocap samples refused", stepped_down=77)
    data = pack_status(rows, total=300, station={"late_p99_recent_ms": 0.42})
    assert data["n"] == STATUS_PAGE and data["next"] == STATUS_PAGE and len(data) <= MAX_MAP
    wire = encode_message(OperatorReply(True, "ok", data))
    assert len(wire) < MAX_MESSAGE_BYTES, len(wire)
    back = unpack_status(decode_message(OperatorReply, wire).data)
    assert list(back) == [r.drone for r in rows[:STATUS_PAGE]]
    d7 = back[rows[7].drone]
    assert d7["x"] == pytest.approx(0.7) and d7["y_ref"] == 0.05 and d7["mode"] == "flight"
    assert d7["loss_rate"] == 0.01 and d7["late_p99_recent_ms"] == 0.42
    d5 = back[rows[5].drone]
    assert d5["x"] is None and d5["drone_seen_s"] is None and "loss_rate" not in d5 and d5["crashed"]
    assert d5["auth"] == "12 mocap samples refused" and d5["stepped_down"] == 77
    view = {r.drone: r for r in fleet_rows(back)}
    assert view[rows[5].drone].severity == Severity.ALARM
    assert "stepped down (epoch 77)" in view[rows[5].drone].alarms
    # texts past the budget keep their flags: still an alarm, the text named as not sent
    late = [d for d in back.values() if d["warnings"] != "none" and "not in this reply" in d["warnings"]]
    assert late and all(view[d["drone"]].severity == Severity.ALARM for d in late)
    # the second page
    rest = unpack_status(pack_status(rows[STATUS_PAGE:], total=300, offset=STATUS_PAGE))
    assert list(rest) == [r.drone for r in rows[STATUS_PAGE:]]


def test_formation_tags_cover_the_request_as_the_station_decodes_it() -> None:
    ids = ["a", "b", "c"]
    keys = {d: generate_key() for d in ids}
    args = formation_args(ids, steps=[{"t": 0.0, "shape": "circle", "radius": 1.2}], speed=0.4)
    req = sign_formation(OperatorRequest(9, 12.5, "formation", args, 77, 100.0), keys, ids)
    got = OperatorCodec("a", keys["a"]).decode(OperatorCodec("a", keys["a"]).encode(req))
    body = request_body(got)
    tags = "".join(split_chunks(got.args, "auth", sep="\x00"))
    assert [tags[16 * i:16 * i + 16] == member_tag(keys[d], d, body) for i, d in enumerate(ids)] == [True] * 3
    other = request_body(OperatorRequest(9, 12.5, "formation", dict(args, speed=0.5), 77, 100.0))
    assert member_tag(keys["b"], "b", other) != tags[16:32]  # another request: another tag
    assert member_tag(generate_key(), "b", body) != tags[16:32]  # another key: another tag


def test_a_rotation_of_places_is_safe_as_a_whole() -> None:
    start = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 1.0], [0.5, 0.87, 1.0]])
    fp = plan_points(start, np.roll(start, -1, axis=0), Limits())
    assert not check_plan(fp, 0.3)  # together: the closest is half a side
    sc = plan_scenarios(fp, ["a", "b", "c"])
    assert sc["a"].kind == "minjerk" and sc["a"].points[0][1:] == (0.0, 0.0, 1.0)
    assert sc["a"].points[-1][1:] == (1.0, 0.0, 1.0) and sc["a"].duration == fp.end
    assert check_plan(plan_points(start, start[[1, 0, 2]], Limits()), 0.3)  # a head-on swap: refused


def test_the_fleet_view_falls_back_to_per_drone_polls() -> None:
    ids = ["a", "b", "c"]
    each_calls: list[list[str]] = []

    def each(rest: list[str]) -> dict[str, tuple[int, Any]]:
        each_calls.append(rest)
        return {d: (EXIT_OK, OperatorReply(True, "ok", {"mode": "idle"})) for d in rest}

    def old(via: str, off: int) -> tuple[int, Any]:  # a station without the op
        return EXIT_USAGE, OperatorReply(False, "malformed request", {"code": "bad_request"})

    got = poll_fleet(ids, old, each)
    assert list(got) == ids and each_calls == [ids]

    pages: list[tuple[str, int]] = []
    rows = [_row(i) for i in range(3)]
    names = [r.drone for r in rows]

    def new(via: str, off: int) -> tuple[int, Any]:  # a station serving the first three, 2 rows a page
        pages.append((via, off))
        if via not in names[:3]:
            return EXIT_OK, OperatorReply(True, "ok", pack_status(rows[3:], total=1))  # another station
        return EXIT_OK, OperatorReply(True, "ok", pack_status(rows[off:min(off + 2, 3)], total=3, offset=off))

    rows.append(_row(3))
    names.append(rows[3].drone)
    each_calls.clear()
    got = poll_fleet(names, new, each)
    assert pages == [(names[0], 0), (names[0], 2), (names[3], 0)]  # two pages, then the other station
    assert each_calls == []
    assert list(got) == names and all(got[d][1].data["mode"] == "flight" for d in names)
    pages.clear()
    got = poll_fleet([*names, "x"], new, each)  # "x": on no station's rows: polled on its own
    assert each_calls == [["x"]] and pages[-1] == ("x", 0)


def test_the_formation_command_builds_its_request(tmp_path: Any) -> None:
    """``groundstation formation``: a shape (centred on the drones unless --center), the tour
    (grid -> circle -> line -> grid, ``--dwell`` s apart), a fleet scenario file (timed
    steps, absolute centres), per-drone points; one of them only."""
    import math

    from groundstation.cli import build_parser
    from groundstation.commands.formation import build
    from mambo.errors import ConfigError

    def args(*argv: str) -> Any:
        return build_parser(["formation"]).parse_args(["formation", *argv])

    ids = ["a", "b"]
    z = {"a": 1.0, "b": 1.2}
    one = build(args("circle", "--radius", "1.2"), ids, z)
    assert one["shape"] == "circle" and one["radius"] == [1.2] and one["rel"] is True and "z" not in one
    line = build(args("line", "--heading", "90", "--center", "1,-2", "--z", "0.8"), ids, z)
    assert line["rel"] is False and line["cx"] == [1.0] and line["cy"] == [-2.0] and line["z"] == [0.8]
    assert line["heading"][0] == pytest.approx(math.pi / 2)
    tour = build(args("tour", "--dwell", "10"), ids, z)
    assert tour["shape"] == "grid,circle,line,grid" and tour["t"] == [0.0, 10.0, 20.0, 30.0]
    plan = tmp_path / "tour.toml"
    plan.write_text('radius = 1.0\nz = 1.1\n[[step]]\nt = 0\nformation = "grid"\n'
                    '[[step]]\nt = 12\nformation = "circle"\ncenter = [0.5, 0.0]\n')
    fp = build(args("--plan", str(plan)), ids, z)
    assert fp["shape"] == "grid,circle" and fp["cx"] == [0.0, 0.5] and fp["z"] == [1.1, 1.1] and fp["rel"] is False
    pts = tmp_path / "p.csv"
    pts.write_text("id,x,y\nb,1,2\na,3,4\n")
    pp = build(args("--points", str(pts)), ids, z)
    assert pp["pts.0"] == [3.0, 4.0, 1.0, 1.0, 2.0, 1.2]  # in id order, z from each drone's z_r
    with pytest.raises(ConfigError, match="no point for drone c"):
        build(args("--points", str(pts)), [*ids, "c"], z)
    with pytest.raises(ConfigError, match="give one of"):
        build(args("grid", "--plan", str(plan)), ids, z)


def test_the_vectorised_guard_helpers_equal_the_scalar_ones() -> None:
    """What ``StationCore.guard_scenarios`` samples and measures (numpy over the instants):
    ``Scenario.at`` and ``path_distance`` element by element."""
    from groundstation.formation import path_distance, polyline_segment_distance, sample_scenario
    from groundstation.references import Scenario

    rng = np.random.default_rng(1)
    for kind in ("step", "linear", "minjerk"):
        for _ in range(20):
            ts = np.cumsum(rng.uniform(0.1, 3.0, int(rng.integers(1, 6))))
            ts[0] = 0.0
            xyz = rng.normal(size=(len(ts), 3))
            sc = Scenario(tuple((float(t), float(x), float(y), float(z)) for t, (x, y, z) in zip(ts, xyz, strict=True)),
                          kind)
            tt = rng.uniform(-1.0, ts[-1] + 2.0, 200)
            assert np.array_equal(sample_scenario(sc, tt), np.array([sc.at(float(t)) for t in tt]))
    for _ in range(300):
        pts = rng.normal(size=(int(rng.integers(1, 8)), 3))
        q = rng.normal(size=(2, 3))
        seg = [tuple(q[0]), tuple(q[1])] if rng.random() < 0.7 else [tuple(q[0])]
        assert polyline_segment_distance(pts, seg[0], seg[-1]) == pytest.approx(
            path_distance([tuple(p) for p in pts], seg), abs=1e-9)
