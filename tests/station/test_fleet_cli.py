"""Operator commands for several drones and the fleet view (issue 14.4), in real processes.

- pure: ``--drone`` selections (all, lists, ranges), the fleet view's rows, worst first, and
  what several drones may not share (one go-to target, one absolute scenario: ``{id}``);
- real processes on loopback: ``groundstation fleet-config --drones 4`` plus a fifth
  section by hand (``fl-004``, a drone with no emulator entry), the key of ``fl-003`` made
  wrong in the station's file, ``drone-emulator run --fleet 4`` and ``groundstation run``;
  then the CLI as an operator runs it (the commands in subprocesses, the polls of the view
  in this process): ``takeoff --drone all`` (the three good drones
  airborne, ``fl-003`` and ``fl-004`` refused, each on its own line, rc 1), a separate
  ``goto`` per drone, ``goto --drone all`` refused before anything is sent, ``fleet --json``
  showing all five with the two failed ones first and the three flying at their targets,
  ``land --drone fl-000..fl-002`` (rc 0). Between: the view is one ``fleet_status`` reply
  (five rows); ``formation --drone all`` refused as a whole (two drones not flying, all or
  none); a circle of the three flown (each within 0.1 m of its slot); a rotation of places
  refused one drone at a time (``goto``) and flown as one formation (``--points``); a circle
  too small for ``station.min_separation`` refused as a whole, nothing moved.
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
GS = [sys.executable, "-m", "groundstation.cli"]


def test_selection_parsing() -> None:
    from groundstation.commands.operator import Selection, parse_selection
    from mambo.errors import ConfigError

    assert parse_selection("all") == Selection(every=True)
    assert parse_selection("1") == Selection(("1",)) and parse_selection("1").single == "1"
    assert parse_selection("1,2,5").ids == ("1", "2", "5")
    assert parse_selection("fc-008..fc-011,x,fc-009").ids == ("fc-008", "fc-009", "fc-010", "fc-011", "x")
    assert parse_selection("d1..d3").ids == ("d1", "d2", "d3")
    assert parse_selection("a,a").single == "a"
    for bad, why in [("all,1", "cannot be combined"), ("1,,2", "empty id"), ("fc-003..fc-001", "is empty"),
                     ("a-1..b-3", "same prefix"), ("x..y", "same prefix"), ("d0..d1000", "at most 1000"),
                     ("a b", "is not allowed"), ("a/1..a/3", "is not allowed")]:
        with pytest.raises(ConfigError, match=why):
            parse_selection(bad)


def test_fleet_rows_worst_first() -> None:
    from groundstation.fleet_view import Severity, fleet_rows, render

    ok = {"mode": "flight", "drone_mode": "flying", "mocap": "fresh", "x": 0.0, "y": 0.0, "z": 1.0,
          "x_ref": 0.0, "y_ref": 0.0, "z_ref": 1.0, "drone_seen_s": 0.02, "warnings": "none", "auth": "ok",
          "loss_rate": 0.01, "late_p99_recent_ms": 0.4}
    off = dict(ok, x=0.4)  # 0.4 m from its reference: degraded
    far = dict(ok, x=0.1)
    idle = dict(ok, mode="idle", drone_seen_s=None, x=5.0)  # never heard: alarm; no error on the ground
    rows = fleet_rows({"a": ok, "b": off, "c": "no reply within 5 s", "d": idle, "e": far})
    assert [r.drone for r in rows] == ["c", "d", "b", "e", "a"]
    assert [r.severity for r in rows] == [Severity.FAILED, Severity.ALARM, Severity.DEGRADED, Severity.OK, Severity.OK]
    assert rows[1].pos_err is None and "no telemetry" in rows[1].alarms
    assert abs(rows[2].pos_err - 0.4) < 1e-12 and "position error 0.40 m" in rows[2].alarms
    text = render(rows)
    assert text.splitlines()[0] == "5 drones: 1 failed, 1 alarm, 1 degraded, 2 ok"
    assert [ln.split()[0] for ln in text.splitlines()[3:]] == ["c", "d", "b", "e", "a"]
    assert rows[0].as_dict()["severity"] == "failed"


# -- real processes --------------------------------------------------------------------------------

def _gs(args: list[str], env: dict[str, str], cwd: Path, timeout: float = 60.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*GS, *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)


def _gs_here(args: list[str]) -> tuple[int, str, str]:
    """The same command line in this process (the polls: no interpreter start-up each time
    on a loaded machine); (rc, stdout, stderr)."""
    import contextlib
    import io

    from groundstation.cli import main

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main(args)
    return rc, out.getvalue(), err.getvalue()


def _fleet(common: list[str], drone: str = "all") -> dict[str, dict[str, Any]]:
    rc, out, err = _gs_here(["fleet", "--drone", drone, "--json", *common])
    assert rc in (0, 1), err
    view = json.loads(out)
    return {d["drone"]: d for d in view["drones"]} | {"_order": [d["drone"] for d in view["drones"]]}  # type: ignore[dict-item]


def _alive(*procs: subprocess.Popen[str]) -> None:
    """Both processes still running (else their exit codes and the end of their stderr)."""
    dead = [p for p in procs if p.poll() is not None]
    assert not dead, [(str(p.args)[-120:], p.returncode, (p.stderr.read() if p.stderr else "")[-2000:]) for p in dead]


def _formation(argv: list[str], common: list[str]) -> dict[str, tuple[float, float, float]]:
    """``groundstation formation ARGV --json`` accepted: each drone's final slot."""
    rc, out, err = _gs_here(["formation", *argv, "--json", *common])
    assert rc == 0, (out, err)
    got = json.loads(out)
    assert got["ok"] and got["message"].startswith("formation started for "), got
    return {d["drone"]: tuple(d["goal"]) for d in got["drones"]}


