"""``mambo-lab demo`` (the README's main job): real processes, wall time, loopback zenoh;
its metrics must agree with the virtual-time run of the same case."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.slow


@pytest.mark.timeout(240)
def test_demo_flies_the_paper_scenario_and_agrees_with_virtual_time(tmp_path):
    out = tmp_path / "demo"
    p = subprocess.run([sys.executable, "-m", "experiments", "demo", "--no-view", "--out", str(out)],
                       capture_output=True, text=True, timeout=220, cwd=ROOT)
    print(p.stdout[-2000:])
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    doc = json.loads((out / "metrics.json").read_text())
    rt, vt = doc["real_time"], doc["virtual_time"]
    assert not rt["crashed"] and not vt["crashed"]
    for ax in ("x", "y"):
        assert abs(rt[f"iae_{ax}"] - vt[f"iae_{ax}"]) <= doc["tolerance_rel_iae"] * vt[f"iae_{ax}"]
    assert rt["station_samples"] > 1400  # 45 s at 30 ms
    assert (out / "fig_demo.png").stat().st_size > 10_000
    from groundstation.recording import read_recording

    topics = {t for t, _, _ in read_recording(out / "flight.mcap")}
    assert any("station" in t for t in topics), topics
