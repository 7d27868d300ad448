"""Outer-loop position controller of the ground station: eq. (10) with the filtered Smith
predictor of Sec. V-C, one step every T_s^o = 30 ms.

Per tick ``k`` (plain floats, no I/O, no clock)::

    p[k]   = x_meas[k]                       (no FSP)
           = F_r(z) x_meas + S(z) u_sent     (FSP, per channel; S strictly proper, so it
                                              uses the commands sent up to k-1)
    v[k]   = (p[k] - p[k-1]) / T_s           backward difference of the (predicted) position
                                              (v[0] = 0)
    u[k]   = -K [p_x - delta x_r, p_y - delta y_r, v_x, v_y, e_ix[k], e_iy[k]]      (10)
    u_sent = clip(u[k], -tilt_max, tilt_max) per axis
    e_i[k+1] = e_i[k] + T_s (r[k] - p[k])    (the integrator as mambo.design.outer_lqr
                                              discretizes it, see _integrate)

u = [phi_r, theta_r]; the x channel is theta_r -> x (x'' = g theta), the y channel
phi_r -> y (y'' = -g phi), hence H_y = -H_x and the y predictor is fed -phi_r (unless a
separate y design ``fsp_y`` is given, e.g. the inner-loop-aware model of that channel).

Unknown-input observer (optional, ``uio=(x design, y design)`` of
:func:`mambo.design.uio.design_uio`; off by default): per channel it estimates the unknown
acceleration w_hat from the measurement and the commands sent (through the delay), and the
command becomes ``u = u_(10) - w_hat / (s g)`` before saturation; the predictor is fed the
sent command minus that compensation (the part that should move the nominal plant), the
observer the whole sent command. See docs/design.md, "Unknown-input observer".

Anti-windup: conditional integration. When an axis command saturates and the integrator
increment of its channel would push the unsaturated command further beyond the limit, the
increment is skipped (the integrator is frozen on that axis for that tick).
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from typing import TYPE_CHECKING, NamedTuple, Protocol

from mambo import paper

if TYPE_CHECKING:
    from groundstation.standby import LoopState
    from mambo.design.smith_predictor import FSPDesign
    from mambo.design.uio import UIOChannel, UIODesign


_isfinite = math.isfinite
_tuple_new = tuple.__new__
_NOT_FROZEN = (False, False)

UIO_MODEL_VELOCITY = True
"""With the observer as predictor: the controller's velocity is the observer's predicted
velocity (not the backward difference of the predicted position)."""


class OuterOutput(NamedTuple):
    """Result of one outer-loop step."""

    phi_r: float
    """Roll reference sent to the drone (rad), saturated to +-tilt_max."""
    theta_r: float
    """Pitch reference sent to the drone (rad), saturated to +-tilt_max."""
    x_pred: float
    """Position fed to the controller on x (m): the FSP prediction, or x_meas without FSP."""
    y_pred: float
    """Position fed to the controller on y (m)."""


class OuterGains(Protocol):
    """What :class:`OuterLoop` needs of a design (:class:`mambo.design.outer_lqr.OuterDesign`
    is one); ``delta`` and ``Ts`` are read when present (defaults: the paper's)."""

    @property
    def K(self) -> Iterable[Iterable[float]]:
        """The 2x6 discrete gain on [x, y, xdot, ydot, e_ix, e_iy], rows (phi_r, theta_r)."""
        ...


def _gain_rows(K: Iterable[Iterable[float]]) -> tuple[tuple[float, ...], tuple[float, ...]]:
    rows = [tuple(float(v) for v in row) for row in K]
    if len(rows) != 2 or any(len(r) != 6 for r in rows):
        raise ValueError(f"outer design K must be 2x6, got {len(rows)}x{len(rows[0]) if rows else 0}")
    if not all(math.isfinite(v) for r in rows for v in r):
        raise ValueError("outer design K has non-finite entries")
    return rows[0], rows[1]


class _Predictor:
    """One channel of the filtered Smith predictor on the design's runtime FSPChannel.

    ``predict(y)`` returns x_p[k] from the measurement y[k] and the command sent at k-1
    (FSPChannel's timing convention); ``sent(u)`` records the command u[k] sent at tick k.
    """

    __slots__ = ("_ch", "_u")

    def __init__(self, fsp: FSPDesign) -> None:
        from mambo.design.smith_predictor import FSPChannel

        self._ch = FSPChannel(fsp)
        self._u = 0.0

    def predict(self, y: float) -> float:
        return self._ch.step(y, self._u)

    def sent(self, u: float) -> None:
        self._u = u

    def reset(self, y: float) -> None:
        self._ch.reset(y)
        self._u = 0.0


class OuterLoop:
    """Eq. (10) + integral action + feed-forward delta + anti-windup + filtered Smith predictor.

    The integrator follows mambo.design.outer_lqr exactly (forward Euler; the command at
    tick k uses e_i[k], the integral *before* adding the error of tick k).

    ``design`` is a :class:`mambo.design.outer_lqr.OuterDesign` (only ``K`` (2x6, discrete at
    T_s^o), ``delta`` and, if present, ``Ts`` are used); ``fsp`` an FSPDesign of
    :func:`mambo.design.smith_predictor.design_fsp` (theta_r -> x, gain_sign +1) or None;
    ``fsp_y`` the phi_r -> y design (gain_sign -1, e.g. on ``nominal_from_inner(inner,
    "y")``), used as is; without it the y channel uses ``for_y_channel(fsp)``.
    """

    __slots__ = (
        "_k0", "_k1", "delta", "Ts", "tilt_max", "_px", "_py", "_eix", "_eiy",
        "_first", "_fx", "_fy", "saturated", "frozen", "last", "_ox", "_oy", "_comp",
        "_uio_predict", "_anchor", "_last_ref",
    )

    def __init__(
        self,
        design: OuterGains,
        fsp: FSPDesign | None = None,
        *,
        tilt_max: float,
        fsp_y: FSPDesign | None = None,
        uio: tuple[UIODesign, UIODesign] | None = None,
    ) -> None:
        if not (isinstance(tilt_max, (int, float)) and math.isfinite(tilt_max) and tilt_max > 0):
            raise ValueError(f"tilt_max must be a positive number of rad, got {tilt_max!r}")
        self._k0, self._k1 = _gain_rows(design.K)
        self.delta = float(getattr(design, "delta", paper.delta))
        self.Ts = float(getattr(design, "Ts", paper.T_s_o))
        self.tilt_max = float(tilt_max)
        if fsp is not None:
            from mambo.design.smith_predictor import for_y_channel

            if fsp.nominal.gain_sign < 0:
                raise ValueError("fsp must be the theta_r -> x design (gain_sign +1)")
            if fsp_y is None:
                # y channel: phi_r -> y with the x model mirrored (H_y = -H_x)
                fsp_y = for_y_channel(fsp)
            elif fsp_y.nominal.gain_sign > 0:
                raise ValueError("fsp_y must be the phi_r -> y design (gain_sign -1)")
            elif fsp_y.d != fsp.d:
                raise ValueError(f"fsp_y is designed for d={fsp_y.d}, fsp for d={fsp.d}")
            self._fx: _Predictor | None = _Predictor(fsp)
            self._fy: _Predictor | None = _Predictor(fsp_y)
        elif fsp_y is not None:
            raise ValueError("fsp_y needs fsp (the x channel design)")
        else:
            self._fx = self._fy = None
        self.saturated = (False, False)
        """(phi_r, theta_r) saturated at the last step."""
        self.frozen = (False, False)
        """(e_ix, e_iy) increment skipped at the last step (anti-windup)."""
        self.last = OuterOutput(0.0, 0.0, 0.0, 0.0)
        self._ox: UIOChannel | None = None
        self._oy: UIOChannel | None = None
        self._comp = (0.0, 0.0)
        """(theta_r, phi_r) compensation of the last step (rad)."""
        self._anchor: tuple[float, float] | None = None
        """Reference (m) at which the tracking form of the law started (see :meth:`step`)."""
        self._last_ref = (0.0, 0.0)
        self._uio_predict = False
        """The observer replaces the Smith predictor (``UIODesign.predict``)."""
        if uio is not None:
            from mambo.design.uio import UIOChannel

            ux, uy = uio
            if ux.axis != "x" or uy.axis != "y":
                raise ValueError("uio must be the (x, y) pair of observer designs")
            self._ox = UIOChannel(ux)
            self._oy = UIOChannel(uy)
            self._uio_predict = bool(ux.predict)
        self.reset()

    # -- state ---------------------------------------------------------------------------

    @property
    def integrators(self) -> tuple[float, float]:
        """(e_ix, e_iy) in m s."""
        return self._eix, self._eiy

    @property
    def has_fsp(self) -> bool:
        return self._fx is not None

    @property
    def has_uio(self) -> bool:
        return self._ox is not None

    @property
    def disturbance(self) -> tuple[float, float]:
        """Estimated unknown acceleration (w_x, w_y) in m/s^2 (0, 0 without the observer)."""
        if self._ox is None or self._oy is None:
            return 0.0, 0.0
        return self._ox.w, self._oy.w

    def reset(
        self,
        x: float | None = None,
        y: float | None = None,
        x_ref: float | None = None,
        y_ref: float | None = None,
    ) -> None:
        """Forget the derivative memory and the predictor history (the predictors restart at
        rest at (x, y)); reset the integrators.

        Law (10) is not translation invariant: at rest at p = r != 0 it commands
        -K_p (1 - delta) r, which only the integrator cancels in steady state. With
        ``x_ref, y_ref`` given the integrators start *bumpless*: at the value that makes the
        command zero at rest at (x, y) with reference (x_ref, y_ref); otherwise at 0.
        """
        self._eix = self._eiy = 0.0
        self._first = True
        self._px = self._py = 0.0
        self._anchor = None
        if self._fx is not None and self._fy is not None:
            self._fx.reset(0.0 if x is None else x)
            self._fy.reset(0.0 if y is None else y)
        if self._ox is not None and self._oy is not None:
            self._ox.reset(0.0 if x is None else x)
            self._oy.reset(0.0 if y is None else y)
        self._comp = (0.0, 0.0)
        if x is not None and y is not None and x_ref is not None and y_ref is not None:
            k0, k1 = self._k0, self._k1
            d = self.delta
            s0 = x - d * x_ref
            s1 = y - d * y_ref
            # solve K[:, 4:6] e = -K[:, 0:2] s
            b0 = -(k0[0] * s0 + k0[1] * s1)
            b1 = -(k1[0] * s0 + k1[1] * s1)
            det = k0[4] * k1[5] - k0[5] * k1[4]
            if det != 0.0 and math.isfinite(det):
                self._eix = (b0 * k1[5] - k0[5] * b1) / det
                self._eiy = (k0[4] * b1 - b0 * k1[4]) / det

    def _release_anchor(self) -> None:
        """Back from the tracking form to (10): shift the integrators by ``e`` with
        ``K_i e = -K_p (1 - delta) (r_last - r_a)`` so that the command does not jump."""
        assert self._anchor is not None
        k0, k1 = self._k0, self._k1
        c = 1.0 - self.delta
        s0 = c * (self._last_ref[0] - self._anchor[0])
        s1 = c * (self._last_ref[1] - self._anchor[1])
        self._anchor = None
        b0 = -(k0[0] * s0 + k0[1] * s1)
        b1 = -(k1[0] * s0 + k1[1] * s1)
        det = k0[4] * k1[5] - k0[5] * k1[4]
        if det != 0.0 and math.isfinite(det):
            self._eix += (b0 * k1[5] - k0[5] * b1) / det
            self._eiy += (k0[4] * b1 - b0 * k1[4]) / det

    def resync(self, x: float, y: float) -> None:
        """After a gap in ticks (a stalled station): restart the predictors and the
        derivative memory at rest at the fresh measurement (x, y), keep the integrators.

        Without it the first tick after a long gap differences a position that moved for
        the whole gap over one period (a velocity spike) and the predictor adds the
        response to commands that were never applied meanwhile: a saturated command, of
        either sign, for several ticks. The integrators hold the steady-state trim
        (disturbances), still valid after the gap."""
        self._first = True
        self._px = self._py = 0.0
        if self._fx is not None and self._fy is not None:
            self._fx.reset(x)
            self._fy.reset(y)
        if self._ox is not None and self._oy is not None:
            self._ox.reset(x)
            self._oy.reset(y)
        self._comp = (0.0, 0.0)
        self.saturated = (False, False)

    # -- the step -----------------------------------------------------------------------

    def step(
        self, x_meas: float, y_meas: float, x_ref: float, y_ref: float, *, commit: bool = True,
        ff: tuple[float, float, float, float] | None = None,
    ) -> OuterOutput:
        """One tick: the commands to send now and the positions the controller used.

        ``ff = (vx_r, vy_r, ax_r, ay_r)``: the velocity (m/s) and acceleration (m/s^2) of a
        smooth reference (a trajectory, :meth:`groundstation.references.Scenario.derivatives`):
        the law tracks it: the velocity error replaces the velocity in (10), the tilt that
        produces the reference acceleration on the nominal model (x'' = g theta,
        y'' = -g phi) is added (``theta += ax_r / g``, ``phi -= ay_r / g``), and the whole
        position error counts, not delta of the reference: the position term is
        ``p - r + (1 - delta) r_a`` with ``r_a`` the reference when tracking started (equal
        to (10)'s ``p - delta r`` there, so the start is bumpless; with (10)'s
        ``p - delta r`` a moving reference is followed with half its displacement until the
        integrator catches up: lag, then overshoot). When ``ff`` is None again the
        integrators are shifted so that (10) continues without a bump. None (the default,
        every step or linear reference): (10) as the paper writes it.

        ``commit=False``: the command is not yet recorded as sent in the predictor; call
        :meth:`sent` once it really went out (e.g. after a successful encode). If it never
        does, the predictor assumes the drone kept the previous command (what the drone's
        jitter buffer does on a missing command)."""
        fx, fy = self._fx, self._fy
        if fx is not None and fy is not None:
            px = fx.predict(x_meas)
            py = fy.predict(y_meas)
        else:
            px, py = x_meas, y_meas
        ox, oy = self._ox, self._oy
        pv: tuple[float, float] | None = None
        if ox is not None and oy is not None:
            ox.step(x_meas)
            oy.step(y_meas)
            cx, cy = ox.compensate(), oy.compensate()
            if not (math.isfinite(cx) and math.isfinite(cy)):
                cx = cy = 0.0
            self._comp = (cx, cy)
            if self._uio_predict:
                # the observer is the predictor: its state when this command starts acting
                (ax, avx), (ay, avy) = ox.ahead(), oy.ahead()
                if all(math.isfinite(q) for q in (ax, avx, ay, avy)):
                    px, py = ax, ay
                    if UIO_MODEL_VELOCITY:
                        pv = (avx, avy)
        else:
            cx = cy = 0.0
        if pv is not None:
            vx, vy = pv
            self._first = False
        elif self._first:
            vx = vy = 0.0
            self._first = False
        else:
            vx = (px - self._px) / self.Ts
            vy = (py - self._py) / self.Ts
        self._px, self._py = px, py
        k0, k1 = self._k0, self._k1
        d = self.delta
        if ff is not None:
            vx, vy = vx - ff[0], vy - ff[1]
            if self._anchor is None:
                self._anchor = (x_ref, y_ref)
            ax0, ay0 = self._anchor
            s0, s1 = px - x_ref + (1.0 - d) * ax0, py - y_ref + (1.0 - d) * ay0
            self._last_ref = (x_ref, y_ref)
        else:
            if self._anchor is not None:
                self._release_anchor()
            s0, s1 = px - d * x_ref, py - d * y_ref
        # u = -K s, s = (s0, s1, vx, vy, e_ix, e_iy), summed left to right
        e0, e1 = self._eix, self._eiy
        g0, g1, g2, g3, g4, g5 = k0
        phi = -(g0 * s0 + g1 * s1 + g2 * vx + g3 * vy + g4 * e0 + g5 * e1)
        g0, g1, g2, g3, g4, g5 = k1
        theta = -(g0 * s0 + g1 * s1 + g2 * vx + g3 * vy + g4 * e0 + g5 * e1)
        if ff is not None:
            phi -= ff[3] / paper.g
            theta += ff[2] / paper.g
        if ox is not None:
            phi += cy
            theta += cx
        tm = self.tilt_max
        phi_s = tm if phi > tm else (-tm if phi < -tm else phi)
        theta_s = tm if theta > tm else (-tm if theta < -tm else theta)
        if not (math.isfinite(phi_s) and math.isfinite(theta_s)):
            phi_s = theta_s = 0.0
        sat_phi, sat_theta = phi_s != phi, theta_s != theta
        self.saturated = (sat_phi, sat_theta)
        if sat_phi or sat_theta:
            self._integrate(x_ref - px, y_ref - py, phi, theta, sat_phi, sat_theta)
        else:  # _integrate inline: nothing saturated, nothing frozen
            dix = self.Ts * (x_ref - px)
            diy = self.Ts * (y_ref - py)
            if _isfinite(dix):
                self._eix += dix
            if _isfinite(diy):
                self._eiy += diy
            self.frozen = _NOT_FROZEN
        if commit:
            self.sent(phi_s, theta_s)
        out = _tuple_new(OuterOutput, (phi_s, theta_s, px, py))  # OuterOutput(...), no __new__ frame
        self.last = out
        return out

    def _integrate(
        self, ex: float, ey: float, phi: float, theta: float, sat_phi: bool, sat_theta: bool
    ) -> None:
        """Forward-Euler integrator e_i[k+1] = e_i[k] + T_s (r[k] - p[k]) with
        conditional integration: skip an increment that drives a saturated command further."""
        dix = self.Ts * ex
        diy = self.Ts * ey
        k0, k1 = self._k0, self._k1
        freeze_x = freeze_y = False
        # x integrator drives theta (channel x), y integrator drives phi (channel y); with a
        # coupled K, freeze an increment whenever it worsens any saturated axis it reaches.
        if sat_theta and theta * (-k1[4] * dix) > 0:
            freeze_x = True
        if sat_phi and phi * (-k0[4] * dix) > 0:
            freeze_x = True
        if sat_phi and phi * (-k0[5] * diy) > 0:
            freeze_y = True
        if sat_theta and theta * (-k1[5] * diy) > 0:
            freeze_y = True
        if not freeze_x and math.isfinite(dix):
            self._eix += dix
        if not freeze_y and math.isfinite(diy):
            self._eiy += diy
        self.frozen = (freeze_x, freeze_y)

    def sent(self, phi_r: float, theta_r: float) -> None:
        """Record (phi_r, theta_r) as the command really sent this tick (predictor input;
        with the observer: the observer gets it whole, the predictor without the
        compensation of this tick)."""
        if self._ox is not None and self._oy is not None:
            self._ox.sent(theta_r)
            self._oy.sent(phi_r)
            cx, cy = self._comp
            theta_r -= cx
            phi_r -= cy
        fx, fy = self._fx, self._fy
        if fx is not None and fy is not None:
            fx.sent(theta_r)
            fy.sent(phi_r)

    def override(
        self, x_meas: float, y_meas: float, phi_r: float, theta_r: float, *, commit: bool = True
    ) -> OuterOutput:
        """A tick where the station sends (phi_r, theta_r) itself (level hover, landing):
        the predictor and derivative memory advance with the command really sent, the
        integrators are frozen. ``commit``: as in :meth:`step`."""
        if self._ox is not None and self._oy is not None:
            self._ox.step(x_meas)
            self._oy.step(y_meas)
            cx, cy = self._ox.compensate(), self._oy.compensate()
            self._comp = (cx, cy) if math.isfinite(cx) and math.isfinite(cy) else (0.0, 0.0)
        if self._fx is not None and self._fy is not None:
            px = self._fx.predict(x_meas)
            py = self._fy.predict(y_meas)
        else:
            px, py = x_meas, y_meas
        if commit:
            self.sent(phi_r, theta_r)
        self._first = False
        self._px, self._py = px, py
        self.saturated = (False, False)
        self.frozen = (True, True)
        out = OuterOutput(phi_r, theta_r, px, py)
        self.last = out
        return out

    # -- mirrored state (a standby station, groundstation.standby) ------------------------

    def snapshot(self) -> LoopState:
        """The loop's memory as typed, immutable state (pure)."""
        from groundstation.standby import FilterState, LoopState, ObserverState

        def filt(p: _Predictor | None) -> FilterState | None:
            if p is None:
                return None
            ch = p._ch
            return FilterState(tuple(ch._fr.zs), tuple(ch._s.zs), p._u)

        def obs(o: UIOChannel | None) -> ObserverState | None:
            if o is None:
                return None
            return ObserverState(tuple(o.x), tuple(o._u), o._i, o.innovation, o.predicted)

        return LoopState(self._eix, self._eiy, self._first, self._px, self._py,
                         filt(self._fx), filt(self._fy), obs(self._ox), obs(self._oy), self._comp,
                         self._anchor, self._last_ref)

    def restore(self, s: LoopState) -> None:
        """Continue from ``s`` (a snapshot of a loop of the same design); ValueError naming
        the mismatch otherwise (nothing is changed then)."""
        pairs = ((self._fx, s.fx, "predictor x"), (self._fy, s.fy, "predictor y"))
        for p, f, name in pairs:
            if (p is None) != (f is None):
                raise ValueError(f"mirrored {name}: {'absent' if f is None else 'present'} in the state, "
                                 f"{'absent' if p is None else 'present'} here (another configuration?)")
            if p is not None and f is not None and (len(f.fr) != len(p._ch._fr.zs) or len(f.s) != len(p._ch._s.zs)):
                raise ValueError(f"mirrored {name}: filter orders differ (another n_tau or model?)")
        for o, ob, name in ((self._ox, s.ox, "observer x"), (self._oy, s.oy, "observer y")):
            if (o is None) != (ob is None):
                raise ValueError(f"mirrored {name}: present on one side only (another uio setting?)")
            if o is not None and ob is not None and (len(ob.x) != len(o.x) or len(ob.u) != len(o._u)
                                                     or not 0 <= ob.i < len(o._u)):
                raise ValueError(f"mirrored {name}: sizes differ (another design?)")
        self._eix, self._eiy = s.eix, s.eiy
        self._first, self._px, self._py = s.first, s.px, s.py
        for p, f, _ in pairs:
            if p is not None and f is not None:
                p._ch._fr.zs = list(f.fr)
                p._ch._s.zs = list(f.s)
                p._u = f.u
        for o, ob in ((self._ox, s.ox), (self._oy, s.oy)):
            if o is not None and ob is not None:
                o.x, o._u, o._i = list(ob.x), list(ob.u), ob.i
                o.innovation, o.predicted = ob.innovation, ob.predicted
        self._comp = s.comp
        self._anchor, self._last_ref = s.anchor, s.last_ref
