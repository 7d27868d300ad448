"""The compact downlink (issue 14.3): drone telemetry sized for the 64 kbit/s link, decoded
by every receiver as the ``DroneTelemetry`` it stands for (docs/protocol.md section 3c)."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest

from mambo.errors import AuthError, ProtocolError
from protocol.auth import SealCodec, sealed_body
from protocol.messages import DroneTelemetry
from protocol.wire import (
    COMPACT_EXTRA_KEYS,
    compact_telemetry_prefix,
    decode_message,
    encode_compact_telemetry,
    encode_message,
)

KEY = bytes(range(32))


def f32(v: float) -> float:
    return float(struct.unpack(">f", struct.pack(">f", v))[0])


def _drone_telemetry() -> DroneTelemetry:
    """A real emulated drone's sample (every link statistic and extra it sends)."""
    from drone_emulator.config import EmulatorConfig
    from drone_emulator.drone import Drone

    d = Drone(EmulatorConfig(), np.random.default_rng(1))
    for k in range(200):
        d.tick(k * 0.005)
    return d.telemetry(1.0)


def test_compact_form_stands_for_the_full_sample() -> None:
    tel = _drone_telemetry()
    full, compact = encode_message(tel), encode_compact_telemetry(tel)
    assert compact.startswith(compact_telemetry_prefix())
    assert len(compact) < 0.4 * len(full), (len(compact), len(full))
    got = decode_message(DroneTelemetry, compact)
    assert got.t == tel.t and got.mode == tel.mode and (got.boot, got.epoch) == (tel.boot, tel.epoch)
    for n in ("x", "y", "z", "phi", "theta", "psi", "z_est", "phi_est", "theta_est", "psi_est",
              "phi_r", "theta_r", "z_r"):
        a, b = getattr(got, n), getattr(tel, n)
        assert (math.isnan(a) and math.isnan(b)) or a == f32(b), n
    assert dict(got.link) == dict(tel.link)  # every link statistic, by position or by name
    assert dict(got.extra) == {k: v for k, v in tel.extra.items() if k in COMPACT_EXTRA_KEYS}
    print(f"\ndrone telemetry: full {len(full)} B, compact {len(compact)} B (+16 B seal)")


def test_sealed_compact_telemetry() -> None:
    tel = _drone_telemetry()
    enc = SealCodec(DroneTelemetry, "d1", KEY, counter0=5)
    dec = SealCodec(DroneTelemetry, "d1", KEY)
    data = enc.encode_compact(tel)
    assert dec.verify(data)
    assert dec.decode(data).mode == tel.mode
    bad = bytearray(enc.encode_compact(tel))
    bad[10] ^= 1
    with pytest.raises(AuthError):
        dec.decode(bytes(bad))
    # the unauthenticated observers (the telemetry view) read it as a DroneTelemetry too
    assert decode_message(DroneTelemetry, sealed_body(data)).t == tel.t
    with pytest.raises(ProtocolError):
        SealCodec(DroneTelemetry, "d1", KEY).encode_compact(
            DroneTelemetry(1.0, "x" * 300, *([0.0] * 13)))  # the receiver's checks apply


@pytest.mark.parametrize("cut", [1, 3, 10, 60])
def test_malformed_compact_is_a_protocol_error(cut: int) -> None:
    data = encode_compact_telemetry(_drone_telemetry())
    with pytest.raises(ProtocolError):
        decode_message(DroneTelemetry, data[:-cut])
