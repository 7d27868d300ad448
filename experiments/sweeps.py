"""Robustness sweeps of the paper scenario (issue: reproduce the paper, item 3).

Each sweep varies one thing around the nominal case (n_tau = 4 unless said), with and
without compensation, and reports IAE (x + y), overshoot and crashes:

- ``mass``: true mass x 0.8 ... 1.2 (the designs keep the nominal m);
- ``inertia``: true I_x, I_y, I_z x 0.7 ... 1.3;
- ``thrust``: true rotor thrust x 0.85 ... 1.15;
- ``mismatch``: predictor designed for d = n_tau - 2 ... n_tau + 2 (true n_tau = 4 and 8);
- ``loss``: uplink Bernoulli loss 0 ... 30 %, without and with redundancy (2 previous
  commands in every packet);
- ``wind``: Dryden gusts of 0 ... 1 m/s rms (plus a 0.3 m/s constant wind when > 0).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

from experiments.closed_loop import Case
from experiments.paper_experiment import run_many
from experiments.plots import sweep_figure
from mambo import paper

SWEEPS = ("mass", "inertia", "thrust", "mismatch", "loss", "wind")

AXES: dict[str, tuple[str, float]] = {
    "mass": (f"true mass (× nominal m = {paper.m * 1000:g} g; the designs keep the nominal)", 1.0),
    "inertia": ("true inertia I_x, I_y, I_z (× nominal; the designs keep the nominal)", 1.0),
    "thrust": ("true rotor thrust (× nominal; the designs keep the nominal)", 1.0),
    "mismatch": (f"predictor delay − true delay (outer samples of {paper.T_s_o * 1000:g} ms)", 1.0),
    "loss": ("uplink Bernoulli loss (% of packets)", 100.0),
    "wind": ("Dryden gust intensity (m/s rms; + 0.3 m/s mean wind when > 0)", 1.0),
}
"""Sweep name -> (x-axis label with its unit, display scale of the swept value)."""

SERIES_LABELS = {"fsp": "filtered Smith predictor", "none": "no compensation",
                 "fsp, no redundancy": "filtered Smith predictor, no redundancy",
                 "fsp, redundancy 2": "filtered Smith predictor, 2 redundant commands",
                 "none, no redundancy": "no compensation, no redundancy",
                 "true n_tau=4": "true n_tau = 4 (tau = 120 ms)",
                 "true n_tau=8": "true n_tau = 8 (tau = 240 ms)"}
"""Legend names of the series labels (the tables keep the short ones)."""


def sweep_cases(variant: str, seed: int) -> dict[str, list[tuple[str, float, Case]]]:
    """sweep name -> list of (series label, swept value, case)."""
    base = Case(delay=4, compensation="fsp", variant=variant, seed=seed)
    out: dict[str, list[tuple[str, float, Case]]] = {k: [] for k in SWEEPS}
    for comp in ("fsp", "none"):
        b = replace(base, compensation=comp)
        for v in (0.8, 0.9, 1.0, 1.1, 1.2):
            out["mass"].append((comp, v, replace(b, mass_scale=v)))
        for v in (0.7, 0.85, 1.0, 1.15, 1.3):
            out["inertia"].append((comp, v, replace(b, inertia_scale=v)))
        for v in (0.85, 1.0, 1.15):
            out["thrust"].append((comp, v, replace(b, thrust_scale=v)))
        for v in (0.0, 0.05, 0.1, 0.2, 0.3):
            out["loss"].append((f"{comp}, no redundancy", v, replace(b, link_overrides=(("loss", v),))))
            if comp == "fsp":
                out["loss"].append((f"{comp}, redundancy 2", v,
                                    replace(b, link_overrides=(("loss", v),), redundancy=2)))
        for v in (0.0, 0.25, 0.5, 1.0):
            out["wind"].append((comp, v, replace(b, gust=v, wind=(0.3, 0.0, 0.0) if v else (0.0, 0.0, 0.0))))
    for d in (4, 8):
        for off in (-2, -1, 0, 1, 2):
            out["mismatch"].append((f"true n_tau={d}", off,
                                    replace(base, delay=d, d_predictor=d + off)))
    return out


def run_sweeps(*, variant: str, seed: int, out: Path, only: Sequence[str] | None = None,
               workers: int | None = None) -> dict[str, Any]:
    """Run the sweeps, write plots and tables under ``out``; return a JSON-able summary."""
    table = sweep_cases(variant, seed)
    names = [n for n in SWEEPS if not only or n in only]
    flat = [(n, lab, v, c) for n in names for (lab, v, c) in table[n]]
    results = run_many([c for *_, c in flat], workers=workers, label="sweeps")
    out.mkdir(parents=True, exist_ok=True)
    doc: dict[str, Any] = {"variant": variant, "seed": seed, "sweeps": {}}
    md = [f"# Robustness sweeps (variant {variant}, seed {seed})\n"]
    for n in names:
        rows = [(lab, v, r) for (nn, lab, v, _), r in zip(flat, results, strict=False) if nn == n]
        series: dict[str, tuple[list[float], list[float]]] = {}
        entries = []
        md.append(f"\n## {n}\n\n| series | value | IAE x | IAE y | OS x % | OS y % | crashed |\n|---|---|---|---|---|---|---|")
        for lab, v, r in rows:
            s = r.summary()
            series.setdefault(lab, ([], []))
            series[lab][0].append(v)
            series[lab][1].append(s["iae_x"] + s["iae_y"])
            entries.append({"series": lab, "value": v, **{k: s[k] for k in (
                "iae_x", "iae_y", "overshoot_x_pct", "overshoot_y_pct", "crashed", "crash_time")}})
            md.append(f"| {lab} | {v:g} | {s['iae_x']:.3f} | {s['iae_y']:.3f} | {s['overshoot_x_pct']:.1f} | "
                      f"{s['overshoot_y_pct']:.1f} | {'yes' if s['crashed'] else 'no'} |")
        doc["sweeps"][n] = entries
        xlabel, xscale = AXES[n]
        where = "with the predictor" if n == "mismatch" else "n_tau = 4 (tau = 120 ms)"
        sweep_figure(out / f"sweep_{n}.png", f"{n} sweep: variant {variant}, {where}, seed {seed}",
                     xlabel, series, labels=SERIES_LABELS, xscale=xscale)
    doc["markdown"] = "\n".join(md) + "\n"
    (out / "sweeps.md").write_text(doc["markdown"])
    (out / "sweeps.json").write_text(json.dumps({k: v for k, v in doc.items() if k != "markdown"}, indent=2))
    return doc
