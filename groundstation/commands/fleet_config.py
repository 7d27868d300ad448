"""``groundstation fleet-config``: the station configuration of an emulator fleet.

Writes one TOML file with a ``[drones.<id>]`` section per member of
``drone-emulator run --fleet N`` (issue 14.3): the same ids (``<prefix>-000`` ..,
:func:`protocol.keys.member_ids`), the flight volume of each centred on the member's home on
the emulator's grid (:func:`protocol.keys.grid_offsets` around ``--x0, --y0``, the
emulator's ``plant.x0, y0``) and, with ``--fleet-key-file``, each member's key derived as
the emulator derives it (:func:`protocol.keys.member_key`). The file is created with mode
0600 (it holds keys) and is read back by the station's loader before this command returns.
"""

from __future__ import annotations

import argparse
import os
import tomllib
from pathlib import Path

from groundstation.config import StationConfig
from mambo.cli_util import existing_file, float_in, int_in, output_file
from mambo.errors import ConfigError
from protocol.ids import check_drone_id
from protocol.keys import FLEET_MAX, grid_offsets, member_ids, member_key, read_fleet_key

DESCRIPTION = """\
Write the ground-station configuration of an emulator fleet (`drone-emulator run --fleet N`):
one [drones.<id>] section per member, ids <prefix>-000 .. <prefix>-<N-1>, each flight volume
centred on the member's home on the emulator's grid, and with --fleet-key-file each member's
key derived from the fleet key as the emulator derives it. The file (mode 0600: it holds
keys) is loaded back by the station's config loader before the command returns."""

EXAMPLES = """\
examples:
  groundstation fleet-config --drones 10 --id-prefix m --fleet-key-file fleet.key --out station.toml
  drone-emulator run --fleet 10 --id m --fleet-key-file fleet.key --connect tcp/127.0.0.1:7447
  groundstation run --config station.toml
  groundstation takeoff --config station.toml --drone m-003"""

#: half-width of a member's flight volume around its home (m): the station's default volume
REACH = 2.0
FLEET_TELEMETRY_EVERY = 3
"""``station.telemetry_every`` of a fleet's config: 10 Hz of station telemetry per drone
(the members' own downlink is 20 Hz; :class:`groundstation.node.StationCore` spreads the
drones over the ticks)."""


def _prefix(text: str) -> str:
    try:
        check_drone_id(text, "--id-prefix")
        check_drone_id(f"{text}-999", "--id-prefix")
    except ConfigError:
        raise argparse.ArgumentTypeError(
            f"{text!r} is not allowed: expected 1 to 28 characters of A-Z a-z 0-9 _ - "
            "(the member ids are <prefix>-000 ..)") from None
    return text


def configure(parser: argparse.ArgumentParser) -> None:
    parser.description = DESCRIPTION
    parser.epilog = EXAMPLES
    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    parser.add_argument("--drones", type=int_in(1, FLEET_MAX), required=True, metavar="N",
                        help=f"fleet size, 1 to {FLEET_MAX} (as `drone-emulator run --fleet N`; required)")
    parser.add_argument("--id-prefix", type=_prefix, default="1", metavar="ID",
                        help="base id of the fleet, the emulator's drone.id / --id (default: 1, the "
                        "emulator's default)")
    parser.add_argument("--spacing", type=float_in(0.4, 10.0), default=1.0, metavar="M",
                        help="grid spacing of the homes (m), as the emulator's --fleet-spacing; at least "
                        "the separation the station's plans keep by default (min_separation 0.3 m + "
                        "plan_margin 0.1 m = 0.4 m) (default: 1.0, the emulator's)")
    parser.add_argument("--x0", type=float_in(-1000.0, 1000.0), default=0.0, metavar="M",
                        help="centre x of the grid (m), the emulator's plant.x0 (default: 0)")
    parser.add_argument("--y0", type=float_in(-1000.0, 1000.0), default=0.0, metavar="M",
                        help="centre y of the grid (m), the emulator's plant.y0 (default: 0)")
    parser.add_argument("--reach", type=float_in(0.0, 100.0, open_lo=True), default=REACH, metavar="M",
                        help="how far (m) the fleet may fly beyond its home grid in x and y: every "
                        "member gets the same flight volume, the grid's extent widened by this (one room: "
                        "a formation puts any drone anywhere in it) "
                        f"(default: {REACH:g}, the station's default volume)")
    parser.add_argument("--fleet-key-file", type=existing_file, metavar="FILE",
                        help="hex fleet key (16 to 64 bytes), as the emulator's --fleet-key-file: each "
                        "member's key = protocol.keys.member_key(fleet key, id) is written to its section "
                        "(default: no keys in the file; the station then finds each member's own key by the "
                        "usual rule, MAMBO_DRONE_KEY_<ID> or the per-user key file, as the emulator does "
                        "without a fleet key)")
    parser.add_argument("--out", type=output_file, default=Path("station.toml"), metavar="FILE",
                        help="file to write, mode 0600 (default: station.toml here)")
    parser.add_argument("--force", action="store_true",
                        help="overwrite --out if it exists (default: refuse)")


