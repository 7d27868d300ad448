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


def test_rhythm_floor_reads_cyclictest_json() -> None:
    """bench_rhythm's host floor: cyclictest's ``--json`` result (rt-tests 2.4's layout, cut
    from a real run: histograms in us per thread) read into lateness quantiles; a wake-up beyond
    the histogram counts at the thread's max."""
    spec = importlib.util.spec_from_file_location("bench_rhythm", ROOT / "bench" / "bench_rhythm.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    doc = {
        "file_version": 1, "rt_test_version:": "2.40", "num_threads": 2,
        "thread": {
            "0": {"histogram": {"38": 990, "120": 8, "2500": 1}, "cycles": 1000, "min": 38,
                  "max": 104000, "avg": 141.2, "cpu": 0, "node": 0},  # one beyond 100 ms
            "1": {"histogram": {"40": 999, "1990": 1}, "cycles": 1000, "min": 40, "max": 1990,
                  "avg": 42.0, "cpu": 1, "node": 0},
        },
    }
    f = mod.floor_stats(doc)
    assert f["floor_ticks"] == 2000
    assert f["floor_over_2ms"] == 2  # 2.5 ms and the 104 ms overflow; 1.99 ms is not over
    assert f["floor_max_ms"] == 104.0
    assert f["floor_p50_ms"] == 0.04  # nearest rank 1000 of 2000: past thread 0's 990 at 38 us
    assert f["floor_p999_ms"] == 1.99  # rank 1998: 1.99 ms, then 2.5 and 104
    assert f["floor_per_cpu"]["0"]["over_2ms"] == 2 and f["floor_per_cpu"]["1"]["over_2ms"] == 0
    assert f["floor_per_cpu"]["1"]["max_ms"] == 1.99
    bad = {"thread": {}}
    try:
        mod.floor_stats(bad)
    except ValueError as e:
        assert "without threads" in str(e)
    else:
        raise AssertionError("an empty result must be refused")
