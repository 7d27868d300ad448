"""No traceback reaches a user: every bad argument of ``groundstation``, ``mambo-lab`` and
``drone-emulator`` is one line on stderr naming it, with exit code 2 (docs/groundstation.md,
"What a user can get wrong").

Each case runs the real command line in a process of its own, as ``python -m groundstation.cli
...``, ``python -m experiments ...`` or ``python -m drone_emulator ...`` would: forked two at a
time by tests/cli_fork_server.py, which has imported the third-party packages once (numpy,
scipy, control, zenoh: about 3 s a case otherwise) and nothing of the project; each child
writes to its own file descriptors, runs the module as ``__main__`` and ends as ``python -m``
ends (exit code, traceback, shutdown). A few cases also run in a fresh interpreter, which must
give the same exit code, stdout and stderr (test_forked_runs_match_fresh_interpreters). None
needs a running daemon (the cases that get past parsing connect to a free port and end with
rc 3 "no ground station running" after ~1 s). Also: ``--version`` (fresh interpreters), and the
help of every subcommand (a description, examples, help for every option).
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import tomllib
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import pytest

ROOT = Path(__file__).resolve().parents[1]
GS = [sys.executable, "-m", "groundstation.cli"]
LAB = [sys.executable, "-m", "experiments"]
EMU = [sys.executable, "-m", "drone_emulator"]
COMMANDS = {"gs": GS, "lab": LAB, "emu": EMU}
PROGS = {"gs": "groundstation", "lab": "mambo-lab", "emu": "drone-emulator"}

# (id, cli, argv, expected rc, substring of the one stderr line). Placeholders: {dir} an
# existing directory, {missing} a path that does not exist, {file} an existing file, {port}
# a free TCP port on 127.0.0.1 (nothing listens there).
CASES: list[tuple[str, str, list[str], int, str]] = [
    # groundstation: paths
    ("gs-run-config-dir", "gs", ["run", "--config", "{dir}"], 2, "argument --config: {dir} is a directory"),
    ("gs-run-config-missing", "gs", ["run", "--config", "{missing}"], 2, "argument --config: {missing}: no such file"),
    ("gs-status-config-dir", "gs", ["status", "--config", "{dir}"], 2, "argument --config: {dir} is a directory"),
    ("gs-telemetry-config-missing", "gs", ["telemetry", "--config", "{missing}"], 2, "argument --config:"),
    ("gs-run-record-dir", "gs", ["run", "--record", "{dir}"], 2, "argument --record: {dir} is a directory"),
    ("gs-run-foxglove-0", "gs", ["run", "--foxglove", "0"], 2, "argument --foxglove: must be a whole number >= 1"),
    ("gs-run-realtime-value", "gs", ["run", "--realtime=yes"], 2, "argument --realtime: ignored explicit argument 'yes'"),
    ("gs-run-standby-value", "gs", ["run", "--standby=yes"], 2, "argument --standby: ignored explicit argument 'yes'"),
    ("gs-router-listen-bogus", "gs", ["router", "--listen", "bogus"], 2, "argument --listen: must look like"),
    ("gs-status-mode-bogus", "gs", ["status", "--mode", "router"], 2, "argument --mode: invalid choice: 'router'"),
    ("gs-telemetry-zenoh-config-missing", "gs", ["telemetry", "--zenoh-config", "{missing}"], 2,
     "argument --zenoh-config: {missing}: no such file"),
    ("gs-design-weights-dir", "gs", ["design", "--weights", "{dir}"], 2, "argument --weights:"),
    # groundstation: endpoints, drone ids
    ("gs-run-listen-bogus", "gs", ["run", "--listen", "bogus"], 2, "argument --listen: must look like"),
    ("gs-land-connect-no-port", "gs", ["land", "--connect", "tcp/127.0.0.1"], 2, "argument --connect:"),
    ("gs-reset-drone-space", "gs", ["reset", "--drone", "a b"], 2, "argument --drone: \"a b\" is not allowed"),
    ("gs-scenario-drone-slash", "gs", ["scenario", "--drone", "a/b", "paper"], 2, "argument --drone:"),
    ("gs-telemetry-drone-space", "gs", ["telemetry", "--drone", "a b"], 2, "argument --drone:"),
    # groundstation: several drones (--drone all, lists, ranges; issue 14.4)
    ("gs-takeoff-drone-all-combined", "gs", ["takeoff", "--drone", "all,1"], 2,
     "argument --drone: 'all,1': 'all' cannot be combined with other ids"),
    ("gs-land-drone-empty-item", "gs", ["land", "--drone", "1,,2"], 2, "argument --drone: '1,,2': an empty id between commas"),
    ("gs-estop-drone-range-reversed", "gs", ["estop", "--drone", "fc-003..fc-001"], 2,
     "argument --drone: range fc-003..fc-001 is empty"),
    ("gs-status-drone-range-prefix", "gs", ["status", "--drone", "a-1..b-3"], 2,
     "argument --drone: range a-1..b-3: both ends must be the same prefix followed by a number"),
    ("gs-goto-drone-all", "gs", ["goto", "--drone", "all", "--x", "0", "--y", "0"], 2,
     "groundstation goto: error: --drone: one go-to target for all drones would send them all to the same point"),
    ("gs-scenario-drone-list-no-id", "gs", ["scenario", "--drone", "1,2", "paper"], 2,
     "groundstation scenario: error: --drone: one scenario for 2 drones would fly them all on the same absolute points"),
    ("gs-formation-radius-0", "gs", ["formation", "circle", "--radius", "0"], 2,
     "argument --radius: must be a number in (0, 100], got '0'"),
    ("gs-formation-none", "gs", ["formation"], 2,
     "groundstation formation: error: formation: name a formation (grid, circle, line, tour), --plan FILE or --points FILE"),
    ("gs-formation-no-station", "gs", ["formation", "circle", "--connect", "tcp/127.0.0.1:{port}", "--timeout", "1"], 3,
     "groundstation formation: no ground station running at tcp/127.0.0.1:{port}"),
    ("gs-fleet-watch-0", "gs", ["fleet", "--watch", "0"], 2, "argument --watch: must be a positive number, got '0'"),
    ("gs-fleet-no-station", "gs", ["fleet", "--connect", "tcp/127.0.0.1:{port}", "--timeout", "1"], 3,
     "groundstation fleet: no ground station running at tcp/127.0.0.1:{port}"),
    # groundstation: numbers
    ("gs-takeoff-timeout-0", "gs", ["takeoff", "--timeout", "0"], 2, "argument --timeout: must be a positive number"),
    ("gs-status-timeout-nan", "gs", ["status", "--timeout", "nan"], 2, "argument --timeout: must be a positive number"),
    ("gs-estop-timeout-neg", "gs", ["estop", "--timeout", "-1"], 2, "argument --timeout: must be a positive number"),
    ("gs-takeoff-z-inf", "gs", ["takeoff", "--z", "inf"], 2, "argument --z:"),
    ("gs-goto-x-nan", "gs", ["goto", "--x", "nan", "--y", "0"], 2, "argument --x: must be a number in [-1000, 1000]"),
    ("gs-goto-x-absurd", "gs", ["goto", "--x", "-1e4", "--y", "0"], 2, "argument --x: must be a number in [-1000, 1000]"),
    ("gs-goto-x-missing", "gs", ["goto", "--y", "0"], 2, "the following arguments are required: --x"),
    ("gs-goto-x-word", "gs", ["goto", "--x", "left", "--y", "0"], 2, "argument --x: not a number: 'left'"),
    ("gs-telemetry-count-neg", "gs", ["telemetry", "--count", "-1"], 2, "argument --count: must be a whole number >= 0"),
    ("gs-telemetry-timeout-neg", "gs", ["telemetry", "--timeout", "-1"], 2, "argument --timeout: must be a number >= 0"),
    ("gs-design-delay-0", "gs", ["design", "--delay", "0", "--alpha", "0.5"], 2, "argument --delay: d: must be a whole number >= 1"),
    ("gs-design-delay-word", "gs", ["design", "--delay", "four"], 2, "argument --delay: not a whole number"),
    ("gs-design-alpha-1", "gs", ["design", "--delay", "3", "--alpha", "1"], 2, "argument --alpha: must be a number in (0, 1)"),
    ("gs-design-alpha-missing", "gs", ["design", "--delay", "3"], 2, "--alpha: give one alpha, or one per --delay"),
    # groundstation fleet-config (the station side of drone-emulator run --fleet N)
    ("gs-fleet-config-drones-missing", "gs", ["fleet-config"], 2, "the following arguments are required: --drones"),
    ("gs-fleet-config-drones-0", "gs", ["fleet-config", "--drones", "0"], 2, "argument --drones: must be a whole number >= 1, got '0'"),
    ("gs-fleet-config-drones-1001", "gs", ["fleet-config", "--drones", "1001"], 2, "argument --drones: must be a whole number <= 1000"),
    ("gs-fleet-config-prefix-slash", "gs", ["fleet-config", "--drones", "3", "--id-prefix", "a/b"], 2,
     "argument --id-prefix: 'a/b' is not allowed: expected 1 to 28 characters"),
    ("gs-fleet-config-spacing-small", "gs", ["fleet-config", "--drones", "3", "--spacing", "0.2"], 2,
     "argument --spacing: must be a number in [0.4, 10], got '0.2'"),
    ("gs-fleet-config-key-missing", "gs", ["fleet-config", "--drones", "3", "--fleet-key-file", "{missing}"], 2,
     "argument --fleet-key-file: {missing}: no such file"),
    ("gs-fleet-config-key-not-hex", "gs", ["fleet-config", "--drones", "3", "--fleet-key-file", "{file}",
                                           "--out", "{dir}/fleet-a.toml"], 2, "--fleet-key-file: {file}: not a hex key"),
    ("gs-fleet-config-out-exists", "gs", ["fleet-config", "--drones", "3", "--out", "{file}"], 2,
     "--out: {file} exists (give --force to overwrite it)"),
    ("gs-fleet-config-out-dir", "gs", ["fleet-config", "--drones", "3", "--out", "{dir}"], 2,
     "argument --out: {dir} is a directory, not a file"),
    # groundstation: the command line itself
    ("gs-log-level-bogus", "gs", ["--log-level", "bogus", "status"], 2, "argument --log-level: invalid choice: 'BOGUS' (choose from 'DEBUG'"),
    ("gs-unknown-command", "gs", ["bogus"], 2, "argument COMMAND: invalid choice: 'bogus'"),
    ("gs-unknown-option", "gs", ["status", "--bogus"], 2, "unrecognized arguments: --bogus"),
    ("gs-lab-command", "gs", ["experiment", "paper"], 2, "'experiment' moved"),
    # negative numbers are values: goto gets past parsing and finds no station (rc 3)
    ("gs-goto-negative-values", "gs",
     ["goto", "--x", "-0.1", "--y", "-1e-1", "--z", "1", "--connect", "tcp/127.0.0.1:{port}", "--timeout", "1"],
     3, "no ground station running at tcp/127.0.0.1:{port}"),
    # mambo-lab experiment paper
    ("lab-paper-t-end-0", "lab", ["experiment", "paper", "--t-end", "0"], 2, "argument --t-end: must be a number >= 1"),
    ("lab-paper-t-end-neg", "lab", ["experiment", "paper", "--t-end", "-1"], 2, "argument --t-end: must be a number >= 1"),
    ("lab-paper-seed-neg", "lab", ["experiment", "paper", "--seed", "-1"], 2, "argument --seed: must be a whole number >= 0"),
    ("lab-paper-out-file", "lab", ["experiment", "paper", "--out", "{file}"], 2, "argument --out: {file} exists and is not a directory"),
    ("lab-paper-delay-13", "lab", ["experiment", "paper", "--delay", "13"], 2, "argument --delay: must be a whole number <= 12"),
    ("lab-paper-workers-0", "lab", ["experiment", "paper", "--workers", "0"], 2, "argument --workers: must be a whole number >= 1"),
    ("lab-paper-variant-bogus", "lab", ["experiment", "paper", "--variant", "bogus"], 2, "argument --variant: invalid choice: 'bogus'"),
    # mambo-lab experiment sweep
    ("lab-sweep-only-bogus", "lab", ["experiment", "sweep", "--only", "bogus"], 2, "argument --only: invalid choice: 'bogus'"),
    ("lab-sweep-seed-neg", "lab", ["experiment", "sweep", "--seed", "-1"], 2, "argument --seed:"),
    ("lab-sweep-out-file", "lab", ["experiment", "sweep", "--out", "{file}"], 2, "argument --out:"),
    ("lab-experiment-which-missing", "lab", ["experiment"], 2, "the following arguments are required: {{paper,sweep,attacks,fleet}}"),
    # mambo-lab experiment fleet
    ("lab-fleet-drones-0", "lab", ["experiment", "fleet", "--drones", "0"], 2, "argument --drones: must be a whole number >= 1, got '0'"),
    ("lab-fleet-drones-201", "lab", ["experiment", "fleet", "--drones", "201"], 2, "argument --drones: must be a whole number <= 200, got '201'"),
    ("lab-fleet-spacing-small", "lab", ["experiment", "fleet", "--spacing", "0.1"], 2, "argument --spacing: must be a number in [0.4, 5], got '0.1'"),
    ("lab-fleet-dwell-short", "lab", ["experiment", "fleet", "--dwell", "1"], 2, "argument --dwell: must be a number in [5, 120], got '1'"),
    # mambo-lab demo
    ("lab-demo-t-end-0", "lab", ["demo", "--t-end", "0"], 2, "argument --t-end: must be a number >= 1"),
    ("lab-demo-t-end-neg", "lab", ["demo", "--t-end", "-1"], 2, "argument --t-end:"),
    ("lab-demo-seed-neg", "lab", ["demo", "--seed", "-1"], 2, "argument --seed: must be a whole number >= 0"),
    ("lab-demo-out-file", "lab", ["demo", "--out", "{file}"], 2, "argument --out: {file} exists and is not a directory"),
    ("lab-demo-delay-neg", "lab", ["demo", "--delay", "-1"], 2, "argument --delay: must be a whole number >= 0"),
    # mambo-lab soak
    ("lab-soak-duration-short", "lab", ["soak", "--duration", "5"], 2, "argument --duration: must be a number >= 10"),
    ("lab-soak-seed-neg", "lab", ["soak", "--seed", "-1"], 2, "argument --seed: must be a whole number >= 0"),
    ("lab-soak-out-file", "lab", ["soak", "--out", "{file}"], 2, "argument --out: {file} exists and is not a directory"),
    ("lab-soak-set-bogus", "lab", ["soak", "--set", "bogus=1", "--out", "{dir}"], 2, "unknown link config key(s): bogus"),
    ("lab-soak-set-no-value", "lab", ["soak", "--set", "loss", "--out", "{dir}"], 2, "--set: expected KEY=VALUE"),
    # mambo-lab: the command line itself
    ("lab-log-level-bogus", "lab", ["--log-level", "bogus", "demo"], 2, "argument --log-level: invalid choice"),
    ("lab-unknown-command", "lab", ["bogus"], 2, "argument COMMAND: invalid choice: 'bogus'"),
    # drone-emulator: paths
    ("emu-run-config-missing", "emu", ["run", "--config", "{missing}"], 2, "argument --config: {missing}: no such file"),
    ("emu-run-mode-bogus", "emu", ["run", "--mode", "router"], 2, "argument --mode: invalid choice: 'router'"),
    ("emu-run-config-dir", "emu", ["run", "--config", "{dir}"], 2, "argument --config: {dir} is a directory"),
    ("emu-check-config-missing", "emu", ["check", "--config", "{missing}"], 2, "argument --config: {missing}: no such file"),
    ("emu-check-config-not-toml", "emu", ["check", "--config", "{file}"], 2, "drone-emulator check: error: {file}: not valid TOML"),
    # drone-emulator: numbers (-1 is a value, refused by its rule)
    ("emu-run-duration-neg", "emu", ["run", "--duration", "-1"], 2, "argument --duration: must be a positive number, got '-1'"),
    ("emu-run-duration-0", "emu", ["run", "--duration", "0"], 2, "argument --duration: must be a positive number"),
    ("emu-run-natnet-neg", "emu", ["run", "--natnet", "-1"], 2, "argument --natnet: must be a whole number >= 0, got '-1'"),
    ("emu-run-natnet-65536", "emu", ["run", "--natnet", "65536"], 2, "argument --natnet: must be a whole number <= 65535"),
    ("emu-run-natnet-word", "emu", ["run", "--natnet", "motive"], 2, "argument --natnet: not a whole number: 'motive'"),
    ("emu-run-seed-neg", "emu", ["run", "--seed", "-1"], 2, "argument --seed: must be a whole number >= 0"),
    ("emu-run-seed-2-63", "emu", ["run", "--seed", str(2**63)], 2, "argument --seed: must be a whole number <= 9223372036854775807"),
    # drone-emulator: drone id, endpoints, choices
    ("emu-run-id-slash", "emu", ["run", "--id", "a/b"], 2, "argument --id: \"a/b\" is not allowed: expected a drone id"),
    ("emu-run-id-empty", "emu", ["run", "--id", ""], 2, "argument --id: \"\" is not allowed"),
    ("emu-run-listen-bogus", "emu", ["run", "--listen", "bogus"], 2, "argument --listen: must look like"),
    ("emu-run-connect-no-port", "emu", ["run", "--connect", "tcp/127.0.0.1"], 2, "argument --connect:"),
    ("emu-run-natnet-version-4.0", "emu", ["run", "--natnet", "1510", "--natnet-version", "4.0"], 2, "argument --natnet-version: invalid choice: '4.0'"),
    ("emu-run-natnet-up-x", "emu", ["run", "--natnet-up", "x"], 2, "argument --natnet-up: invalid choice: 'x'"),
    ("emu-run-realtime-value", "emu", ["run", "--realtime=1"], 2, "argument --realtime: ignored explicit argument '1'"),
    # drone-emulator: the command line itself
    ("emu-log-level-bogus", "emu", ["--log-level", "bogus", "check"], 2, "argument --log-level: invalid choice: 'BOGUS'"),
    ("emu-run-log-level-bogus", "emu", ["run", "--log-level", "bogus"], 2, "drone-emulator run: error: argument --log-level: invalid choice"),
    ("emu-unknown-command", "emu", ["bogus"], 2, "argument COMMAND: invalid choice: 'bogus'"),
    ("emu-command-missing", "emu", [], 2, "the following arguments are required: COMMAND"),
    ("emu-unknown-option", "emu", ["run", "--bogus"], 2, "unrecognized arguments: --bogus"),
]


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


MODULES = {"gs": "groundstation.cli", "lab": "experiments", "emu": "drone_emulator"}
#: the cases also run in a fresh interpreter: one per command, past parsing (zenoh), the
#: lab's heaviest imports, a value refused after parsing
FRESH = ("gs-fleet-no-station", "gs-run-config-missing", "lab-paper-t-end-0", "lab-soak-set-bogus",
         "emu-check-config-not-toml")


@pytest.fixture(scope="module")
def setting(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, str], dict[str, str]]:
    """The working directory, the placeholders' values and the environment of every case."""
    tmp = tmp_path_factory.mktemp("cli_errors")
    (tmp / "file.txt").write_text("not a directory\n")
    subs = {"dir": str(tmp), "missing": str(tmp / "missing.toml"), "file": str(tmp / "file.txt"),
            "port": str(_free_port())}
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""),
               MAMBO_KEY_DIR=str(tmp / "keys"), COLUMNS="100")
    env.pop("MAMBO_DRONE_KEY", None)
    return tmp, subs, env


