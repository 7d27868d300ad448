"""The paper experiment through the whole stack in virtual time (issue: reproduce the paper)."""

from __future__ import annotations

import json
import re
import subprocess
import sys
import time
import warnings
from dataclasses import replace
from pathlib import Path

import pytest

from experiments.analysis import MOCAP_AGE, analyse_channel
from experiments.closed_loop import Case, run_case
from experiments.paper_experiment import default_cases, run_many, write_outputs
from experiments.variants import RECOMMENDED, designs, get_variant
from mambo.vehicle.params import NOMINAL

ROOT = Path(__file__).resolve().parents[1]


def _rho(variant: str, delay: int, compensation: str) -> float:
    """Spectral radius of the linear cascade of a case, as in the report's analysis table
    (the emulator's nominal drag and mocap-frame age)."""
    inner, outer, fsp = designs(get_variant(variant), delay, compensation)
    with warnings.catch_warnings():  # python-control's margin fallbacks (as analysis_rows)
        warnings.simplefilter("ignore")
        return analyse_channel(inner, outer, fsp, d_true=delay, drag=NOMINAL.drag,
                               extra_delay=MOCAP_AGE).spectral_radius


@pytest.fixture(scope="module")
def recommended(tmp_path_factory):
    cases = default_cases(RECOMMENDED, seed=1)
    t0 = time.perf_counter()
    results = run_many(cases)
    wall = time.perf_counter() - t0
    out = tmp_path_factory.mktemp("paper")
    doc = write_outputs(results, out)
    print(f"\nsix cases ({RECOMMENDED}) in {wall:.1f} s wall")
    return {(c["delay"], c["compensation"]): c for c in doc["cases"]}, out, wall


def test_six_cases_under_a_minute_with_outputs(recommended):
    by, out, wall = recommended
    assert set(by) == {(0, "none"), (4, "fsp"), (4, "none"), (8, "fsp"), (8, "none")}
    assert wall < 60.0
    for name in ("metrics.json", "metrics.md", "fig_delay0.png", "fig_delay4.png", "fig_delay8.png"):
        assert (out / name).stat().st_size > 0
    doc = json.loads((out / "metrics.json").read_text())
    for c in doc["cases"]:
        for key, typ in (("delay", int), ("compensation", str), ("variant", str), ("iae_x", float),
                         ("iae_y", float), ("overshoot_x_pct", float), ("overshoot_y_pct", float),
                         ("crashed", bool)):
            assert isinstance(c[key], typ), key
        assert c["settling_x_s"] is None or isinstance(c["settling_x_s"], float)


def test_recommended_variant_recovers_no_delay_performance(recommended):
    by, _, _ = recommended
    base = by[(0, "none")]
    print()
    for key, c in sorted(by.items()):
        print(f"  n_tau={key[0]} {key[1]:4s}: IAE x {c['iae_x']:.3f} y {c['iae_y']:.3f} "
              f"crashed={c['crashed']}")
    assert not base["crashed"]
    for d in (4, 8):
        c = by[(d, "fsp")]
        assert not c["crashed"], d
        assert c["iae_x"] <= 1.5 * base["iae_x"], (d, c["iae_x"], base["iae_x"])
        assert c["iae_y"] <= 1.5 * base["iae_y"], (d, c["iae_y"], base["iae_y"])
    # n_tau = 8 without compensation (docs/paper-reproduction.md): the linear loop is
    # unstable (spectral radius 1.0191) while the recommended predictor's is stable (0.9830);
    # in the emulator the oscillation is bounded by the station's tilt limit (no crash within
    # the run) and costs 8x / 6.4x the compensated IAE (seeds 2-4: 8-10x / 6-10x)
    assert _rho(RECOMMENDED, 8, "none") > 1.0 > _rho(RECOMMENDED, 8, "fsp")
    comp, none = by[(8, "fsp")], by[(8, "none")]
    assert not none["crashed"], none["crash_reason"]
    assert none["iae_x"] >= 5.0 * comp["iae_x"], (none["iae_x"], comp["iae_x"])
    assert none["iae_y"] >= 5.0 * comp["iae_y"], (none["iae_y"], comp["iae_y"])


