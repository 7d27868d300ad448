"""Link model: statistics over >= 100 000 packets match the configuration; determinism;
config validation; the Bluetooth overload result of the paper (Sec. II-A)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats as sps

from mambo.errors import ConfigError
from mambo.paper import T_s_i, T_s_o
from protocol.auth import CommandCodec
from protocol.link import PARETO_SHAPE, LinkConfig, LinkModel, overload_experiment
from protocol.messages import Command

N = 120_000
PERIOD = 0.001


def run(cfg: LinkConfig, n: int = N, seed: int = 1, size: int = 20, period: float = PERIOD):
    """Send n numbered packets; return (link, arrivals [(t, seq, payload)], sent_at)."""
    link = LinkModel(cfg, np.random.default_rng(seed))
    pad = bytes(max(0, size - 4))
    for k in range(n):
        link.send(k * period, k.to_bytes(4, "big") + pad)
    arr = [(t, int.from_bytes(p[:4], "big"), p) for t, p in link.poll_timed(math.inf)]
    return link, arr


def test_bernoulli_loss_rate():
    link, arr = run(LinkConfig(loss=0.1, delay=0.01))
    got = {s for _, s, _ in arr}
    assert abs((1 - len(got) / N) - 0.1) < 0.005
    assert link.stats.dropped["loss"] == N - len(got)
    assert link.stats.delivered == len(arr)


def test_gilbert_elliott_loss_and_burst_length():
    p, r = 0.02, 0.25
    cfg = LinkConfig(loss_model="gilbert", ge_p=p, ge_r=r, ge_1mh=1.0, ge_1mk=0.0)
    link, arr = run(cfg, n=200_000)
    received = np.zeros(200_000, dtype=bool)
    received[[s for _, s, _ in arr]] = True
    loss = 1 - received.mean()
    assert abs(loss - cfg.loss_rate) < 0.005, (loss, cfg.loss_rate)
    lost = ~received
    starts = np.flatnonzero(lost[1:] & ~lost[:-1]) + 1
    ends = np.flatnonzero(~lost[1:] & lost[:-1]) + 1
    if lost[0]:
        starts = np.r_[0, starts]
    if lost[-1]:
        ends = np.r_[ends, len(lost)]
    mean_burst = float(np.mean(ends - starts))
    assert abs(mean_burst - 1 / r) / (1 / r) < 0.10, mean_burst
    print(
        f"\nGilbert-Elliott p={p} r={r}: loss {loss:.4f} (expected {cfg.loss_rate:.4f}), mean burst {mean_burst:.2f} (expected {1 / r:.2f})"
    )


def test_gilbert_elliott_partial_loss_states():
    cfg = LinkConfig(loss_model="gilbert", ge_p=0.05, ge_r=0.2, ge_1mh=0.7, ge_1mk=0.02)
    _, arr = run(cfg)
    loss = 1 - len({s for _, s, _ in arr}) / N
    assert abs(loss - cfg.loss_rate) < 0.005, (loss, cfg.loss_rate)


@pytest.mark.parametrize("dist", ["uniform", "normal", "pareto"])
def test_delay_quantiles(dist):
    d0, j = 0.05, 0.01
    _, arr = run(LinkConfig(delay=d0, jitter=j, jitter_dist=dist))
    delays = np.array([t - s * PERIOD for t, s, _ in arr])
    qs = np.array([0.05, 0.25, 0.5, 0.75, 0.95])
    if dist == "uniform":
        expect = d0 - j + 2 * j * qs
    elif dist == "normal":
        expect = d0 + j * sps.norm.ppf(qs)
    else:
        a = PARETO_SHAPE
        expect = d0 + j * (a - 1) * ((1 - qs) ** (-1 / a) - 1)
        assert abs(delays.mean() - (d0 + j)) < 0.05 * j
    got = np.quantile(delays, qs)
    assert np.all(np.abs(got - expect) < 0.03 * j + 1e-5), (got, expect)


def test_jitter_correlation():
    _, arr = run(LinkConfig(delay=0.05, jitter=0.01, jitter_dist="normal", jitter_corr=0.8))
    arr.sort(key=lambda x: x[1])
    d = np.array([t - s * PERIOD for t, s, _ in arr])
    rho = np.corrcoef(d[:-1], d[1:])[0, 1]
    assert abs(rho - 0.8) < 0.02
    assert abs(d.std() - 0.01) < 0.001  # marginal preserved


@pytest.mark.parametrize("gap", [1, 3])
def test_reorder_gap_semantics(gap):
    P = 0.1
    link, arr = run(LinkConfig(delay=0.05, reorder=P, reorder_gap=gap))
    t_arr = np.empty(N)
    for t, s, _ in arr:
        t_arr[s] = t
    # a packet is reordered when it arrives before some packet sent earlier
    prev_max = np.maximum.accumulate(t_arr)[:-1]
    overtaking = int(np.sum(t_arr[1:] < prev_max))
    expect = P / (1 + (gap - 1) * P)  # one reordered packet per cycle of (gap-1) + 1/P
    assert overtaking == link.stats.reordered
    assert abs(overtaking / N - expect) < 0.005, (overtaking / N, expect)


def test_duplicate_and_corrupt_rates():
    link, arr = run(LinkConfig(delay=0.01, duplicate=0.05, corrupt=0.02), size=32)
    assert abs(link.stats.duplicated / N - 0.05) < 0.005
    assert len(arr) == N + link.stats.duplicated
    ref = bytes(28)
    flipped = 0
    for _, _, p in arr:
        body = p[4:]
        if body != ref:
            assert sum(bin(b).count("1") for b in body) == 1
            flipped += 1
    # corruption may also hit the 4-byte header; count all single-bit corruptions via stats
    assert abs(link.stats.corrupted / len(arr) - 0.02) < 0.004
    assert flipped <= link.stats.corrupted


def test_rate_limit_queue_and_tail_drop():
    # 1000 B every 1 ms = 8 Mbit/s offered into 1 Mbit/s: 7/8 tail-dropped, delay grows to limit*L/R
    cfg = LinkConfig(rate_bps=1e6, overhead_bytes=0, queue_limit=50)
    link, arr = run(cfg, n=20_000, size=1000)
    delivered = len({s for _, s, _ in arr})
    assert abs(delivered / 20_000 - 1 / 8) < 0.01
    assert link.stats.dropped["queue"] == 20_000 - delivered
    delays = [t - s * PERIOD for t, s, _ in arr]
    assert max(delays) == pytest.approx(50 * 8e-3, rel=0.05)
    # under the rate: no drop, delay = L/R
    link, arr = run(cfg, n=10_000, size=100)
    assert link.stats.dropped["queue"] == 0
    assert max(t - s * PERIOD for t, s, _ in arr) == pytest.approx(800 / 1e6)


def test_same_seed_same_sequence():
    cfg = LinkConfig.profile("bluetooth").replace(
        duplicate=0.01, reorder=0.02, corrupt=0.01, jitter_corr=0.3
    )
    a = run(cfg, n=20_000, seed=7)[1]
    b = run(cfg, n=20_000, seed=7)[1]
    c = run(cfg, n=20_000, seed=8)[1]
    assert a == b
    assert a != c


def test_config_validation_and_profiles():
    assert LinkConfig.profile("ideal") == LinkConfig()
    assert LinkConfig.from_dict({"profile": "bluetooth", "loss": 0.2}).loss == 0.2
    with pytest.raises(ConfigError, match="bogus"):
        LinkConfig.from_dict({"delay": 0.1, "bogus": 1})
    with pytest.raises(ConfigError):
        LinkConfig.profile("carrier-pigeon")
    for bad in (
        {"loss": True},
        {"loss": 1.5},
        {"delay": -1},
        {"jitter_dist": "cauchy"},
        {"reorder_gap": 0},
        {"jitter_corr": 1.0},
        {"queue_limit": 0},
    ):
        with pytest.raises(ConfigError):
            LinkConfig.from_dict(bad)


def test_poll_order_and_next_due():
    link = LinkModel(LinkConfig(delay=0.1, jitter=0.05), np.random.default_rng(3))
    for k in range(100):
        link.send(k * 0.001, bytes([k]))
    last = -1.0
    while (t := link.next_due()) is not None:
        assert t >= last
        out = link.poll(t)
        assert out
        last = t
    assert link.poll(1e9) == []


def test_bluetooth_overload_figure():
    """Paper Sec. II-A: large packets every 5 ms -> delays of hundreds of ms, > 50 % loss;
    compact packets every 30 ms -> small delay, little loss."""
    bt = LinkConfig.profile("bluetooth")
    codec = CommandCodec("d1", b"k" * 32, history=2)
    for k in range(3):  # the third packet carries two redundant commands
        pkt = codec.encode(Command(10**6 + k, 1000.0 + k * T_s_o, 0.5, -0.5, 1.0))
    cmd_bytes = len(pkt)
    cases = [(200, T_s_i, "large, every 5 ms"), (100, T_s_i, "medium, every 5 ms"), (cmd_bytes, T_s_i, "command, every 5 ms"),
             (cmd_bytes, T_s_o, "command, every 30 ms")]  # fmt: skip
    print(
        f"\nBluetooth profile: rate {bt.rate_bps / 1e3:.0f} kbit/s, overhead {bt.overhead_bytes} B/packet, queue {bt.queue_limit} packets"
    )
    print(
        f"  {'case':24s} {'payload':>7s} {'offered':>9s} {'loss':>7s} {'p50 delay':>10s} {'p95 delay':>10s}"
    )
    res = {}
    for size, period, name in cases:
        r = overload_experiment(bt, size, period, 60.0, np.random.default_rng(5))
        res[name] = r
        print(
            f"  {name:24s} {size:5d} B {r['offered_bps'] / 1e3:6.0f} kb/s {100 * r['loss']:6.1f}% {1e3 * r['delay_p50']:7.1f} ms {1e3 * r['delay_p95']:7.1f} ms"
        )
    large, small = res["large, every 5 ms"], res["command, every 30 ms"]
    assert large["loss"] > 0.5 and large["delay_p50"] > 0.2
    assert res["medium, every 5 ms"]["loss"] > 0.5 and res["medium, every 5 ms"]["delay_p50"] > 0.2
    assert small["loss"] < 0.02 and small["delay_p95"] < 0.04


def test_corrupted_commands_are_rejected_by_the_mac():
    link = LinkModel(LinkConfig(delay=0.01, corrupt=0.05, duplicate=0.02), np.random.default_rng(9))
    enc, dec = CommandCodec("d1", b"k" * 32, history=1), CommandCodec("d1", b"k" * 32)
    for k in range(20_000):
        link.send(k * T_s_o, enc.encode(Command(k, k * T_s_o, 0.1, -0.1, 1.0)))
    accepted = 0
    for p in link.poll(math.inf):
        try:
            dec.decode(p)
            accepted += 1
        except Exception as e:  # only the protocol's own errors may escape
            assert type(e).__name__ in ("AuthError", "ProtocolError")
    s = dec.stats
    assert s.bad_mac + s.malformed == link.stats.corrupted  # every flipped bit is caught
    assert s.replayed <= link.stats.duplicated  # intact duplicates are rejected as replays
    assert 20_000 - link.stats.corrupted <= accepted <= 20_000
    assert accepted + s.bad_mac + s.malformed + s.replayed == link.stats.delivered
