"""Lossy link emulator with netem semantics (pure: ``now`` and bytes in, bytes out).

One :class:`LinkModel` emulates one direction of a link in *virtual* time: the caller
passes ``now`` (s) to :meth:`LinkModel.send` and :meth:`LinkModel.poll`; the model never
reads a clock, does no I/O, and draws every random number from the
``numpy.random.Generator`` it was given (same seed + same calls -> same output).
:mod:`protocol.relay` drives it in wall time between two zenoh key spaces.

Per packet, in netem's order (``net/sched/sch_netem.c``, ``netem_enqueue``):

1. duplication: with probability ``duplicate`` a second copy is also sent; the copy goes
   through steps 2-5 independently (netem re-enqueues the clone at the root qdisc);
2. loss: Bernoulli(``loss``) or Gilbert-Elliott with netem's ``gemodel p r 1-h 1-k``
   (state transition first, then the loss decision with the *previous* state's loss
   probability, exactly as ``loss_gilb_ell``);
3. tail drop when ``queue_limit`` packets are already in the link (netem's ``limit``, which
   counts delayed packets too);
4. corruption: with probability ``corrupt`` one random bit of the payload is flipped;
5. timing: with reordering (``reorder`` P, ``reorder_gap`` N, netem semantics: after a
   reordered packet the next N-1 packets are delayed normally, then each packet is sent
   immediately with probability P) the packet skips the delay; otherwise
   ``d = delay + jitter * X`` with X from ``jitter_dist`` and AR(1) correlation
   ``jitter_corr`` (Gaussian copula, the marginal distribution is exact), and with a rate
   limit ``t_deliver = max(now + d, T_last) + L/R`` with ``L = 8 (len + overhead_bytes)``
   bits and ``R = rate_bps`` (netem's rate: the last queued packet is the reference),
   ``T_last`` the previous ``t_deliver``.

Hot-path code uses plain floats; numpy is used only to draw blocks of random numbers.
"""

from __future__ import annotations

import dataclasses
import heapq
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mambo.errors import ConfigError

JITTER_DISTS = ("uniform", "normal", "pareto")
LOSS_MODELS = ("bernoulli", "gilbert")
PARETO_SHAPE = 3.0
"""Shape a of the Lomax (Pareto II) jitter: extra delay = jitter*(a-1)*((1-U)^(-1/a) - 1),
whose mean is ``jitter`` (heavy right tail, never below ``delay``)."""


