"""First contact and the failures a user can cause, with real processes (docs/groundstation.md,
"What a user can get wrong"): no daemon, a fresh home, an unknown drone id, a key mismatch
between the station and the drone. Each gives one line naming the problem and its exit code."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PY = sys.executable


def _env(tmp: Path, key: str | None) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("MAMBO_")}
    env["HOME"] = str(tmp / "home")  # a fresh home: no key store yet
    env["MAMBO_KEY_DIR"] = str(tmp / "home" / "keys")
    if key is not None:
        env["MAMBO_DRONE_KEY"] = key
    return env


def _run(args: list[str], env: dict[str, str], timeout: float = 60.0) -> tuple[subprocess.CompletedProcess, float]:
    t0 = time.monotonic()
    r = subprocess.run([PY, "-m", *args], env=env, cwd=ROOT, capture_output=True, text=True, timeout=timeout)
    return r, time.monotonic() - t0


def _one_line(r: subprocess.CompletedProcess) -> str:
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    return lines[0]


@pytest.mark.parametrize("op", [["status"], ["estop"], ["takeoff"], ["goto", "--x", "0.1", "--y", "0"]])
def test_no_daemon_and_a_fresh_home_says_no_station(tmp_path, op):
    from protocol.zenoh_transport import free_tcp_port

    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    r, dt = _run(["groundstation.cli", *op, "--connect", ep], _env(tmp_path, None))
    line = _one_line(r)
    print(f"\n{op[0]}: rc {r.returncode} after {dt:.2f} s: {line}")
    assert r.returncode == 3
    assert "no ground station running at " + ep in line and "groundstation run" in line
    assert dt < 15.0  # ~2 s on an idle machine (see the printed figure); generous under load


@pytest.fixture(scope="module")
def station(tmp_path_factory):
    """A daemon and an emulator with different keys (the station's is in its config)."""
    from protocol.zenoh_transport import free_tcp_port

    tmp = tmp_path_factory.mktemp("fc")
    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    gs_key, drone_key = "ab" * 32, "cd" * 32
    cfg = tmp / "gs.toml"
    cfg.write_text(f'[station]\nstatus_every = 0.0\n[drones.1]\nkey = "{gs_key}"\n')
    os.chmod(cfg, 0o600)
    logs = [open(tmp / n, "w") for n in ("gs.log", "em.log")]
    gs = subprocess.Popen([PY, "-m", "groundstation.cli", "run", "--config", str(cfg), "--listen", ep],
                          env=_env(tmp, None), cwd=ROOT, stdout=logs[0], stderr=subprocess.STDOUT)
    em = subprocess.Popen([PY, "-m", "drone_emulator", "run", "--connect", ep, "--log-level", "WARNING"],
                          env=_env(tmp, drone_key), cwd=ROOT, stdout=logs[1], stderr=subprocess.STDOUT)
    try:
        t_end = time.monotonic() + 60
        while True:  # up when it answers a status
            r, _ = _run(["groundstation.cli", "status", "--config", str(cfg), "--connect", ep], _env(tmp, None))
            if r.returncode == 0:
                break
            assert gs.poll() is None and time.monotonic() < t_end, (tmp / "gs.log").read_text()
        yield {"ep": ep, "cfg": cfg, "env": _env(tmp, None), "tmp": tmp}
    finally:
        for p in (em, gs):
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for p in (em, gs):
            try:
                p.wait(15)
            except subprocess.TimeoutExpired:
                p.kill()
        for f in logs:
            f.close()


def test_unknown_drone_id_is_named_quickly(station):
    r, dt = _run(["groundstation.cli", "status", "--drone", "7", "--connect", station["ep"]], station["env"])
    line = _one_line(r)
    print(f"\nunknown id: rc {r.returncode} after {dt:.2f} s: {line}")
    assert r.returncode == 2
    assert line == "groundstation status: no ground station serves drone '7'; the reachable ones serve: 1"
    assert dt < 15.0


def test_key_mismatch_is_a_failed_takeoff_with_the_reason(station):
    """The emulator seals its mocap and telemetry with another key: the station refuses them
    (bad MAC) and the take-off is refused with the reason."""
    args = ["groundstation.cli", "takeoff", "--config", str(station["cfg"]), "--connect", station["ep"]]
    t_end = time.monotonic() + 60
    while True:  # until the station has seen the emulator's (refused) samples
        r, _dt = _run(args, station["env"])
        if "key mismatch?" in r.stderr:
            break
        assert time.monotonic() < t_end, r.stderr
        time.sleep(0.5)
    assert r.returncode != 0 and "REFUSED" in r.stderr and "bad MAC" in r.stderr, (r.stdout, r.stderr)
    r, _ = _run(["groundstation.cli", "status", "--config", str(station["cfg"]), "--connect", station["ep"]],
                station["env"])
    assert r.returncode == 0 and "key mismatch?" in r.stdout and "mocap_forged" in r.stdout, r.stdout
