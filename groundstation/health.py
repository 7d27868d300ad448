"""Link and loop health of the ground station (pure: numbers in, warnings out).

Warnings, per drone (like motion-capture ground stations give them):

``mocap_rate``     good mocap frames per second outside [mocap_rate_min, mocap_rate_max]
                   (checked once a frame has ever arrived or while flying)
``latency``        command delay reported by the drone's jitter buffer (``delay_ms_mean``
                   of the forwarded link statistics) above tau + latency_max_ms
``loss``           command loss rate over the window above loss_max: lost / (applied +
                   recovered + lost) from the differences of the drone's link counters
``tau``            the drone's constant delay differs from the station's tau = n_tau T_s^o
                   (either direction): the drone's ``tau`` (s) or ``tau_ms`` from the
                   link statistics when it reports one (tolerance 1 ms), else inferred
                   from its applied-delay statistics (``delay_ms_mean``; tolerance
                   ``tau_tolerance_ms``). The FSP is designed for the station's tau.
``drone_silent``   no drone telemetry for more than 1 s while flying
``late``           the outer tick woke later than late_max_ms (station-wide)

:class:`Health.check` returns the active warnings as ``{name: message}``;
:meth:`Health.due` says which of them to log now (at most one line per warning per
``warn_interval``) and which cleared.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping

from groundstation.config import HealthConfig
from protocol.messages import FrozenDict

_KEYS: dict[str, tuple[str, str, str]] = {}
"""A link counter's name -> the keys it may come under (itself, ``jb_``, ``jitter_``)."""
_isfinite = math.isfinite


def _link_num(link: Mapping[str, object], *names: str) -> float | None:
    get = link.get
    for n in names:
        ks = _KEYS.get(n)
        if ks is None:
            ks = _KEYS[n] = (n, f"jb_{n}", f"jitter_{n}")
        for k in ks:
            v = get(k)
            if v is None:
                continue
            t = type(v)
            if t is float or t is int:  # the common case (bool is neither)
                if _isfinite(v):  # type: ignore[arg-type]
                    return float(v)  # type: ignore[arg-type]
            elif isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v):
                return float(v)
    return None