@pytest.fixture(scope="module")
def results(setting: tuple[Path, dict[str, str], dict[str, str]]
            ) -> dict[str, tuple[subprocess.CompletedProcess[str], dict[str, str]]]:
    """Every case run once, each in a process of its own forked by tests/cli_fork_server.py
    (two at a time), whose own output must be empty."""
    tmp, subs, env = setting
    jobs = []
    for cid, cli, argv, _, _ in CASES:
        jobs.append({"module": MODULES[cli], "argv": [a.format(**subs) for a in argv],
                     "out": str(tmp / f"{cid}.out"), "err": str(tmp / f"{cid}.err")})
    (tmp / "jobs.json").write_text(json.dumps(jobs))
    server = subprocess.run([sys.executable, str(ROOT / "tests" / "cli_fork_server.py"), str(tmp / "jobs.json"),
                             str(tmp / "codes.json")], cwd=tmp, env=env, capture_output=True, text=True, timeout=900)
    assert server.returncode == 0 and server.stdout == server.stderr == "", server
    codes = json.loads((tmp / "codes.json").read_text())
    slowest = sorted(zip((c["seconds"] for c in codes), (c[0] for c in CASES), strict=True), reverse=True)
    print("the slowest cases (s):", slowest[:5])
    out = {}
    for (cid, cli, _, _, _), job, code in zip(CASES, jobs, codes, strict=True):
        r = subprocess.CompletedProcess(COMMANDS[cli] + job["argv"], code["rc"],
                                        Path(job["out"]).read_text(), Path(job["err"]).read_text())
        out[cid] = (r, subs)
    return out


