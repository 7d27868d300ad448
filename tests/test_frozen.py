"""mambo.frozen.maker: the hot paths' constructors build the same objects as the classes'
own ``__init__`` (equal, same type, still frozen), and refuse classes they would get wrong."""

from __future__ import annotations

import dataclasses
import math

import pytest

from mambo.frozen import maker
from protocol.jitter_buffer import Setpoint, SetpointStatus
from protocol.messages import Command, DroneTelemetry, FrozenDict, MocapFrame
from protocol.vocab import CommandFlags


def _same(a: object, b: object) -> None:
    assert type(a) is type(b)
    for f in dataclasses.fields(a):  # type: ignore[arg-type]
        va, vb = getattr(a, f.name), getattr(b, f.name)
        assert type(va) is type(vb), f.name
        assert va == vb or (isinstance(va, float) and math.isnan(va) and math.isnan(vb)), f.name


@pytest.mark.parametrize("args, kw", [
    ((5, 1.25, 0.01, -0.02, 1.0, CommandFlags.ARM | CommandFlags.TAKEOFF), {}),
    ((2**32 - 1, 0.0, 0.0, 0.0, None, CommandFlags(0)), {"epoch": 7}),
    ((1, 2.0, 0.1, 0.2, 0.9), {}),  # the defaults: flags, history, epoch
])
def test_command(args: tuple[object, ...], kw: dict[str, object]) -> None:
    _same(maker(Command)(*args, **kw), Command(*args, **kw))  # type: ignore[arg-type]


def test_setpoint_and_mocap_frame() -> None:
    a = (0.01, -0.02, None, 17, SetpointStatus.FRESH, 3.5, CommandFlags.ARM, 0.12)
    _same(maker(Setpoint)(*a), Setpoint(*a))  # type: ignore[arg-type]
    m = (9, 1.5, 0.1, 0.2, 1.0, 1.0, 0.0, 0.0, 0.0, True)
    _same(maker(MocapFrame)(*m), MocapFrame(*m))  # type: ignore[arg-type]
    _same(maker(MocapFrame)(*m[:-1]), MocapFrame(*m[:-1]))  # type: ignore[arg-type]


def test_post_init_only_when_promised() -> None:
    with pytest.raises(TypeError, match="__post_init__"):
        maker(DroneTelemetry)
    mk = maker(DroneTelemetry, post_init_done=True)
    link, extra = FrozenDict({"jb_lost": 2.0}), FrozenDict({"boot": "x"})
    vals = (1.0, "flight", *([0.5] * 13))
    _same(mk(*vals, link, extra, 3, 4), DroneTelemetry(*vals, link, extra, 3, 4))  # type: ignore[arg-type]


def test_still_frozen_and_refusals() -> None:
    c = maker(Command)(1, 2.0, 0.1, 0.2, 0.9)
    with pytest.raises(dataclasses.FrozenInstanceError):
        c.seq = 2  # type: ignore[misc]

    @dataclasses.dataclass(slots=True)
    class Plain:
        a: int

    @dataclasses.dataclass(frozen=True)
    class NoSlots:
        a: int

    with pytest.raises(TypeError, match="not frozen"):
        maker(Plain)
    with pytest.raises(TypeError, match="no __slots__"):
        maker(NoSlots)
    with pytest.raises(TypeError, match="not a dataclass"):
        maker(int)

    @dataclasses.dataclass(frozen=True, slots=True)
    class Named:  # field names that a generated function must not confuse with its own
        o: int
        cls: str = "c"
        make_Named: float = 1.0

    _same(maker(Named)(1), Named(1))
    _same(maker(Named)(2, "x", make_Named=3.0), Named(2, "x", 3.0))