@dataclass(frozen=True, slots=True)
class LinkConfig:
    """Parameters of one direction of an emulated link (netem vocabulary)."""

    delay: float = 0.0
    """Constant one-way delay (s)."""
    jitter: float = 0.0
    """Delay variation (s): uniform -> +-jitter, normal -> std dev, pareto -> mean extra."""
    jitter_dist: str = "uniform"
    """"uniform" | "normal" | "pareto"."""
    jitter_corr: float = 0.0
    """Correlation in [0, 1) of successive jitter draws (AR(1) on a Gaussian copula)."""
    loss: float = 0.0
    """Bernoulli loss probability in [0, 1] (loss_model "bernoulli")."""
    loss_model: str = "bernoulli"
    """"bernoulli" | "gilbert" (Gilbert-Elliott with ge_* below)."""
    ge_p: float = 0.0
    """Gilbert-Elliott P(good -> bad) per packet (netem gemodel p)."""
    ge_r: float = 1.0
    """Gilbert-Elliott P(bad -> good) per packet (netem r); mean bad burst = 1/r packets."""
    ge_1mh: float = 1.0
    """Loss probability in the bad state (netem 1-h)."""
    ge_1mk: float = 0.0
    """Loss probability in the good state (netem 1-k)."""
    duplicate: float = 0.0
    """Duplication probability in [0, 1]."""
    reorder: float = 0.0
    """Reordering probability P in [0, 1] (netem reorder)."""
    reorder_gap: int = 1
    """netem gap N >= 1: packets between reorder opportunities are N-1."""
    corrupt: float = 0.0
    """Probability of a single random bit flip in [0, 1]."""
    rate_bps: float = 0.0
    """Link rate (bit/s); 0 = unlimited."""
    overhead_bytes: int = 0
    """Per-packet overhead counted by the rate limit (bytes): headers below the payload."""
    queue_limit: int = 1000
    """Maximum packets in the link (queued + delayed), tail drop beyond (netem limit)."""

    def __post_init__(self) -> None:
        def prob(name: str) -> None:
            v = getattr(self, name)
            if type(v) not in (int, float) or not 0.0 <= v <= 1.0:
                raise ConfigError(name, f"must be a probability in [0, 1], got {v!r}")

        for name in ("loss", "ge_p", "ge_r", "ge_1mh", "ge_1mk", "duplicate", "reorder", "corrupt"):
            prob(name)
        for name in ("delay", "jitter", "rate_bps"):
            v = getattr(self, name)
            if type(v) not in (int, float) or not math.isfinite(v) or v < 0:
                raise ConfigError(name, f"must be a finite number >= 0, got {v!r}")
        if type(self.jitter_corr) not in (int, float) or not 0.0 <= self.jitter_corr < 1.0:
            raise ConfigError("jitter_corr", f"must be in [0, 1), got {self.jitter_corr!r}")
        if self.jitter_dist not in JITTER_DISTS:
            raise ConfigError(
                "jitter_dist", f"must be one of {JITTER_DISTS}, got {self.jitter_dist!r}"
            )
        if self.loss_model not in LOSS_MODELS:
            raise ConfigError(
                "loss_model", f"must be one of {LOSS_MODELS}, got {self.loss_model!r}"
            )
        if type(self.reorder_gap) is not int or self.reorder_gap < 1:
            raise ConfigError("reorder_gap", f"must be an int >= 1, got {self.reorder_gap!r}")
        if type(self.overhead_bytes) is not int or self.overhead_bytes < 0:
            raise ConfigError("overhead_bytes", f"must be an int >= 0, got {self.overhead_bytes!r}")
        if type(self.queue_limit) is not int or self.queue_limit < 1:
            raise ConfigError("queue_limit", f"must be an int >= 1, got {self.queue_limit!r}")

    # -- construction ----------------------------------------------------------------------
    @classmethod
    def profile(cls, name: str) -> LinkConfig:
        """A named profile: "ideal", "wifi", "bluetooth" (sources in docs/protocol.md)."""
        try:
            return PROFILES[name]
        except KeyError:
            raise ConfigError(
                "profile", f"unknown link profile {name!r}; known: {sorted(PROFILES)}"
            ) from None

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> LinkConfig:
        """From a config mapping; an optional "profile" key selects the base profile that the
        other keys override. Unknown keys raise ConfigError naming them."""
        if not isinstance(d, Mapping):
            raise ConfigError("link", f"expected a mapping, got {type(d).__name__}")
        d = dict(d)
        base = cls.profile(d.pop("profile")) if "profile" in d else cls()
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise ConfigError(
                "link." + unknown[0], f"unknown link config key(s): {', '.join(unknown)}"
            )
        return dataclasses.replace(base, **d)

    def replace(self, **kw: Any) -> LinkConfig:
        return dataclasses.replace(self, **kw)

    @property
    def loss_rate(self) -> float:
        """Long-run loss probability implied by the loss model (ignores queue drops)."""
        if self.loss_model == "bernoulli":
            return self.loss
        if self.ge_p + self.ge_r == 0:
            return self.ge_1mk
        pb = self.ge_p / (self.ge_p + self.ge_r)
        return pb * self.ge_1mh + (1 - pb) * self.ge_1mk


PROFILES: dict[str, LinkConfig] = {
    "ideal": LinkConfig(),
    # Wi-Fi (802.11n, uncongested LAN): ~1-3 ms one-way latency, sub-ms jitter, rare loss.
    "wifi": LinkConfig(
        delay=0.002,
        jitter=0.001,
        jitter_dist="normal",
        loss=0.001,
        rate_bps=20e6,
        overhead_bytes=60,
    ),
    # Bluetooth link of the Mambo (paper Sec. II-A; parameters and sources in docs/protocol.md):
    # application-level throughput of tens of kbit/s, per-packet overhead of zenoh + UDP/IP +
    # BNEP/L2CAP headers, a short radio queue, a few ms of scheduling delay and residual loss.
    "bluetooth": LinkConfig(
        delay=0.008,
        jitter=0.004,
        jitter_dist="uniform",
        loss=0.005,
        rate_bps=64_000.0,
        overhead_bytes=60,
        queue_limit=20,
    ),
}


