"""The station tick's fast paths against the plain code they replace, bit for bit.

- :class:`mambo.design.smith_predictor._DF2T`'s unrolled step against the loop it was;
- :meth:`protocol.auth.CommandCodec.encode_fields` against ``encode(Command(...))``;
- :func:`groundstation.node._tick_output`, :func:`groundstation.station._make_command` against ``TickOutput(...)``, ``Command(...)``;
- :class:`groundstation.health.Health`'s cached link warnings against a fresh monitor;
- :meth:`groundstation.formation.SeparationMonitor.step_paths`'s prefilter against every box compared;
- :meth:`groundstation.references.Scenario.at_derivatives` against ``at`` and ``derivatives``.
"""

from __future__ import annotations

import math
import random
from typing import Any

import pytest

from groundstation.config import HealthConfig
from groundstation.health import Health
from groundstation.node import TickOutput, _tick_output
from mambo.design.smith_predictor import _DF2T
from mambo.errors import ProtocolError
from protocol.auth import CommandCodec, generate_key
from protocol.messages import Command, FrozenDict
from protocol.vocab import CommandFlags


def _loop_step(zs: list[float], b: list[float], a: list[float], x: float) -> float:
    """The DF2T step as a loop (the code the unrolled one replaces)."""
    n = len(zs)
    y = b[0] * x + (zs[0] if n else 0.0)
    for i in range(n - 1):
        zs[i] = b[i + 1] * x - a[i + 1] * y + zs[i + 1]
    if n:
        zs[n - 1] = b[n] * x - a[n] * y
    return y


@pytest.mark.parametrize("order", range(9))
def test_unrolled_df2t_is_the_loop(order: int) -> None:
    rng = random.Random(order)
    b = [rng.gauss(0.0, 1.0) for _ in range(order + 1)]
    a = [1.0] + [rng.gauss(0.0, 0.2) for _ in range(order)]
    f = _DF2T(b, a)
    f.set_steady(0.3, 0.3)
    zs = list(f.zs)
    for k in range(400):
        x = -0.0 if k % 11 == 0 else rng.gauss(0.0, 1.0)
        y1, y2 = f.step(x), _loop_step(zs, f.b, f.a, x)
        assert repr(y1) == repr(y2)
        assert [repr(v) for v in f.zs] == [repr(v) for v in zs]
    f.zs = [0.5] * order  # restore assigns a list: the next step continues from it
    zs = [0.5] * order
    assert repr(f.step(0.25)) == repr(_loop_step(zs, f.b, f.a, 0.25))


@pytest.mark.parametrize("history", [0, 2])
def test_encode_fields_is_encode(history: int) -> None:
    key = generate_key()
    a, b = CommandCodec("d1", key, history), CommandCodec("d1", key, history)
    rng = random.Random(history)
    flags = [CommandFlags(0), CommandFlags.ARM, CommandFlags.ARM | CommandFlags.LAND | CommandFlags.SCENARIO,
             CommandFlags.ESTOP, 3]
    for seq in range(1, 60):
        t = 0.03 * seq if seq % 13 else 5e5  # beyond the compact time form too
        phi, theta = rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5)
        z = None if seq % 7 == 0 else rng.uniform(0.0, 2.0)
        fl = flags[seq % len(flags)]
        ep = 0 if seq % 3 else 1_700_000_000
        assert a.encode(Command(seq, t, phi, theta, z, fl, epoch=ep)) == b.encode_fields(seq, t, phi, theta, z, fl, ep)  # type: ignore[arg-type]
    explicit = ((0.1, -0.1), (0.0, 0.2))
    assert a.encode(Command(99, 3.0, 0.1, 0.2, 1.0, CommandFlags.ARM, explicit)) == \
        b.encode_fields(99, 3.0, 0.1, 0.2, 1.0, CommandFlags.ARM, 0, explicit)
    for bad in ((1, -1.0, 0.0, 0.0, None, 0, 0), (1, 1.0, 0.9, 0.0, None, 0, 0), (1, 1.0, 0.0, 0.0, 99.0, 0, 0),
                (1, 1.0, 0.0, 0.0, None, 1 << 12, 0), (-1, 1.0, 0.0, 0.0, None, 0, 0),
                (1, math.nan, 0.0, 0.0, None, 0, 0)):
        with pytest.raises(ProtocolError) as e1:
            a.encode(Command(bad[0], bad[1], bad[2], bad[3], bad[4], bad[5], epoch=bad[6]))  # type: ignore[arg-type]
        with pytest.raises(ProtocolError) as e2:
            b.encode_fields(*bad)
        assert str(e1.value) == str(e2.value)


def test_tick_output_helper() -> None:
    args = ("d1", b"\x01", (1.0, None), None, (), ())
    o = _tick_output(*args)
    assert type(o) is TickOutput and o == TickOutput(*args)
    with pytest.raises(AttributeError):
        o.drone = "x"  # type: ignore[misc]


