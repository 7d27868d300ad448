"""The link model's inlined send (``LinkModel._send_plain``, for configs without duplicates,
corruption, reordering, Gilbert-Elliott losses, correlated or Pareto jitter: the fleet's
Bluetooth link) equals its general path bit for bit: the same deliveries at the same times,
the same statistics and state, on every profile and random plain configs."""

from __future__ import annotations

import numpy as np
import pytest

from protocol.link import PROFILES, LinkConfig, LinkModel, _plain


def _trace(cfg: LinkConfig, fast: bool, seed: int) -> tuple[object, ...]:
    link = LinkModel(cfg, np.random.default_rng(seed))
    if not fast:
        link._fast = None  # the general path
    rng = np.random.default_rng(seed + 1)
    out: list[tuple[float, bytes]] = []
    t = 0.0
    for _ in range(3000):
        t += float(rng.exponential(0.01))
        link.send(t, bytes(rng.integers(0, 256, int(rng.integers(1, 80)), dtype=np.uint8)))
        out.extend(link.poll_timed(t + float(rng.uniform(0, 0.005))))
    out.extend(link.poll_timed(t + 100.0))
    return (out, repr(link.stats), link._t_last, link._z, link._order, sorted(link._inflight))


def _random_plain(rng: np.random.Generator) -> LinkConfig:
    return LinkConfig(delay=float(rng.uniform(0, 0.02)),
                      jitter=float(rng.choice([0.0, rng.uniform(0, 0.01)])),
                      jitter_dist=str(rng.choice(["uniform", "normal"])),
                      loss=float(rng.choice([0.0, rng.uniform(0, 0.3)])),
                      rate_bps=float(rng.choice([0.0, 64_000.0, 5_000.0])),
                      overhead_bytes=int(rng.integers(0, 80)), queue_limit=int(rng.integers(1, 30)))


@pytest.mark.parametrize("name", sorted(PROFILES))
def test_profiles(name: str) -> None:
    cfg = PROFILES[name]
    assert _trace(cfg, True, 3) == _trace(cfg, False, 3)


def test_random_plain_configs_take_the_fast_path_and_equal_the_general_one() -> None:
    rng = np.random.default_rng(11)
    for k in range(20):
        cfg = _random_plain(rng)
        assert _plain(cfg) and LinkModel(cfg, np.random.default_rng(0))._fast is cfg
        assert _trace(cfg, True, k) == _trace(cfg, False, k), cfg
    assert _plain(PROFILES["bluetooth"])
    assert not _plain(LinkConfig(reorder=0.1)) and not _plain(LinkConfig(jitter_dist="pareto"))
