"""The drone telemetry's shortcuts make the same message as the general path, bit for bit:
``drone._link_stats`` against the counters' ``as_dict`` with prefixed keys, and
``drone._drone_telemetry`` against ``DroneTelemetry(...)``."""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from drone_emulator.drone import _CODEC_KEY, _JB_KEY, _drone_telemetry, _link_stats
from protocol.jitter_buffer import JitterStats
from protocol.messages import DroneTelemetry, FrozenDict
from protocol.vocab import DroneMode
from protocol.wire import CodecStats


def _generic(js: JitterStats, cs: CodecStats) -> dict[str, float]:
    link = {_JB_KEY[k]: float(v) for k, v in js.as_dict().items()}
    for k, v in cs.as_dict().items():
        link[_CODEC_KEY[k]] = v
    return link


def test_link_stats_equal_the_prefixed_as_dicts() -> None:
    rng = np.random.default_rng(4)
    for trial in range(200):
        ints = [int(x) for x in rng.integers(0, 1000, 8)]
        hist = ({} if trial % 5 == 0 else
                {int(k): int(v) for k, v in zip(rng.integers(100, 130, 4), rng.integers(1, 50, 4), strict=True)})
        js = JitterStats(*ints, jitter=float(rng.random()), delay_hist=hist,
                         tick_error_max=float(rng.random()) * 0.003)
        cs = CodecStats(*[int(x) for x in rng.integers(0, 100, 4)], fenced=int(trial % 3 == 0) * 7)
        a, b = _link_stats(js, cs), _generic(js, cs)
        assert list(a.items()) == list(b.items())
        assert [type(v) for v in a.values()] == [type(v) for v in b.values()]


def test_drone_telemetry_equals_its_init() -> None:
    floats = [0.1 * i for i in range(12)] + [math.nan]  # x .. z_r (NaN: unknown)
    vals: list[object] = [1.25, DroneMode.FLIGHT, *floats, FrozenDict({"jb_received": 3.0}),
                          FrozenDict({"armed": True, "z_us": None}), 7, 2]
    a = _drone_telemetry(*vals)
    b = DroneTelemetry(*vals)  # type: ignore[arg-type]
    assert a == b and repr(a) == repr(b) and hash(repr(a)) == hash(repr(b))
    for f in dataclasses.fields(DroneTelemetry):
        assert getattr(a, f.name) is getattr(b, f.name) or getattr(a, f.name) == getattr(b, f.name)
        assert type(getattr(a, f.name)) is type(getattr(b, f.name))
    assert a.link is vals[15]  # kept as it is, as __post_init__ keeps a FrozenDict
