"""The import contract of the design card (docs/architecture.md, "Packages").

``mambo`` and ``protocol`` at the bottom; ``groundstation`` and ``drone_emulator`` side by side,
never importing each other or the lab; ``experiments`` (the lab) on top. Every import
statement of every module is checked, including imports inside functions and under
``TYPE_CHECKING``, so a lazy import cannot hide a violation. The operator commands must
start without the design stack (scipy, python-control): checked in a fresh interpreter.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PROJECT = ("mambo", "protocol", "groundstation", "drone_emulator", "experiments")

ALLOWED: dict[str, set[str]] = {
    "mambo": {"mambo"},
    "protocol": {"mambo", "protocol"},
    "groundstation": {"mambo", "protocol", "groundstation"},
    "drone_emulator": {"mambo", "protocol", "drone_emulator"},
    "experiments": set(PROJECT),
}


def _imports(path: Path) -> list[tuple[int, str]]:
    tree = ast.parse(path.read_text(encoding="utf-8"), str(path))
    pkg = path.relative_to(ROOT).parts[0]
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:  # relative: stays inside its own package
                out.append((node.lineno, pkg))
            elif node.module:
                out.append((node.lineno, node.module))
    return out


def _violations(pkg: str) -> list[str]:
    bad = []
    for path in sorted((ROOT / pkg).rglob("*.py")):
        for line, mod in _imports(path):
            top = mod.split(".")[0]
            if top in PROJECT and top not in ALLOWED[pkg]:
                bad.append(f"{path.relative_to(ROOT)}:{line} imports {mod}")
    return bad


@pytest.mark.parametrize("pkg", PROJECT)
def test_package_imports_only_what_the_design_card_allows(pkg):
    assert _violations(pkg) == []


def test_the_checker_sees_a_violation(tmp_path, monkeypatch):
    """The check can fail: a lazy import of the emulator inside a station function is found."""
    fake = tmp_path / "groundstation"
    fake.mkdir()
    (fake / "bad.py").write_text("def f():\n    from drone_emulator.drone import Drone\n    return Drone\n")
    monkeypatch.setattr(sys.modules[__name__], "ROOT", tmp_path)
    assert _violations("groundstation") == ["groundstation/bad.py:2 imports drone_emulator.drone"]


HEAVY = ("scipy", "control", "matplotlib", "experiments", "drone_emulator")


@pytest.mark.parametrize("argv", [["--help"], ["status", "--help"], ["estop", "--help"],
                                  ["takeoff", "--help"], ["telemetry", "--help"], ["run", "--help"]])
def test_groundstation_cli_imports_only_the_chosen_subcommand(argv):
    code = (
        "import sys\n"
        "from groundstation import cli\n"
        "try:\n"
        f"    cli.main({argv!r})\n"
        "except SystemExit:\n"
        "    pass\n"
        f"heavy = sorted({{m.split('.')[0] for m in sys.modules}} & {set(HEAVY)!r})\n"
        "print('HEAVY', ','.join(heavy))\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert r.returncode == 0, r.stderr
    line = [x for x in r.stdout.splitlines() if x.startswith("HEAVY")][-1]
    assert line == "HEAVY ", f"{argv}: imported {line[6:]}"


def test_an_operator_command_that_runs_imports_no_design_stack():
    """Not only --help: a real `status` (here with no daemon: rc 3 after its probe) loads
    neither scipy, python-control, matplotlib, the lab nor the emulator."""
    from protocol.zenoh_transport import free_tcp_port

    code = (
        "import sys\n"
        "from groundstation import cli\n"
        f"rc = cli.main(['status', '--connect', 'tcp/127.0.0.1:{free_tcp_port()}', '--timeout', '0.5'])\n"
        f"heavy = sorted({{m.split('.')[0] for m in sys.modules}} & {set(HEAVY)!r})\n"
        "print('RC', rc, 'HEAVY', ','.join(heavy))\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert r.stdout.splitlines()[-1] == "RC 3 HEAVY ", (r.stdout, r.stderr)