def test_forked_runs_match_fresh_interpreters(results: dict[str, Any],
                                              setting: tuple[Path, dict[str, str], dict[str, str]]) -> None:
    """The forked run of a case is the run of ``python -m``: same exit code, stdout, stderr."""
    tmp, subs, env = setting
    cases = {c[0]: c for c in CASES}

    def fresh(cid: str) -> subprocess.CompletedProcess[str]:
        _, cli, argv, _, _ = cases[cid]
        return subprocess.run(COMMANDS[cli] + [a.format(**subs) for a in argv], cwd=tmp, env=env,
                              capture_output=True, text=True, timeout=120)

    with ThreadPoolExecutor(max_workers=2) as pool:
        runs = dict(zip(FRESH, pool.map(fresh, FRESH), strict=True))
    for cid, r in runs.items():
        forked = results[cid][0]
        assert (r.returncode, r.stdout, r.stderr) == (forked.returncode, forked.stdout, forked.stderr), cid


@pytest.mark.parametrize("cid,cli,argv,rc,needle", CASES, ids=[c[0] for c in CASES])
def test_bad_argument_is_one_line(results: dict[str, Any], cid: str, cli: str, argv: list[str], rc: int,
                                  needle: str) -> None:
    r, subs = results[cid]
    assert "Traceback" not in r.stderr, r.stderr
    assert r.returncode == rc, (r.returncode, r.stderr)
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, r.stderr
    assert needle.format(**subs) in lines[0], lines[0]
    assert lines[0].startswith(PROGS[cli]), lines[0]
    if rc == 2:
        assert r.stdout == "", r.stdout


