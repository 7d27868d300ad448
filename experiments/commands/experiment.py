"""``mambo-lab experiment``: reproduce the paper's experiment in virtual time.

``mambo-lab experiment paper [--delay N] [--compensation fsp|none] [--variant NAME]
[--seed S] [--out DIR] [--json]`` flies the Sec. VI scenario through the whole stack
(station, codec, lossy link, jitter buffer, onboard estimator, inner loop, nonlinear plant)
in virtual time. ``mambo-lab experiment sweep`` runs the robustness sweeps.

This is an offline tool: it imports the emulator's core (the ground-station *daemon* never
does).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def configure(parser: argparse.ArgumentParser) -> None:
    from experiments.variants import RECOMMENDED, VARIANTS

    sub = parser.add_subparsers(dest="which", metavar="WHICH", required=True)
    p = sub.add_parser("paper", help="the Sec. VI step scenario (Figs. 4-6)")
    p.add_argument("--delay", type=int, action="append", choices=[0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12],
                   help="n_tau (repeatable); default: 0, 4 and 8")
    p.add_argument("--compensation", choices=["fsp", "none"], action="append",
                   help="fsp or none (repeatable); default: both")
    p.add_argument("--variant", default=RECOMMENDED, choices=sorted(VARIANTS),
                   help=f"design variant (default {RECOMMENDED}; 'paper' is the literal design)")
    p.add_argument("--seed", type=int, default=1, help="random seed (default 1)")
    p.add_argument("--out", type=Path, default=Path("out/paper"), help="output folder (default out/paper)")
    p.add_argument("--json", action="store_true", help="print the metrics JSON contract on stdout")
    p.add_argument("--workers", type=int, default=None, help="parallel processes (default: cores)")
    p.add_argument("--t-end", type=float, default=None, help="scenario end time (s, default 45)")
    s = sub.add_parser("sweep", help="robustness sweeps (uncertainty, delay mismatch, loss, wind)")
    s.add_argument("--variant", default=RECOMMENDED, choices=sorted(VARIANTS))
    s.add_argument("--seed", type=int, default=1)
    s.add_argument("--out", type=Path, default=Path("out/sweeps"))
    s.add_argument("--json", action="store_true")
    s.add_argument("--only", action="append", help="run only these sweeps (repeatable)")
    s.add_argument("--workers", type=int, default=None)


def run(args: argparse.Namespace) -> int:
    if args.which == "paper":
        from experiments.paper_experiment import run_paper

        doc = run_paper(delays=args.delay, compensations=args.compensation, variant=args.variant,
                        seed=args.seed, out=args.out, workers=args.workers, t_end=args.t_end)
        if args.json:
            json.dump(doc, sys.stdout, indent=2)
            sys.stdout.write("\n")
        else:
            from experiments.paper_experiment import metrics_markdown

            sys.stdout.write(metrics_markdown(doc["cases"]))
            print(f"\nfigures and metrics written to {args.out}/")
        return 0
    from experiments.sweeps import run_sweeps

    doc = run_sweeps(variant=args.variant, seed=args.seed, out=args.out, only=args.only,
                     workers=args.workers)
    if args.json:
        json.dump(doc, sys.stdout, indent=2)
        sys.stdout.write("\n")
    else:
        print(doc["markdown"])
        print(f"plots and tables written to {args.out}/")
    return 0
