"""Fixtures of the NatNet tests; the harness is natnet_harness.py."""

from __future__ import annotations

from collections.abc import Iterator

import pytest
from natnet_harness import ServerProc


@pytest.fixture
def server(request: pytest.FixtureRequest) -> Iterator[ServerProc]:
    """A NatNet server process; parametrize indirectly with ServerProc's keyword args."""
    srv = ServerProc(**getattr(request, "param", {}))
    yield srv
    srv.stop()
