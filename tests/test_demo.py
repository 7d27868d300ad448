"""``mambo-lab demo`` (the README's main job): real processes, wall time, loopback zenoh;
it lands before it stops anything, stops the daemon then the emulator, and its metrics must
lie in the band of the virtual-time runs of the same case."""

from __future__ import annotations

import json
import stat
import subprocess
import sys
from pathlib import Path

import pytest

from experiments.commands.demo import IAE_MARGIN, band, touchdown

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_demo_flies_lands_stops_in_order_and_agrees_with_virtual_time(tmp_path: Path) -> None:
    out = tmp_path / "demo"
    p = subprocess.run([sys.executable, "-m", "experiments", "demo", "--no-view", "--out", str(out)],
                       capture_output=True, text=True, timeout=280, cwd=ROOT)
    print(p.stdout[-3000:])
    print(p.stderr[-3000:])
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    doc = json.loads((out / "metrics.json").read_text())
    assert doc["ok"] and all(doc["checks"].values()), doc["checks"]
    rt, vt = doc["real_time"], doc["virtual_time"]
    assert not rt["crashed"] and not vt["crashed"]
    assert rt["station_samples"] > 1400  # 45 s at 30 ms

    # the pass band: made of the virtual-time seeds, the flight inside it
    sums = [s["iae_x"] + s["iae_y"] for s in doc["virtual_seeds"]]
    assert len(sums) == doc["rule"]["reference_seeds"] >= 3
    lo, hi = band(sums)
    assert lo <= rt["iae_x"] + rt["iae_y"] <= hi
    assert "overshoot_x_pct" in rt and "overshoot_y_pct" in rt

    # landed (the drone said so) before anything was stopped; the daemon first, then the
    # emulator, each on SIGTERM and none killed
    landing = doc["landing"]
    assert landing["complete"] and landing["landed_after_s"] is not None, landing
    assert landing["station_mode"] not in ("takeoff", "flight", "landing")
    assert landing["z"] is not None and abs(landing["z"]) < 0.05
    order = doc["stop"]["order"]
    assert [e["process"] for e in order] == ["daemon", "emulator"], order
    assert all(e["signal"] == "SIGTERM" and not e["killed"] for e in order), order
    log = (out / "groundstation.log").read_text()
    assert "shutdown_timeout" not in log
    shut = [ln for ln in log.splitlines() if ": shutdown " in ln]
    assert shut and all("landing=False" in ln for ln in shut), shut
    assert "landed" in p.stderr + p.stdout and "then emulator" in p.stderr + p.stdout

    # the configs hold the drone key: owner-only
    for name in ("emulator.toml", "groundstation.toml"):
        mode = stat.S_IMODE((out / name).stat().st_mode)
        assert mode == 0o600, (name, oct(mode))
    assert (out / "fig_demo.png").stat().st_size > 10_000
    from groundstation.recording import read_recording

    topics = {t for t, _, _ in read_recording(out / "flight.mcap")}
    assert any("station" in t for t in topics), topics


def test_band_is_the_seeds_range_widened_by_the_margin() -> None:
    lo, hi = band([2.4, 2.3, 2.5])
    assert lo == pytest.approx((1 - IAE_MARGIN) * 2.3)
    assert hi == pytest.approx((1 + IAE_MARGIN) * 2.5)
    # the faults the rule is there for: no compensation (x3.8 IAE) fails, the seed spread passes
    assert not lo <= 3.8 * 2.35 <= hi and lo <= 2.35 <= hi


def test_touchdown_from_drone_telemetry() -> None:
    # 50 Hz samples, descending at 0.3 m/s, land request at rx = 10.0 (drone t = 100.0)
    samples = []
    for i in range(300):
        t = 100.0 + 0.02 * i
        z = max(0.0, 1.0 - 0.3 * max(0.0, t - 100.5))
        mode = "flight" if t < 100.0 else ("landing" if t < 104.5 else "landed")
        samples.append({"t": t, "rx": 10.0 + 0.02 * i + 0.001, "z": z, "x": -0.6, "y": -0.2, "mode": mode})
    td = touchdown(samples, 10.0)
    assert td["contact_after_s"] == pytest.approx(0.5 + 1.0 / 0.3, abs=0.03)
    assert td["descent_speed"] == pytest.approx(0.3, abs=1e-6)
    assert td["landed_after_s"] == pytest.approx(4.5, abs=0.03)
    assert (td["x"], td["y"], td["z"]) == (-0.6, -0.2, 0.0)
    assert touchdown(samples, 1e9)["landed_after_s"] is None  # nothing after the request
