"""The station's per-tick fast constructors make the objects the dataclasses would."""

from __future__ import annotations

import dataclasses
import math

from groundstation.node import Record, TickOutput, _tick_output
from groundstation.station import _telemetry
from protocol.messages import FrozenDict, StationTelemetry
from protocol.wire import decode_message, encode_message


def _values() -> tuple:  # type: ignore[type-arg]
    extra = FrozenDict({"mocap": "fresh", "mocap_age_ms": 3.3, "rejected": 0, "sent": True,
                        "e_ix": None})
    return (1.5, 0.1, -0.2, 1.0, 0.0, 0.5, 1.0, math.nan, 0.2, 0.01, -0.02, 7, 0.4, "flight", extra)


def test_station_telemetry_fast_constructor_equals_the_dataclass() -> None:
    v = _values()
    fast, slow = _telemetry(*v), StationTelemetry(*v[:-1], extra=dict(v[-1]))
    assert type(fast) is StationTelemetry and type(fast.extra) is FrozenDict
    assert [getattr(fast, f.name) for f in dataclasses.fields(StationTelemetry)][8:] == \
        [getattr(slow, f.name) for f in dataclasses.fields(StationTelemetry)][8:]
    assert math.isnan(fast.x_pred) and math.isnan(slow.x_pred)
    assert encode_message(fast) == encode_message(slow)
    assert encode_message(decode_message(StationTelemetry, encode_message(fast))) == encode_message(slow)
    try:
        fast.x = 0.0  # type: ignore[misc]
    except dataclasses.FrozenInstanceError:
        pass
    else:  # pragma: no cover
        raise AssertionError("still frozen")


def test_tick_output_fast_constructor_equals_the_dataclass() -> None:
    tel = _telemetry(*_values())
    rec = (Record("/mambo/1/station", 1.5, {"a": 1}),)
    args = ("1", b"\x01\x02", tel, None, rec, ())
    assert _tick_output(*args) == TickOutput(*args)
    assert type(_tick_output(*args)) is TickOutput
