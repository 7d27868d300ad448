"""The station's NatNetSource when the library never learnt the body's name (its own
model-definition request lost: seen once in CI under a CPU hog, 2398 frames relayed and all
"untracked"): after RECONNECT_AFTER frames without the body that the server's model list has,
the library client is made anew, and frames flow."""

from __future__ import annotations

import sys
import time
import types
from typing import Any

import pytest

from groundstation import mocap_natnet
from groundstation.mocap_natnet import NatNetSource


class _Pose:
    def __init__(self, k: int) -> None:
        self.position = (0.001 * k, 0.0, 1.0)
        self.rotation = types.SimpleNamespace(w=1.0, x=0.0, y=0.0, z=0.0)


class _Client:
    """A libmotioncapture client: the first one made never has the body."""

    made = 0

    def __init__(self) -> None:
        _Client.made += 1
        self.knows = _Client.made > 1
        self.k = 0
        self.rigidBodies: dict[str, Any] = {}

    def waitForNextFrame(self) -> None:  # noqa: N802 - the library's name
        time.sleep(1 / 240)
        self.k += 1
        self.rigidBodies = {"mambo1": _Pose(self.k)} if self.knows else {}


@pytest.mark.parametrize("server", [{"version": "4.1", "up": "z"}], indirect=True)
def test_a_client_without_the_body_is_made_anew(server, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    _Client.made = 0
    fake = types.ModuleType("motioncapture")
    fake.connect = lambda kind, opts: _Client()  # type: ignore[attr-defined]
    monkeypatch.setitem(sys.modules, "motioncapture", fake)
    monkeypatch.setattr(mocap_natnet, "RECONNECT_AFTER", 30)
    monkeypatch.setattr(NatNetSource, "_bind_library", lambda self, before: None)  # no socket
    src = NatNetSource("127.0.0.1", "mambo1", command_port=server.command_port, timeout=5.0)
    src.start()
    try:
        deadline = time.monotonic() + 20
        while src.frames < 20 and time.monotonic() < deadline:
            time.sleep(0.05)
    finally:
        src.close()
    st = src.stats()
    assert st["reconnects"] == 1, st
    assert _Client.made == 2
    assert st["untracked"] >= 30 and src.frames >= 20, st
    assert "reconnected" in str(st["last_error"])