def test_health_link_cache_is_a_fresh_check() -> None:
    """The cached latency / tau warnings of a link seen before: what a monitor that never
    saw it says, every tick, also when the link changes back and forth."""
    cfg = HealthConfig()
    cached, links = Health(cfg, 120.0), [
        FrozenDict({"jb_delay_ms_mean": 400.0, "jb_lost": 3, "jb_applied": 100, "jb_recovered": 1}),
        FrozenDict({"jb_delay_ms_mean": 121.0, "tau": 0.09, "jb_lost": 5, "jb_applied": 130}),
        FrozenDict({"jb_delay_ms_mean": 121.0, "jb_lost": 5, "jb_applied": 160}),
    ]
    for k in range(90):
        now = 0.03 * k
        link = links[(k // 7) % 3]
        fresh = Health(cfg, 120.0)
        fresh._counts, fresh.loss_rate = cached._counts.copy(), cached.loss_rate
        w1 = cached.check(now, mocap_rate=100.0, mocap_seen=True, flying=True, link=link, drone_age=0.1)
        w2 = fresh.check(now, mocap_rate=100.0, mocap_seen=True, flying=True, link=link, drone_age=0.1)
        assert list(w1.items()) == list(w2.items())
        assert (cached.latency_ms, cached.drone_tau_ms, cached.loss_rate) == \
            (fresh.latency_ms, fresh.drone_tau_ms, fresh.loss_rate)


def test_make_command_is_the_command() -> None:
    from groundstation.station import _make_command

    for seq, t, phi, theta, z, fl, ep in ((1, 0.5, 0.1, -0.2, 1.0, CommandFlags.ARM, 0),
                                          (7, 0.0, 0.0, 0.0, None, CommandFlags.ESTOP, 42)):
        c = _make_command(seq, t, phi, theta, z, fl, (), ep)
        ref = Command(seq, t, phi, theta, z, fl, epoch=ep)
        assert type(c) is Command and c == ref and repr(c) == repr(ref) and hash(c) == hash(ref)


def _old_step_paths(mon: Any, p: Any, ok: Any) -> set[int]:
    """SeparationMonitor.step_paths before its first-axis prefilter (the reference)."""
    import numpy as np

    from groundstation.formation import _closest_on_affine

    n = p.shape[0]
    far = mon.min_separation + mon.hysteresis
    lo, hi = p.min(axis=1), p.max(axis=1)
    gap2 = np.zeros((n, n))
    for ax in range(p.shape[2]):
        lo_a, hi_a = lo[:, ax], hi[:, ax]
        gap = np.maximum(lo_a[None, :] - hi_a[:, None], lo_a[:, None] - hi_a[None, :])
        np.maximum(gap, 0.0, out=gap)
        gap2 += gap * gap
    near = gap2 < far * far
    near &= ok[:, None]
    near &= ok[None, :]
    iu, ju = np.nonzero(np.triu(near, k=1))
    d = np.full(len(iu), np.inf)
    if len(iu):
        rel = p[iu] - p[ju]
        seg, _ = _closest_on_affine(rel[:, :-1], rel[:, 1:])
        d = seg.min(axis=1)
    dist = {(int(a), int(b)): float(x) for a, b, x in zip(iu, ju, d, strict=True)}
    flagged = {pair for pair, x in dist.items() if x < mon.min_separation}
    for pair in mon._flagged:
        if ok[pair[0]] and ok[pair[1]] and dist.get(pair, math.inf) <= far:
            flagged.add(pair)
    mon._flagged = flagged
    return {k for pair in flagged for k in pair}


def test_separation_prefilter_is_the_full_box_test() -> None:
    """The guard's first-axis prefilter: the same flagged pairs as every box compared, on
    drones in a tight grid moving about (pairs flagged, held, released), NaN rows included."""
    import numpy as np

    from groundstation.formation import SeparationMonitor

    rng = np.random.default_rng(5)
    n, k = 40, 11
    base = np.column_stack([np.repeat(np.arange(8), 5) * 0.45, np.tile(np.arange(5), 8) * 0.45, np.ones(n)])
    new, old = SeparationMonitor(0.3), SeparationMonitor(0.3)
    for step in range(60):
        p0 = base + rng.normal(0.0, 0.12, (n, 3))
        paths = p0[:, None, :] + np.cumsum(rng.normal(0.0, 0.02, (n, k, 3)), axis=1)
        if step % 9 == 4:
            paths[rng.integers(n)] = np.nan
        ok = rng.random(n) > 0.05
        assert new.step_paths(paths, ok) == _old_step_paths(old, paths, ok)
        assert new.pairs == old.pairs
    assert old.pairs  # the case flags pairs at all


def test_at_derivatives_is_at_and_derivatives() -> None:
    from groundstation.references import Scenario

    sc = Scenario(((0.0, 0.0, 0.0, 1.0), (2.0, 1.0, -0.5, 1.2), (3.5, 1.0, 0.7, 0.9)), "minjerk")
    for sc_ in (sc, Scenario(sc.points, "linear"), Scenario(sc.points, "step"), Scenario.hold(1.0, 2.0, 1.0)):
        for t in [-1.0, 0.0, 1e-9, 0.3, 1.0, 2.0, 2.0 + 1e-12, 2.7, 3.5, 3.6, 10.0] + [0.013 * i for i in range(300)]:
            assert repr(sc_.at_derivatives(t)) == repr((sc_.at(t), sc_.derivatives(t)))
