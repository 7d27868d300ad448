"""Golden wire bytes: the exact encoding of a fixed set of messages of every type.

The hex strings were produced by the code before the split of ``protocol/messages.py`` into
``messages`` / ``wire`` / ``auth``; any change of the wire format (field order, integer or
float encoding, fixed-point scaling, MAC) makes this test fail. Never regenerate them to make
a refactoring pass: a mismatch here is a protocol change, which needs a new ``VERSION``.

Changed deliberately once, for issue 12 (replay protection across restarts): the command MAC
is now ``mambo-cmd-v2`` over the drone's boot id too (every command tag changed; the bodies
of epoch-0 commands did not), ``DroneTelemetry`` gained ``boot`` and ``epoch`` and
``OperatorRequest`` ``bind`` and ``expires`` (two more array elements each: an old peer
refuses them by the array length, so ``VERSION`` stays 1).
"""

from __future__ import annotations

import math
from collections.abc import Iterator

import pytest

from protocol.auth import CommandCodec, OperatorCodec, SealCodec, mac
from protocol.messages import (
    Command,
    DroneTelemetry,
    MocapFrame,
    OperatorReply,
    OperatorRequest,
    StationTelemetry,
)
from protocol.wire import decode_message, encode_message

KEY = bytes(range(32))
NAN, INF = math.nan, math.inf
MAC_LEN = 8

GOLDEN = {
    "cmd_min": "970100000000c000db94baf796d47072",
    "cmd_no_z": "9701cd04d2ce0001e208cd01f4d1ff38c0016fd8bd59c0c46492",
    "cmd_z": "9701cd04d3ce0001e334d1ec78cd1388cd733c3f9b8d690472ba2613",
    "cmd_z_neg": "9701ceffffffffceffb43480cd04d2d1ef1fd1ec780b9c57e38b657c0563",
    "cmd_history": "9d014dcd5a3c64ccc8cd03e8216ed088d1ec78cd138800cd09c41eee9f3b2e161896",
    "cmd_t_float": "970163cb412a5e003f359ff5cd07d0d1f830cd05dc03b72694151217b6c7",
    "cmd_t_edge": "970164ceffffffff0000c0002562ff68261886ca",
    "cmd_codec_history_0": "9701cd01f4ce000249f00000cd03e80327a639cc71c7d173",
    "cmd_codec_history_1": "9901cd01f5ce00024b1c64d09ccd03e80300006e0b73897986554c",
    "cmd_codec_history_2": "9b01cd01f6ce00024c48ccc8d1ff38cd03e80364d09c0000c1268fbf21a63520",
    "cmd_codec_history_3": "9b01cd01f7ce00024d74cd012cd1fed4cd03e803ccc8d1ff3864d09cfe58ce3bf41ff33f",
    "op_status": "98010501cb0000000000000000a67374617475738000cb7ff000000000000087c2d87e4f2eaff4",
    "op_goto": "98010502cb4029000000000000a4676f746f83a178cb3ff0000000000000a179cbbfe0000000000000a17a0100cb7ff0000000000000dedf373b5f3f928d",
    "op_scenario": "98010503cb402a000000000000a87363656e6172696f84a46e616d65a57061706572a46c6f6f70c2a176c0a370747392cb3ff0000000000000cb400400000000000000cb7ff0000000000000418bba3bde1cc05e",
    "op_estop_other_id": "980105ceffffffffcb412e848000000000a56573746f708000cb7ff0000000000000a4077f9424ea22df",
    "mocap": "9c010207cb3ff4000000000000cb3fb999999999999acbbfc999999999999acb3ff0000000000000cb3feccccccccccccdcb3fb999999999999acb3fc999999999999acb3fd3333333333333c3",
    "mocap_int_fields": "9c0102080100000101000000c3",
    "mocap_invalid": "9c010209cb3ff4cccccccccccdcb7ff8000000000000cb7ff8000000000000cb7ff8000000000000cb7ff8000000000000cb7ff8000000000000cb7ff8000000000000cb7ff8000000000000c2",
    "drone_tel": "dc00150103cb400c000000000000cb3fb999999999999acb3fc999999999999acb3ff0000000000000cb3f847ae147ae147bcbbf947ae147ae147bcb3f9eb851eb851eb8cb3fefae147ae147aecb3f86872b020c49bacbbf95810624dd2f1bcb3f9fbe76c8b43958cb3fa999999999999acbbfa999999999999acb3ff0000000000000a6666c6967687484ab6a625f7265636569766564cb4028000000000000ae636f6465635f61636365707465640ca872656a656374656400a66a6974746572cb7ff800000000000086a561726d6564c3a86661696c73616665a0aa63726173685f74696d65c0a5625f657374cb3fe0000000000000a16efda3626967cf00000100000000000000",
    "drone_tel_nan": "dc00150103cb7ff8000000000000cb7ff8000000000000cb7ff8000000000000cb7ff8000000000000cb7ff8000000000000cb7ff8000000000000cb7ff8000000000000cb7ff0000000000000cbfff0000000000000cb0000000000000000cb0000000000000000cb0000000000000000cb0000000000000000cb0000000000000000a469646c6580800000",
    "station_tel": "dc00110104cb4010000000000000cb3fb999999999999acb3fc999999999999acb3ff0000000000000cb0000000000000000cb0000000000000000cb3ff0000000000000cb3fbc28f5c28f5c29cb3fcae147ae147ae1cb3f847ae147ae147bcbbf847ae147ae147bce0001e240cb3fd0000000000000a6666c6967687483a56d6f636170a56672657368a564726f6e65a131a3616765cb3f70624dd2f1a9fc",
    "station_tel_nan": "dc00110104cb7ff8000000000000cb7ff8000000000000cb7ff8000000000000cb7ff8000000000000cb7ff8000000000000cb7ff8000000000000cb7ff8000000000000cb7ff8000000000000cb7ff8000000000000cb7ff8000000000000cb7ff800000000000000cb7ff8000000000000a469646c6580",
    "request_plain": "98010505cb4000000000000000a774616b656f666681a17acb3fe999999999999a00cb7ff0000000000000",
    "reply": "950106c3a26f6b84a46d6f6465a469646c65a561726d6564c2a17692cb3ff0000000000000cb4000000000000000a16e03",
    "cmd_epoch_boot": "980107cd3a9864d09ccd03e801ce693f8310ae88ad3f06e419b0",
    "cmd_epoch_history": "9a0108cd3bc40000c001ce693f831064d09c133bd608a489bdab",
    "op_bound": "98010504cb4008000000000000a46c616e6480ce693f8310cb404540000000000050fc41597e0e6bf7",
    "drone_tel_boot_epoch": "dc00150103cb3ff0000000000000cb0000000000000000cb0000000000000000cb0000000000000000cb0000000000000000cb0000000000000000cb0000000000000000cb0000000000000000cb0000000000000000cb0000000000000000cb0000000000000000cb0000000000000000cb0000000000000000cb0000000000000000a6666c696768748080cedeadbeefce693f8310",
    "reply_empty": "950106c2a080",
}