class Health:
    """Health monitor of one drone (or, with drone_id="station", of the loop)."""

    __slots__ = (
        "cfg", "tau_ms", "active", "_last_log", "_counts", "loss_rate", "latency_ms", "_mocap_first",
        "drone_tau_ms", "_link_of", "_link_vals", "_link_w", "_link_tau", "_link_key",
    )

    def __init__(self, cfg: HealthConfig, tau_ms: float = 0.0) -> None:
        self.cfg = cfg
        self.tau_ms = tau_ms
        self.active: dict[str, str] = {}
        self._last_log: dict[str, float] = {}
        self._counts: deque[tuple[float, float, float]] = deque()
        self.loss_rate: float | None = None
        self.latency_ms: float | None = None
        self._mocap_first: float | None = None
        self.drone_tau_ms: float | None = None
        """The drone's tau (ms), reported or inferred, at the last check."""
        self._link_of: object = None
        """The read-only link mapping whose numbers ``_link_vals`` holds (a FrozenDict, which
        cannot change: the station keeps the drone's between two telemetry messages)."""
        self._link_vals: tuple[float | None, float | None, float | None, float | None, float] = (
            None, None, None, None, 0.0)
        self._link_w: dict[str, str] = {}
        """The latency and tau warnings of ``_link_of`` (as :meth:`check` made them)."""
        self._link_tau: float | None = None
        self._link_key: tuple[float, HealthConfig] | None = None
        """(tau_ms, cfg) when ``_link_w`` was made (either changed: made again)."""

    def check(
        self,
        now: float,
        *,
        mocap_rate: float | None = None,
        mocap_seen: bool = False,
        flying: bool = False,
        link: Mapping[str, object] | None = None,
        drone_age: float | None = None,
        late_ms: float | None = None,
    ) -> dict[str, str]:
        c = self.cfg
        w: dict[str, str] = {}
        if mocap_seen and self._mocap_first is None:
            self._mocap_first = now
        # the rate needs one full window of frames before it means anything
        settled = self._mocap_first is not None and now - self._mocap_first >= 1.0
        if mocap_rate is not None and ((mocap_seen and settled) or flying):
            if not (c.mocap_rate_min <= mocap_rate <= c.mocap_rate_max):
                w["mocap_rate"] = (
                    f"mocap rate {mocap_rate:.0f} Hz outside [{c.mocap_rate_min:g}, {c.mocap_rate_max:g}] Hz"
                )
        if link:
            if link is self._link_of and self._link_key == (self.tau_ms, c):
                # the same read-only link as at the previous check: its numbers and what they
                # say about latency and tau (a function of them, tau_ms and cfg) as then
                lat, tau_s, tau_ms, lost, ok = self._link_vals
                self.latency_ms = lat
                self.drone_tau_ms = self._link_tau
                if self._link_w:
                    w.update(self._link_w)
            else:
                lat = _link_num(link, "delay_ms_mean")
                tau_s = _link_num(link, "tau")
                tau_ms = _link_num(link, "tau_ms")
                lost = _link_num(link, "lost")
                ok = (_link_num(link, "applied") or 0.0) + (_link_num(link, "recovered") or 0.0)
                self.latency_ms = lat
                lw: dict[str, str] = {}
                if lat is not None and lat > self.tau_ms + c.latency_max_ms:
                    lw["latency"] = f"command delay {lat:.0f} ms > tau {self.tau_ms:.0f} ms + {c.latency_max_ms:g} ms"
                self._check_tau(tau_s, tau_ms, lat, lw)
                w.update(lw)
                if type(link) is FrozenDict:
                    self._link_of, self._link_vals = link, (lat, tau_s, tau_ms, lost, ok)
                    self._link_w, self._link_tau, self._link_key = lw, self.drone_tau_ms, (self.tau_ms, c)
            if lost is not None:
                q = self._counts
                q.append((now, lost, ok))
                while len(q) > 2 and q[1][0] <= now - c.window:
                    q.popleft()
                d_lost = q[-1][1] - q[0][1]
                d_ok = q[-1][2] - q[0][2]
                tot = d_lost + d_ok
                if tot > 0 and d_lost >= 0:
                    self.loss_rate = d_lost / tot
                    if self.loss_rate > c.loss_max:
                        w["loss"] = f"command loss {100 * self.loss_rate:.0f} % > {100 * c.loss_max:g} %"
        if flying and drone_age is not None and drone_age > 1.0:
            w["drone_silent"] = (
                "no drone telemetry" if math.isinf(drone_age) else f"no drone telemetry for {drone_age:.1f} s"
            )
        if late_ms is not None and late_ms > c.late_max_ms:
            w["late"] = f"tick {late_ms:.1f} ms late (> {c.late_max_ms:g} ms)"
        return w

    def _check_tau(self, tau_s: float | None, tau_ms: float | None, delay_ms: float | None,
                   w: dict[str, str]) -> None:
        """The drone's ``tau`` (s) and ``tau_ms`` from its link statistics, if it reports them."""
        if tau_s is not None:
            t, tol, how = 1e3 * tau_s, 1.0, "reported"
        elif tau_ms is not None:
            t, tol, how = tau_ms, 1.0, "reported"
        elif delay_ms is not None:
            t, tol, how = delay_ms, self.cfg.tau_tolerance_ms, "inferred from the applied delay"
        else:
            self.drone_tau_ms = None
            return
        self.drone_tau_ms = t
        if abs(t - self.tau_ms) > tol:
            w["tau"] = (
                f"drone tau {t:.0f} ms ({how}) != station tau {self.tau_ms:.0f} ms "
                f"(n_tau * T_s^o): the Smith predictor is designed for the station's"
            )

    def due(self, now: float, warnings: dict[str, str]) -> tuple[dict[str, str], list[str]]:
        """(warnings to log now, names of warnings that cleared since the last call)."""
        if not warnings and not self.active:  # the common case: nothing to say
            return {}, []
        out = {}
        for k, msg in warnings.items():
            last = self._last_log.get(k)
            if last is None or now - last >= self.cfg.warn_interval:
                out[k] = msg
                self._last_log[k] = now
        cleared = [k for k in self.active if k not in warnings]
        for k in cleared:
            self._last_log.pop(k, None)
        self.active = dict(warnings)
        return out, cleared
