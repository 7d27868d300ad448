"""A real recording for the Foxglove tests: the real daemon flown in virtual time."""

from __future__ import annotations

from pathlib import Path

from mcap.reader import make_reader

from experiments.vdaemon import Step, fly_daemon

DRONE = "1"  # the emulator's default id (fly_daemon)


def record_flight(path: Path) -> Path:
    """A 9 s virtual flight: idle, take-off, the paper scenario, landing, a status request
    and a refused go-to, recorded by the daemon's own Recorder to ``path``."""
    steps = [Step(0.5, "takeoff"), Step(3.0, "scenario", {"name": "paper"}), Step(6.0, "land"),
             Step(6.5, "status"), Step(7.0, "goto", {"x": 99.0})]  # the last one is refused
    res = fly_daemon(steps, 9.0, seed=2, station={"record": True, "record_path": str(path)})
    assert res.stats["rc"] == 0 and not res.crashed
    return path


def channels_of(path: Path) -> dict[str, tuple[str, str, str, bytes]]:
    """topic -> (message encoding, schema name, schema encoding, schema data), from the summary."""
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    out = {}
    for ch in summary.channels.values():
        s = summary.schemas[ch.schema_id]
        out[ch.topic] = (ch.message_encoding, s.name, s.encoding, s.data)
    return out