def fleet_toml(n: int, prefix: str = "1", spacing: float = 1.0, *, x0: float = 0.0, y0: float = 0.0,
               reach: float = REACH, fleet_key: bytes | None = None) -> str:
    """The TOML text: one ``[drones.<id>]`` per member (pure; no file touched). Every member
    gets one shared flight volume, the home grid's extent widened by ``reach``: a formation
    may send any drone to any part of the room (a volume around each drone's own home refused
    a third 100-drone tour, whose assignment sent a drone from the grid's bottom row to the
    circle's top)."""
    ids = member_ids(prefix, n)
    offs = grid_offsets(n, spacing)
    xs = [x0 + dx for dx, _ in offs]
    ys = [y0 + dy for _, dy in offs]
    vol = (f"volume = {{ x = [{min(xs) - reach!r}, {max(xs) + reach!r}], "
           f"y = [{min(ys) - reach!r}, {max(ys) + reach!r}], z = [0.2, 2.0] }}")
    lines = [f"# groundstation fleet-config --drones {n} --id-prefix {prefix} --spacing {spacing:g}"
             f" --x0 {x0:g} --y0 {y0:g} --reach {reach:g}"
             + (" --fleet-key-file ..." if fleet_key is not None else ""),
             "# the station side of `drone-emulator run --fleet N` (ids, homes, keys); mode 0600",
             "# (keys inside)" if fleet_key is not None else "# (no keys: each member's own key by the usual rule)",
             "",
             "[station]",
             f"# every drone's station telemetry every {FLEET_TELEMETRY_EVERY} ticks (10 Hz), the drones spread over",
             "# the ticks (at every tick: 3 300 samples/s to build, encode and publish for 100 drones)",
             f"telemetry_every = {FLEET_TELEMETRY_EVERY}",
             ""]
    for did, (dx, dy) in zip(ids, offs, strict=True):
        hx, hy = x0 + dx, y0 + dy
        lines.append(f"[drones.{did}]")
        lines.append(f"# home ({hx:.6g}, {hy:.6g}) m")
        if fleet_key is not None:
            lines.append(f'key = "{member_key(fleet_key, did).hex()}"')
        lines.append(vol)
        lines.append("")
    return "\n".join(lines)


def write_private(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` with mode 0600 (also when the file existed)."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    try:
        os.fchmod(fd, 0o600)
        os.write(fd, text.encode())
    finally:
        os.close(fd)


def run(args: argparse.Namespace) -> int:
    out: Path = args.out
    if out.exists() and not args.force:
        raise ConfigError("--out", f"{out} exists (give --force to overwrite it)")
    fleet_key = read_fleet_key(args.fleet_key_file) if args.fleet_key_file else None
    text = fleet_toml(args.drones, args.id_prefix, args.spacing, x0=args.x0, y0=args.y0,
                      reach=args.reach, fleet_key=fleet_key)
    cfg = StationConfig.from_dict(tomllib.loads(text), base=out.parent)  # the loader accepts it
    write_private(out, text)
    StationConfig.from_toml(out)  # and reads the file back
    ids = list(cfg.drones)
    print(f"{out}: {len(ids)} drones {ids[0]} .. {ids[-1]}"
          + (", keys derived from the fleet key" if fleet_key is not None else ", no keys (usual rule)"))
    return 0
