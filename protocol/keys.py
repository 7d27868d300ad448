"""Zenoh key-expression scheme of mambo-gs, per drone (documented in docs/protocol.md).

::

    <prefix>/<id>/cmd                  ground -> relay (or drone when no relay): Command bytes
    <prefix>/<id>/link/cmd             relay -> drone: the same bytes after the emulated link
    <prefix>/<id>/mocap                mocap emulator / driver -> ground: MocapFrame
    <prefix>/<id>/telemetry/drone      drone -> ground: DroneTelemetry
    <prefix>/<id>/telemetry/station    ground -> observers: StationTelemetry
    <prefix>/<id>/ctl                  queryable of the ground station: OperatorRequest (auth)
    <prefix>/<id>/alive/<role>         liveliness token of each process (role: ground, drone,
                                       relay, mocap, operator, ...)
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

from mambo.errors import ConfigError
from protocol.ids import KEY_CHUNK, check_drone_id

_ROLE = re.compile(rf"^{KEY_CHUNK}$")
_PREFIX = re.compile(rf"^{KEY_CHUNK}(/{KEY_CHUNK}){{0,3}}$")


@dataclass(frozen=True, slots=True)
class KeySpace:
    """All key expressions of one drone. ``drone_id`` follows the one drone-id rule of
    :mod:`protocol.ids`; ``role`` is one key chunk, [A-Za-z0-9_-]{1,32}."""

    drone_id: str
    """Drone identifier (also authenticated inside every command MAC)."""
    prefix: str = "mambo"
    """Key-expression prefix (one to four chunks)."""

    def __post_init__(self) -> None:
        check_drone_id(self.drone_id, "drone_id")
        if not isinstance(self.prefix, str) or not _PREFIX.fullmatch(self.prefix):
            raise ConfigError("prefix", f"{self.prefix!r} is not a valid key prefix")

    @property
    def root(self) -> str:
        return f"{self.prefix}/{self.drone_id}"

    @property
    def cmd(self) -> str:
        return f"{self.root}/cmd"

    @property
    def link_cmd(self) -> str:
        return f"{self.root}/link/cmd"

    @property
    def mocap(self) -> str:
        return f"{self.root}/mocap"

    @property
    def telemetry_drone(self) -> str:
        return f"{self.root}/telemetry/drone"

    @property
    def telemetry_station(self) -> str:
        return f"{self.root}/telemetry/station"

    @property
    def ctl(self) -> str:
        return f"{self.root}/ctl"

    @property
    def liveliness_all(self) -> str:
        """Wildcard matching every liveliness token of this drone."""
        return f"{self.root}/alive/*"

    def liveliness(self, role: str) -> str:
        if not isinstance(role, str) or not _ROLE.fullmatch(role):
            raise ConfigError("role", f"{role!r} must match [A-Za-z0-9_-]{{1,32}}")
        return f"{self.root}/alive/{role}"

    @staticmethod
    def role_of(liveliness_key: str) -> str:
        """The role chunk of a liveliness key (last chunk)."""
        return str(liveliness_key).rsplit("/", 1)[-1]


# --- fleets (issue 14): member ids, derived keys and the home grid, shared by the emulator's
# fleet shell (drone_emulator.fleet_runtime) and the station's generated fleet config
# (groundstation fleet-config), which may not import each other.

FLEET_MAX = 1000
"""Largest fleet (ids ``<id>-000`` .. ``<id>-999``)."""

FLEET_PERSON = b"mambo-fleet-v1"
"""BLAKE2b personalisation of :func:`member_key`."""


def member_ids(base: str, n: int) -> list[str]:
    """``<base>-000`` .. ``<base>-<n-1>`` (each checked by the drone-id rule)."""
    if not 1 <= n <= FLEET_MAX:
        raise ConfigError("fleet", f"size {n} outside [1, {FLEET_MAX}]")
    ids = [f"{base}-{i:03d}" for i in range(n)]
    check_drone_id(ids[-1], "fleet")
    return ids


def fleet_of(drone_id: str) -> str | None:
    """The fleet id of a member id ``<fleet-id>-NNN`` (three or more digits), else None (a
    lone drone's id can look the same: whether it *is* in a fleet is for the caller to know,
    e.g. from its authentic bodies in that fleet's mocap frames)."""
    base, sep, num = drone_id.rpartition("-")
    if not sep or not base or len(num) < 3 or not num.isdigit() or not num.isascii():
        return None
    return base


def fleet_cmd_key(prefix: str, fleet_id: str) -> str:
    """``<prefix>/fleet/<fleet-id>/cmd``: the fleet's commands of one tick in one sample
    (:func:`protocol.auth.pack_fleet_commands`), beside its mocap frames on
    ``<prefix>/fleet/<fleet-id>/mocap``."""
    return f"{prefix}/fleet/{fleet_id}/cmd"


def fleet_mocap_key(prefix: str, fleet_id: str) -> str:
    """``<prefix>/fleet/<fleet-id>/mocap``: the fleet's mocap frames."""
    return f"{prefix}/fleet/{fleet_id}/mocap"


def member_key(fleet_key: bytes, drone_id: str) -> bytes:
    """Per-member 32-byte key: BLAKE2b-256 keyed by the fleet key (16..64 bytes),
    personalised ``mambo-fleet-v1``, over the member id (UTF-8)."""
    import hashlib

    if not 16 <= len(fleet_key) <= 64:
        raise ConfigError("fleet key", f"must be 16 to 64 bytes, got {len(fleet_key)}")
    return hashlib.blake2b(drone_id.encode(), key=fleet_key, digest_size=32, person=FLEET_PERSON).digest()


def grid_offsets(n: int, spacing: float) -> list[tuple[float, float]]:
    """Home offsets (m) of fleet members 0..n-1 from the fleet's centre: a square grid of
    ``ceil(sqrt(n))`` columns, ``spacing`` m apart, centred (member i in column ``i % cols``,
    row ``i // cols``), as ``drone_emulator.fleet_runtime.member_configs`` lays them out."""
    import math

    if not (math.isfinite(spacing) and spacing > 0.0):
        raise ConfigError("spacing", f"must be a length > 0 m, got {spacing!r}")
    cols = math.ceil(math.sqrt(n))
    rows = math.ceil(n / cols)
    return [((i % cols - (cols - 1) / 2.0) * spacing, (i // cols - (rows - 1) / 2.0) * spacing)
            for i in range(n)]


def read_fleet_key(path: str | Path) -> bytes:
    """The hex fleet key in ``path`` (one line); errors name the file, never the key."""
    p = Path(path)
    try:
        text = p.read_text().strip()
    except OSError as e:
        raise ConfigError("--fleet-key-file", f"{p}: {e.strerror or e}") from None
    try:
        key = bytes.fromhex(text)
    except ValueError:
        raise ConfigError("--fleet-key-file", f"{p}: not a hex key") from None
    if not 16 <= len(key) <= 64:
        raise ConfigError("--fleet-key-file", f"{p}: key must be 16 to 64 bytes, got {len(key)}")
    return key
