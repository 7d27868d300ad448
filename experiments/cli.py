"""``mambo-lab``: the lab on top of the stack (paper experiment, sweeps, the demo).

The lab imports both sides (the ground station and the emulator); the ``groundstation`` and
``drone-emulator`` commands never import it. Subcommands live in
``experiments/commands/<name>.py`` (``configure(parser)``, ``run(args) -> int``) and are
imported only when chosen.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from mambo.errors import MamboError

SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("experiments.commands.demo", "fly the paper scenario in real time across processes (the main job)"),
    "experiment": ("experiments.commands.experiment", "reproduce the paper's experiment in virtual time"),
}


def build_parser(argv: list[str]) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="mambo-lab",
        description="mambo-gs lab: the paper's experiment and sweeps in virtual time, and the "
        "real-time demo (emulator + ground-station daemon as separate processes).",
    )
    parser.add_argument("--log-level", default="INFO", help="logging level (default INFO)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    chosen = next((a for a in argv if a in SUBCOMMANDS), None)
    for name, (modname, help_) in SUBCOMMANDS.items():
        p = sub.add_parser(name, help=help_, description=help_)
        if name == chosen:
            mod = importlib.import_module(modname)
            mod.configure(p)
            p.set_defaults(_run=mod.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    import logging

    argv = sys.argv[1:] if argv is None else argv
    parser = build_parser(argv)
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=getattr(logging, str(args.log_level).upper(), logging.INFO),
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
        stream=sys.stderr,
    )
    if args.command is None:
        parser.print_help()
        return 2
    try:
        return int(args._run(args) or 0)
    except MamboError as exc:
        print(f"mambo-lab {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
