"""``groundstation`` command line: one CLI, one module per subcommand.

Each subcommand lives in ``groundstation/commands/<name>.py`` and provides
``configure(parser)`` and ``run(args) -> int``. Modules are imported lazily so that
``groundstation --help`` stays fast and a subcommand only pays for what it uses.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from mambo.cli_util import ArgumentParser, add_log_level, add_version, run_subcommand

#: subcommand -> (module, one-line help)
SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "run": ("groundstation.commands.run", "run the ground-station daemon (outer loop, 30 ms)"),
    "takeoff": ("groundstation.commands.operator", "ask the running daemon to take off a drone"),
    "land": ("groundstation.commands.operator", "ask the running daemon to land a drone"),
    "goto": ("groundstation.commands.operator", "send a go-to target to a drone"),
    "scenario": ("groundstation.commands.operator", "start a reference scenario (e.g. the paper's)"),
    "estop": ("groundstation.commands.operator", "emergency stop: cut the motors of a drone"),
    "status": ("groundstation.commands.operator", "query the daemon's status"),
    "reset": ("groundstation.commands.operator", "acknowledge a crash (take-off is refused after one until then)"),
    "fleet": ("groundstation.commands.operator", "the fleet view: one row per drone, the worst first (status --drone all)"),
    "formation": ("groundstation.commands.formation", "move several drones into a formation on one clock (all or none)"),
    "telemetry": ("groundstation.commands.telemetry", "subscribe to live telemetry"),
    "design": ("groundstation.commands.design", "print every designed quantity (gains, poles, FSP)"),
    "router": ("groundstation.commands.router", "run a zenoh router between hosts (the station, drones and CLI connect to it as clients)"),
    "fleet-config": ("groundstation.commands.fleet_config", "write the station config of an emulator fleet (drone-emulator run --fleet N)"),
}
LAB = "the lab (paper experiment, sweeps, demo) is `mambo-lab`: see `mambo-lab --help`"
EPILOG = f"""examples:
  groundstation run                          # the daemon, listening on tcp/127.0.0.1:7447
  groundstation takeoff --drone 1            # then: goto, scenario paper, land
  groundstation goto --drone 1 --x -0.5 --y 0.3
  groundstation status --drone 1 --json
  groundstation takeoff --drone all          # several: --drone 1,2,5 or --drone fc-000..fc-009
  groundstation fleet --watch 1              # one row per drone, the worst first
  groundstation formation --drone all circle --radius 1.2
  groundstation design --json                # every designed gain, pole and predictor

'groundstation COMMAND --help' describes a command and its options.
Exit codes: 0 done, 1 refused by the station, 2 bad arguments, 3 no ground station reachable.
{LAB}"""


def _chosen(argv: list[str]) -> str | None:
    """The subcommand named on the command line (the first word that is one), if any."""
    it = iter(argv)
    for a in it:
        if a in SUBCOMMANDS:
            return a
        if a == "--log-level":
            next(it, None)
        elif not a.startswith("-"):
            return None
    return None


def build_parser(argv: list[str] | None = None) -> argparse.ArgumentParser:
    """The parser; only the chosen subcommand's module is imported (the others are listed
    with their one-line help), so ``groundstation estop`` pays for nothing else. Each module's
    ``configure`` adds its options, description and examples."""
    parser = ArgumentParser(
        prog="groundstation",
        description=(
            "mambo-gs ground station: outer-loop LQR with integral action and feed-forward,\n"
            "filtered Smith predictor, over zenoh to Parrot Mambo-class drones."
        ),
        epilog=EPILOG,
    )
    add_version(parser)
    add_log_level(parser)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    chosen = _chosen(list(sys.argv[1:] if argv is None else argv))
    for name, (modname, help_) in SUBCOMMANDS.items():
        p = sub.add_parser(name, help=help_, description=help_)
        if name != chosen:
            continue
        mod = importlib.import_module(modname)
        conf = mod.configure
        conf(p) if conf.__code__.co_argcount == 1 else conf(p, name)
        p.set_defaults(_run=mod.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Exit codes: 0 done, 1 refused / failed, 2 bad arguments (one line on stderr naming the
    argument), 3 no ground station reachable (operator commands), 130 interrupted."""
    if argv is None:
        argv = sys.argv[1:]
    if argv and argv[0] in ("experiment", "demo", "sweep"):
        print(f"groundstation: '{argv[0]}' moved: {LAB}", file=sys.stderr)
        return 2
    return run_subcommand("groundstation", build_parser(argv), argv)

if __name__ == "__main__":
    sys.exit(main())
