"""Shared fixture of tests/recording: one real recording for the session."""

from __future__ import annotations

from pathlib import Path

import pytest
from flight_fixture import record_flight


@pytest.fixture(scope="session")
def flight(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The real daemon's recording of a short virtual flight (flight_fixture.record_flight)."""
    return record_flight(tmp_path_factory.mktemp("foxglove") / "flight.mcap")
