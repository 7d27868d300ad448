"""``groundstation design``: print every designed quantity of the paper (gains, poles, FSP).

``groundstation design [--json] [--delay D ...] [--alpha A ...] [--weights FILE.toml]
[--nominal {double_integrator,inner_loop}]``

The ``--json`` output is a contract read by other tools (see ``docs/design.md``): an object
with at least ``inner.K`` (4x8), ``inner.poles`` (rad/s, [re, im] pairs, continuous
equivalents of the discrete design), ``outer.K`` (2x6), ``outer.poles``, ``kalman.K``
(13x9), ``kalman.states``, ``kalman.measurements`` and ``fsp`` (list of
``{"d", "alpha", "a": [a3, a2, a1, a0], ...}``, always starting with the paper's two cases).
"""

from __future__ import annotations

import argparse
import json
import sys

from mambo.cli_util import existing_file, float_in, int_in
from mambo.design import report

DESCRIPTION = """\
Print every designed quantity of the paper: the inner LQR (7) gains and poles, the outer
LQR (10) with integral action, the steady-state Kalman gain (5) and the filtered Smith
predictor (11)-(12) for the paper's two cases (d = 4, alpha = 0.7 and d = 8, alpha = 0.9)
plus any asked for with --delay/--alpha. Nothing is sent anywhere."""

EXAMPLES = """\
examples:
  groundstation design
  groundstation design --json > design.json              # the contract of docs/design.md
  groundstation design --delay 2 6 --alpha 0.8 --nominal inner_loop"""

#: largest FSP delay asked on the command line (the station's n_tau bound)
DELAY_MAX = 100


def configure(parser: argparse.ArgumentParser) -> None:
    parser.description = DESCRIPTION
    parser.epilog = EXAMPLES
    parser.add_argument("--json", action="store_true",
                        help="print the JSON contract instead of text (default: text)")
    parser.add_argument(
        "--delay", type=int_in(1, DELAY_MAX, "d: "), nargs="+", metavar="D", default=None,
        help=f"extra FSP delays d, 1 to {DELAY_MAX} outer samples of 30 ms (tau = d x 30 ms), "
        "added to the paper's d=4 and d=8 (default: none); needs --alpha",
    )
    parser.add_argument(
        "--alpha", type=float_in(0.0, 1.0, open_lo=True, open_hi=True), nargs="+", metavar="A",
        default=None,
        help="FSP filter pole(s) in (0, 1): one for all --delay values, or one per delay "
        "(default: none)",
    )
    parser.add_argument(
        "--weights", metavar="FILE.toml", type=existing_file, default=None,
        help=f"TOML overriding any of {', '.join(report.WEIGHT_KEYS)} (diagonals or matrices; "
        "default: the paper's)",
    )
    parser.add_argument(
        "--nominal", choices=report.NOMINALS, default="double_integrator",
        help="FSP nominal model: the paper's double integrator (11), or the closed inner loop "
        "times it (inner_loop)",
    )


def run(args: argparse.Namespace) -> int:
    weights = report.load_weights(args.weights) if args.weights else {}
    cases = report.fsp_cases(args.delay, args.alpha)
    summary = report.design_all(weights, cases, nominal=args.nominal)
    if args.json:
        json.dump(summary, sys.stdout, indent=1)
        sys.stdout.write("\n")
    else:
        sys.stdout.write(report.format_text(summary))
    return 0
