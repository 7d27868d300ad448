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
  (std ``watermark``) is added to phi_r, theta_r. The test looks for its signature in the
  *attitude* of the mocap frames (the tracked body's quaternion), where the inner loop makes
  it appear within a few ticks (in the position it is double-integrated and buried under
  the loop's own motion: docs/resilience.md). Per axis, the measured angle follows an ARX
  model of the closed attitude loop (identified from clean flights, ``wm_arx_x/y``)::

      ang[k] = sum_i a_i ang[k-i] + sum_j b_j u[k-1-d-j] + c + n[k]       (n ~ white)

  With u = u_c + e (the controller's part and the watermark),
  ``r[k] = ang[k] - sum a_i ang[k-i] - sum b_j u_c[k-1-d-j] - c`` equals the signature
  ``s[k] = sum b_j e[k-1-d-j]`` plus white noise on a live stream, and contains no e at all
  on a replayed one. Over the last M ticks (both axes, r and s about their per-axis window
  means: the attitude trim is not in the ARX constant)
  ``Z = sum r s / sqrt(sum s^2 * mean (r - s)^2)`` is ~N(sqrt(sum s^2 / var n), 1) live and
  ~N(0, 1) under replay: alarm ``Z < wm_z_min`` (the signature is missing);
* **optical flow** (independent of mocap): the drone's own velocity estimate (telemetry
  ``vx_est, vy_est``) against the observer's mocap velocity, 1-s means; a CUSUM on
  ``|dv| - flow_k`` catches a slow bias ramp, which the mocap innovations cannot see (a
  ramp of mocap looks like a steady wind to any model of the position loop);
* **command link**: the drone's telemetry (``cmd_delay_ms`` of the command in force, its
  jitter-buffer ``jb_late`` and codec ``codec_bad_mac`` counters): a delay above tau +
  ``delay_margin_ms`` or late commands climbing (a delay attack), bad MACs climbing
  (forgery); and the **age** of the command in force on the station's own clock,
  ``now - cmd_t_send`` at the receipt of the telemetry: its minimum over ``age_window``
  exceeds tau + ``age_margin_ms`` when the uplink is delayed beyond tau (the drone's clock
  estimator absorbs a constant extra delay as a clock offset and then reports tau).

**Frame age**: the station samples the newest mocap frame at its tick, so the frame's age
varies from tick to tick (120 Hz frames at a 33.3 Hz tick: 0-8 ms, and 8 ms more after a
lost frame); at 1 m/s that is millimetres of apparent position error, several innovation
sigmas, and it was the source of every false alarm of the residual test on clean flights
(docs/resilience.md). The detector notes the receipt time of every raw frame
(:meth:`AttackDetector.frame`, on the station clock) and, per tick, corrects the measured
position to the mean age: ``y_c = y + v_hat (a - a_bar)`` with ``a = now - t_receipt``,
``a_bar`` its running mean (``age_avg_ticks``) and ``v_hat`` the observer's velocity.

After a tick without a fresh frame (a dropout: the station sends level commands and the
drone holds on its own estimate, so the model's input is unknown) the residual, CUSUM and
watermark tests pause for ``gap_rearm`` fresh ticks.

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


ARX_X = (0.18299, 0.19554, 0.16566, 0.2015, 0.00343, 0.04986, 0.07386, 0.06823, 0.0415, 0.01634, 0.0003)
"""theta_r -> mocap pitch ARX (a_1..a_4, b_0..b_5, c) of the nominal drone at n_tau = 4:
least squares on a clean 118-s flight (seed 202, calm, watermark 4 mrad); residual 2.2 mrad,
white (lag-1 autocorrelation -0.03), the same in 0.25 and 1 m/s rms gusts."""
ARX_Y = (0.38305, 0.23916, 0.17159, 0.04112, 0.00835, 0.04887, 0.06796, 0.04006, 0.01524, -0.0125, -0.00086)
"""phi_r -> mocap roll ARX (same flight): residual 2.5 mrad."""


@dataclass(frozen=True, slots=True)
class DetectorConfig:
    """Thresholds, designed from the measured distributions of clean flights
    (docs/resilience.md, section 2: calibration seeds, then measured on other seeds)."""

    window: int = 4
    """N of the windowed chi-square (ticks)."""
    chi2_threshold: float = 400.0
    """On the chi-square of the normalized innovations over N ticks (docs/resilience.md)."""
    cusum_k: float = 3.0
    cusum_h: float = math.inf
    """CUSUM on |nu| - k per axis: off by default (its statistic is still computed). Its
    tail on clean flights is heavy (max 246 in 24 calibration flights, from the scenario's
    saturated steps): any finite threshold that catches what the chi-square misses costs
    more than the false-alarm budget; slow drifts go to the optical-flow test."""
    freeze_ticks: int = 4
    gap_rearm: int = 15
    """Fresh ticks after a dropout before the residual tests count again."""
    wm_window: int = 100
    """M of the watermark test (ticks, 3 s)."""
    wm_z_min: float = 2.0
    """Alarm when the watermark statistic Z falls below this (its live mean is
    sqrt(sum s^2 / var n), ~6-8 at 15 mrad)."""
    wm_arx_x: tuple[float, ...] = ARX_X
    wm_arx_y: tuple[float, ...] = ARX_Y
    flow_window: float = 2.0
    """Averaging window (s) of the optical-flow check."""
    flow_k: float = 0.01
    """Drift of the signed CUSUMs (m/s per window, per axis): half the 2 cm/s ramp to catch;
    the hover difference of 2-s means has a std of ~9 mm/s and a mean within 2 mm/s."""
    flow_h: float = 0.06
    """CUSUM threshold (m/s windows) of the optical-flow check (0.05 before: the largest
    clean-flight value of the first 75-flight run was 0.041, too little margin)."""
    flow_scale: float = 0.1
    """Extra tolerance per m/s of speed on that axis (the flow sensor's scale error is 5 %)."""
    age_margin_ms: float = 40.0
    """Command-age check: min over ``age_window`` of now - cmd_t_send above tau + this."""
    age_window: float = 1.0
    delay_margin_ms: float = 15.0
    late_max: int = 5
    """Late commands (jitter buffer) within ``link_window`` s: a delay attack."""
    mac_max: int = 5
    """Bad MACs within ``link_window`` s: forgery."""
    link_window: float = 2.0
    arm_ticks: int = 30
    """Ticks after a reset before the residual tests count (the observer settles)."""
    age_correct: bool = True
    """Correct each tick's measurement to the mean frame age (module docstring)."""
    age_avg_ticks: int = 100
    """Horizon (ticks) of the running mean of the frame age."""


@dataclass(frozen=True, slots=True)
class Alarm:
    """One detection."""

    t: float
    kind: str
    """``residual``, ``drift``, ``frozen``, ``sequence``, ``replay``, ``flow``, ``delay``, ``mac``."""
    statistic: float
    threshold: float
    detail: str


class _Chan:
    """One axis: the observer runtime plus the watermark's ARX residual."""

    __slots__ = ("obs", "sigma", "g", "a", "b", "c", "ang", "u", "e", "d")

    def __init__(self, design: UIODesign, arx: tuple[float, ...]) -> None:
        from mambo.design.uio import UIOChannel

        if len(arx) != 11 or not all(math.isfinite(float(v)) for v in arx):
            raise ValueError(f"wm_arx_{design.axis} must be 11 finite numbers (a1..a4, b0..b5, c)")
        self.obs = UIOChannel(design)
        self.sigma = design.sigma
        self.g = 0.0
        self.a = tuple(float(v) for v in arx[:4])
        self.b = tuple(float(v) for v in arx[4:10])
        self.c = float(arx[10])
        self.d = design.d
        self.ang: deque[float] = deque(maxlen=4)
        """Measured angles of the last fresh ticks, newest last."""
        self.u: deque[float] = deque([0.0] * (design.d + 6), maxlen=design.d + 6)
        """Commands sent (total), newest last."""
        self.e: deque[float] = deque([0.0] * (design.d + 6), maxlen=design.d + 6)
        """Their watermark part."""

    def clear(self) -> None:
        self.g = 0.0
        self.ang.clear()

    def wm_residual(self, ang: float) -> tuple[float, float] | None:
        """(r, s) of the watermark test at this tick (module docstring), None until four
        angles are known; then records ``ang``."""
        out = None
        h = self.ang
        if len(h) == 4:
            u, e, b, d = self.u, self.e, self.b, self.d
            n = len(u)
            r = ang - self.c
            sig = 0.0
            for i in range(4):
                r -= self.a[i] * h[3 - i]
            for j in range(6):
                k = n - 1 - d - j  # u[k-1-d-j], the newest being u[k-1]
                r -= b[j] * (u[k] - e[k])
                sig += b[j] * e[k]
            out = (r, sig)
        h.append(ang)
        return out


def _euler(q: tuple[float, float, float, float]) -> tuple[float, float]:
    """(roll, pitch) of a unit quaternion (w, x, y, z), Hamilton, R_WB (ZYX Euler)."""
    qw, qx, qy, qz = q
    phi = math.atan2(2.0 * (qw * qx + qy * qz), 1.0 - 2.0 * (qx * qx + qy * qy))
    sp = 2.0 * (qw * qy - qz * qx)
    theta = math.asin(1.0 if sp > 1.0 else (-1.0 if sp < -1.0 else sp))
    return phi, theta


class AttackDetector:
    """Residual, freeze, sequence, watermark, optical-flow and link tests for one drone
    (module docstring).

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
        self._cx = _Chan(uio[0], self.cfg.wm_arx_x)
        self._cy = _Chan(uio[1], self.cfg.wm_arx_y)
        self.rng = rng
        self.tau_ms = float(tau_ms)
        self.wm = float(watermark)
        self.alarms: list[Alarm] = []
        """Every alarm since the last reset (the first of each kind)."""
        self.kinds: set[str] = set()
        self._q: deque[float] = deque(maxlen=self.cfg.window)
        self._wm: deque[tuple[float, ...]] = deque(maxlen=self.cfg.wm_window)
        self._wm_sum = [0.0] * 12
        """Window sums per axis (x then y): n, sum r, sum s, sum r s, sum s^2, sum (r - s)^2."""
        self._last_xyz: tuple[float, float, float] | None = None
        self._same = 0
        self._seq: int | None = None
        self._seq_xyz: tuple[float, float, float] | None = None
        self._link: deque[tuple[float, float, float]] = deque()
        self._age: deque[tuple[float, float]] = deque()
        self._age_seq: object = None
        """Start (s) of the current command-age window."""
        self._flow: deque[tuple[float, float, float, float, float]] = deque()
        self._flow_t0: float | None = None
        self._flow_g = [0.0, 0.0, 0.0, 0.0]
        self.dv = (0.0, 0.0, 0.0)
        """The last optical-flow window: mocap minus onboard mean velocity (x, y) and the
        mocap speed (m/s)."""
        self._delay_bad = 0
        self._ticks = 0
        self._quiet = 0
        self._tick_seq: int | None = None
        self._rx: deque[tuple[int, float]] = deque(maxlen=32)
        """(frame number, receipt time on the station clock) of the last raw frames."""
        self._age_bar = math.nan
        self.age = (0.0, 0.0)
        """This tick's frame age (s, receipt to tick) and its deviation from the mean."""
        self.flight_ticks = 0
        """Fresh ticks flown with the tests armed (for the false-alarm rate)."""
        self.chi2 = 0.0
        self.z = math.nan
        self.max_chi2 = 0.0
        self.max_cusum = 0.0
        self.min_z = math.inf
        """Smallest watermark Z seen on a full window (live: well above wm_z_min)."""
        self.max_flow = 0.0
        self.max_age_ms = 0.0
        """Largest windowed-minimum command age (ms)."""

    @property
    def attacked(self) -> bool:
        return bool(self.kinds)

    @property
    def max_z(self) -> float:
        """Compatibility: the smallest watermark Z (the statistic is one-sided, low = alarm)."""
        return self.min_z

    def stats(self) -> dict[str, float | None]:
        """The test statistics' extremes since construction (calibration, docs/resilience.md)
        and the armed flight time (s, at 33.3 ticks/s of fresh frames)."""
        def f(v: float) -> float | None:
            return v if math.isfinite(v) else None
        return {"flight_ticks": self.flight_ticks, "max_cusum": self.max_cusum, "min_z": f(self.min_z),
                "max_flow": self.max_flow, "max_age_ms": self.max_age_ms}

    def reset(self, x: float, y: float) -> None:
        """A new flight from rest at (x, y): forget history and alarms."""
        self._cx.obs.reset(x)
        self._cy.obs.reset(y)
        for c in (self._cx, self._cy):
            c.clear()
        self.alarms = []
        self.kinds = set()
        self._q.clear()
        self._wm_clear()
        self._same = 0
        self._ticks = 0
        self._quiet = 0
        self._delay_bad = 0
        self._link.clear()
        self._age.clear()
        self._flow.clear()
        self._flow_t0 = None
        self._flow_g = [0.0, 0.0, 0.0, 0.0]
        self._age_bar = math.nan

    def _age_dev(self, now: float, seq: int | None) -> float:
        """The deviation (s) of this tick's frame age from its running mean (0 if unknown)."""
        t_rx = None
        for s_, t_ in reversed(self._rx):
            if s_ == seq:
                t_rx = t_
                break
        if t_rx is None or not math.isfinite(t_rx):
            return 0.0
        a = now - t_rx
        if -1e-3 < a < 0.0:  # received at the tick itself (rounding of the two clocks' sums)
            a = 0.0
        if not (0.0 <= a < 1.0):
            return 0.0
        if not math.isfinite(self._age_bar):
            self._age_bar = a
        dev = a - self._age_bar
        self._age_bar += (a - self._age_bar) / self.cfg.age_avg_ticks
        self.age = (a, dev)
        return dev

    def _wm_clear(self) -> None:
        self._wm.clear()
        self._wm_sum = [0.0] * 12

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
        self._rx.append((seq, float(now)))
        return out

    def step(self, now: float, xyz: tuple[float, float, float] | None, flying: bool,
             seq: int | None = None, q: tuple[float, float, float, float] | None = None) -> list[Alarm]:
        """One station tick with the newest raw frame's position, number and attitude
        quaternion (None: no frame yet / no attitude). The observer always runs; the tests
        count only while ``flying``."""
        out: list[Alarm] = []
        cx, cy = self._cx, self._cy
        new = xyz is not None and seq != self._tick_seq
        self._tick_seq = seq
        cfg = self.cfg
        vx, vy = cx.obs.x[3], cy.obs.x[3]
        if xyz is not None:
            mx, my = xyz[0], xyz[1]
            if new and cfg.age_correct:
                dev = self._age_dev(now, seq)
                if math.isfinite(vx) and math.isfinite(vy):
                    mx, my = mx + vx * dev, my + vy * dev
            rx = cx.obs.step(mx, new)
            ry = cy.obs.step(my, new)
        else:
            rx = cx.obs.step(math.nan, False)
            ry = cy.obs.step(math.nan, False)
        if not flying:
            self._ticks = 0
            self._same = 0
            return out
        if not new:  # no new frame this tick (a dropout): nothing to test, re-arm after it
            self._quiet = cfg.gap_rearm
            self._q.clear()
            cx.clear()
            cy.clear()
            self._wm_clear()
            return out
        assert xyz is not None
        self._ticks += 1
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
        quiet = self._quiet > 0
        if quiet:
            self._quiet -= 1
        if armed and not quiet:
            self.flight_ticks += 1
        if self.wm > 0.0 and q is not None:
            try:
                phi, theta = _euler(q)
            except (TypeError, ValueError):
                phi = theta = math.nan
            if math.isfinite(phi) and math.isfinite(theta):
                self._watermark_test(now, cx.wm_residual(theta), cy.wm_residual(phi), armed and not quiet, out)
        if not (math.isfinite(rx) and math.isfinite(ry)):
            return out
        nx, ny = rx / cx.sigma, ry / cy.sigma
        self._q.append(nx * nx + ny * ny)
        qs = sum(self._q)
        self.chi2 = qs
        for c, nu in ((cx, nx), (cy, ny)):
            c.g = max(0.0, c.g + abs(nu) - cfg.cusum_k)
        if armed and not quiet:
            self.max_chi2 = max(self.max_chi2, qs)
            if qs > cfg.chi2_threshold:
                a = self._raise(now, "residual", qs, cfg.chi2_threshold,
                                f"mocap innovation chi2 {qs:.0f} over {len(self._q)} ticks "
                                f"(r = {rx * 1e3:.1f}, {ry * 1e3:.1f} mm)")
                if a:
                    out.append(a)
            g = max(cx.g, cy.g)
            self.max_cusum = max(self.max_cusum, g)
            if g > cfg.cusum_h:
                a = self._raise(now, "drift", g, cfg.cusum_h, "mocap innovation CUSUM")
                if a:
                    out.append(a)
        return out

    def _watermark_test(self, now: float, wx: tuple[float, float] | None, wy: tuple[float, float] | None,
                        armed: bool, out: list[Alarm]) -> None:
        """Z over the last ``wm_window`` ticks, each axis' r and s taken about their window
        means (the attitude trim, e.g. in a steady wind, is not in the ARX constant: a
        residual offset times a window sum of s that is not zero biased Z down to ~0 on a
        live stream)."""
        row: list[float] = []
        for w in (wx, wy):
            if w is None:
                row.extend((0.0,) * 6)
            else:
                r, sg = w
                row.extend((1.0, r, sg, r * sg, sg * sg, (r - sg) * (r - sg)))
        if row[0] == 0.0 and row[6] == 0.0:
            return
        sm = self._wm_sum
        if len(self._wm) == self._wm.maxlen:
            o = self._wm[0]
            for i in range(12):
                sm[i] -= o[i]
        self._wm.append(tuple(row))
        for i in range(12):
            sm[i] += row[i]
        if len(self._wm) < self.cfg.wm_window:
            return
        c = ss = dd = 0.0
        dof = 0.0
        for b in (0, 6):
            n = sm[b]
            if n < 2.0:
                continue
            sr, sg, srs, sss, sdd = sm[b + 1], sm[b + 2], sm[b + 3], sm[b + 4], sm[b + 5]
            c += srs - sr * sg / n
            ss += sss - sg * sg / n
            dd += sdd - (sr - sg) * (sr - sg) / n
            dof += n - 1.0
        if ss <= 0.0 or dd <= 0.0 or dof <= 0.0:
            return
        z = c / math.sqrt(ss * dd / dof)
        self.z = z
        if not armed:
            return
        self.min_z = min(self.min_z, z)
        if z < self.cfg.wm_z_min:
            a = self._raise(now, "replay", z, self.cfg.wm_z_min,
                            f"the watermark's signature is missing from the mocap attitude (Z = {z:.1f}): replay?")
            if a:
                out.append(a)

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
        for c, u, e in ((self._cx, theta_r, wm[1]), (self._cy, phi_r, wm[0])):
            c.u.append(float(u) if math.isfinite(u) else 0.0)
            c.e.append(float(e) if math.isfinite(e) else 0.0)

    def link(self, now: float, link: Mapping[str, Any], extra: Mapping[str, Any]) -> list[Alarm]:
        """The drone's telemetry at its receipt ``now`` (station clock): its link counters,
        the command in force, its own velocity estimate."""
        out: list[Alarm] = []
        cfg = self.cfg

        def num(v: object) -> float | None:
            if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v):
                return float(v)
            return None

        d = num(extra.get("cmd_delay_ms"))
        if d is not None:
            if d > self.tau_ms + cfg.delay_margin_ms:
                self._delay_bad += 1
                if self._delay_bad >= 3:
                    a = self._raise(now, "delay", d, self.tau_ms + cfg.delay_margin_ms,
                                    f"commands take {d:.0f} ms to apply (tau {self.tau_ms:.0f} ms)")
                    if a:
                        out.append(a)
            else:
                self._delay_bad = 0
        # the age of the command in force on our own clock (a delay the drone cannot see)
        ts = num(extra.get("cmd_t_send"))
        if ts is not None and self._ticks > self.cfg.arm_ticks:
            ag = self._age
            if not ag:
                self._age_seq = now  # the window's start
            ag.append((now, 1e3 * (now - ts)))
            while ag and ag[0][0] < now - cfg.age_window:
                ag.popleft()
            t0 = self._age_seq
            if isinstance(t0, float) and now - t0 >= cfg.age_window:
                m = min(a for _, a in ag)
                self.max_age_ms = max(self.max_age_ms, m)
                if m > self.tau_ms + cfg.age_margin_ms:
                    a = self._raise(now, "delay", m, self.tau_ms + cfg.age_margin_ms,
                                    f"the command in force is at least {m:.0f} ms old on arrival of the telemetry "
                                    f"(tau {self.tau_ms:.0f} ms): the uplink is delayed past tau")
                    if a:
                        out.append(a)
        elif ts is None:
            self._age.clear()
        # optical flow: the drone's own velocity against the mocap observer's
        vx, vy = num(extra.get("vx_est")), num(extra.get("vy_est"))
        if vx is not None and vy is not None and self._ticks > self.cfg.arm_ticks and self._quiet == 0:
            self._flow_check(now, vx, vy, out)
        elif self._quiet:
            self._flow.clear()
            self._flow_t0 = None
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

    def _flow_check(self, now: float, vx: float, vy: float, out: list[Alarm]) -> None:
        """Accumulate one telemetry sample; at the end of each ``flow_window``: the CUSUM."""
        cfg = self.cfg
        ox, oy = self._cx.obs.x[3], self._cy.obs.x[3]
        if not (math.isfinite(ox) and math.isfinite(oy)):
            return
        if self._flow_t0 is None:
            self._flow_t0 = now
        self._flow.append((ox, oy, vx, vy, 0.0))
        if now - self._flow_t0 < cfg.flow_window:
            return
        n = len(self._flow)
        mox = sum(f[0] for f in self._flow) / n
        moy = sum(f[1] for f in self._flow) / n
        mvx = sum(f[2] for f in self._flow) / n
        mvy = sum(f[3] for f in self._flow) / n
        self._flow.clear()
        self._flow_t0 = now
        self.dv = (mox - mvx, moy - mvy, math.hypot(mox, moy))
        g = self._flow_g
        for i, (dv, v) in enumerate(((mox - mvx, mox), (moy - mvy, moy))):
            tol = cfg.flow_k + cfg.flow_scale * abs(v)
            g[2 * i] = max(0.0, g[2 * i] + dv - tol)
            g[2 * i + 1] = max(0.0, g[2 * i + 1] - dv - tol)
        gm = max(g)
        self.max_flow = max(self.max_flow, gm)
        if gm > cfg.flow_h:
            a = self._raise(now, "flow", gm, cfg.flow_h,
                            f"mocap velocity ({mox:.3f}, {moy:.3f}) m/s disagrees with the drone's own "
                            f"({mvx:.3f}, {mvy:.3f}) m/s")
            if a:
                out.append(a)