def _reach(common: list[str], ids: list[str], goals: dict[str, tuple[float, float, float]],
           within: float = 0.1, bound: float = 30.0) -> None:
    """Every drone of ``ids`` at its goal (reference there, measured within ``within`` m)."""
    deadline = time.monotonic() + bound
    while True:
        view = _fleet(common, ",".join(ids))
        there = [d for d in ids if np.allclose([view[d]["data"][k] for k in ("x_ref", "y_ref", "z_ref")], goals[d],
                                               atol=1e-3)
                 and view[d]["row"]["pos_err_m"] is not None and view[d]["row"]["pos_err_m"] < within]
        if len(there) == len(ids):
            return
        assert time.monotonic() < deadline, {d: (view[d]["data"], goals[d]) for d in ids}
        time.sleep(0.3)


def test_takeoff_goto_land_a_fleet_with_one_wrong_key_and_one_missing_drone(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from protocol.auth import generate_key
    from protocol.zenoh_transport import free_tcp_port

    kf = tmp_path / "fleet.key"
    kf.write_text(generate_key().hex())
    out = tmp_path / "station.toml"
    env = dict(os.environ, MAMBO_KEY_DIR=str(tmp_path / "keys"),
               PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    env.pop("MAMBO_DRONE_KEY", None)
    monkeypatch.setenv("MAMBO_KEY_DIR", env["MAMBO_KEY_DIR"])  # the in-process commands' seq files
    monkeypatch.delenv("MAMBO_DRONE_KEY", raising=False)
    rc, _o, err = _gs_here(["fleet-config", "--drones", "4", "--id-prefix", "fl", "--fleet-key-file", str(kf),
                            "--out", str(out)])
    assert rc == 0, err
    text = out.read_text()
    head, sep, rest = text.partition("[drones.fl-003]\n")
    rest = rest.replace('key = "', f'key = "{generate_key().hex()}"  # wrong: was "', 1)
    text = head + sep + rest + ('\n[drones.fl-004]\n# no emulator entry\nkey = "' + generate_key().hex() + '"\n'
                                "volume = { x = [-2.0, 2.0], y = [0.5, 4.5], z = [0.2, 2.0] }\n")
    out.write_text(text)
    port = free_tcp_port()
    ep = f"tcp/127.0.0.1:{port}"
    common = ["--config", str(out), "--connect", ep]
    # as deployed (deploy/systemd: --realtime): at stock priority on a machine loaded ~10x its
    # cores the station's ticks ran 1.2 s late and the drones crashed before the view
    gs = subprocess.Popen([*GS, "--log-level", "WARNING", "run", "--config", str(out), "--listen", ep, "--realtime"],
                          cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    emu = subprocess.Popen([sys.executable, "-m", "drone_emulator", "run", "--fleet", "4", "--id", "fl",
                            "--fleet-key-file", str(kf), "--connect", ep, "--log-level", "WARNING", "--realtime"],
                           cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    good = ["fl-000", "fl-001", "fl-002"]
    try:
        # goto for several is refused before anything is sent (while the processes start)
        refused = subprocess.Popen([*GS, "goto", "--drone", "all", "--x", "0", "--y", "0", *common], cwd=tmp_path,
                                   env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        o, e = refused.communicate(timeout=60)
        assert refused.returncode == 2 and o == "" and "one go-to target for all drones" in e, e

        # the station up and the good drones heard, with fresh mocap
        deadline = time.monotonic() + 45.0
        while True:
            _alive(gs, emu)
            rc, out_, err_ = _gs_here(["fleet", "--drone", ",".join(good), "--json", *common])
            if rc == 0:
                view = json.loads(out_)
                if all(d["data"].get("drone_seen_s") is not None and d["data"].get("mocap") == "fresh"
                       for d in view["drones"]):
                    break
            assert time.monotonic() < deadline, (out_, err_)
            time.sleep(0.5)

        # take-off of all: the good ones airborne (retried on "no fresh mocap" as the other
        # tests do), the two bad ones refused on their own lines
        todo = "all"
        lines: dict[str, str] = {}
        while True:
            _alive(gs, emu)
            r = _gs(["takeoff", "--drone", todo, *common], env, tmp_path)
            if todo == "all":
                first = r
            for ln in (r.stdout + r.stderr).splitlines():
                if ln.startswith("drone "):
                    lines[ln.split(":")[0].split()[1]] = ln
            retry = [d for d in good if d not in lines or "no fresh mocap" in lines[d]
                     or "no telemetry from drone" in lines[d]]
            if not retry:
                break
            assert time.monotonic() < deadline, (r.stdout, r.stderr)
            todo = ",".join(retry)
            time.sleep(0.5)
        for d in good:
            assert f"drone {d}: takeoff: airborne at z = " in lines[d], lines[d]
        assert lines["fl-003"].startswith("drone fl-003: takeoff: REFUSED: take-off refused: "), lines
        assert "refused for a bad MAC, none accepted (key mismatch?)" in lines["fl-003"], lines
        assert lines["fl-004"].startswith("drone fl-004: takeoff: REFUSED: take-off refused: no "), lines
        assert "for drone fl-004" in lines["fl-004"], lines
        assert re.search(r"groundstation takeoff: [23] of 5 drones failed: .*fl-003, fl-004$", first.stderr, re.M), first.stderr
        assert first.returncode == 1

        # separate go-tos, 0.3 m in +x from where each is
        view = _fleet(common)
        targets = {}
        for d in good:
            row = view[d]
            assert row["rc"] == 0 and row["data"]["mode"] == "flight", row
            targets[d] = (round(row["data"]["x_ref"] + 0.3, 3), round(row["data"]["y_ref"], 3))
        procs = [subprocess.Popen([*GS, "goto", "--drone", d, "--x", str(x), "--y", str(y), *common], cwd=tmp_path,
                                  env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
                 for d, (x, y) in targets.items()]
        for p, d in zip(procs, targets, strict=True):
            o, e = p.communicate(timeout=60)
            assert p.returncode == 0, (d, e)
            assert o.startswith(f"drone {d}: goto: "), o

        # the view: all five, the two failed ones first, the three flying at their targets
        deadline = time.monotonic() + 20.0
        while True:
            view = _fleet(common)
            order = view["_order"]
            assert sorted(order) == [*good, "fl-003", "fl-004"], order
            assert set(order[:2]) == {"fl-003", "fl-004"}, order
            for d in ("fl-003", "fl-004"):
                assert view[d]["row"]["severity"] == "alarm", view[d]["row"]
                assert "no telemetry from the drone yet" in view[d]["row"]["alarms"], view[d]["row"]
            rows = {d: view[d]["row"] for d in good}
            assert all(rw["mode"] == "flight" for rw in rows.values()), rows
            there = all(abs(view[d]["data"]["x_ref"] - targets[d][0]) < 1e-6 and rows[d]["pos_err_m"] is not None
                        and rows[d]["pos_err_m"] < 0.1 for d in good)
            if there:
                break
            assert time.monotonic() < deadline, rows
            time.sleep(0.5)
        rc, out_, err_ = _gs_here(["status", "--drone", "all", *common])  # the table: worst first
        assert rc == 0, err_
        table = out_.splitlines()
        assert table[0].startswith("5 drones: 2 alarm"), out_
        assert {table[3].split()[0], table[4].split()[0]} == {"fl-003", "fl-004"}, out_
        rc, out_, err_ = _gs_here(["fleet", "--watch", "0.2", "--count", "2", *common])  # refreshed: two views
        assert rc == 0, err_
        assert sum(ln.startswith("5 drones: ") for ln in out_.splitlines()) == 2, out_

        # the view came in one fleet_status reply: a row for each of the five drones served
        from groundstation.commands.operator import request
        from groundstation.config import load
        from groundstation.fleet_ops import unpack_status

        code, rep = request("fl-000", "fleet_status", {}, cfg=load(str(out)), connect=[ep])
        assert code == 0, rep
        assert sorted(unpack_status(rep.data)) == [*good, "fl-003", "fl-004"] and rep.data["next"] is None

        # formations (groundstation formation): all or none. All five: refused as a whole, two
        # are not flying
        rc, out_, err_ = _gs_here(["formation", "--drone", "all", "circle", "--radius", "0.8", *common])
        assert rc == 1 and out_ == "", (out_, err_)
        assert err_.count("REFUSED: formation refused: drone fl-003 is not flying (mode idle)") == 5, err_
        assert "refused for all 5 drones (all or none)" in err_, err_
        goals = _formation(["--drone", "fl-000..fl-002", "circle", "--radius", "0.8", "--speed", "1.0",
                            "--accel", "0.8"], common)
        _reach(common, good, goals)
        # a rotation of places (each to the next one's slot): refused one drone at a time, safe
        # together
        nxt = {d: goals[good[(i + 1) % 3]] for i, d in enumerate(good)}
        rc, _o, err_ = _gs_here(["goto", "--drone", "fl-000", "--x", str(nxt["fl-000"][0]), "--y",
                                 str(nxt["fl-000"][1]), *common])
        assert rc == 1 and "comes within" in err_, err_
        pts = tmp_path / "rotate.csv"
        pts.write_text("id,x,y,z\n" + "".join(f"{d},{x},{y},{z}\n" for d, (x, y, z) in nxt.items()))
        goals = _formation(["--drone", "fl-000..fl-002", "--points", str(pts), "--speed", "1.0",
                            "--accel", "0.8"], common)
        assert all(np.allclose(goals[d], nxt[d], atol=1e-3) for d in good), (goals, nxt)
        _reach(common, good, goals)
        # a formation that would bring two drones too close: refused as a whole, nothing moves
        rc, out_, err_ = _gs_here(["formation", "--drone", "fl-000..fl-002", "circle", "--radius", "0.1", *common])
        assert rc == 1 and "come within" in err_ and "station.min_separation 0.3 m + station.plan_margin 0.1 m" in err_, err_
        view = _fleet(common, "fl-000..fl-002")
        assert all(np.allclose([view[d]["data"][k] for k in ("x_ref", "y_ref", "z_ref")], goals[d], atol=1e-3)
                   for d in good), view

        # land the three (a range); the two on the ground stay as they are
        r = _gs(["land", "--drone", "fl-000..fl-002", *common], env, tmp_path)
        assert r.returncode == 0, r.stderr
        assert [ln.split(":")[0] for ln in r.stdout.splitlines()] == [f"drone {d}" for d in good], r.stdout
        view = _fleet(common, "fl-000..fl-002")
        assert all(view[d]["data"]["mode"] in ("landing", "idle") for d in good), view
    finally:
        for p in (emu, gs):
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for p in (emu, gs):
            try:
                p.communicate(timeout=30)
            except subprocess.TimeoutExpired:
                p.kill()
                p.communicate()
    assert gs.returncode == 0, gs.stderr
    assert emu.returncode == 0, emu.stderr


def test_a_scenario_per_drone_through_id(tmp_path: Path) -> None:
    """``scenario --drone a,b 'plans/{id}.toml'``: each drone's own file travels as its points;
    without ``{id}``, or for ``goto``, several drones are refused before anything is sent."""
    from groundstation.cli import build_parser
    from groundstation.commands.operator import build_args, check_several
    from mambo.errors import ConfigError

    for did, x in (("a", 0.5), ("b", -0.5)):
        (tmp_path / f"{did}.toml").write_text(
            f'name = "hop-{did}"\nkind = "linear"\nz = 1.0\n\n[[point]]\nt = 0.0\nx = {x}\ny = 0.0\n\n'
            f"[[point]]\nt = 4.0\nx = {x + 0.2}\ny = 0.0\n")
    args = build_parser(["scenario"]).parse_args(["scenario", "--drone", "a,b", str(tmp_path / "{id}.toml")])
    check_several(args)
    pa, pb = build_args(args, "a")["points"], build_args(args, "b")["points"]
    assert pa[1] == 0.5 and pb[1] == -0.5 and pa[5] == 0.7, (pa, pb)
    for argv in (["scenario", "--drone", "a,b", "paper"], ["scenario", "--drone", "all"],
                 ["goto", "--drone", "d1..d2", "--x", "0", "--y", "0"]):
        args = build_parser([argv[0]]).parse_args(argv)
        with pytest.raises(ConfigError, match="--drone"):
            check_several(args)
    one = build_parser(["goto"]).parse_args(["goto", "--drone", "d1", "--x", "0", "--y", "0"])
    check_several(one)  # one drone: fine


def test_the_telemetry_view_lists_the_worst_first() -> None:
    from groundstation.commands.telemetry import rows

    st = {"a": {"station": {"mode": "flight", "mocap": "fresh"}},
          "b": {"station": {"mode": "landing", "mocap": "fresh"}},
          "c": {"station": {"mode": "flight", "mocap": "hold"}},
          "d": {"station": {"mode": "flight", "mocap": "fresh"}, "drone": {"link": {"jb_lost": 5, "jb_applied": 95}}}}
    assert [r[0] for r in rows(st)] == ["c", "b", "d", "a"]
