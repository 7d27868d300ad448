"""The per-user key store's least exposure: directories 0700, key files 0600."""

from __future__ import annotations

import os
import stat

from protocol.auth_keys import default_key_file, resolve_drone_key


def _mode(p) -> int:
    return stat.S_IMODE(os.stat(p).st_mode)


def test_created_store_is_private(tmp_path) -> None:
    env = {"MAMBO_KEY_DIR": str(tmp_path / "a" / "b" / "keys")}
    old = os.umask(0o022)
    try:
        k = resolve_drone_key("d1", prefix="drone", env=env, create=True)
    finally:
        os.umask(old)
    kf = default_key_file("d1", env)
    assert len(k) == 32
    assert _mode(kf) == 0o600
    for d in (kf.parent, kf.parent.parent, kf.parent.parent.parent):  # every directory made
        assert _mode(d) == 0o700, d


def test_open_store_is_tightened(tmp_path) -> None:
    keys = tmp_path / "keys"
    keys.mkdir(mode=0o755)
    os.chmod(keys, 0o755)
    kf = keys / "drone-d2.key"
    kf.write_text("ab" * 32 + "\n")
    os.chmod(kf, 0o644)
    env = {"MAMBO_KEY_DIR": str(keys)}
    assert resolve_drone_key("d2", prefix="drone", env=env) == bytes.fromhex("ab" * 32)
    assert _mode(keys) == 0o700 and _mode(kf) == 0o600


def test_existing_parent_is_not_touched(tmp_path) -> None:
    os.chmod(tmp_path, 0o755)
    env = {"MAMBO_KEY_DIR": str(tmp_path / "keys")}
    resolve_drone_key("d3", prefix="drone", env=env, create=True)
    assert _mode(tmp_path) == 0o755 and _mode(tmp_path / "keys") == 0o700