SEALED_GOLDEN = {
    # mocap frame "mocap" above || counter 1.7e15 (uint64 BE) || BLAKE2b-64 "mambo-mocap-v1"
    "sealed_mocap": "9c010207cb3ff4000000000000cb3fb999999999999acbbfc999999999999acb3ff0000000000000cb3feccccccccccccdcb3fb999999999999acb3fc999999999999acb3fd3333333333333c300060a24181e40001a4f1ea73a901044",
    "sealed_mocap_next": "9c0102080100000101000000c300060a24181e400129223d3b37a814d6",
    # drone telemetry "drone_tel_nan" || counter 2^64-1 || BLAKE2b-64 "mambo-dtel-v1", drone-7
    "sealed_drone_tel": "dc00150103cb7ff8000000000000cb7ff8000000000000cb7ff8000000000000cb7ff8000000000000cb7ff8000000000000cb7ff8000000000000cb7ff8000000000000cb7ff0000000000000cbfff0000000000000cb0000000000000000cb0000000000000000cb0000000000000000cb0000000000000000cb0000000000000000a469646c6580800000ffffffffffffffff8ad156ec4adec2b9",
    # an operator request for the drone's own queryable: BLAKE2b-64 "mambo-opdrone-v1"
    "op_drone_estop": "98010503cb0000000000000000a56573746f708000cb7ff0000000000000e87130e777101cbc",
}
"""The sealed envelopes (docs/protocol.md section 3a); the plain messages above are
unchanged (``encode_message`` / ``decode_message`` for local use)."""