def test_literal_design_fsp_does_not_recover_n_tau_8(recommended):
    """The paper's own predictor (double-integrator model, no attitude lag): stable at
    n_tau = 4 (spectral radius 0.9950, IAE 1.11x / 1.23x the no-delay case), unstable at
    n_tau = 8 (1.0064): a growing, tilt-limited oscillation, IAE 4.5x / 4.7x, no crash
    (docs/paper-reproduction.md, summary and analysis table)."""
    by, _, _ = recommended
    base = by[(0, "none")]  # the variants differ only in the predictor: same no-delay loop
    rho4, rho8 = _rho("paper", 4, "fsp"), _rho("paper", 8, "fsp")
    print(f"\n  paper FSP spectral radius: n_tau=4 {rho4:.4f}, n_tau=8 {rho8:.4f}")
    assert rho4 < 1.0 < rho8
    assert rho8 == pytest.approx(1.0064, abs=5e-4)
    r4, r8 = (r.summary() for r in run_many(
        [Case(delay=d, compensation="fsp", variant="paper", seed=1) for d in (4, 8)]))
    for c in (r4, r8):
        print(f"  paper n_tau={c['delay']} fsp: IAE x {c['iae_x']:.3f} "
              f"({c['iae_x'] / base['iae_x']:.2f}x) y {c['iae_y']:.3f} "
              f"({c['iae_y'] / base['iae_y']:.2f}x) crashed={c['crashed']}")
        assert not c["crashed"], (c["delay"], c["crash_reason"])
    # n_tau = 4: most of the no-delay performance recovered (the loop is stable)
    assert r4["iae_x"] <= 1.5 * base["iae_x"] and r4["iae_y"] <= 1.5 * base["iae_y"]
    # n_tau = 8: not recovered (the loop with the predictor is unstable)
    assert r8["iae_x"] >= 3.0 * base["iae_x"], (r8["iae_x"], base["iae_x"])
    assert r8["iae_y"] >= 3.0 * base["iae_y"], (r8["iae_y"], base["iae_y"])
    assert r8["iae_x"] >= 3.0 * by[(8, "fsp")]["iae_x"]  # the recommended predictor's run
    assert r8["iae_y"] >= 3.0 * by[(8, "fsp")]["iae_y"]


def test_deterministic_for_a_seed_and_seeds_differ():
    c = Case(delay=4, compensation="fsp", variant=RECOMMENDED, seed=7, t_end=27.0)
    a, b = run_case(c), run_case(c)
    assert a.trace.x == b.trace.x and a.trace.y == b.trace.y
    assert a.summary() == b.summary()
    other = run_case(replace(c, seed=8))
    assert other.trace.x != a.trace.x


def test_report_analysis_table_matches_the_code():
    from experiments.analysis import analysis_markdown

    text = (ROOT / "docs" / "paper-reproduction.md").read_text()
    m = re.search(r"<!-- analysis:begin -->\n(.*?)<!-- analysis:end -->", text, re.S)
    assert m, "analysis block missing from docs/paper-reproduction.md"
    assert m.group(1).strip() == analysis_markdown().strip(), (
        "docs/paper-reproduction.md analysis table is stale: regenerate with "
        "python -m experiments.report")


def test_cli_json_contract_single_case(tmp_path):
    p = subprocess.run(
        [sys.executable, "-m", "experiments", "experiment", "paper", "--delay", "4",
         "--compensation", "fsp", "--t-end", "26", "--out", str(tmp_path), "--json"],
        capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert p.returncode == 0, p.stderr
    doc = json.loads(p.stdout)
    assert [(c["delay"], c["compensation"], c["variant"]) for c in doc["cases"]] == [(4, "fsp", RECOMMENDED)]
    assert (tmp_path / "fig_delay4.png").exists()


def test_bad_variant_is_a_clear_error(tmp_path):
    p = subprocess.run([sys.executable, "-m", "experiments", "experiment", "paper",
                        "--variant", "nope", "--out", str(tmp_path)],
                       capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert p.returncode == 2 and "nope" in p.stderr
