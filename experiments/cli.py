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

from mambo.cli_util import ArgumentParser, add_log_level, add_version, run_subcommand

SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("experiments.commands.demo", "fly the paper scenario in real time across processes (the main job)"),
    "experiment": ("experiments.commands.experiment", "reproduce the paper's experiment in virtual time"),
    "soak": ("experiments.commands.soak", "fly scenario loops through a hostile link for a duration, checked"),
}


EPILOG = """\
examples:
  mambo-lab demo                                 # the main job (about 90 s)
  mambo-lab experiment paper                     # Sec. VI, six cases, virtual time (< 1 min)
  mambo-lab experiment paper --variant paper --delay 8 --json
  mambo-lab experiment sweep --only loss

'mambo-lab COMMAND --help' describes a command and its options.
Exit codes: 0 done, 1 failed (demo: flight or agreement), 2 bad arguments."""


def build_parser(argv: list[str]) -> argparse.ArgumentParser:
    parser = ArgumentParser(
        prog="mambo-lab",
        description="mambo-gs lab: the paper's experiment and sweeps in virtual time, and the\n"
        "real-time demo (emulator + ground-station daemon as separate processes).",
        epilog=EPILOG,
    )
    add_version(parser)
    add_log_level(parser)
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
    """Exit codes: 0 done, 1 failed, 2 bad arguments (one line on stderr naming the argument),
    130 interrupted."""
    argv = sys.argv[1:] if argv is None else argv
    return run_subcommand("mambo-lab", build_parser(argv), argv)

if __name__ == "__main__":
    sys.exit(main())