@dataclass(slots=True)
class LinkStats:
    """Counters of one LinkModel (mutable, owned by the model)."""

    sent: int = 0
    """Packets offered to the link (send calls)."""
    delivered: int = 0
    """Packets returned by poll (duplicates included)."""
    duplicated: int = 0
    """Extra copies created."""
    reordered: int = 0
    """Packets sent immediately by the reorder rule."""
    corrupted: int = 0
    """Packets with one bit flipped."""
    bytes_sent: int = 0
    """Payload bytes offered."""
    queue_peak: int = 0
    """Largest number of packets simultaneously in the link."""
    dropped: dict[str, int] = field(default_factory=lambda: {"loss": 0, "queue": 0})
    """Drops by reason: "loss" (loss model), "queue" (tail drop at queue_limit)."""

    def as_dict(self) -> dict[str, int]:
        d = {
            k: getattr(self, k)
            for k in (
                "sent",
                "delivered",
                "duplicated",
                "reordered",
                "corrupted",
                "bytes_sent",
                "queue_peak",
            )
        }
        d.update({f"drop_{k}": v for k, v in self.dropped.items()})
        return d


class _Draws:
    """Blocks of uniforms / standard normals from a numpy Generator, served as floats."""

    __slots__ = ("_rng", "_u", "_n", "_block")

    def __init__(self, rng: np.random.Generator, block: int = 4096) -> None:
        if not isinstance(rng, np.random.Generator):
            raise ConfigError("rng", "must be a numpy.random.Generator")
        self._rng, self._block = rng, block
        self._u: list[float] = []
        self._n: list[float] = []

    def u(self) -> float:
        if not self._u:
            self._u = self._rng.random(self._block).tolist()
            self._u.reverse()
        return self._u.pop()

    def n(self) -> float:
        if not self._n:
            self._n = self._rng.standard_normal(self._block).tolist()
            self._n.reverse()
        return self._n.pop()


_SQRT_HALF = math.sqrt(0.5)


