"""Jitter buffer: constant delay tau within one inner tick under jitter, reordering,
duplication, 30 % loss and clock offset/drift; redundancy; late/held/duplicate handling."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from protocol_sim import phi_of, simulate, theta_of

from mambo.errors import ConfigError
from mambo.paper import T_s_i, T_s_o
from protocol.auth import quantize
from protocol.jitter_buffer import STATUSES, ClockEstimator, JitterBuffer
from protocol.link import LinkConfig
from protocol.messages import Command

WARMUP = 5.0  # s of ground time excluded: the floor of the delay must first be sampled


@pytest.mark.parametrize(
    ("n_tau", "drift", "offset"),
    [(4, 100e-6, 5.3), (8, -100e-6, -3.7), (8, 100e-6, 12345.6)],
)
def test_constant_delay_within_one_tick(n_tau, drift, offset):
    tau = n_tau * T_s_o
    cfg = LinkConfig(
        delay=tau / 2, jitter=tau / 2, loss=0.3, duplicate=0.05, reorder=0.1, reorder_gap=2
    )
    jb = JitterBuffer(tau)
    sends, arrived, applied, to_drone = simulate(
        jb, cfg, duration=60.0, drift=drift, offset=offset, history=2
    )
    errs = []
    for seq, (t, status, phi, theta) in applied.items():
        s = sends[seq]
        if s < WARMUP:
            continue
        errs.append(t - to_drone(s + tau))
        k = seq - 1000
        q = quantize(Command(seq, s, phi_of(k), theta_of(k)))
        assert (phi, theta) == (q.phi_r, q.theta_r), (seq, status)
    on_time = [q for q in arrived if sends[q] >= WARMUP and sends[q] < 60 - 1]
    assert on_time and all(q in applied for q in on_time)  # every on-time command applied
    assert jb.stats.late == 0
    lo, hi = min(errs), max(errs)
    print(f"\nn_tau={n_tau} drift={drift * 1e6:+.0f} ppm offset={offset} s: apply error in [{lo * 1e3:.3f}, {hi * 1e3:.3f}] ms, "
          f"skew est {jb.clock.skew * 1e6:+.2f} ppm, stats {jb.stats.as_dict()}")  # fmt: skip
    # nearest tick (+-T_s_i/2) plus estimation error; recovered ones may wait one tick
    assert -T_s_i <= lo and hi <= T_s_i
    assert jb.stats.recovered > 0 and jb.stats.duplicates > 0
    assert abs(jb.clock.skew - drift) < 20e-6


def test_known_delay_floor_is_subtracted():
    """A link with a 15 ms floor and a heavy-tailed (pareto) jitter of mean 30 ms; the known
    floor is given as d_min, so commands are applied tau after the *send* instant."""
    tau, floor = 0.12, 0.015
    cfg = LinkConfig(delay=floor, jitter=0.03, jitter_dist="pareto", loss=0.3, duplicate=0.05)
    worst = [0.0, 0.0]
    for seed, drift in ((1, 100e-6), (2, -100e-6)):
        jb = JitterBuffer(tau, d_min=floor)
        sends, arrived, applied, to_drone = simulate(jb, cfg, duration=40.0, drift=drift, seed=seed)
        errs = [
            t - to_drone(sends[q] + tau) for q, (t, *_) in applied.items() if sends[q] >= WARMUP
        ]
        worst = [min(worst[0], min(errs)), max(worst[1], max(errs))]
        on_time = [
            q for q in arrived if WARMUP <= sends[q] < 39 and arrived[q] <= to_drone(sends[q] + tau)
        ]
        assert all(q in applied for q in on_time)
        assert jb.stats.late > 0  # the pareto tail exceeds tau: those are dropped
    print(
        f"\nfloor {floor * 1e3:.0f} ms + pareto jitter: apply error in [{worst[0] * 1e3:.2f}, {worst[1] * 1e3:.2f}] ms"
    )
    assert -T_s_i <= worst[0] and worst[1] <= T_s_i


def _feed(jb, cmds_arrivals, t_end, t0=0.0):
    """Push (arrival, cmd) in time order while ticking every T_s_i; return tick log."""
    log = []
    ev = sorted(cmds_arrivals, key=lambda x: x[0])
    i, t = 0, t0
    while t <= t_end:
        while i < len(ev) and ev[i][0] <= t:
            jb.push(ev[i][0], ev[i][1])
            i += 1
        log.append((t, jb.current(t)))
        t += T_s_i
    return log


def _stream(n, history=0, drop=(), delay=0.010):
    out = []
    for k in range(n):
        if k in drop:
            continue
        hist = tuple((0.01 * (k - i), -0.01 * (k - i)) for i in range(1, history + 1) if k - i >= 0)
        out.append((k * T_s_o + delay, Command(k, k * T_s_o, 0.01 * k, -0.01 * k, 1.0, 0, hist)))
    return out


def test_redundancy_recovers_single_losses():
    drop = set(range(5, 200, 3))
    jb = JitterBuffer(0.06)
    log = _feed(jb, _stream(200, history=1, drop=drop), 200 * T_s_o + 0.2)
    rec = {sp.seq: sp for _, sp in log if sp.status == "recovered"}
    assert set(rec) == drop - {199}
    assert all(rec[k].phi_r == pytest.approx(0.01 * k) for k in rec)
    assert jb.stats.lost == 0
    assert all(sp.seq == 199 for _, sp in log if sp.status == "held")  # only after the stream ended
    # without redundancy every single loss is held and counted
    jb = JitterBuffer(0.06)
    log = _feed(jb, _stream(200, history=0, drop=drop), 200 * T_s_o + 0.2)
    assert not any(sp.status == "recovered" for _, sp in log)
    assert jb.stats.lost == len(drop - {199}) and jb.stats.held > 0
    held = [sp for _, sp in log if sp.status == "held"]
    assert all(sp.seq + 1 in drop or sp.seq == 199 for sp in held)


def test_late_packets_dropped_and_counted():
    tau = 0.06
    ev = _stream(50)
    ev[20] = (ev[20][0] + tau + 0.02, ev[20][1])  # 80 ms late w.r.t. the 10 ms floor
    jb = JitterBuffer(tau)
    log = _feed(jb, ev, 2.0)
    assert jb.stats.late == 1 and jb.stats.lost == 1
    assert 20 not in {sp.seq for _, sp in log}


def test_tau_zero_with_grace_applies_on_arrival():
    ev = []
    for k in range(300):
        extra = 0.015 * ((k * 7) % 5) / 4  # 0..15 ms above the floor
        ev.append((k * T_s_o + 0.003 + extra, Command(k, k * T_s_o, 0.001 * k, 0.0)))
    arrival = {c.seq: a for a, c in ev}
    jb = JitterBuffer(0.0, grace=0.020)
    log = _feed(jb, ev, 300 * T_s_o)
    first = {}
    for t, sp in log:
        first.setdefault(sp.seq, t)
    assert jb.stats.late == 0
    for k, t in first.items():
        if k >= 0:
            assert 0 <= t - arrival[k] < T_s_i + 1e-9
    jb = JitterBuffer(0.0, grace=0.005)
    _feed(jb, ev, 300 * T_s_o)
    assert jb.stats.late > 100


def test_duplicates_reorder_none_and_level():
    jb = JitterBuffer(0.09, on_missing="level")
    assert jb.current(0.0).status == "none"
    c0, c1, c2, c4 = (Command(k, k * T_s_o, 0.1, 0.2, 1.0) for k in (0, 1, 2, 4))
    jb.push(0.01, c0)
    jb.push(0.075, c2)  # reordered
    jb.push(0.076, c1)
    jb.push(0.077, c1)  # duplicate
    assert jb.stats.duplicates == 1
    sp = jb.current(0.10)
    assert (sp.seq, sp.status) == (0, "fresh") and sp.t_apply == pytest.approx(0.10)
    assert jb.current(0.13).seq == 1 and jb.current(0.16).seq == 2
    sp = jb.current(0.195)  # seq 3 missing, nothing later yet
    assert sp.status == "held" and (sp.phi_r, sp.theta_r) == (0.0, 0.0) and sp.z_r == 1.0
    jb.push(0.2, c4)
    assert jb.current(0.23).seq == 4 and jb.stats.lost == 1
    jb.push(0.24, c2)
    assert jb.stats.duplicates == 2


def test_rejects_inconsistent_time_and_bad_config():
    jb = JitterBuffer(0.06)
    jb.push(0.0, Command(10, 1.0, 0, 0))
    jb.push(0.03, Command(11, 50.0, 0, 0))  # t_send inconsistent with seq
    assert jb.stats.rejected == 1
    for kw in (
        {"tau": -1},
        {"tau": math.nan},
        {"tau": 0.1, "period": 0},
        {"tau": 0.1, "on_missing": "x"},
    ):
        with pytest.raises(ConfigError):
            JitterBuffer(**kw)


def test_clock_estimator_skew_under_heavy_jitter():
    import numpy as np

    rng = np.random.default_rng(4)
    ce = ClockEstimator()
    for k in range(3000):
        s = k * T_s_o
        ce.observe(s, 7.0 + (1 + 80e-6) * s + float(rng.exponential(0.05)))
    assert abs(ce.skew - 80e-6) < 10e-6
    s = 3000 * T_s_o
    assert abs((s + ce.offset(s)) - (7.0 + (1 + 80e-6) * s)) < 1e-3


def test_ground_restart_resyncs_after_consistent_new_stream():
    from protocol.auth import initial_seq

    jb = JitterBuffer(0.06)
    ev = _stream(100)
    # restart: seq continues from a wall-clock seq, send clock restarts at 0
    s0 = initial_seq(1.8e9)
    t_restart = 100 * T_s_o + 1.0
    ev += [
        (t_restart + k * T_s_o + 0.01, Command(s0 + k, k * T_s_o, 0.2, 0.0, 1.0))
        for k in range(100)
    ]
    log = _feed(jb, ev, t_restart + 100 * T_s_o + 0.2)
    assert jb.resyncs == 1 and jb.stats.rejected == jb.resync_after - 1
    applied = {sp.seq for _, sp in log if sp.status == "fresh"}
    assert set(range(100)) <= applied and all(
        s0 + k in applied for k in range(jb.resync_after - 1, 100)
    )


def test_ground_restart_whose_seq_and_send_clock_look_continuous_is_followed():
    """The blind spot of the seq / send-time check (seen in tests/station/test_faults.py): a
    restarted station whose seq (wall-clock based) and send clock (from its own start) happen
    to continue the old stream's relation within the check's 1 s tolerance. Its send clock
    started 6.4 s later, so the clock fitted on the old stream puts every new command 6.4 s in
    the past: all late, for the clock's whole 60 s window. Far-late packets count towards the
    same resync: after ``resync_after`` of them the buffer follows the new stream."""
    from protocol.jitter_buffer import RESYNC_LATE

    jb = JitterBuffer(0.12)
    ev = _stream(178)  # the old station: 5.3 s of commands, its send clock from 0
    # the new one starts 6.4 s after the old one (send clock 0 then) and sends its first
    # command 6.1 s after its own start; its seq continues the old stream's within 1 s
    dt0, idle = 6.4, 6.1
    rs, rk = 177 * T_s_o, 177  # the old stream's last command
    k0 = rk + round((idle - rs) / T_s_o) + 30  # 30 periods (0.9 s) off: still "consistent"
    t_first = dt0 + idle
    new = [(t_first + k * T_s_o + 0.01, Command(k0 + k, idle + k * T_s_o, 0.2, 0.0, 1.0))
           for k in range(100)]
    assert abs((idle - rs) - (k0 - rk) * T_s_o) <= 1.0  # inside the seq / send-time tolerance
    log = _feed(jb, ev + new, t_first + 100 * T_s_o + 0.3)
    assert jb.resyncs == 1 and jb.stats.rejected == 0
    assert jb.stats.late == jb.resync_after  # the far-late packets before the resync, no more
    assert RESYNC_LATE < dt0
    applied = {sp.seq for _, sp in log if sp.status == "fresh"}
    assert all(k0 + k in applied for k in range(jb.resync_after, 100))


@settings(max_examples=150, deadline=None)
@given(
    events=st.lists(
        st.tuples(st.integers(0, 60), st.floats(0.0, 0.5), st.integers(0, 2)),
        max_size=80,
    ),
    tau=st.sampled_from([0.0, 0.03, 0.12]),
    grace=st.sampled_from([0.0, 0.01]),
)
def test_random_arrivals_keep_invariants(events, tau, grace):
    """Any arrival pattern (loss, duplicates, reordering, late, garbage timing): no crash,
    the applied seq never goes back, every push is accounted for."""
    jb = JitterBuffer(tau, grace=grace)
    ev = []
    for k, extra, hist in events:
        h = tuple((0.01, 0.02) for _ in range(hist))
        ev.append((k * T_s_o + extra, Command(k, k * T_s_o, 0.001 * k, 0.0, None, 0, h)))
    log = _feed(jb, ev, 60 * T_s_o + 1.0)
    last = -1
    for _, sp in log:
        assert sp.status in STATUSES
        if sp.status in ("fresh", "recovered"):
            assert sp.seq >= last
            last = sp.seq
    s = jb.stats
    assert s.received == len(ev)
    assert s.applied + s.late + s.duplicates + s.rejected + jb.pending == s.received
