"""Codec: sizes, property round trips, authentication, replay window, fuzz."""

from __future__ import annotations

import dataclasses
import math
import random
import typing

import msgpack
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mambo.errors import AuthError, ConfigError, ProtocolError
from protocol import auth as A
from protocol import messages as M
from protocol import wire as W
from protocol.auth import (
    CommandCodec,
    OperatorCodec,
    ReplayWindow,
    generate_key,
    quantize,
)
from protocol.messages import (
    Command,
    DroneTelemetry,
    MocapFrame,
    OperatorReply,
    OperatorRequest,
    StationTelemetry,
)
from protocol.schema import Real
from protocol.vocab import FLAGS_ALL, CommandFlags, Op
from protocol.wire import MessageDecoder, decode_message, encode_message

KEY = bytes(range(32))
FAST = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])

angle = st.floats(-0.5, 0.5, allow_nan=False)
finite = st.floats(-1e6, 1e6, allow_nan=False, allow_infinity=False)
anyfloat = st.floats(allow_nan=True, allow_infinity=True)
u32 = st.integers(0, 2**32 - 1)
short_text = st.text(max_size=40)
keys = st.text(min_size=1, max_size=20)
scalar = st.one_of(st.none(), st.booleans(), st.integers(-(2**63), 2**64 - 1), finite, short_text)
arg_value = st.one_of(scalar, st.lists(finite, max_size=5).map(tuple))
numbers = st.one_of(st.integers(-(2**31), 2**31), anyfloat)

commands = st.builds(
    Command,
    seq=u32,
    t_send=st.one_of(st.floats(0, 4e5, allow_nan=False), st.floats(0, 1e10, allow_nan=False)),
    phi_r=angle,
    theta_r=angle,
    z_r=st.one_of(st.none(), st.floats(-5.0, 30.0, allow_nan=False)),
    flags=st.integers(0, FLAGS_ALL),
    history=st.lists(st.tuples(angle, angle), max_size=A.MAX_HISTORY).map(tuple),
)


def _eq_nan(a, b) -> bool:
    if isinstance(a, float) and isinstance(b, float):
        return (math.isnan(a) and math.isnan(b)) or a == b
    if hasattr(a, "keys") and hasattr(b, "keys"):
        return set(a) == set(b) and all(_eq_nan(a[k], b[k]) for k in a)
    if isinstance(a, tuple | list) and isinstance(b, tuple | list):
        return len(a) == len(b) and all(_eq_nan(x, y) for x, y in zip(a, b, strict=True))
    return a == b


def _same(m1, m2) -> bool:
    return type(m1) is type(m2) and all(
        _eq_nan(getattr(m1, f), getattr(m2, f)) for f in m1.__slots__
    )


mocap_pos = st.floats(-M.MOCAP_POS_MAX, M.MOCAP_POS_MAX, allow_nan=False)
mocaps = st.one_of(
    st.builds(MocapFrame, seq=u32, t=finite, x=mocap_pos, y=mocap_pos, z=mocap_pos,
              qw=st.just(1.0), qx=st.just(0.0), qy=st.just(0.0), qz=st.just(0.0), valid=st.just(True)),
    st.builds(MocapFrame, seq=u32, t=anyfloat, x=anyfloat, y=anyfloat, z=anyfloat,
              qw=anyfloat, qx=anyfloat, qy=anyfloat, qz=anyfloat, valid=st.just(False)),
)  # fmt: skip
def _floats(cls: type) -> list[str]:
    """The telemetry float fields (NaN/inf allowed) of a message class."""
    hints = typing.get_type_hints(cls, include_extras=True)
    return [n for n, h in hints.items() if Real(finite=False) in getattr(h, "__metadata__", ())]


drone_tel = st.builds(
    DroneTelemetry, mode=short_text, **{n: anyfloat for n in _floats(DroneTelemetry)},
    link=st.dictionaries(keys, numbers, max_size=8), extra=st.dictionaries(keys, scalar, max_size=8),
)  # fmt: skip
station_tel = st.builds(
    StationTelemetry, **{n: anyfloat for n in _floats(StationTelemetry)}, seq=u32,
    mode=short_text, extra=st.dictionaries(keys, scalar, max_size=8),
)  # fmt: skip
requests = st.builds(OperatorRequest, seq=u32, t=finite, op=st.sampled_from(list(Op)),
                     args=st.dictionaries(keys, arg_value, max_size=6))  # fmt: skip
replies = st.builds(
    OperatorReply,
    ok=st.booleans(),
    message=short_text,
    data=st.dictionaries(keys, arg_value, max_size=6),
)


