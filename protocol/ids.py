"""Drone identity on the wire and in configuration: the one drone-id rule and the key form.

A drone id is one chunk of a zenoh key expression (``mambo/<id>/cmd``), a file-name part
(``drone-<id>.key``), part of an environment variable name (``MAMBO_DRONE_KEY_<ID>``) and
is authenticated in every command MAC: 1 to 32 characters from ``A-Z a-z 0-9 _ -``. The
station's ``[drones.<id>]`` sections, the emulator's ``drone.id``, :class:`protocol.keys.KeySpace`
and :mod:`protocol.auth_keys` all check it here (:data:`DroneId` in config models,
:func:`check_drone_id` elsewhere), with the same message.

A drone key in a configuration file is hex of 16 to 64 bytes, or empty (then it comes from
``key_file``, the environment or the per-user key file, see :mod:`protocol.auth_keys`):
:data:`HexKey`. Its value is never shown in an error.
"""

from __future__ import annotations

import re
from typing import Annotated

from pydantic import AfterValidator, StringConstraints

from mambo.errors import ConfigError
from mambo.settings import Expect, Secret, invalid, kind_of, show

KEY_CHUNK = r"[A-Za-z0-9_-]{1,32}"
"""One chunk of a key expression (drone id, role, prefix part)."""
DRONE_ID_PATTERN = rf"^{KEY_CHUNK}$"
DRONE_ID_RULE = "a drone id (1 to 32 characters of A-Z a-z 0-9 _ -)"
"""The rule in words, as error messages say it."""
_DRONE_ID = re.compile(DRONE_ID_PATTERN)

DroneId = Annotated[str, StringConstraints(pattern=DRONE_ID_PATTERN), Expect(DRONE_ID_RULE)]
"""A drone id in a configuration model."""


def check_drone_id(drone_id: object, key: str = "drone_id") -> str:
    """``drone_id`` if it is a valid drone id, else :class:`ConfigError` naming ``key``:
    ``drone_id: "a/b" is not allowed: expected a drone id (1 to 32 characters of ...)``."""
    if not isinstance(drone_id, str):
        raise ConfigError(key, f"{show(drone_id)} is {kind_of(drone_id)}: expected {DRONE_ID_RULE}")
    if not _DRONE_ID.fullmatch(drone_id):  # fullmatch: "$" alone would accept "d1\n"
        raise ConfigError(key, f"{show(drone_id)} is not allowed: expected {DRONE_ID_RULE}")
    return drone_id


KEY_BYTES = (16, 64)
"""Length range of a drone authentication key (bytes)."""
KEY_RULE = (f"a hex key of {KEY_BYTES[0]} to {KEY_BYTES[1]} bytes ({2 * KEY_BYTES[0]} to "
            f"{2 * KEY_BYTES[1]} hex digits), or empty")


def _check_hex_key(text: str) -> str:
    if not text:
        return text
    try:
        k = bytes.fromhex(text)
    except ValueError:
        raise invalid("is not hex") from None
    if not KEY_BYTES[0] <= len(k) <= KEY_BYTES[1]:
        raise invalid(f"has {len(k)} byte{'' if len(k) == 1 else 's'}")
    return text


HexKey = Annotated[str, AfterValidator(_check_hex_key), Expect(KEY_RULE), Secret()]
"""A drone key written in a configuration file (never shown in errors)."""

__all__ = ["DroneId", "check_drone_id", "DRONE_ID_PATTERN", "DRONE_ID_RULE", "KEY_CHUNK",
           "HexKey", "KEY_BYTES", "KEY_RULE"]
