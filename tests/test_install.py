"""A non-editable install runs from any directory with the same defaults as the checkout.

The project is built into a wheel and installed (without dependencies, which the test's
interpreter already has) into a private folder; from an empty working directory, with only
that folder on the path (not the source tree), the emulator and the daemon start with their
shipped defaults, find each other, and answer an operator ``status``; the lab's entry point
loads. The configuration defaults are compared with the checkout's.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("install")
    wheels, target, src = tmp / "wheels", tmp / "site", tmp / "src"
    # build from a copy: setuptools writes build/ and *.egg-info next to the sources
    shutil.copytree(ROOT, src, ignore=shutil.ignore_patterns(
        ".git", ".venv", "build", "out", "recordings", "*.egg-info", "__pycache__", ".mypy_cache",
        ".pytest_cache", ".ruff_cache"))
    r = subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps",
                        "-w", str(wheels), str(src)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    (whl,) = wheels.glob("mambo_gs-*.whl")
    r = subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--target", str(target),
                        str(whl)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    work = tmp / "elsewhere"
    work.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH",)}
    env.update(PYTHONPATH=str(target), MAMBO_KEY_DIR=str(tmp / "keys"), PYTHONSAFEPATH="1")
    return {"target": target, "cwd": work, "env": env}


def _py(inst, code: str, timeout: float = 60) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], cwd=inst["cwd"], env=inst["env"],
                          capture_output=True, text=True, timeout=timeout)


def test_packages_and_defaults_come_from_the_install(installed):
    code = (
        "import json, groundstation, drone_emulator, experiments, protocol, mambo\n"
        "from drone_emulator.config import defaults\n"
        "from groundstation.config import load\n"
        "print(json.dumps({'files': [m.__file__ for m in (groundstation, drone_emulator, experiments, protocol, mambo)],\n"
        "  'emu': defaults().model_dump(mode='json'), 'gs': load(None).model_dump(mode='json')}))\n"
    )
    r = _py(installed, code)
    assert r.returncode == 0, r.stderr
    got = json.loads(r.stdout)
    assert all(f.startswith(str(installed["target"])) for f in got["files"]), got["files"]
    from drone_emulator.config import defaults
    from groundstation.config import load

    assert got["emu"] == defaults().model_dump(mode="json")
    assert got["gs"] == load(None).model_dump(mode="json")


def test_installed_emulator_and_daemon_find_each_other(installed):
    from protocol.zenoh_transport import free_tcp_port

    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    env = dict(installed["env"], MAMBO_DRONE_KEY="cd" * 32)
    boot = "import sys; sys.argv[0] = {name!r}; from {mod} import main; sys.exit(main())"
    gs = subprocess.Popen([sys.executable, "-c", boot.format(name="groundstation", mod="groundstation.cli"),
                           "run", "--listen", ep], cwd=installed["cwd"], env=env,
                          stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    em = subprocess.Popen([sys.executable, "-c", boot.format(name="drone-emulator", mod="drone_emulator.cli"),
                           "run", "--connect", ep], cwd=installed["cwd"], env=env,
                          stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        deadline = time.monotonic() + 60
        data = {}
        while time.monotonic() < deadline:
            r = subprocess.run([sys.executable, "-c", boot.format(name="groundstation", mod="groundstation.cli"),
                                "status", "--json", "--connect", ep, "--timeout", "3"],
                               cwd=installed["cwd"], env=env, capture_output=True, text=True, timeout=60)
            if r.returncode == 0:
                data = json.loads(r.stdout)["data"]
                if data.get("mocap") == "fresh" and data.get("drone_mode") == "idle":
                    break
            time.sleep(0.5)
        assert data.get("mocap") == "fresh" and data.get("drone_mode") == "idle", (data, r.stderr)
    finally:
        for p in (em, gs):
            p.terminate()
        for p in (em, gs):
            try:
                p.wait(timeout=15)
            except subprocess.TimeoutExpired:
                p.kill()


def test_installed_lab_entry_point_loads(installed):
    r = _py(installed, "import sys; sys.argv = ['mambo-lab', '--help']\nfrom experiments.cli import main\nmain()")
    assert r.returncode == 0 and "demo" in r.stdout and "experiment" in r.stdout, r.stderr