# ------------------------------------------------------------------------------------------
# command codec
# ------------------------------------------------------------------------------------------


def test_command_sizes_printed():
    c0 = CommandCodec("d1", KEY)
    worst = Command(2**32 - 1, 429_000.0, -0.5, 0.5, None, FLAGS_ALL)
    worst_z = Command(2**32 - 1, 429_000.0, -0.5, 0.5, 29.5, FLAGS_ALL)
    typical = Command(1234, 12.34, 0.05, -0.02, 1.0, CommandFlags.ARM)
    body, body_z, body_t = len(c0.body(worst)), len(c0.body(worst_z)), len(c0.body(typical))
    assert body <= 24 and body_z <= 24
    assert len(c0.encode(worst_z)) == body_z + A.MAC_LEN
    rows = [("worst, no z_r", body), ("worst, with z_r", body_z), ("typical", body_t)]
    for r in (1, 2, 3):
        c = CommandCodec("d1", KEY, history=r)
        for k in range(r + 1):
            pkt = c.encode(Command(2**32 - 1 - r + k, 429_000.0, -0.5, 0.5, 29.5, FLAGS_ALL))
        rows.append((f"worst, with z_r, history={r}", len(pkt) - A.MAC_LEN))
    print("\ncommand packet sizes (bytes): payload / with 8-byte MAC")
    for name, n in rows:
        print(f"  {name:32s} {n:3d} / {n + A.MAC_LEN:3d}")


@FAST
@given(commands)
def test_command_round_trip(cmd):
    enc = CommandCodec("drone-7", KEY)
    dec = CommandCodec("drone-7", KEY)
    data = enc.encode(cmd)
    out = dec.decode(data)
    assert out == quantize(cmd)
    assert abs(out.phi_r - cmd.phi_r) <= A.ANGLE_LSB / 2 + 1e-12
    assert abs(out.t_send - cmd.t_send) <= max(A.TIME_LSB / 2 + 1e-9, 1e-9 * cmd.t_send)
    assert enc.encode(out) == data  # quantisation is idempotent
    assert dec.stats.accepted == 1


def test_history_filled_by_encoder_and_gaps_stop_it():
    enc = CommandCodec("d1", KEY, history=2)
    dec = CommandCodec("d1", KEY)
    for k in range(5):
        out = dec.decode(enc.encode(Command(k, k * 0.03, 0.01 * k, -0.01 * k)))
    assert (
        out.history == quantize(Command(0, 0, 0, 0, history=((0.03, -0.03), (0.02, -0.02)))).history
    )
    out = dec.decode(enc.encode(Command(10, 0.3, 0.0, 0.0)))  # not consecutive: no history
    assert out.history == ()


@pytest.mark.parametrize(
    "cmd",
    [
        Command(-1, 0.0, 0.0, 0.0),
        Command(2**32, 0.0, 0.0, 0.0),
        Command(1, math.nan, 0.0, 0.0),
        Command(1, -1.0, 0.0, 0.0),
        Command(1, 0.0, 0.51, 0.0),
        Command(1, 0.0, 0.0, math.inf),
        Command(1, 0.0, 0.0, 0.0, z_r=31.0),
        Command(1, 0.0, 0.0, 0.0, flags=0x40),
        Command(1, 0.0, 0.0, 0.0, flags=True),
        Command(1, 0.0, 0.0, 0.0, history=((0.6, 0.0),)),
        Command(1, 0.0, 0.0, 0.0, history=((0.0, 0.0),) * 9),
    ],
)
def test_invalid_commands_refused_at_encode(cmd):
    with pytest.raises(ProtocolError):
        CommandCodec("d1", KEY).encode(cmd)