def _commands() -> Iterator[tuple[str, bytes, str]]:
    c = CommandCodec("d1", KEY)
    yield "cmd_min", c.encode(Command(0, 0.0, 0.0, 0.0)), "d1"
    yield "cmd_no_z", c.encode(Command(1234, 12.34, 0.05, -0.02, None, 0x01)), "d1"
    yield "cmd_z", c.encode(Command(1235, 12.37, -0.5, 0.5, 29.5, 0x3F)), "d1"
    yield "cmd_z_neg", c.encode(Command(2**32 - 1, 429_000.0, 0.1234, -0.4321, -5.0, 0x0B)), "d1"
    yield (
        "cmd_history",
        c.encode(
            Command(77, 2.31, 0.01, 0.02, 1.0, 0x21, ((0.011, -0.012), (-0.5, 0.5), (0.0, 0.25)))
        ),
        "d1",
    )
    # t_send beyond the integer range: float64 fallback
    yield "cmd_t_float", c.encode(Command(99, 864_000.123456, 0.2, -0.2, 1.5, 0x03)), "d1"
    yield "cmd_t_edge", c.encode(Command(100, 429_496.7295, 0.0, 0.0)), "d1"
    h = CommandCodec("drone-7", KEY, history=2)  # history filled by the encoder
    for k in range(4):
        cmd = Command(500 + k, 15.0 + 0.03 * k, 0.01 * k, -0.01 * k, 1.0, 0x03)
        yield f"cmd_codec_history_{k}", h.encode(cmd), "drone-7"
    # issue 12: a station epoch (uint32 at [7], the array length turns even) and a boot id
    # (in the MAC only: the same bytes but the tag)
    b = CommandCodec("d1", KEY, boot=0xDEADBEEF)
    yield "cmd_epoch_boot", b.encode(Command(7, 1.5, 0.01, -0.01, 1.0, 0x01, epoch=1_765_770_000)), "d1"
    yield "cmd_epoch_history", b.encode(
        Command(8, 1.53, 0.0, 0.0, None, 0x01, ((0.01, -0.01),), epoch=1_765_770_000)), "d1"


def _operator_requests() -> Iterator[tuple[str, bytes, str]]:
    o = OperatorCodec("d1", KEY)
    yield "op_status", o.encode(OperatorRequest(1, 0.0, "status")), "d1"
    yield "op_goto", o.encode(OperatorRequest(2, 12.5, "goto", {"x": 1.0, "y": -0.5, "z": 1})), "d1"
    args = {"name": "paper", "loop": False, "v": None, "pts": [1.0, 2.5]}
    yield "op_scenario", o.encode(OperatorRequest(3, 13.0, "scenario", args)), "d1"
    o7 = OperatorCodec("drone-7", KEY)
    yield "op_estop_other_id", o7.encode(OperatorRequest(2**32 - 1, 1e6, "estop", {})), "drone-7"
    # issue 12: bound to a station epoch, expiring at 42.5 s of the station's clock
    yield "op_bound", o.encode(OperatorRequest(4, 3.0, "land", {}, 1_765_770_000, 42.5)), "d1"


def _messages() -> Iterator[tuple[str, object]]:
    yield "mocap", MocapFrame(7, 1.25, 0.1, -0.2, 1.0, 0.9, 0.1, 0.2, 0.3)
    yield "mocap_int_fields", MocapFrame(8, 1, 0, 0, 1, 1, 0, 0, 0)  # ints stay ints on the wire
    yield "mocap_invalid", MocapFrame(9, 1.3, NAN, NAN, NAN, NAN, NAN, NAN, NAN, valid=False)
    yield "drone_tel", DroneTelemetry(
        3.5, "flight", 0.1, 0.2, 1.0, 0.01, -0.02, 0.03, 0.99, 0.011, -0.021, 0.031, 0.05,
        -0.05, 1.0,
        link={"jb_received": 12.0, "codec_accepted": 12, "rejected": 0, "jitter": NAN},
        extra={"armed": True, "failsafe": "", "crash_time": None, "b_est": 0.5, "n": -3,
               "big": 2**40},
    )  # fmt: skip
    yield "drone_tel_nan", DroneTelemetry(NAN, "idle", *([NAN] * 6), INF, -INF, *([0.0] * 5))
    yield "drone_tel_boot_epoch", DroneTelemetry(
        1.0, "flight", *([0.0] * 13), boot=0xDEADBEEF, epoch=1_765_770_000)
    yield (
        "station_tel",
        StationTelemetry(
            4.0,
            0.1,
            0.2,
            1.0,
            0.0,
            0.0,
            1.0,
            0.11,
            0.21,
            0.01,
            -0.01,
            123456,
            0.25,
            "flight",
            extra={"mocap": "fresh", "drone": "1", "age": 0.004},
        ),
    )
    yield "station_tel_nan", StationTelemetry(*([NAN] * 11), 0, NAN, "idle")
    yield "request_plain", OperatorRequest(5, 2.0, "takeoff", {"z": 0.8})
    yield (
        "reply",
        OperatorReply(True, "ok", {"mode": "idle", "armed": False, "v": [1.0, 2.0], "n": 3}),
    )
    yield "reply_empty", OperatorReply(False, "")


