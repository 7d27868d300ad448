"""``mambo-lab soak``: fly scenario loops through a hostile link for a duration, checking
continuously (experiments.soak): no process died, RSS slope of both processes, station tick
lateness, tracking error, link and drone counters balancing; a summary table; rc 1 on a
violation."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from mambo.cli_util import float_in, int_in, output_dir


def configure(parser: argparse.ArgumentParser) -> None:
    parser.epilog = ("examples:\n  mambo-lab soak --duration 120\n"
                     "  mambo-lab soak --duration 1800 --out out/soak --set loss=0.1\n"
                     "  mambo-lab soak --duration 300 --clean-link --out out/clean && "
                     "mambo-lab soak --duration 1800 --against out/clean")
    parser.add_argument("--duration", type=float_in(10.0), default=300.0, metavar="S",
                        help="seconds of scenario loops (default 300; at least 10)")
    parser.add_argument("--out", type=output_dir, default=Path("out/soak"), metavar="DIR",
                        help="configs, logs and summary.md (default out/soak)")
    parser.add_argument("--seed", type=int_in(0, 2**63 - 1), default=1, metavar="N",
                        help="seed of the emulator and the link (default 1)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="override a field of the hostile link (protocol.link.LinkConfig), e.g. loss=0.1")
    parser.add_argument("--clean-link", action="store_true", help="no link impairment (UDP straight)")
    parser.add_argument("--against", type=Path, default=None, metavar="DIR",
                        help="a previous run's folder (e.g. a --clean-link run): its summary.json "
                             "is shown as a column, with the hover RMS ratio (read at the end)")


def run(args: argparse.Namespace) -> int:
    from experiments.soak import HOSTILE, soak, summary_table
    from mambo.errors import ConfigError
    from protocol.link import LinkConfig

    link = {} if args.clean_link else dict(HOSTILE)
    for item in args.set:
        k, sep, v = item.partition("=")
        if not sep:
            raise ConfigError("--set", f"expected KEY=VALUE, got {item!r}")
        try:
            link[k] = json.loads(v)
        except json.JSONDecodeError:
            link[k] = v
    LinkConfig.from_dict(dict(link))  # a bad key or value: one line, rc 2

    def say(msg: str) -> None:
        print(msg, file=sys.stderr, flush=True)

    res = soak(args.out, args.duration, link=link, seed=args.seed, say=say)
    (args.out / "summary.json").write_text(json.dumps(res.to_json(), indent=1) + "\n")
    against = None
    if args.against is not None:
        try:
            against = json.loads((args.against / "summary.json").read_text())
        except (OSError, ValueError) as exc:
            say(f"soak: --against {args.against}: {exc}")
    table = summary_table(res, against)
    (args.out / "summary.md").write_text(table + "\n")
    print(table)
    for v in res.violations:
        print(f"violation: {v}")
    return 1 if res.violations else 0