def test_auth_rejects_other_drone_other_key_and_tampering():
    real = CommandCodec("d1", KEY).encode(Command(5, 1.0, 0.1, 0.2))
    other_drone = CommandCodec("d2", KEY).encode(Command(6, 1.0, 0.1, 0.2))
    other_key = CommandCodec("d1", generate_key()).encode(Command(7, 1.0, 0.1, 0.2))
    dec = CommandCodec("d1", KEY)
    for bad in (other_drone, other_key):
        with pytest.raises(AuthError):
            dec.decode(bad)
    for i in range(len(real) * 8):
        b = bytearray(real)
        b[i // 8] ^= 1 << (i % 8)
        with pytest.raises(AuthError):
            dec.decode(bytes(b))
    assert dec.decode(real).seq == 5
    with pytest.raises(AuthError):
        dec.decode(real)  # replay
    assert dec.stats.as_dict() == {
        "accepted": 1,
        "malformed": 0,
        "bad_mac": 2 + len(real) * 8,
        "replayed": 1,
    }


def test_key_never_in_repr_and_bad_keys_refused():
    c = CommandCodec("d1", KEY)
    assert KEY.hex() not in repr(c) and str(KEY) not in repr(c)
    for k in (b"short", "string-key" * 4, b"x" * 65):
        with pytest.raises(ConfigError):
            CommandCodec("d1", k)


def test_replay_window_rfc4303():
    w = ReplayWindow(8)
    assert w.accept(10) and not w.accept(10)
    assert w.accept(5) and not w.accept(5)  # within window, first time
    assert not w.accept(2)  # 10 - 2 = 8 >= size: too old
    assert w.accept(100)  # big jump clears the window
    assert not w.accept(92) and w.accept(93) and w.accept(99) and not w.accept(99)
    rng = random.Random(0)
    w = ReplayWindow(64)
    seen = set()
    for _ in range(5000):
        s = rng.randrange(0, 3000)
        ok = w.accept(s)
        if s in seen:
            assert not ok
        if ok:
            seen.add(s)


# ------------------------------------------------------------------------------------------
# generic messages
# ------------------------------------------------------------------------------------------


@FAST
@given(st.one_of(mocaps, drone_tel, station_tel, requests, replies))
def test_message_round_trip(msg):
    data = encode_message(msg)
    out = decode_message(type(msg), data)
    assert _same(out, msg)
    assert encode_message(out) == data


@FAST
@given(requests)
def test_operator_codec_round_trip_and_auth(req):
    enc, dec = OperatorCodec("d1", KEY), OperatorCodec("d1", KEY)
    data = enc.encode(req)
    assert _same(dec.decode(data), req)
    with pytest.raises(AuthError):
        dec.decode(data)
    with pytest.raises(AuthError):
        OperatorCodec("d2", KEY).decode(data)


def test_wrong_class_and_wrong_type_id():
    data = encode_message(MocapFrame(1, 0.0, 0, 0, 0, 1, 0, 0, 0))
    with pytest.raises(ProtocolError):
        decode_message(DroneTelemetry, data)
    with pytest.raises(ProtocolError):
        decode_message(int, data)
    with pytest.raises(ProtocolError):
        encode_message(Command(1, 0.0, 0.0, 0.0))


# ------------------------------------------------------------------------------------------
# fuzz: every input decodes to a valid message or raises ProtocolError, and is counted
# ------------------------------------------------------------------------------------------

junk = st.recursive(
    st.one_of(
        st.none(),
        st.booleans(),
        st.integers(-(2**63), 2**64 - 1),
        anyfloat,
        st.text(max_size=8),
        st.binary(max_size=8),
    ),
    lambda ch: st.one_of(
        st.lists(ch, max_size=20),
        st.dictionaries(st.one_of(st.text(max_size=4), st.integers(-100, 100)), ch, max_size=5),
    ),
    max_leaves=30,
)


def _mutations(valid: list) -> st.SearchStrategy:
    """Arrays shaped like a valid message with one element replaced by junk (wrong types,
    NaN/inf, out-of-range angles, wrong version), plus truncations and extensions."""
    n = len(valid)

    def mutate(args):
        i, v, cut, extra = args
        arr = list(valid)
        arr[i % n] = v
        if cut:
            arr = arr[: cut % (n + 1)]
        return arr + extra

    special = st.sampled_from(
        [
            math.nan,
            math.inf,
            -math.inf,
            0.51,
            -0.51,
            6000,
            -6000,
            2**32,
            -1,
            2,
            0,
            "x",
            b"",
            [],
            {},
            True,
            1e192,  # finite but overflows when squared (regression: OverflowError escaped)
            -1e192,
            1e200,
            -1.7e308,
        ]
    )
    return st.tuples(
        st.integers(0, n - 1),
        st.one_of(special, junk),
        st.integers(0, n + 1),
        st.lists(junk, max_size=2),
    ).map(mutate)


def _sign(body: bytes) -> bytes:
    return body + A.mac(KEY, CommandCodec.DOMAIN, b"d1", body)


VALID_CMD = msgpack.unpackb(
    CommandCodec("d1", KEY).body(Command(7, 1.5, 0.1, -0.1, 1.0, 1, ((0.1, 0.1),)))
)


@settings(max_examples=800, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    st.one_of(
        st.binary(max_size=300),
        st.binary(min_size=257, max_size=2000),
        _mutations(VALID_CMD).map(lambda a: _sign(msgpack.packb(a, use_bin_type=True))),
        junk.map(lambda j: _sign(msgpack.packb(j, use_bin_type=True))),
        st.tuples(commands, st.integers(0, 40)).map(
            lambda t: CommandCodec("d1", KEY).encode(t[0])[: t[1]]
        ),
    )
)
def test_fuzz_command_decoder(data):
    dec = CommandCodec("d1", KEY)
    try:
        cmd = dec.decode(data)
    except ProtocolError:  # AuthError is a ProtocolError
        pass
    else:
        assert isinstance(cmd, Command)
        CommandCodec("d1", KEY).body(cmd)  # valid: re-encodable
        assert abs(cmd.phi_r) <= 0.5 and abs(cmd.theta_r) <= 0.5 and math.isfinite(cmd.t_send)
    s = dec.stats
    assert s.accepted + s.malformed + s.bad_mac + s.replayed == 1


SAMPLES = {
    MocapFrame: MocapFrame(1, 0.0, 0.1, 0.2, 0.3, 1.0, 0.0, 0.0, 0.0),
    DroneTelemetry: DroneTelemetry(
        1.0, "flying", *([0.0] * 13), link={"late": 1}, extra={"a": "b"}
    ),
    StationTelemetry: StationTelemetry(
        *([0.0] * 11), seq=3, late_ms=0.1, mode="run", extra={"x": 1.0}
    ),
    OperatorRequest: OperatorRequest(1, 0.0, "goto", {"x": 1.0, "y": 0.0, "z": 1.0}),
    OperatorReply: OperatorReply(True, "ok", {"v": [1.0, 2.0]}),
}


@pytest.mark.parametrize("cls", list(SAMPLES))
@settings(
    max_examples=200,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)
@given(data=st.data())
def test_fuzz_message_decoder(cls, data):
    valid = msgpack.unpackb(encode_message(SAMPLES[cls]))
    raw = data.draw(
        st.one_of(
            st.binary(max_size=200),
            _mutations(valid).map(lambda a: msgpack.packb(a, use_bin_type=True)),
            junk.map(lambda j: msgpack.packb(j, use_bin_type=True)),
            st.integers(0, 60).map(lambda n: encode_message(SAMPLES[cls])[:n]),
        )
    )
    dec = MessageDecoder(cls)
    try:
        msg = dec.decode(raw)
    except ProtocolError:
        pass
    else:
        assert isinstance(msg, cls)
        encode_message(msg)  # valid: re-encodable
    assert dec.stats.accepted + dec.stats.malformed == 1


HUGE = (1e155, -1e192, 1e200, 1.7e308, -1.7e308)


@pytest.mark.parametrize("huge", HUGE)
@pytest.mark.parametrize("field", ["x", "y", "z", "qw", "qx", "qy", "qz"])
def test_mocap_huge_finite_floats_are_protocol_errors(field, huge):
    """Regression: qx=-1e192 made ``x ** 2`` raise OverflowError out of decode_message."""
    arr = msgpack.unpackb(encode_message(SAMPLES[MocapFrame]))
    arr[2 + ["seq", "t", "x", "y", "z", "qw", "qx", "qy", "qz"].index(field)] = huge
    data = msgpack.packb(arr, use_bin_type=True)
    with pytest.raises(ProtocolError, match=field):
        decode_message(MocapFrame, data)
    dec = MessageDecoder(MocapFrame)
    with pytest.raises(ProtocolError):
        dec.decode(data)
    assert dec.stats.malformed == 1 and dec.stats.accepted == 0
    frame = MocapFrame(1, 0.0, 0.1, 0.2, 0.3, 1.0, 0.0, 0.0, 0.0)
    with pytest.raises(ProtocolError):  # the sender applies the same checks
        encode_message(dataclasses.replace(frame, **{field: huge}))
    # an untracked frame carries no numbers worth checking: still accepted
    arr[-1] = False
    assert decode_message(MocapFrame, msgpack.packb(arr)).valid is False


def test_mocap_sanity_range_edges():
    ok = MocapFrame(1, 0.0, M.MOCAP_POS_MAX, -M.MOCAP_POS_MAX, 0.0, 1.0, 0.0, 0.0, 0.0)
    assert decode_message(MocapFrame, encode_message(ok)) == ok
    wire = msgpack.unpackb(encode_message(ok))
    for i, v in ((2 + 2, math.nextafter(M.MOCAP_POS_MAX, math.inf)), (2 + 5, 1.1000001)):
        bad = list(wire)
        bad[i] = v
        with pytest.raises(ProtocolError):
            decode_message(MocapFrame, msgpack.packb(bad))


def _boom(*_args):
    raise ZeroDivisionError("validator bug")


def test_unexpected_exceptions_become_counted_protocol_errors(monkeypatch):
    """Only ProtocolError escapes any public decode path, whatever goes wrong inside."""
    good_frame = encode_message(SAMPLES[MocapFrame])
    op = OperatorCodec("d1", KEY)
    good_req = op.encode(SAMPLES[OperatorRequest])
    good_cmd = CommandCodec("d1", KEY).encode(Command(1, 0.5, 0.1, 0.0))
    for cls in (MocapFrame, OperatorRequest):
        monkeypatch.setitem(W._SCHEMAS, cls, dataclasses.replace(W._SCHEMAS[cls], decode=_boom))
    monkeypatch.setattr(A, "_dq_angle", _boom)
    with pytest.raises(ProtocolError, match="ZeroDivisionError"):
        decode_message(MocapFrame, good_frame)
    dec = MessageDecoder(MocapFrame)
    with pytest.raises(ProtocolError):
        dec.decode(good_frame)
    assert dec.stats.as_dict() == {"accepted": 0, "malformed": 1, "bad_mac": 0, "replayed": 0}
    with pytest.raises(ProtocolError):
        OperatorCodec("d1", KEY).decode(good_req)
    odec = OperatorCodec("d1", KEY)
    with pytest.raises(ProtocolError):
        odec.decode(good_req)
    assert odec.stats.malformed == 1 and odec.replay.highest is None
    cdec = CommandCodec("d1", KEY)
    with pytest.raises(ProtocolError) as ei:
        cdec.decode(good_cmd)
    assert type(ei.value) is ProtocolError and ei.value.__cause__ is None
    assert cdec.stats.as_dict() == {"accepted": 0, "malformed": 1, "bad_mac": 0, "replayed": 0}
    assert cdec.replay.highest is None  # nothing accepted, window untouched


def test_oversized_and_non_bytes():
    dec = MessageDecoder(DroneTelemetry)
    for bad in (b"\x00" * (W.MAX_MESSAGE_BYTES + 1), "text", None, 12):
        with pytest.raises(ProtocolError):
            dec.decode(bad)
    cdec = CommandCodec("d1", KEY)
    for bad in (b"\x00" * 300, "text", None, b""):
        with pytest.raises(ProtocolError):
            cdec.decode(bad)


def test_message_mappings_are_read_only_but_plain_dicts():
    import copy
    import dataclasses
    import json
    import pickle

    tel = SAMPLES[DroneTelemetry]
    assert isinstance(tel.link, dict) and json.dumps(tel.link) == '{"late": 1}'
    assert dataclasses.asdict(tel)["link"] == {"late": 1}
    assert pickle.loads(pickle.dumps(tel)) == tel and copy.deepcopy(tel) == tel
    with pytest.raises(TypeError):
        tel.link["late"] = 2
    with pytest.raises(TypeError):
        tel.extra.update(x=1)
    req = OperatorRequest(1, 0.0, "goto", {"xyz": [1.0, 2.0, 3.0]})
    assert req.args["xyz"] == (1.0, 2.0, 3.0) and hash(req)
    assert decode_message(OperatorRequest, encode_message(req)) == req


def test_initial_seq_period_is_the_papers_outer_period():
    import inspect

    from mambo import paper

    assert inspect.signature(A.initial_seq).parameters["period"].default is paper.T_s_o
    assert A.initial_seq(1.8e9) == int(1.8e9 // 0.030) & M.SEQ_MAX  # value unchanged
    assert A.initial_seq(1.8e9 + paper.T_s_o) == A.initial_seq(1.8e9) + 1


def test_session_clock_keeps_t_send_compact_on_a_long_uptime_host():
    codec = CommandCodec("d1", KEY)
    boot = 10 * 86400.0  # monotonic clock of a host up for 10 days
    t0 = boot + 3.25  # station started then
    now = t0 + 12.34
    raw = codec.encode(Command(1234, now, 0.1, -0.1, 1.0))  # raw monotonic: float64 fallback
    rel = A.session_clock(now, t0)
    assert rel == pytest.approx(12.34)
    compact = codec.encode(Command(1235, rel, 0.1, -0.1, 1.0))
    assert len(raw) == len(compact) + 4 and len(compact) == 28
    dec = CommandCodec("d1", KEY)
    assert dec.decode(raw).t_send == now  # the fallback is exact (float64)
    assert abs(dec.decode(compact).t_send - rel) <= A.TIME_LSB / 2
    assert A.session_clock(t0 - 1e-6, t0) == 0.0  # never negative
    limit = A.TIME_INT_MAX * A.TIME_LSB
    assert len(codec.body(Command(1, limit, 0.0, 0.0))) + 4 == len(
        codec.body(Command(1, limit + 1e-3, 0.0, 0.0))
    )
