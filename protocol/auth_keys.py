"""Where a drone's authentication key comes from: one rule for every process.

The drone emulator, the ground-station daemon and the operator CLI on one machine must find
the same key, so they all resolve it here, in this order:

1. ``key`` of the configuration (hex);
2. ``key_file`` of the configuration (a file holding the hex key);
3. the environment: ``MAMBO_DRONE_KEY_<ID>`` (id upper-cased, ``-`` -> ``_``), then
   ``MAMBO_DRONE_KEY``;
4. the per-user key file :func:`default_key_file`, ``$MAMBO_KEY_DIR/drone-<id>.key``
   (default ``~/.config/mambo-gs/keys``), generated (32 random bytes, mode 0600) when
   ``create`` is true and it does not exist.

Least exposure: the directories this module creates are mode 0700, the key files 0600;
a key directory or key file of the store found more open (group or other bits, e.g. a
0755 directory made by an older version or by hand) and owned by this user is tightened
to 0700 / 0600 when it is used (:func:`secure_key_store`).

Keys are 16..64 bytes. Errors are :class:`mambo.errors.ConfigError` naming the source
(``<prefix>.key``, ``<prefix>.key_file``, the variable or the file). A key is never logged.
"""

from __future__ import annotations

import os
import secrets
from pathlib import Path

from mambo.errors import ConfigError
from protocol.ids import check_drone_id


def default_key_file(drone_id: str, env: dict[str, str] | None = None) -> Path:
    """``$MAMBO_KEY_DIR/drone-<id>.key`` (default ``~/.config/mambo-gs/keys``); the id
    follows the one drone-id rule of :mod:`protocol.ids` (no ``/``, no ``..``)."""
    check_drone_id(drone_id, "drone_id")
    env = dict(os.environ) if env is None else env
    base = env.get("MAMBO_KEY_DIR") or str(Path.home() / ".config" / "mambo-gs" / "keys")
    return Path(base) / f"drone-{drone_id}.key"


def _tighten(path: Path, mode: int) -> None:
    """chmod ``path`` to ``mode`` when it has group/other bits and belongs to this user."""
    try:
        st = path.stat()
        if st.st_mode & 0o077 and st.st_uid == os.getuid():
            os.chmod(path, mode)
    except OSError:
        pass


def _make_dirs(d: Path) -> None:
    """Create ``d`` and its missing parents, each mode 0700 (the umask can only narrow it)."""
    missing = []
    p = d
    while not p.exists():
        missing.append(p)
        if p.parent == p:
            break
        p = p.parent
    for q in reversed(missing):
        try:
            q.mkdir(mode=0o700)
        except FileExistsError:
            pass


def secure_key_store(key_file: Path) -> None:
    """Key directory 0700 and key file 0600 (see the module docstring)."""
    _tighten(key_file.parent, 0o700)
    if key_file.exists():
        _tighten(key_file, 0o600)


def resolve_drone_key(drone_id: str, *, key: str = "", key_file: str = "", prefix: str,
                      env: dict[str, str] | None = None, create: bool = False) -> bytes:
    """The authentication key of drone ``drone_id`` (see the module docstring).

    ``prefix`` names the configuration section in errors (``drone`` for the emulator,
    ``drones.<id>`` for the station).
    """
    check_drone_id(drone_id, "drone_id")
    env = dict(os.environ) if env is None else env
    src, text = f"{prefix}.key", key
    if not text and key_file:
        src = f"{prefix}.key_file"
        try:
            text = Path(key_file).read_text().strip()
        except OSError as exc:
            raise ConfigError(src, f"cannot read key file {key_file}: {exc.strerror}") from None
    if not text:
        for name in (f"MAMBO_DRONE_KEY_{drone_id.upper().replace('-', '_')}", "MAMBO_DRONE_KEY"):
            if env.get(name):
                src, text = name, env[name].strip()
                break
    if not text:
        kf = default_key_file(drone_id, env)
        try:
            if create and not kf.exists():
                _make_dirs(kf.parent)
                try:
                    fd = os.open(kf, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
                    with os.fdopen(fd, "w") as fh:
                        fh.write(secrets.token_hex(32) + "\n")
                except FileExistsError:
                    pass
            if kf.exists():
                secure_key_store(kf)
                src, text = str(kf), kf.read_text().strip()
        except OSError:
            text = ""
    if not text:
        raise ConfigError(
            f"{prefix}.key",
            "no authentication key: set key or key_file in the config, or MAMBO_DRONE_KEY "
            "(hex, e.g. from: python -c 'import secrets; print(secrets.token_hex(32))')",
        )
    try:
        k = bytes.fromhex(text)
    except ValueError:
        raise ConfigError(src, "key must be hex") from None
    if not 16 <= len(k) <= 64:
        raise ConfigError(src, f"key must be 16..64 bytes, got {len(k)}")
    return k
