"""The envelope is derived from the message declarations: order, counts, enums, refusals."""

from __future__ import annotations

import dataclasses
import math
from typing import Annotated

import msgpack
import pytest

from mambo.errors import ProtocolError
from protocol import wire
from protocol.auth import CommandCodec, quantize
from protocol.messages import (
    Command,
    DroneTelemetry,
    MocapFrame,
    OperatorReply,
    OperatorRequest,
    StationTelemetry,
)
from protocol.schema import Real, UInt
from protocol.vocab import CommandFlags, DroneMode, Op, SetpointStatus, StationMode
from protocol.wire import decode_message, encode_message

KEY = bytes(range(32))


def test_wire_order_and_counts_are_those_of_docs_protocol_md():
    names = {cls: wire.schema(cls).wire_names for cls in wire.TYPE_IDS}
    assert names[MocapFrame] == ("seq", "t", "x", "y", "z", "qw", "qx", "qy", "qz", "valid")
    assert names[DroneTelemetry] == (
        "t", "x", "y", "z", "phi", "theta", "psi", "z_est", "phi_est", "theta_est", "psi_est",
        "phi_r", "theta_r", "z_r", "mode", "link", "extra", "boot", "epoch",
    )  # fmt: skip
    assert names[StationTelemetry] == (
        "t", "x", "y", "z", "x_ref", "y_ref", "z_ref", "x_pred", "y_pred", "phi_r", "theta_r",
        "seq", "late_ms", "mode", "extra",
    )  # fmt: skip
    assert names[OperatorRequest] == ("seq", "t", "op", "args", "bind", "expires")
    assert names[OperatorReply] == ("ok", "message", "data")
    assert {cls: wire.TYPE_IDS[cls] for cls in names} == {
        MocapFrame: 2, DroneTelemetry: 3, StationTelemetry: 4, OperatorRequest: 5, OperatorReply: 6,
    }  # fmt: skip
    # every dataclass field is on the wire exactly once
    for cls, wn in names.items():
        assert sorted(wn) == sorted(f.name for f in dataclasses.fields(cls))


def test_enum_values_encode_like_their_strings_and_decode_typed():
    tel = DroneTelemetry(1.0, DroneMode.FLIGHT, *([0.0] * 13), extra={"sp": SetpointStatus.HELD})
    plain = DroneTelemetry(1.0, "flight", *([0.0] * 13), extra={"sp": "held"})
    assert encode_message(tel) == encode_message(plain)
    out = decode_message(DroneTelemetry, encode_message(tel))
    assert out.mode == DroneMode.FLIGHT and type(out.mode) is str  # any str accepted on the wire
    st = StationTelemetry(*([0.0] * 11), 1, 0.0, StationMode.ESTOP)
    assert encode_message(st) == encode_message(dataclasses.replace(st, mode="estop"))
    req = decode_message(OperatorRequest, encode_message(OperatorRequest(1, 0.0, "goto")))
    assert req.op is Op.GOTO
    assert encode_message(OperatorRequest(1, 0.0, Op.GOTO)) == encode_message(req)
    with pytest.raises(ProtocolError, match="op"):
        encode_message(OperatorRequest(1, 0.0, "fly"))


def test_command_flags_are_an_int_on_the_wire_and_come_back_as_command_flags():
    flags = CommandFlags.ARM | CommandFlags.TAKEOFF
    a = CommandCodec("d1", KEY).encode(Command(1, 0.5, 0.1, 0.0, 1.0, flags))
    b = CommandCodec("d1", KEY).encode(Command(1, 0.5, 0.1, 0.0, 1.0, 0x03))
    assert a == b and msgpack.unpackb(a[:-8])[6] == 3
    out = CommandCodec("d1", KEY).decode(a)
    assert type(out.flags) is CommandFlags and out.flags == flags
    assert CommandFlags.TAKEOFF in out.flags and CommandFlags.LAND not in out.flags
    assert quantize(Command(1, 0.5, 0.1, 0.0, None, 5)).flags is CommandFlags(5)
    for bad in (True, 0x40, -1, 1.0):
        with pytest.raises(ProtocolError, match="flags"):
            CommandCodec("d1", KEY).encode(Command(1, 0.5, 0.1, 0.0, None, bad))


def test_mocap_conditional_constraints_and_norm_rule():
    ok = MocapFrame(1, 0.0, 0.1, 0.2, 0.3, 1.0, 0.0, 0.0, 0.0)
    encode_message(ok)
    with pytest.raises(ProtocolError, match="quaternion norm"):
        encode_message(dataclasses.replace(ok, qw=0.5))
    with pytest.raises(ProtocolError, match="t: not finite"):
        encode_message(dataclasses.replace(ok, t=math.nan))
    untracked = dataclasses.replace(ok, t=math.nan, x=1e300, qw=0.0, valid=False)
    assert decode_message(MocapFrame, encode_message(untracked)).valid is False


def test_a_message_class_needs_one_constraint_per_field():
    @dataclasses.dataclass(frozen=True, slots=True)
    class Bad:
        seq: Annotated[int, UInt(9)]
        t: float

    with pytest.raises(TypeError, match="Bad.t"):
        wire.schema_of(Bad, 99)  # type: ignore[arg-type]

    @dataclasses.dataclass(frozen=True, slots=True)
    class Twice:
        t: Annotated[float, Real(), Real(finite=False)]

    with pytest.raises(TypeError, match="Twice.t"):
        wire.schema_of(Twice, 99)  # type: ignore[arg-type]