def test_cases_cover_every_subcommand() -> None:
    from experiments.cli import SUBCOMMANDS as LAB_COMMANDS
    from groundstation.cli import SUBCOMMANDS as GS_COMMANDS

    gs = {argv[0] for _, cli, argv, _, _ in CASES if cli == "gs"}
    lab = {" ".join(argv[:2]) if argv[0] == "experiment" else argv[0] for _, cli, argv, _, _ in CASES if cli == "lab"}
    assert set(GS_COMMANDS) <= gs
    assert set(LAB_COMMANDS) - {"experiment"} <= lab
    assert {"experiment paper", "experiment sweep", "experiment fleet"} <= lab
    emu = {argv[0] for _, cli, argv, _, _ in CASES if cli == "emu" and argv}
    assert {"run", "check"} <= emu


def test_the_table_is_in_the_docs() -> None:
    """Every case id is in docs/groundstation.md, "What a user can get wrong"."""
    doc = (ROOT / "docs" / "groundstation.md").read_text(encoding="utf-8")
    section = doc.split("## What a user can get wrong", 1)[1].split("\n## ", 1)[0]
    missing = [c[0] for c in CASES if f"[{c[0]}]" not in section]
    assert not missing, missing


# -- --version, help ----------------------------------------------------------------------------

@pytest.mark.parametrize("cmd,prog", [(GS, "groundstation"), (LAB, "mambo-lab"), (EMU, "drone-emulator")])
def test_version(cmd: list[str], prog: str) -> None:
    version = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["version"]
    r = subprocess.run([*cmd, "--version"], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert r.stdout == f"{prog} {version} (mambo-gs)\n"


def test_version_fallback_matches_pyproject() -> None:
    from mambo import cli_util

    assert cli_util.VERSION == tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["version"]


def _leaves(parser: Any, path: tuple[str, ...] = ()) -> list[tuple[tuple[str, ...], Any]]:
    import argparse

    subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    if not subs:
        return [(path, parser)]
    out = []
    for name, p in subs[0].choices.items():
        out += _leaves(p, (*path, name))
    return out


def _check_help(path: tuple[str, ...], parser: Any) -> None:
    assert parser.description and len(parser.description) > 40, path
    assert parser.epilog and "examples:" in parser.epilog, path
    for a in parser._actions:
        if a.option_strings and a.option_strings != ["-h", "--help"]:
            assert a.help, (path, a.option_strings)
    parser.format_help()  # every %(default)s expands


@pytest.mark.parametrize("name", ["run", "takeoff", "land", "goto", "scenario", "estop", "status",
                                  "reset", "telemetry", "design", "router", "fleet-config", "fleet"])
def test_groundstation_help(name: str) -> None:
    from groundstation.cli import build_parser

    parser = build_parser([name])
    (sub,) = [p for path, p in _leaves(parser) if path == (name,)]
    _check_help((name,), sub)
    assert "examples:" in (parser.epilog or "")


def test_lab_help() -> None:
    from experiments.cli import build_parser

    for chosen in ("demo", "experiment"):
        parser = build_parser([chosen])
        leaves = [(path, p) for path, p in _leaves(parser) if path[0] == chosen]
        assert leaves
        for path, p in leaves:
            _check_help(path, p)
            text = p.format_help()
            for v in ("paper:", "inner-model:", "separated:", "separated-inner-model:", "recommended"):
                assert v in text, (path, v)  # the variants explained in --variant's help


def test_emulator_help() -> None:
    from drone_emulator.cli import build_parser

    parser = build_parser()
    leaves = _leaves(parser)
    assert {path for path, _ in leaves} == {("run",), ("check",)}
    for path, p in leaves:
        _check_help(path, p)
    assert parser.description and "examples:" in (parser.epilog or "")
    run = dict(leaves)[("run",)].format_help()
    for opt in ("--natnet PORT", "--natnet-bind", "--natnet-multicast", "--natnet-version", "--natnet-up"):
        assert opt in run, opt


def test_negative_numbers_are_values() -> None:
    from groundstation.cli import build_parser

    for x in ("-0.1", "-1e3", "-.5", "-1E-3", "-7"):
        args = build_parser(["goto"]).parse_args(["goto", "--x", x, "--y", x])
        assert args.x == float(x) == args.y
    args = build_parser(["goto"]).parse_args(["goto", "--x=-0.1", "--y", "0"])
    assert args.x == -0.1
