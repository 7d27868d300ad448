"""What the command lines share (``groundstation``, ``mambo-lab``; ``drone-emulator`` may).

- :class:`ArgumentParser`: a usage error is **one line** on stderr,
  ``<prog>: error: argument --x: <why> (see '<prog> --help')``, exit code 2 (argparse's
  usage block is not repeated); a negative number is a value, never an option
  (``--x -0.1``, ``--x -1e3``, ``--x -inf``: argparse alone reads ``-1e3`` as an option);
  :class:`HelpFormatter` by default, also for every subparser.
- :class:`HelpFormatter`: description and epilog verbatim (examples), an option's help
  wrapped line by line (a newline in a help string starts a new line; the continuation
  lines of the second and later ones are indented, as a list) and its default
  appended unless the help says it or the default is None/False.
- ``type=`` validators that raise :class:`argparse.ArgumentTypeError` with the reason, so
  the one line names the option: :func:`positive_float`, :func:`non_negative_float`,
  :func:`positive_int`, :func:`non_negative_int`, :func:`int_in`, :func:`float_in`,
  :func:`existing_file`, :func:`output_dir`, :func:`output_file`, :func:`endpoint`, and
  :func:`checked` (a project check that raises ConfigError, e.g. the drone-id rule).
- :func:`add_version` (``--version``: ``<prog> 0.1.0 (mambo-gs)``) and
  :func:`add_log_level` (``--log-level`` with the valid choices, case-insensitive).

Only the standard library (and :mod:`mambo.errors`): the groundstation CLI imports this before it knows the
subcommand, and ``groundstation --help`` must stay fast.
"""

from __future__ import annotations

import argparse
import math
import os
import re
import sys
import textwrap
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, NoReturn, TypeVar

from mambo.errors import ConfigError

T = TypeVar("T")

DIST = "mambo-gs"
"""The distribution whose version ``--version`` reports."""
VERSION = "0.1.0"
"""The version when the distribution's metadata is not installed (kept equal to
``pyproject.toml``'s ``project.version``: tests/test_cli_errors.py checks it)."""
LOG_LEVELS = ("DEBUG", "INFO", "WARNING", "ERROR", "CRITICAL")

_ENDPOINT = re.compile(r"^[A-Za-z][A-Za-z0-9+-]*/\S+$")
_HOST_PORT = re.compile(r"^(?:tcp|udp|tls|quic|ws)/(?:\[[^\]/]+\]|[^/:\[\]#\s]+):(?P<port>\d+)(?:[#?].*)?$",
                        re.IGNORECASE)
_NEGATIVE_NUMBER = re.compile(r"^-(?:(?:\d+\.?\d*|\.\d+)(?:e[-+]?\d+)?|inf|infinity|nan)$", re.IGNORECASE)
"""What a negative number looks like on a command line (argparse's own pattern misses
exponents and inf/nan)."""


def version() -> str:
    """The installed version of mambo-gs, else :data:`VERSION`."""
    try:
        from importlib.metadata import PackageNotFoundError
        from importlib.metadata import version as dist_version
    except ImportError:  # pragma: no cover - always there on Python >= 3.8
        return VERSION
    try:
        return dist_version(DIST)
    except PackageNotFoundError:
        return VERSION


class HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """Verbatim description and epilog; option help wrapped per line, with its default."""

    def _split_lines(self, text: str, width: int) -> list[str]:
        lines: list[str] = []
        for i, para in enumerate(text.splitlines()):
            lines += textwrap.wrap(" ".join(para.split()), width, subsequent_indent="  " if i else "",
                                   break_on_hyphens=False) or [""]
        return lines

    def _get_help_string(self, action: argparse.Action) -> str | None:
        text = action.help or ""
        d = action.default
        if (not action.option_strings or "default" in text or d is None or d is False
                or d == argparse.SUPPRESS or d == []):
            return text
        return text + " (default: %(default)s)"


