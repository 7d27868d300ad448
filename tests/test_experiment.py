"""The paper experiment through the whole stack in virtual time (issue: reproduce the paper)."""

from __future__ import annotations

import json
import re
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import pytest

from experiments.closed_loop import Case, run_case
from experiments.paper_experiment import default_cases, run_many, write_outputs
from experiments.variants import RECOMMENDED

ROOT = Path(__file__).resolve().parents[1]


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
    comp, none = by[(8, "fsp")], by[(8, "none")]
    assert none["crashed"] or (none["iae_x"] >= 1.5 * comp["iae_x"] and none["iae_y"] >= 1.5 * comp["iae_y"])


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
