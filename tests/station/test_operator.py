"""The operator CLI's request seq (groundstation.commands.operator.next_operator_seq): never
backwards, per drone state file, accepted in order by the daemon's replay window."""

from __future__ import annotations

from groundstation.commands.operator import next_operator_seq
from protocol.auth import OperatorCodec
from protocol.messages import OperatorRequest

KEY = bytes(range(32))


def test_operator_seq_never_goes_backwards(tmp_path):
    f = tmp_path / "keys" / "drone-1.opseq"
    w = 1_765_000_000.5
    a = next_operator_seq(f, w)
    b = next_operator_seq(f, w)  # same second (another CLI process)
    c = next_operator_seq(f, w - 3600.0)  # the wall clock stepped back
    e = next_operator_seq(f, w + 10.0)
    assert a == int(w) and b == a + 1 and c == a + 2 and e == int(w) + 10
    assert (f.stat().st_mode & 0o777) == 0o600
    # no usable state file: the wall time in whole seconds (no 49.7-day wrap)
    assert next_operator_seq(None, w) == int(w)
    assert next_operator_seq(tmp_path, w) == int(w)  # a directory: falls back
    # the daemon's replay window accepts them in order
    op = OperatorCodec("1", KEY)
    for s in (a, b, c, e):
        op.decode(op.encode(OperatorRequest(s, 0.0, "status", {})))
