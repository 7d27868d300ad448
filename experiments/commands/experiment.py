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

from mambo.cli_util import float_in, int_in, non_negative_int, output_dir, positive_int

DELAY_MAX = 12
"""Largest n_tau of the experiment (tau = 360 ms)."""
T_END_MIN = 1.0
"""Shortest scenario (s): the metrics need a few outer samples."""

VARIANT_LINES = {
    "paper": "the literal Sec. VI design; its predictor fails at n_tau = 8 (the inner loop "
             "is not much faster than the outer one)",
    "inner-model": "recommended: the paper's gains, a predictor that models the closed inner "
                   "loop; no-delay performance at n_tau = 4 and 8, station software only",
    "separated": "inner attitude weights x100 (a firmware change); the paper's own predictor "
                 "then works, best damping",
    "separated-inner-model": "both changes",
}


def variant_help(recommended: str) -> str:
    """``--variant`` help: one line per variant (experiments/variants.py,
    docs/paper-reproduction.md)."""
    from experiments.variants import VARIANTS

    lines = [f"design variant (default {recommended}):"]
    lines += [f"{name}: {VARIANT_LINES.get(name, v.description)}" for name, v in VARIANTS.items()]
    lines.append("<variant>+uio (e.g. inner-model+uio): with the station's unknown-input observer "
                 "(wind rejection, docs/resilience.md)")
    return "\n".join(lines)


def add_case_options(p: argparse.ArgumentParser, *, out: str) -> None:
    """--variant, --seed, --out, --json, --workers (paper and sweep)."""
    from experiments.variants import RECOMMENDED, variant_names

    p.add_argument("--variant", default=RECOMMENDED, choices=variant_names(), metavar="NAME",
                   help=variant_help(RECOMMENDED))
    p.add_argument("--seed", type=non_negative_int, default=1, metavar="N", help="random seed, >= 0")
    p.add_argument("--out", type=output_dir, default=Path(out), metavar="DIR",
                   help="output folder, created if missing")
    p.add_argument("--json", action="store_true",
                   help="print the results as JSON on stdout (default: Markdown tables)")
    p.add_argument("--workers", type=positive_int, default=None, metavar="N",
                   help="parallel processes (default: the number of cores)")


PAPER_DESCRIPTION = """\
Fly the paper's Sec. VI step scenario through the whole stack in virtual time (ground-station
core, codec, lossy Bluetooth link, jitter buffer, onboard estimator, inner loop, nonlinear
plant) for n_tau = 0, 4, 8 with and without the filtered Smith predictor; write the figures
(Figs. 4-6) and the metrics (IAE, overshoot, settling, steady-state error) under --out."""

PAPER_EXAMPLES = """\
examples:
  mambo-lab experiment paper                          # recommended variant, six cases
  mambo-lab experiment paper --variant paper          # the literal design
  mambo-lab experiment paper --delay 4 --compensation fsp --t-end 30 --json"""

SWEEP_DESCRIPTION = """\
Robustness sweeps around the nominal case (n_tau = 4 unless said), with and without
compensation: true mass, inertia and thrust, predictor delay mismatch, uplink loss (with and
without redundancy) and wind; plots and tables under --out."""

SWEEP_EXAMPLES = """\
examples:
  mambo-lab experiment sweep
  mambo-lab experiment sweep --only loss --only wind
  mambo-lab experiment sweep --variant separated --json > sweeps.json"""


FLEET_MAX = 200
"""Largest fleet of ``mambo-lab experiment fleet``."""

FLEET_DESCRIPTION = """\
Fly N drones in virtual time, each with the real station node and the real emulator core: all
take off from a grid, hover, fly the formation tour grid -> circle -> line -> grid (minimum-jerk
moves within 0.5 m/s and 0.4 m/s^2, the plan checked for 0.4 m separation - the guard's
0.3 m plus the 0.1 m plan margin - before anything flies), land. Prints each drone's worst formation error and the closest approach; writes a
top-down figure and an error-vs-time figure under --out."""

FLEET_EXAMPLES = """\
examples:
  mambo-lab experiment fleet                   # 9 drones
  mambo-lab experiment fleet --drones 25 --json"""


def _fleet(args: argparse.Namespace) -> int:
    from experiments.fleet import FleetCase, fleet_figures, run_fleet

    case = FleetCase(n=args.drones, seed=args.seed, spacing=args.spacing, dwell=args.dwell,
                     variant=args.variant)
    print(f"flying {case.n} drones in virtual time ...", file=sys.stderr, flush=True)
    try:
        res = run_fleet(case)
    except ValueError as exc:
        print(f"mambo-lab experiment fleet: {exc}", file=sys.stderr)
        return 1
    args.out.mkdir(parents=True, exist_ok=True)
    figs = fleet_figures(res, str(args.out / f"fleet{case.n}"))
    summ = res.summary()
    if args.json:
        json.dump(summ, sys.stdout, indent=2)
        sys.stdout.write("\n")
    else:
        print("| drones | worst formation error (m) | worst drone | RMS (m) | closest approach (m) | "
              "separation alarms | crashed | speed (x real time) |")
        print("|---|---|---|---|---|---|---|---|")
        print(f"| {case.n} | {summ['formation_error_max_m']:.3f} | {summ['formation_error_max_drone']} | "
              f"{summ['formation_error_rms_m']:.3f} | {summ['min_distance_m']:.3f} | "
              f"{summ['separation_alarms']} | {len(res.crashed)} | {summ['speed_x']:.1f} |")
        print(f"\nfigures: {', '.join(figs)}")
    return 0 if not res.crashed else 1


