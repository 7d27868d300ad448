"""Attack detection for one drone (pure step object: ``now`` in, alarms out; no I/O, no clock).

What it watches (docs/resilience.md):

* **mocap residual**: the unknown-input observer of :mod:`mambo.design.uio` (the
  predictor's nominal model through the delay, fed the commands really sent) predicts the
  next position; the innovation ``r = y - y_pred``, normalized by its design standard
  deviation ``sigma`` (``sqrt(C P C^T + R)``), enters

  - a **windowed chi-square** test: ``q = sum_{j<N} (nu_x^2 + nu_y^2)`` over the last N ticks,
    ~ chi^2(2N) under no attack; alarm ``q > chi2_threshold`` (bias steps, jumps, a second
    source);
  - a two-sided **CUSUM** per axis on nu: ``g = max(0, g + |nu| - k)``, alarm ``g > h``
    (slower drifts whose onset is visible);
* **frozen stream**: the same (x, y, z) at ``freeze_ticks`` consecutive ticks (sub-mm noise
  makes an exact repeat impossible while flying);
* **sequence**: a frame number that goes back or repeats with other values (two sources);
* **replay (physical watermark, Mo & Sinopoli)**: a secret zero-mean Gaussian signal e[k]
  (std ``watermark``) is added to phi_r, theta_r. Its expected signature in the innovation
  is ``s[k] = C (A xi[k-1] + B e[k-1-d])`` with ``xi[k] = (I - L C)(A xi[k-1] + B e[k-1-d])``
  (the part of the observer's prediction driven by e). A live measurement contains the
  response to e, so r is independent of s; a replayed one does not, so r contains -s. The
  test statistic over a window of M ticks is ``Z = -sum r s / (sigma sqrt(sum s^2))``,
  ~N(0, 1) without replay; alarm ``Z > z_threshold``;
* **command link**: the drone's telemetry (``cmd_delay_ms`` of the command in force, its
  jitter-buffer ``jb_late`` and codec ``codec_bad_mac`` counters): a delay above tau +
  ``delay_margin_ms`` or late commands climbing (a delay attack), bad MACs climbing (forgery).

An alarm latches until :meth:`reset` (a new take-off): the station's response
(``drones.<id>.on_attack``) is applied by :class:`groundstation.station.DroneStation`.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    import numpy as np

    from mambo.design.uio import UIODesign


@dataclass(frozen=True, slots=True)
class DetectorConfig:
    """Thresholds (designed in docs/resilience.md, false-alarm rate measured there)."""

    window: int = 4
    """N of the windowed chi-square (ticks)."""
    chi2_threshold: float = 400.0
    """chi^2(2N = 8) exceeds 60 with probability 1e-9 per check for Gaussian innovations of
    the design sigma; the measured innovations are not that: during the step responses of
    the paper scenario (saturated tilt, nonlinear plant) chi2 reaches 70 in calm air and
    ~280 with 1 m/s rms gusts, hence 400 (docs/resilience.md)."""
    cusum_k: float = 3.0
    cusum_h: float = 80.0
    """Measured CUSUM maxima on clean flights: ~40 (calm and 1 m/s rms gusts)."""
    freeze_ticks: int = 4
    wm_window: int = 100
    """M of the watermark test (ticks, 3 s)."""
    z_threshold: float = 5.0
    """One-sided N(0, 1): 2.9e-7 per check."""
    delay_margin_ms: float = 15.0
    late_max: int = 5
    """Late commands (jitter buffer) within ``link_window`` s: a delay attack."""
    mac_max: int = 5
    """Bad MACs within ``link_window`` s: forgery."""
    link_window: float = 2.0
    arm_ticks: int = 30
    """Ticks after a reset before the residual tests count (the observer settles)."""


@dataclass(frozen=True, slots=True)
class Alarm:
    """One detection."""

    t: float
    kind: str
    """``residual``, ``drift``, ``frozen``, ``sequence``, ``replay``, ``delay``, ``mac``."""
    statistic: float
    threshold: float
    detail: str


class _Chan:
    """One axis: the observer runtime plus the watermark-signature filter."""

    __slots__ = ("obs", "A", "B", "C2", "IL", "xi", "e_q", "e_i", "sigma", "g")

    def __init__(self, design: UIODesign) -> None:
        from mambo.design.uio import UIOChannel

        self.obs = UIOChannel(design)
        self.A = [[float(a) for a in row] for row in design.A]
        self.B = [float(b) for b in design.B]
        L = [float(x) for x in design.L]
        self.IL = [[(1.0 if i == j else 0.0) - (L[i] if j == 2 else 0.0) for j in range(5)] for i in range(5)]
        self.xi = [0.0] * 5
        self.e_q = [0.0] * (design.d + 1)
        self.e_i = 0
        self.sigma = design.sigma
        self.g = 0.0

    def signature(self) -> float:
        """Advance xi with the watermark that reaches the plant now; return s[k]."""
        e = self.e_q[self.e_i]
        A, B, xi = self.A, self.B, self.xi
        pr = [sum(A[i][j] * xi[j] for j in range(5)) + B[i] * e for i in range(5)]
        IL = self.IL
        self.xi = [sum(IL[i][j] * pr[j] for j in range(5)) for i in range(5)]
        return pr[2]

    def sent_watermark(self, e: float) -> None:
        self.e_q[self.e_i] = e
        self.e_i = (self.e_i + 1) % len(self.e_q)


class AttackDetector:
    """Residual, freeze, sequence, watermark and link tests for one drone (module docstring).

    Parameters
    ----------
    uio : (UIODesign, UIODesign)
        The (x, y) observer designs (:func:`groundstation.station.uio_designs`).
    rng : numpy.random.Generator
        Source of the secret watermark.
    tau_ms : float
        The delay the jitter buffer enforces (n_tau T_s^o), ms.
    watermark : float
        Watermark standard deviation (rad); 0 disables it and the replay test.
    config : DetectorConfig
    """

    def __init__(self, uio: tuple[UIODesign, UIODesign], rng: np.random.Generator, *, tau_ms: float,
                 watermark: float = 0.0, config: DetectorConfig | None = None) -> None:
        self.cfg = config or DetectorConfig()
        self._cx = _Chan(uio[0])
        self._cy = _Chan(uio[1])
        self.rng = rng
        self.tau_ms = float(tau_ms)
        self.wm = float(watermark)
        self.alarms: list[Alarm] = []
        """Every alarm since the last reset (the first of each kind)."""
        self.kinds: set[str] = set()
        self._q: deque[float] = deque(maxlen=self.cfg.window)
        self._wm: deque[tuple[float, float]] = deque(maxlen=self.cfg.wm_window)
        self._last_xyz: tuple[float, float, float] | None = None
        self._same = 0
        self._seq: int | None = None
        self._seq_xyz: tuple[float, float, float] | None = None
        self._link: deque[tuple[float, float, float]] = deque()
        self._delay_bad = 0
        self._ticks = 0
        self._tick_seq: int | None = None
        self.last_wm = (0.0, 0.0)
        self.chi2 = 0.0
        self.z = 0.0
        self.max_chi2 = 0.0
        self.max_z = -math.inf

    @property
    def attacked(self) -> bool:
        return bool(self.kinds)

    def reset(self, x: float, y: float) -> None:
        """A new flight from rest at (x, y): forget history and alarms."""
        self._cx.obs.reset(x)
        self._cy.obs.reset(y)
        for c in (self._cx, self._cy):
            c.xi = [0.0] * 5
            c.e_q = [0.0] * len(c.e_q)
            c.g = 0.0
        self.alarms = []
        self.kinds = set()
        self._q.clear()
        self._wm.clear()
        self._same = 0
        self._ticks = 0
        self._delay_bad = 0
        self._link.clear()

    def _raise(self, now: float, kind: str, stat: float, thr: float, detail: str) -> Alarm | None:
        if kind in self.kinds:
            return None
        a = Alarm(now, kind, stat, thr, detail)
        self.kinds.add(kind)
        self.alarms.append(a)
        return a

    # -- inputs -------------------------------------------------------------------------------

    def frame(self, now: float, seq: int, x: float, y: float, z: float) -> list[Alarm]:
        """A raw mocap frame as received (before the gate): the sequence test."""
        out: list[Alarm] = []
        xyz = (x, y, z)
        if self._seq is not None and self._ticks > self.cfg.arm_ticks:
            back = (seq - self._seq) & 0xFFFFFFFF
            if (back == 0 and xyz != self._seq_xyz) or back > 0x7FFFFFFF:
                a = self._raise(now, "sequence", float(seq), float(self._seq),
                                f"frame {seq} after frame {self._seq}: a second source?")
                if a:
                    out.append(a)
        self._seq, self._seq_xyz = seq, xyz
        return out

    def step(self, now: float, xyz: tuple[float, float, float] | None, flying: bool,
             seq: int | None = None) -> list[Alarm]:
        """One station tick with the newest raw frame's position and number (None: no frame
        yet). The observer always runs; the tests count only while ``flying``."""
        out: list[Alarm] = []
        cx, cy = self._cx, self._cy
        new = xyz is not None and seq != self._tick_seq
        self._tick_seq = seq
        rx = cx.obs.step(xyz[0], new) if xyz is not None else cx.obs.step(math.nan, False)
        ry = cy.obs.step(xyz[1], new) if xyz is not None else cy.obs.step(math.nan, False)
        sx, sy = cx.signature(), cy.signature()
        if not flying:
            self._ticks = 0
            self._same = 0
            return out
        if not new:  # no new frame this tick (a dropout): nothing to test
            return out
        assert xyz is not None
        self._ticks += 1
        cfg = self.cfg
        armed = self._ticks > cfg.arm_ticks
        # frozen stream: new frame numbers, the same pose
        if xyz == self._last_xyz:
            self._same += 1
            if self._same >= cfg.freeze_ticks and armed:
                a = self._raise(now, "frozen", float(self._same), float(cfg.freeze_ticks),
                                f"the same mocap position for {self._same} ticks")
                if a:
                    out.append(a)
        else:
            self._same = 0
        self._last_xyz = xyz
        if not (math.isfinite(rx) and math.isfinite(ry)):
            return out
        nx, ny = rx / cx.sigma, ry / cy.sigma
        self._q.append(nx * nx + ny * ny)
        q = sum(self._q)
        self.chi2 = q
        for c, nu in ((cx, nx), (cy, ny)):
            c.g = max(0.0, c.g + abs(nu) - cfg.cusum_k)
        if armed:
            self.max_chi2 = max(self.max_chi2, q)
            if q > cfg.chi2_threshold:
                a = self._raise(now, "residual", q, cfg.chi2_threshold,
                                f"mocap innovation chi2 {q:.0f} over {len(self._q)} ticks "
                                f"(r = {rx * 1e3:.1f}, {ry * 1e3:.1f} mm)")
                if a:
                    out.append(a)
            g = max(cx.g, cy.g)
            if g > cfg.cusum_h:
                a = self._raise(now, "drift", g, cfg.cusum_h, "mocap innovation CUSUM")
                if a:
                    out.append(a)
        if self.wm > 0.0:
            # -r s: positive mean under replay (r lacks the response to e)
            self._wm.append((-(rx * sx) / (cx.sigma * cx.sigma) - (ry * sy) / (cy.sigma * cy.sigma),
                             (sx * sx) / (cx.sigma * cx.sigma) + (sy * sy) / (cy.sigma * cy.sigma)))
            if len(self._wm) == cfg.wm_window and armed:
                num = sum(a for a, _ in self._wm)
                den = sum(b for _, b in self._wm)
                z = num / math.sqrt(den) if den > 0 else 0.0
                self.z = z
                self.max_z = max(self.max_z, z)
                if z > cfg.z_threshold:
                    a = self._raise(now, "replay", z, cfg.z_threshold,
                                    "the watermark's signature is missing from mocap (replay?)")
                    if a:
                        out.append(a)
        return out

    def watermark(self) -> tuple[float, float]:
        """The secret (phi, theta) watermark to add to this tick's command (0, 0 when off)."""
        if self.wm <= 0.0:
            return 0.0, 0.0
        e = self.rng.normal(0.0, self.wm, 2)
        return float(e[0]), float(e[1])

    def sent(self, phi_r: float, theta_r: float, wm: tuple[float, float] = (0.0, 0.0)) -> None:
        """The command really sent this tick (watermark included) and its watermark part."""
        self._cx.obs.sent(theta_r)
        self._cy.obs.sent(phi_r)
        self._cx.sent_watermark(wm[1])
        self._cy.sent_watermark(wm[0])

    def link(self, now: float, link: Mapping[str, Any], extra: Mapping[str, Any]) -> list[Alarm]:
        """The drone's telemetry (its link counters and the delay of the command in force)."""
        out: list[Alarm] = []
        cfg = self.cfg
        d = extra.get("cmd_delay_ms")
        if isinstance(d, (int, float)) and not isinstance(d, bool) and math.isfinite(d):
            if d > self.tau_ms + cfg.delay_margin_ms:
                self._delay_bad += 1
                if self._delay_bad >= 3:
                    a = self._raise(now, "delay", float(d), self.tau_ms + cfg.delay_margin_ms,
                                    f"commands take {d:.0f} ms to apply (tau {self.tau_ms:.0f} ms)")
                    if a:
                        out.append(a)
            else:
                self._delay_bad = 0
        late, mac = link.get("jb_late"), link.get("codec_bad_mac")
        if all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in (late, mac)):
            q = self._link
            q.append((now, float(late), float(mac)))  # type: ignore[arg-type]
            while len(q) > 2 and q[1][0] <= now - cfg.link_window:
                q.popleft()
            dl, dm = q[-1][1] - q[0][1], q[-1][2] - q[0][2]
            if dl >= cfg.late_max:
                a = self._raise(now, "delay", dl, float(cfg.late_max),
                                f"{int(dl)} commands arrived after their play-out time in {cfg.link_window:g} s "
                                "(delay pushed past tau)")
                if a:
                    out.append(a)
            if dm >= cfg.mac_max:
                a = self._raise(now, "mac", dm, float(cfg.mac_max),
                                f"{int(dm)} commands with a bad MAC in {cfg.link_window:g} s (forgery?)")
                if a:
                    out.append(a)
        return out
