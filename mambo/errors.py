"""Exception hierarchy of mambo-gs.

Every error raised on purpose by the project derives from :class:`MamboError` and names the
culprit (argument, config key, field, peer) in its message.

- :class:`ConfigError`   bad configuration or bad argument given by a local user or caller.
- :class:`DesignError`   a control design that cannot be computed (not stabilizable, ...).
- :class:`ProtocolError` bad bytes or a bad message from the network (counted, never fatal).
- :class:`AuthError`     a message that fails authentication or replay checks.
- :class:`SafetyError`   an operator request refused for safety reasons.
"""

from __future__ import annotations


class MamboError(Exception):
    """Base class of every deliberate error of mambo-gs."""


class ConfigError(MamboError, ValueError):
    """Invalid configuration value or argument; the message names the key/argument.

    ``str(e)`` is one line ``<key>: <message>``. A configuration file with several errors
    reports the first; ``errors`` holds every one, one line each (``(str(e),)`` otherwise).
    """

    def __init__(self, key: str, message: str, *, errors: tuple[str, ...] = ()) -> None:
        self.key = key
        self.message = message
        super().__init__(f"{key}: {message}")
        self.errors: tuple[str, ...] = errors or (f"{key}: {message}",)


class DesignError(MamboError):
    """A control design could not be computed (e.g. pair not stabilizable)."""


class ProtocolError(MamboError):
    """Bytes or message from a remote peer that cannot be accepted."""


class AuthError(ProtocolError):
    """Message failed MAC verification, replay window, or addressing checks."""


class SafetyError(MamboError):
    """An operator request refused because it is unsafe; the message says why."""