def configure(parser: argparse.ArgumentParser) -> None:
    from experiments.sweeps import SWEEPS

    parser.description = ("Reproduce the paper's experiment through the whole stack in virtual "
                          "time:\n'paper' the Sec. VI scenario (six cases, under a minute), "
                          "'sweep' the robustness sweeps, 'attacks' attack detection, 'fleet' a "
                          "formation flight of N drones.")
    parser.epilog = ("examples:\n  mambo-lab experiment paper\n  mambo-lab experiment sweep --only loss\n"
                     "  mambo-lab experiment paper --help")
    sub = parser.add_subparsers(dest="which", metavar="{paper,sweep,attacks,fleet}", required=True)
    p = sub.add_parser("paper", help="the Sec. VI step scenario (Figs. 4-6)",
                       description=PAPER_DESCRIPTION, epilog=PAPER_EXAMPLES)
    p.add_argument("--delay", type=int_in(0, DELAY_MAX), action="append", metavar="N",
                   help=f"n_tau, 0 to {DELAY_MAX} outer samples of 30 ms (repeatable; default: 0, 4 and 8)")
    p.add_argument("--compensation", choices=["fsp", "none"], action="append",
                   help="fsp (filtered Smith predictor) or none (repeatable; default: both)")
    add_case_options(p, out="out/paper")
    p.add_argument("--t-end", type=float_in(T_END_MIN), default=None, metavar="S",
                   help=f"scenario end time (s, >= {T_END_MIN:g}; default: 45, the paper's)")
    s = sub.add_parser("sweep", help="robustness sweeps (uncertainty, delay mismatch, loss, wind)",
                       description=SWEEP_DESCRIPTION, epilog=SWEEP_EXAMPLES)
    add_case_options(s, out="out/sweeps")
    s.add_argument("--only", action="append", choices=SWEEPS, metavar="SWEEP",
                   help=f"run only this sweep (repeatable), one of: {', '.join(SWEEPS)} "
                   "(default: all)")
    a = sub.add_parser("attacks", help="attacks on the control loop and their detection (docs/resilience.md)",
                       description="Inject attacks on mocap and the command link in virtual time (bias, ramp, "
                                   "jump, freeze, replay, second source, delay past tau); detection delay, worst "
                                   "deviation with and without the station's response, false alarms per clean "
                                   "hour, the watermark cost-vs-delay curve.",
                       epilog="examples:\n  mambo-lab experiment attacks                  # every attack, 10 clean hours\n"
                              "  mambo-lab experiment attacks --clean-hours 1 --json")
    add_case_options(a, out="out/attacks")
    a.add_argument("--clean-hours", type=float_in(0.0), default=10.0, metavar="H",
                   help="clean simulated hours for the false-alarm rate (default 10)")
    f = sub.add_parser("fleet", help="a fleet flying the formation tour (grid, circle, line, grid)",
                       description=FLEET_DESCRIPTION, epilog=FLEET_EXAMPLES)
    f.add_argument("--drones", type=int_in(1, FLEET_MAX), default=9, metavar="N",
                   help=f"drones in the fleet, 1 to {FLEET_MAX} (default 9)")
    from experiments.variants import RECOMMENDED, variant_names

    f.add_argument("--variant", default=RECOMMENDED, choices=variant_names(), metavar="NAME",
                   help=variant_help(RECOMMENDED))
    f.add_argument("--seed", type=non_negative_int, default=1, metavar="N", help="random seed, >= 0")
    f.add_argument("--spacing", type=float_in(0.4, 5.0), default=0.8, metavar="M",
                   help="grid and line spacing in m, 0.4 (the plan's separation) to 5 (default 0.8)")
    f.add_argument("--dwell", type=float_in(5.0, 120.0), default=15.0, metavar="S",
                   help="seconds between formations, 5 to 120 (default 15)")
    f.add_argument("--out", type=output_dir, default=Path("out/fleet"), metavar="DIR",
                   help="output folder for the figures, created if missing")
    f.add_argument("--json", action="store_true", help="print the summary as JSON on stdout")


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
    if args.which == "fleet":
        return _fleet(args)
    if args.which == "attacks":
        from experiments.attacks import run_attacks

        adoc = run_attacks(seed=args.seed, out=args.out, workers=args.workers, clean_hours=args.clean_hours,
                           variant=args.variant)
        if args.json:
            json.dump({k: v for k, v in adoc.items() if k != "markdown"}, sys.stdout, indent=2)
            sys.stdout.write("\n")
        else:
            print(adoc["markdown"])
            print(f"tables and figures written to {args.out}/")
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