COMMANDS = {name: (data, drone_id) for name, data, drone_id in _commands()}
REQUESTS = {name: (data, drone_id) for name, data, drone_id in _operator_requests()}
MESSAGES = dict(_messages())


def test_every_golden_case_is_generated() -> None:
    assert sorted([*COMMANDS, *REQUESTS, *MESSAGES]) == sorted(GOLDEN)


@pytest.mark.parametrize("name", list(COMMANDS))
def test_command_bytes(name: str) -> None:
    data, drone_id = COMMANDS[name]
    assert data.hex() == GOLDEN[name]
    boot = 0xDEADBEEF if name.startswith("cmd_epoch") else 0
    cmd = CommandCodec(drone_id, KEY, boot=boot).decode(bytes.fromhex(GOLDEN[name]))
    assert CommandCodec(drone_id, KEY).body(cmd) == data[:-MAC_LEN]  # decodes to the same body
    # the tag: BLAKE2b-64 "mambo-cmd-v2" over len(id) || id || boot (4 B) || body
    assert data[-MAC_LEN:] == mac(KEY, b"mambo-cmd-v2", drone_id.encode(), boot.to_bytes(4, "big") + data[:-MAC_LEN])
    if boot:  # a command for another boot of the drone is worthless
        with pytest.raises(Exception, match="bad MAC"):
            CommandCodec(drone_id, KEY).decode(data)


@pytest.mark.parametrize("name", list(REQUESTS))
def test_operator_request_bytes(name: str) -> None:
    data, drone_id = REQUESTS[name]
    assert data.hex() == GOLDEN[name]
    req = OperatorCodec(drone_id, KEY).decode(bytes.fromhex(GOLDEN[name]))
    assert OperatorCodec(drone_id, KEY).encode(req) == data


@pytest.mark.parametrize("name", list(MESSAGES))
def test_message_bytes(name: str) -> None:
    msg = MESSAGES[name]
    data = encode_message(msg)
    assert data.hex() == GOLDEN[name]
    out = decode_message(type(msg), bytes.fromhex(GOLDEN[name]))
    assert type(out) is type(msg)
    if name != "mocap_int_fields":  # decoding turns the int fields into floats
        assert encode_message(out) == data


def _sealed() -> Iterator[tuple[str, bytes, str, str]]:
    m = SealCodec(MocapFrame, "d1", KEY, counter0=1_700_000_000_000_000)
    yield "sealed_mocap", m.encode(MESSAGES["mocap"]), "d1", "mambo-mocap-v1"  # type: ignore[arg-type]
    yield "sealed_mocap_next", m.encode(MESSAGES["mocap_int_fields"]), "d1", "mambo-mocap-v1"  # type: ignore[arg-type]
    t = SealCodec(DroneTelemetry, "drone-7", KEY, counter0=2**64 - 1)
    yield "sealed_drone_tel", t.encode(MESSAGES["drone_tel_nan"]), "drone-7", "mambo-dtel-v1"  # type: ignore[arg-type]
    o = OperatorCodec("d1", KEY, target="drone")
    yield "op_drone_estop", o.encode(OperatorRequest(3, 0.0, "estop")), "d1", "mambo-opdrone-v1"


SEALED = {name: rest for name, *rest in _sealed()}


def test_every_sealed_case_is_generated() -> None:
    assert sorted(SEALED) == sorted(SEALED_GOLDEN)


@pytest.mark.parametrize("name", list(SEALED))
def test_sealed_bytes(name: str) -> None:
    data, drone_id, domain = SEALED[name]
    assert data.hex() == GOLDEN_ALL[name]
    # the layout, independently of the codec: plain message || [counter] || tag
    tag = data[-MAC_LEN:]
    assert tag == mac(KEY, domain.encode(), drone_id.encode(), data[:-MAC_LEN])
    if name.startswith("sealed_"):
        plain = {"sealed_mocap": "mocap", "sealed_mocap_next": "mocap_int_fields",
                 "sealed_drone_tel": "drone_tel_nan"}[name]
        assert data[:-16].hex() == GOLDEN[plain]  # the plain bytes, unchanged
        cls = type(MESSAGES[plain])
        out = SealCodec(cls, drone_id, KEY).decode(data)  # type: ignore[type-var]
        assert type(out) is cls
    else:
        req = OperatorCodec(drone_id, KEY, target="drone").decode(data)
        assert req.op == "estop"
        with pytest.raises(Exception, match="bad MAC"):  # worthless at the station
            OperatorCodec(drone_id, KEY).decode(data)


GOLDEN_ALL = {**GOLDEN, **SEALED_GOLDEN}