class ArgumentParser(argparse.ArgumentParser):
    """argparse with one-line usage errors and negative numbers as values (module doc)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs.setdefault("formatter_class", HelpFormatter)
        super().__init__(*args, **kwargs)
        # read "-1e3", "-inf" as values too (argparse only knows "-1" and "-.5"); an option
        # that looks like a negative number would turn this off, as in argparse
        self._negative_number_matcher = _NEGATIVE_NUMBER

    def error(self, message: str) -> NoReturn:
        """One line on stderr, exit code 2."""
        text = " ".join(message.split())
        self.exit(2, f"{self.prog}: error: {text} (see '{self.prog} --help')\n")


class _VersionAction(argparse.Action):
    """``--version``: ``<prog> <version> (mambo-gs)``, the version looked up only when asked."""

    def __init__(self, option_strings: Sequence[str], dest: str = argparse.SUPPRESS,
                 default: str = argparse.SUPPRESS, help: str | None = None) -> None:
        super().__init__(option_strings, dest=dest, default=default, nargs=0, help=help)

    def __call__(self, parser: argparse.ArgumentParser, namespace: argparse.Namespace,
                 values: str | Sequence[Any] | None, option_string: str | None = None) -> None:
        sys.stdout.write(f"{parser.prog} {version()} ({DIST})\n")
        parser.exit(0)


def add_version(parser: argparse.ArgumentParser) -> None:
    """``--version`` on ``parser``."""
    parser.add_argument("--version", action=_VersionAction, help="print the version and exit")


def add_log_level(parser: argparse.ArgumentParser, default: str = "INFO") -> None:
    """``--log-level LEVEL``, one of :data:`LOG_LEVELS` (any case)."""
    parser.add_argument("--log-level", type=str.upper, choices=LOG_LEVELS, default=default,
                        metavar="LEVEL", help=f"logging level: {', '.join(LOG_LEVELS)}")


# -- type= validators -------------------------------------------------------------------------

def _float(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None


def _int(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a whole number: {text!r}") from None


def positive_float(text: str) -> float:
    """A finite number > 0."""
    v = _float(text)
    if not (math.isfinite(v) and v > 0):
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text!r}")
    return v


def non_negative_float(text: str) -> float:
    """A finite number >= 0."""
    v = _float(text)
    if not (math.isfinite(v) and v >= 0):
        raise argparse.ArgumentTypeError(f"must be a number >= 0, got {text!r}")
    return v


def positive_int(text: str) -> int:
    """A whole number >= 1."""
    v = _int(text)
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be a whole number >= 1, got {text!r}")
    return v


def non_negative_int(text: str) -> int:
    """A whole number >= 0."""
    v = _int(text)
    if v < 0:
        raise argparse.ArgumentTypeError(f"must be a whole number >= 0, got {text!r}")
    return v


def int_in(lo: int, hi: int | None = None, what: str = "") -> Callable[[str], int]:
    """A validator of whole numbers from ``lo`` to ``hi`` (no upper bound with None); the
    reason names the bound that is crossed, after ``what``."""
    def check(text: str) -> int:
        v = _int(text)
        if v < lo:
            raise argparse.ArgumentTypeError(f"{what}must be a whole number >= {lo}, got {text!r}")
        if hi is not None and v > hi:
            raise argparse.ArgumentTypeError(f"{what}must be a whole number <= {hi}, got {text!r}")
        return v

    check.__name__ = "int_in"
    return check


def float_in(lo: float, hi: float = math.inf, *, open_lo: bool = False, open_hi: bool = False,
             what: str = "") -> Callable[[str], float]:
    """A validator of finite numbers in [lo, hi] (an end excluded with ``open_lo``/``open_hi``;
    ``hi`` infinite: no upper bound)."""
    if math.isinf(hi):
        span = f"{'>' if open_lo else '>='} {lo:g}"
    else:
        span = f"in {'(' if open_lo else '['}{lo:g}, {hi:g}{')' if open_hi else ']'}"

    def check(text: str) -> float:
        v = _float(text)
        ok = (math.isfinite(v) and (v > lo if open_lo else v >= lo) and (v < hi if open_hi else v <= hi))
        if not ok:
            raise argparse.ArgumentTypeError(f"{what}must be a number {span}, got {text!r}")
        return v

    check.__name__ = "float_in"
    return check


def checked(check: Callable[[str], T], name: str = "") -> Callable[[str], T]:
    """``check`` (which raises :class:`ConfigError`) as a ``type=`` validator: the error's
    message, without its key, becomes the reason (argparse names the option)."""
    def convert(text: str) -> T:
        try:
            return check(text)
        except ConfigError as exc:
            raise argparse.ArgumentTypeError(exc.message) from None

    convert.__name__ = name or getattr(check, "__name__", "value")
    return convert


def _probe(text: str) -> Path:
    if not text:
        raise argparse.ArgumentTypeError("empty path")
    if "\0" in text:
        raise argparse.ArgumentTypeError(f"{text!r} is not a path (NUL byte)")
    return Path(text)


def _nearest_existing(p: Path) -> Path:
    a = p.absolute()
    while not a.exists() and a != a.parent:
        a = a.parent
    return a


def existing_file(text: str) -> Path:
    """A path to an existing, readable regular file."""
    p = _probe(text)
    try:
        if p.is_dir():
            raise argparse.ArgumentTypeError(f"{text} is a directory, not a file")
        if not p.exists():
            raise argparse.ArgumentTypeError(f"{text}: no such file")
        if not p.is_file():
            raise argparse.ArgumentTypeError(f"{text} is not a regular file")
    except OSError as exc:
        raise argparse.ArgumentTypeError(f"{text}: {exc.strerror or exc}") from None
    if not os.access(p, os.R_OK):
        raise argparse.ArgumentTypeError(f"{text}: not readable (permission denied)")
    return p


def output_dir(text: str) -> Path:
    """A directory to write into: an existing writable one, or one that can be created
    (nothing is created here)."""
    p = _probe(text)
    try:
        if p.exists() and not p.is_dir():
            raise argparse.ArgumentTypeError(f"{text} exists and is not a directory")
        a = _nearest_existing(p)
        if not a.is_dir():
            raise argparse.ArgumentTypeError(f"cannot create {text}: {a} is not a directory")
    except OSError as exc:
        raise argparse.ArgumentTypeError(f"{text}: {exc.strerror or exc}") from None
    if not os.access(a, os.W_OK | os.X_OK):
        raise argparse.ArgumentTypeError(f"cannot write in {text}: {a} is not writable")
    return p


def output_file(text: str) -> Path:
    """A file to write: not a directory, in a directory that exists or can be created."""
    p = _probe(text)
    try:
        if p.is_dir():
            raise argparse.ArgumentTypeError(f"{text} is a directory, not a file")
    except OSError as exc:
        raise argparse.ArgumentTypeError(f"{text}: {exc.strerror or exc}") from None
    output_dir(str(p.parent))
    return p


def endpoint(text: str) -> str:
    """A zenoh endpoint ``PROTOCOL/ADDRESS``; for tcp, udp, tls, quic and ws the address is
    ``HOST:PORT`` (IPv6 in brackets) with a port from 0 to 65535."""
    rule = "must look like tcp/127.0.0.1:7447 (PROTOCOL/HOST:PORT)"
    if not _ENDPOINT.match(text):
        raise argparse.ArgumentTypeError(f"{rule}, got {text!r}")
    proto = text.split("/", 1)[0].lower()
    if proto in ("tcp", "udp", "tls", "quic", "ws"):
        m = _HOST_PORT.match(text)
        if m is None or int(m["port"]) > 65535:
            raise argparse.ArgumentTypeError(f"{rule}, port 0 to 65535, got {text!r}")
    return text


def add_zenoh_session(parser: argparse.ArgumentParser, *, mode: bool = True) -> None:
    """``--mode peer|client`` and ``--zenoh-config FILE.json5``: the zenoh session settings
    of the configuration (``zenoh_mode`` / ``zenoh_config``), overridden on the command line."""
    if mode:
        parser.add_argument("--mode", choices=("peer", "client"), default=None,
                            help="zenoh session mode: peer (one host, or peers that reach each other) or "
                            "client (behind a router: `groundstation router`) (default: the config's "
                            "zenoh_mode, peer)")
    parser.add_argument("--zenoh-config", metavar="FILE.json5", type=existing_file, default=None,
                        help="a zenoh configuration file (e.g. TLS settings) under the explicit settings "
                        "(default: the config's zenoh_config, none)")


def run_subcommand(prog: str, parser: argparse.ArgumentParser, argv: list[str]) -> int:
    """Parse ``argv`` and run the chosen subcommand (``args._run``): the one main() of the
    subcommand CLIs. Exit codes: what the subcommand returns; 2 for a usage error (its one
    line is printed by the parser), a missing subcommand or a :class:`mambo.errors.MamboError`
    (printed as ``PROG COMMAND: error: ...``); 0 for --help/--version; 130 on ^C."""
    import logging

    from mambo.errors import MamboError

    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # a usage error (its one line is printed), --help, --version
        return exc.code if isinstance(exc.code, int) else 2 if exc.code else 0
    logging.basicConfig(
        level=getattr(logging, args.log_level, logging.INFO),
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
        stream=sys.stderr,
    )
    if args.command is None:
        parser.print_help()
        return 2
    try:
        return int(args._run(args) or 0)
    except MamboError as exc:
        print(f"{prog} {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