class LinkModel:
    """One direction of an emulated link, in virtual time (see module docstring)."""

    def __init__(self, config: LinkConfig, rng: np.random.Generator) -> None:
        if not isinstance(config, LinkConfig):
            raise ConfigError("config", "must be a LinkConfig")
        self.config = config
        self._d = _Draws(rng)
        self._heap: list[tuple[float, int, bytes]] = []  # (t_deliver, order, payload)
        self._inflight: list[float] = []  # delivery times of packets in the link (min-heap)
        self._order = 0
        self._t_last = -math.inf
        self._ge_bad = False
        self._z = 0.0  # AR(1) state of the jitter copula
        self._z_init = False
        self._reorder_counter = 0
        self.stats = LinkStats()

    # -- per-packet decisions ------------------------------------------------------------
    def _lost(self) -> bool:
        c = self.config
        if c.loss_model == "bernoulli":
            return c.loss > 0.0 and self._d.u() < c.loss
        if not self._ge_bad:
            if self._d.u() < c.ge_p:
                self._ge_bad = True
            return c.ge_1mk > 0.0 and self._d.u() < c.ge_1mk
        if self._d.u() < c.ge_r:
            self._ge_bad = False
        return c.ge_1mh > 0.0 and self._d.u() < c.ge_1mh

    def _delay(self) -> float:
        c = self.config
        if c.jitter == 0.0:
            return c.delay
        e = self._d.n()
        rho = c.jitter_corr
        if rho > 0.0 and self._z_init:
            self._z = rho * self._z + math.sqrt(1.0 - rho * rho) * e
        else:
            self._z, self._z_init = e, True
        z = self._z
        if c.jitter_dist == "normal":
            d = c.delay + c.jitter * z
        else:
            u = 0.5 * (1.0 + math.erf(z * _SQRT_HALF))
            if c.jitter_dist == "uniform":
                d = c.delay + c.jitter * (2.0 * u - 1.0)
            else:  # pareto (Lomax), mean extra delay = jitter
                u = min(u, 1.0 - 1e-12)
                a = PARETO_SHAPE
                d = c.delay + c.jitter * (a - 1.0) * ((1.0 - u) ** (-1.0 / a) - 1.0)
        return d if d > 0.0 else 0.0

    def _enqueue(self, now: float, payload: bytes) -> None:
        c, st = self.config, self.stats
        if self._lost():
            st.dropped["loss"] += 1
            return
        infl = self._inflight
        while infl and infl[0] <= now:
            heapq.heappop(infl)
        if len(infl) >= c.queue_limit:
            st.dropped["queue"] += 1
            return
        if c.corrupt > 0.0 and payload and self._d.u() < c.corrupt:
            bit = min(int(self._d.u() * len(payload) * 8), len(payload) * 8 - 1)
            b = bytearray(payload)
            b[bit >> 3] ^= 1 << (bit & 7)
            payload = bytes(b)
            st.corrupted += 1
        tx = (len(payload) + c.overhead_bytes) * 8.0 / c.rate_bps if c.rate_bps > 0.0 else 0.0
        reorder = False
        if c.reorder > 0.0:
            if self._reorder_counter < c.reorder_gap - 1 or self._d.u() >= c.reorder:
                self._reorder_counter += 1
            else:
                self._reorder_counter = 0
                reorder = True
        if reorder:
            t = now + tx
            st.reordered += 1
        else:
            t = now + self._delay()
            if c.rate_bps > 0.0:
                if self._t_last > t:
                    t = self._t_last
                t += tx
                self._t_last = t
        heapq.heappush(infl, t)
        if len(infl) > st.queue_peak:
            st.queue_peak = len(infl)
        self._order += 1
        heapq.heappush(self._heap, (t, self._order, payload))

    # -- public API ------------------------------------------------------------------------
    def send(self, now: float, payload: bytes) -> None:
        """Offer ``payload`` to the link at time ``now`` (s)."""
        st = self.stats
        st.sent += 1
        st.bytes_sent += len(payload)
        dup = self.config.duplicate > 0.0 and self._d.u() < self.config.duplicate
        self._enqueue(now, bytes(payload))
        if dup:
            st.duplicated += 1
            self._enqueue(now, bytes(payload))

    def poll(self, now: float) -> list[bytes]:
        """Payloads whose delivery time is <= now, in delivery order."""
        out = []
        h = self._heap
        while h and h[0][0] <= now:
            out.append(heapq.heappop(h)[2])
        self.stats.delivered += len(out)
        return out

    def poll_timed(self, now: float) -> list[tuple[float, bytes]]:
        """Like poll, with each payload's exact delivery time (s)."""
        out = []
        h = self._heap
        while h and h[0][0] <= now:
            t, _, p = heapq.heappop(h)
            out.append((t, p))
        self.stats.delivered += len(out)
        return out

    def next_due(self) -> float | None:
        """Delivery time (s) of the next packet, or None if the link is empty."""
        return self._heap[0][0] if self._heap else None

    def __len__(self) -> int:
        return len(self._heap)


def overload_experiment(
    config: LinkConfig, payload_bytes: int, period: float, duration: float, rng: np.random.Generator
) -> dict[str, float]:
    """Offer ``payload_bytes`` every ``period`` s for ``duration`` s through a fresh link (in
    virtual time) and measure delivery: loss fraction and one-way delay statistics (s).
    Delays are of distinct packets (duplicates ignored). Offline analysis: uses numpy."""
    link = LinkModel(config, rng)
    n = int(round(duration / period))
    sent_at: dict[int, float] = {}
    delays: list[float] = []
    for k in range(n):
        now = k * period
        payload = k.to_bytes(4, "big") + bytes(max(0, payload_bytes - 4))
        sent_at[k] = now
        link.send(now, payload)
        for t, p in link.poll_timed(now):
            s = int.from_bytes(p[:4], "big")
            if s in sent_at:
                delays.append(t - sent_at.pop(s))
    for t, p in link.poll_timed(math.inf):
        s = int.from_bytes(p[:4], "big")
        if s in sent_at:
            delays.append(t - sent_at.pop(s))
    d = np.asarray(delays) if delays else np.asarray([math.nan])
    offered = (payload_bytes + config.overhead_bytes) * 8.0 / period
    return {
        "payload_bytes": float(payload_bytes),
        "period_s": period,
        "offered_bps": offered,
        "packets": float(n),
        "loss": 1.0 - len(delays) / n,
        "delay_mean": float(np.mean(d)),
        "delay_p50": float(np.quantile(d, 0.5)),
        "delay_p95": float(np.quantile(d, 0.95)),
        "delay_max": float(np.max(d)),
        "drop_queue": float(link.stats.dropped["queue"]),
        "drop_loss": float(link.stats.dropped["loss"]),
    }
