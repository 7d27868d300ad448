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
