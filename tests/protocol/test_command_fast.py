"""CommandCodec.encode (the fast path: quantized past, a kept MAC state) gives the same
bytes as the reference construction ``body(cmd with its history) + mac(...)``."""

from __future__ import annotations

import numpy as np
import pytest

from mambo.errors import ProtocolError
from protocol.auth import CommandCodec, mac
from protocol.messages import Command
from protocol.vocab import CommandFlags

KEY = bytes(range(32))


class _Reference:
    """The encoder as it was: history filled from raw past values, a fresh keyed MAC."""

    def __init__(self, drone: str, history: int, boot: int = 0) -> None:
        self.codec = CommandCodec(drone, KEY, history=history, boot=boot)
        self.history = history
        self.past: list[tuple[int, float, float]] = []

    def encode(self, cmd: Command) -> bytes:
        if self.history and not cmd.history:
            past = {s: (p, th) for s, p, th in self.past}
            hist = []
            for i in range(1, self.history + 1):
                if cmd.seq - i not in past:
                    break
                hist.append(past[cmd.seq - i])
            if hist:
                cmd = Command(cmd.seq, cmd.t_send, cmd.phi_r, cmd.theta_r, cmd.z_r, cmd.flags, tuple(hist),
                              cmd.epoch)
        body = self.codec.body(cmd)
        if self.history:
            self.past.append((cmd.seq, cmd.phi_r, cmd.theta_r))
            del self.past[: -self.history]
        boot = self.codec.boot.to_bytes(4, "big")
        return body + mac(KEY, CommandCodec.DOMAIN, self.codec.drone_id.encode(), boot + body)


@pytest.mark.parametrize("history", [0, 1, 3, 8])
def test_encode_is_bit_identical_to_the_reference(history: int) -> None:
    rng = np.random.default_rng(history)
    for boot in (0, 0xDEADBEEF):
        fast = CommandCodec("m-007", KEY, history=history, boot=boot)
        ref = _Reference("m-007", history, boot=boot)
        seq = int(rng.integers(0, 2**31))
        for k in range(400):
            seq += 1 if rng.random() > 0.1 else int(rng.integers(-2, 4))  # gaps, repeats
            seq = max(seq, 0)
            t = float(rng.uniform(0, 5e5)) if rng.random() < 0.05 else k * 0.03 + float(rng.random())
            phi, theta = (float(v) for v in rng.uniform(-0.5, 0.5, 2))
            if rng.random() < 0.05:
                phi = 0  # type: ignore[assignment]  # an int is accepted
            z = None if rng.random() < 0.2 else float(rng.uniform(-5, 30))
            flags = CommandFlags(int(rng.integers(0, 8))) if rng.random() < 0.5 else int(rng.integers(0, 8))
            epoch = 0 if rng.random() < 0.3 else int(rng.integers(1, 2**32))
            hist: tuple[tuple[float, float], ...] = ()
            if rng.random() < 0.1:
                hist = tuple((float(a), float(b)) for a, b in rng.uniform(-0.5, 0.5, (int(rng.integers(1, 9)), 2)))
            cmd = Command(seq, t, phi, theta, z, flags, hist, epoch)  # type: ignore[arg-type]
            assert fast.encode(cmd) == ref.encode(cmd), (k, cmd)
            if k == 200:  # the drone rebooted: the MAC covers its new boot id
                fast.boot = ref.codec.boot = 12345


@pytest.mark.parametrize("bad", [
    {"seq": -1}, {"seq": 2**32}, {"t_send": -0.5}, {"t_send": float("nan")}, {"t_send": float("inf")},
    {"phi_r": 0.6}, {"theta_r": float("nan")}, {"z_r": 31.0}, {"z_r": float("inf")}, {"flags": 99},
    {"epoch": -3}, {"epoch": 2**32}, {"phi_r": True}, {"history": ((0.1,),)}, {"history": ((0.0, 0.9),)},
])
def test_encode_refuses_what_body_refuses(bad: dict[str, object]) -> None:
    fields: dict[str, object] = {"seq": 5, "t_send": 1.0, "phi_r": 0.0, "theta_r": 0.0, "z_r": 1.0, "epoch": 7}
    fields.update(bad)
    cmd = Command(**fields)  # type: ignore[arg-type]
    codec = CommandCodec("d", KEY, history=2)
    with pytest.raises(ProtocolError):
        codec.body(cmd)
    with pytest.raises(ProtocolError):
        codec.encode(cmd)


def test_decode_accepts_the_fast_encoding_after_a_boot_change() -> None:
    tx = CommandCodec("d", KEY, history=2, boot=1)
    rx = CommandCodec("d", KEY, history=0, boot=1)
    assert rx.decode(tx.encode(Command(1, 0.1, 0.01, 0.02, 1.0))).seq == 1
    tx.boot = rx.boot = 2
    assert rx.decode(tx.encode(Command(2, 0.2, 0.01, 0.02, 1.0))).history == ((0.01, 0.02),)
