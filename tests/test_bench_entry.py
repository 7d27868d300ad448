"""``python -m bench``: the rotorpy comparison runs through the benchmark entry and prints its
table (a smoke test: the figures belong in docs/benchmarks.md, no bound on them here)."""

from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_bench_entry_rotorpy_quick_prints_its_table() -> None:
    doc = ROOT / "docs" / "benchmarks.md"
    before = doc.read_bytes() if doc.exists() else b""
    r = subprocess.run([sys.executable, "-m", "bench", "--only", "rotorpy", "--quick", "--no-write"],
                       cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    out = r.stdout
    assert "<!-- bench:rotorpy -->" in out and "<!-- /bench:rotorpy -->" in out
    assert "exit code 0" in out, out[-3000:]
    assert "| simulator | what runs |" in out
    for row in ("| closed loop |", "| closed loop, real daemon |", "| emulator core alone |", "| plant alone |"):
        assert row in out, row
    # the replays reproduce the closed loop's flight (else the core/plant rows time another one)
    assert "TRAJECTORY DIFFERS" not in out
    assert out.count("same trajectory") >= 2
    if importlib.util.find_spec("rotorpy") is None:
        assert "rotorpy: not installed" in out
    else:
        assert "| rotorpy, hover |" in out and "| rotorpy plant alone |" in out
        assert "closed loop vs rotorpy hover (same run)" in out
    assert (doc.read_bytes() if doc.exists() else b"") == before  # --no-write
