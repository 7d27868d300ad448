"""Filtered Smith predictor of Sec. V-C, paper eqs. (11)-(12), for any delay and alpha.

Design (theta_r -> x channel; the phi_r -> y channel differs only by the sign of the plant
gain, see :func:`for_y_channel`):

* nominal delay-free model ``H_n(z) = s * num(z) / (den_stable(z) (z - 1)^n)`` with ``n``
  integrators known *exactly* (the paper's (11): ``s = +1``, ``num = Ts^2 g/2 (z + 1)``,
  ``den_stable = 1``, ``n = 2``);
* filter (12) generalized to order ``n + 1``:
  ``F_r(z) = N_r(z) / (z - alpha)^(n+1)``, with ``N_r`` the **remainder** of the division of
  ``D_r(z) z^d = (z - alpha)^(n+1) z^d`` by ``(z - 1)^(n+1)``; hence
  ``D_r z^d - N_r = (z - 1)^(n+1) p_x(z)`` exactly (``p_x`` the quotient), ``deg N_r <= n``
  (for n = 2: ``a3 = 0``), and ``F_r(1) = 1``;
* predictor ``S(z) = H_n(z) (1 - F_r(z) z^-d) = s num(z) (z - 1) p_x(z) / (den_stable(z) D_r(z) z^d)``:
  the ``(z - 1)^n`` of the plant is cancelled **by construction** (the division is done in
  exact rational arithmetic with :class:`fractions.Fraction` on the binary values of the
  floats), so S has poles only at the roots of ``den_stable``, at ``alpha`` and at 0.

The prediction is ``X_p(z) = F_r(z) X(z) + S(z) Theta_r(z)`` (Fig. 3b).

Runtime: :class:`FSPChannel` (pure-Python floats, direct-form-II-transposed) implements it.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from fractions import Fraction
from typing import Any

import numpy as np

from mambo import paper
from mambo.design import _validate as v
from mambo.errors import ConfigError

Poly = list[Fraction]  # descending powers of z


# --------------------------------------------------------------------------------------
# exact polynomial arithmetic (descending coefficients)
# --------------------------------------------------------------------------------------
def _pmul(a: Poly, b: Poly) -> Poly:
    out = [Fraction(0)] * (len(a) + len(b) - 1)
    for i, x in enumerate(a):
        if x == 0:
            continue
        for j, y in enumerate(b):
            out[i + j] += x * y
    return out


def _ppow(a: Poly, k: int) -> Poly:
    out: Poly = [Fraction(1)]
    for _ in range(k):
        out = _pmul(out, a)
    return out


def _pdivmod(num: Poly, den: Poly) -> tuple[Poly, Poly]:
    """Exact long division: num = q * den + r, deg r < deg den."""
    num = list(num)
    if len(num) < len(den):
        return [Fraction(0)], num
    q = [Fraction(0)] * (len(num) - len(den) + 1)
    for i in range(len(q)):
        c = num[i] / den[0]
        q[i] = c
        if c:
            for j, dj in enumerate(den):
                num[i + j] -= c * dj
    r = num[len(q):]
    return q, r


def _frac_poly(coeffs: Sequence[float], name: str) -> Poly:
    out: Poly = []
    for c in coeffs:
        c = float(c)
        if not math.isfinite(c):
            raise ConfigError(name, "coefficients must be finite")
        out.append(Fraction(c))
    while len(out) > 1 and out[0] == 0:
        out.pop(0)
    if not out or all(c == 0 for c in out):
        raise ConfigError(name, "polynomial must be non-zero")
    return out


def _floats(p: Poly) -> tuple[float, ...]:
    return tuple(float(c) for c in p)


# --------------------------------------------------------------------------------------
# nominal model
# --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class NominalModel:
    """Delay-free nominal model ``H_n(z) = gain_sign * num(z) / (den_stable(z) (z-1)^integrators)``.

    Attributes
    ----------
    num : tuple of float
        Numerator, descending powers of z.
    den_stable : tuple of float
        Stable part of the denominator (all roots strictly inside the unit circle),
        descending powers; ``(1.0,)`` for none.
    integrators : int
        Number of exact ``(z - 1)`` factors of the denominator (>= 0). The filter F_r then has
        order ``integrators + 1``.
    gain_sign : int
        +1 (theta_r -> x) or -1 (phi_r -> y, eq. (11)).
    Ts : float or None
        Sample time the model is meant for (informational; checked against the design).
    """

    num: tuple[float, ...]
    den_stable: tuple[float, ...] = (1.0,)
    integrators: int = 2
    gain_sign: int = 1
    Ts: float | None = None

    def __post_init__(self) -> None:
        num = _frac_poly(self.num, "nominal.num")
        den = _frac_poly(self.den_stable, "nominal.den_stable")
        if isinstance(self.integrators, bool) or not isinstance(self.integrators, int) or self.integrators < 0:
            raise ConfigError("nominal.integrators", f"must be an int >= 0, got {self.integrators!r}")
        if self.gain_sign not in (1, -1):
            raise ConfigError("nominal.gain_sign", f"must be +1 or -1, got {self.gain_sign!r}")
        if len(den) > 1:
            r = np.roots([float(c) for c in den])
            if np.any(np.abs(r) >= 1.0):
                raise ConfigError("nominal.den_stable", f"roots must be inside the unit circle, got |z|max={np.max(np.abs(r)):.6g}")
        # strictly proper: deg num < deg den_total  (FSPChannel relies on it: no algebraic loop)
        if len(num) - 1 >= len(den) - 1 + self.integrators:
            raise ConfigError("nominal.num", "nominal model must be strictly proper (deg num < deg den)")
        object.__setattr__(self, "num", _floats(num))
        object.__setattr__(self, "den_stable", _floats(den))

    def den(self) -> tuple[float, ...]:
        """Full denominator ``den_stable(z) (z - 1)^integrators`` (descending powers)."""
        d = _pmul([Fraction(c) for c in self.den_stable], _ppow([Fraction(1), Fraction(-1)], self.integrators))
        return _floats(d)


def double_integrator(Ts: float = paper.T_s_o, g: float = paper.g, gain_sign: int = 1) -> NominalModel:
    """The paper's nominal model (11): ``H_x = Ts^2 g / 2 (z + 1)/(z - 1)^2`` (``gain_sign=-1``: H_y).

    Parameters
    ----------
    Ts : float
        Outer sample time T_s^o (s).
    g : float
        Gravitational acceleration (m/s^2).
    gain_sign : int
        +1 for theta_r -> x, -1 for phi_r -> y.
    """
    Ts = v.sample_time(Ts, "Ts")
    g = v.positive_float(g, "g")
    c = Ts * Ts * g / 2.0
    return NominalModel(num=(c, c), den_stable=(1.0,), integrators=2, gain_sign=gain_sign, Ts=Ts)


def velocity_integrator(Ts: float = paper.T_s_o, g: float = paper.g, gain_sign: int = 1) -> NominalModel:
    """Nominal model of the velocity channel theta_r -> xdot: ``Ts g / (z - 1)`` (ZOH of (8)).

    The outer law (10) needs xdot as well as x; a second predictor on this model
    (``integrators=1`` -> second-order filter) gives the delay-free velocity consistently with
    the position predictor.
    """
    Ts = v.sample_time(Ts, "Ts")
    g = v.positive_float(g, "g")
    return NominalModel(num=(Ts * g,), den_stable=(1.0,), integrators=1, gain_sign=gain_sign, Ts=Ts)


# --------------------------------------------------------------------------------------
# design
# --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class FSPDesign:
    """A filtered Smith predictor (Sec. V-C) for one channel; polynomials descending in z.

    Attributes
    ----------
    d : int
        Delay in outer samples (tau = d T_s^o).
    alpha : float
        Filter pole (12).
    a : tuple of float
        Numerator of F_r padded to the filter order + 1 entries; for the paper's 3rd-order
        filter this is ``(a3, a2, a1, a0)`` of (12) (``a3 = 0``).
    Fr_num, Fr_den : tuple of float
        F_r(z) = Fr_num / Fr_den, ``Fr_den = (z - alpha)^(n+1)``.
    S_num, S_den : tuple of float
        S(z) = S_num / S_den after exact cancellation of the plant's (z-1)^n.
    p_x : tuple of float
        Quotient of ``(D_r z^d - N_r) / (z - 1)^(n+1)``.
    Ts : float
        Outer sample time.
    nominal : NominalModel
        The delay-free model H_n used.
    """

    d: int
    alpha: float
    a: tuple[float, ...]
    Fr_num: tuple[float, ...]
    Fr_den: tuple[float, ...]
    S_num: tuple[float, ...]
    S_den: tuple[float, ...]
    p_x: tuple[float, ...]
    Ts: float
    nominal: NominalModel

    @property
    def order(self) -> int:
        """Filter order ``integrators + 1`` (3 for the paper)."""
        return len(self.Fr_den) - 1

    def S_poles(self) -> v.Eigenvalues:
        """Poles of S(z) (numerically, for checking only)."""
        return np.roots(self.S_den) if len(self.S_den) > 1 else np.zeros(0)

    def Fr_at_1(self) -> float:
        """F_r(1), equal to 1 by construction (step-disturbance rejection)."""
        return float(np.polyval(self.Fr_num, 1.0) / np.polyval(self.Fr_den, 1.0))


def _check_d(d: object) -> int:
    if isinstance(d, bool) or not isinstance(d, (int, np.integer)):
        raise ConfigError("d", f"must be an int >= 0 (delay in outer samples), got {d!r}")
    if d < 0:
        raise ConfigError("d", f"must be >= 0, got {d}")
    return int(d)


def _check_alpha(alpha: object) -> float:
    if isinstance(alpha, bool) or not isinstance(alpha, (int, float, np.floating)):
        raise ConfigError("alpha", f"must be a number in (0, 1), got {alpha!r}")
    a = float(alpha)
    if not (0.0 < a < 1.0):
        raise ConfigError("alpha", f"must be in the open interval (0, 1), got {alpha!r}")
    return a


def filter_numerator(d: int, alpha: float, order: int = 3) -> tuple[float, ...]:
    """N_r of (12): remainder of ``(z - alpha)^order z^d`` divided by ``(z - 1)^order``.

    Returned padded to ``order + 1`` coefficients (descending), e.g. ``(a3, a2, a1, a0)``.
    """
    d = _check_d(d)
    alpha = _check_alpha(alpha)
    _, _, nr = _filter_exact(d, alpha, order)
    return _floats(nr)


def _filter_exact(d: int, alpha: float, order: int) -> tuple[Poly, Poly, Poly]:
    """Return (D_r, quotient p_x, N_r padded) exactly."""
    one_m = [Fraction(1), Fraction(-1)]
    Dr = _ppow([Fraction(1), -Fraction(alpha)], order)
    Drzd = Dr + [Fraction(0)] * d
    q, r = _pdivmod(Drzd, _ppow(one_m, order))
    nr = [Fraction(0)] * (order + 1 - len(r)) + r
    return Dr, q, nr


def design_fsp(d: int, alpha: float, Ts: float = paper.T_s_o, nominal: NominalModel | None = None) -> FSPDesign:
    """Design the filtered Smith predictor of Sec. V-C for delay ``d`` and filter pole ``alpha``.

    Parameters
    ----------
    d : int
        Delay in outer samples, ``d = tau / T_s^o >= 0`` (eq. (11)).
    alpha : float
        Tuning pole of (12), in (0, 1).
    Ts : float
        Outer sample time (s); used for the default nominal model.
    nominal : NominalModel, optional
        Delay-free nominal model H_n; default the paper's double integrator (11) for the
        theta_r -> x channel.

    Returns
    -------
    FSPDesign
        Exact F_r (12) and S = H_n (1 - F_r z^-d). With ``d = 0`` this is still the formal
        design (F_r(z) = 1 - (z-1)^(n+1)/(z-alpha)^(n+1), S = H_n (z-1)^(n+1)/(z-alpha)^(n+1));
        nominally X_p = X. :class:`FSPChannel` bypasses it for d = 0 (see there).

    Raises
    ------
    ConfigError
        ``d`` negative / not int, ``alpha`` outside (0, 1), bad ``Ts`` or ``nominal``.
    """
    d = _check_d(d)
    alpha = _check_alpha(alpha)
    Ts = v.sample_time(Ts, "Ts")
    if nominal is None:
        nominal = double_integrator(Ts)
    elif not isinstance(nominal, NominalModel):
        raise ConfigError("nominal", f"must be a NominalModel, got {type(nominal).__name__}")
    elif nominal.Ts is not None and not math.isclose(nominal.Ts, Ts, rel_tol=1e-9):
        raise ConfigError("nominal", f"model is for Ts={nominal.Ts}, design asked for Ts={Ts}")
    order = nominal.integrators + 1
    Dr, px, nr = _filter_exact(d, alpha, order)
    sgn = Fraction(nominal.gain_sign)
    num = [Fraction(c) for c in nominal.num]
    den_s = [Fraction(c) for c in nominal.den_stable]
    S_num = _pmul(_pmul([sgn * c for c in num], [Fraction(1), Fraction(-1)]), px)
    S_den = _pmul(den_s, Dr + [Fraction(0)] * d)
    return FSPDesign(
        d=d,
        alpha=alpha,
        a=_floats(nr),
        Fr_num=_floats(nr),
        Fr_den=_floats(Dr),
        S_num=_floats(S_num),
        S_den=_floats(S_den),
        p_x=_floats(px),
        Ts=Ts,
        nominal=nominal,
    )


def for_y_channel(design: FSPDesign) -> FSPDesign:
    """The same predictor for the phi_r -> y channel: H_y = -H_x (eq. (11)), so S flips sign.

    F_r is unchanged (it does not depend on the plant gain).
    """
    nom = design.nominal
    flipped = NominalModel(nom.num, nom.den_stable, nom.integrators, -nom.gain_sign, nom.Ts)
    return FSPDesign(
        d=design.d,
        alpha=design.alpha,
        a=design.a,
        Fr_num=design.Fr_num,
        Fr_den=design.Fr_den,
        S_num=tuple(-c for c in design.S_num),
        S_den=design.S_den,
        p_x=design.p_x,
        Ts=design.Ts,
        nominal=flipped,
    )


def divisibility_remainder(design: FSPDesign) -> tuple[float, ...]:
    """Remainder of ``(D_r z^d - N_r) / (z - 1)^(n+1)`` recomputed in floating point (~0)."""
    Drzd = np.concatenate([design.Fr_den, np.zeros(design.d)])
    nr = np.concatenate([np.zeros(len(Drzd) - len(design.Fr_num)), design.Fr_num])
    div = np.poly(np.ones(design.order))
    _, r = np.polydiv(Drzd - nr, div)
    return tuple(float(x) for x in r)


def nominal_from_inner(inner: object, axis: str = "x", Ts: float = paper.T_s_o) -> NominalModel:
    """Richer nominal model: closed inner attitude loop (resampled at ``Ts``) times the double integrator.

    theta_r -> x (``axis='x'``) or phi_r -> y (``axis='y'``), built from the ZOH model of
    [angle, rate, position, velocity] at T_s^i with the inner gain K_i, lifted to T_s^o by
    holding the reference for T_s^o/T_s^i inner ticks. The two integrators are structural
    (exact); ``den_stable`` is the characteristic polynomial of the attitude closed loop.

    Parameters
    ----------
    inner : mambo.design.inner_lqr.InnerDesign
    axis : {'x', 'y'}
    Ts : float
        Outer sample time (integer multiple of ``inner.Ts``).
    """
    from mambo.design.inner_lqr import InnerDesign, lifted_channel

    if not isinstance(inner, InnerDesign):
        raise ConfigError("inner", f"must be an InnerDesign, got {type(inner).__name__}")
    if axis not in ("x", "y"):
        raise ConfigError("axis", f"must be 'x' or 'y', got {axis!r}")
    Ts = v.sample_time(Ts, "Ts")
    Acl, Bcl, Ccl = lifted_channel(inner, axis, Ts)
    A11 = Acl[:2, :2]
    den_s = np.real(np.poly(A11))
    # exact structural denominator: den_s (z-1)^2; numerator of C adj(zI-A) B (SISO, D=0):
    # num = charpoly(A - B C) - charpoly(A)
    den_full = np.polymul(den_s, [1.0, -2.0, 1.0])
    num = np.real(np.poly(Acl - Bcl @ Ccl)) - den_full
    num = np.trim_zeros(num, "f")
    sign = 1 if axis == "x" else -1
    num = sign * num  # store magnitude; gain_sign carries the sign
    return NominalModel(num=tuple(num), den_stable=tuple(den_s), integrators=2, gain_sign=sign, Ts=Ts)


# --------------------------------------------------------------------------------------
# runtime
# --------------------------------------------------------------------------------------
_Factory = Callable[[tuple[float, ...], tuple[float, ...]], Callable[["_DF2T", float], float]]
_UNROLLED: dict[int, _Factory] = {}


def _unrolled(n: int) -> _Factory:
    """A factory of :meth:`_DF2T.step` for a filter of ``n`` states written out (no loop, the
    coefficients in closure cells; ~0.6x the loop's time at n = 7): the same expressions in
    the same order, so the same floats bit for bit. Made once per order."""
    known = _UNROLLED.get(n)
    if known is not None:
        return known
    bs = ", ".join(f"b{i}" for i in range(n + 1))
    as_ = ", ".join(f"a{i}" for i in range(n + 1))
    lines = ["def factory(b, a):", f"    ({bs},) = b", f"    ({as_},) = a", "    def step(self, x):"]
    if n == 0:
        lines.append("        return b0 * x + 0.0")
    else:
        lines += ["        zs = self.zs", "        y = b0 * x + zs[0]"]
        terms = [f"b{i + 1} * x - a{i + 1} * y + zs[{i + 1}]" for i in range(n - 1)]
        terms.append(f"b{n} * x - a{n} * y")
        lines += [f"        self.zs = [{', '.join(terms)}]", "        return y"]
    lines.append("    return step")
    ns: dict[str, Any] = {}
    exec("\n".join(lines), ns)  # noqa: S102 - generated from the order only, no outside text
    made: _Factory = ns["factory"]
    _UNROLLED[n] = made
    return made


class _DF2T:
    """Direct-form-II-transposed IIR filter on plain floats (same convention as scipy lfilter).

    ``zs`` is replaced by a new list at each :meth:`step` (never shared: read it, or assign
    a list of the same length)."""

    __slots__ = ("b", "a", "zs", "_step")

    def __init__(self, b: Sequence[float], a: Sequence[float]) -> None:
        n = max(len(a), len(b))
        a0 = float(a[0])
        bb = [0.0] * (n - len(b)) + [float(x) / a0 for x in b]
        aa = [float(x) / a0 for x in a] + [0.0] * (n - len(a))
        # b and a aligned in powers of z^-1: pad b on the left = same degree as a (proper)
        self.b = bb
        self.a = aa
        self.zs = [0.0] * (n - 1)
        self._step = _unrolled(n - 1)(tuple(bb), tuple(aa))

    def set_steady(self, x_in: float, y_out: float) -> None:
        """Set the state to the equilibrium for constant input x_in and output y_out."""
        n = len(self.zs)
        # z_{n-1} = b_n x - a_n y ; z_i = b_{i+1} x - a_{i+1} y + z_{i+1}
        acc = 0.0
        for i in range(n - 1, -1, -1):
            acc += self.b[i + 1] * x_in - self.a[i + 1] * y_out
            self.zs[i] = acc

    def step(self, x: float) -> float:
        """y[k] from x[k]: ``y = b0 x + z0``, ``z_i = b_(i+1) x - a_(i+1) y + z_(i+1)``,
        ``z_(n-1) = b_n x - a_n y`` (:func:`_unrolled`)."""
        return self._step(self, x)


class FSPChannel:
    """Runtime filtered Smith predictor for one channel (Fig. 3b), pure Python floats.

    Timing convention (outer tick k, period T_s^o):

    * ``x_meas`` is the position measured at tick k, x[k];
    * ``u_prev`` is the command the outer controller *issued* at tick k-1 (theta_r[k-1] for
      the x channel, after any saturation, before the network delay: i.e. the value that
      reaches the drone at tick k-1+d);
    * ``step`` returns ``x_p[k] = (F_r X)[k] + (S U)[k]``. Because H_n is strictly proper,
      S is strictly proper, so x_p[k] depends on u[k-1], u[k-2], ... only; internally the
      filter realizes ``z S(z)`` (biproper) driven by ``u[k-1]``. The controller then
      computes u[k] from x_p[k] and calls ``step`` at tick k+1 with it.

    With ``d == 0`` and ``bypass_zero_delay=True`` (default) there is nothing to predict and
    ``step`` returns ``x_meas`` unchanged (the paper's n_tau = 0 case runs without FSP).

    Parameters
    ----------
    design : FSPDesign
    x0 : float
        Initial position: the filters start at the equilibrium x_p = x = x0, u = 0.
    bypass_zero_delay : bool
    """

    __slots__ = ("d", "bypass", "_fr", "_s")

    def __init__(self, design: FSPDesign, x0: float = 0.0, bypass_zero_delay: bool = True) -> None:
        if not isinstance(design, FSPDesign):
            raise ConfigError("design", f"must be an FSPDesign, got {type(design).__name__}")
        self.d = design.d
        self.bypass = bool(bypass_zero_delay) and design.d == 0
        self._fr = _DF2T(design.Fr_num, design.Fr_den)
        # z * S(z): shift numerator one power up (S strictly proper => still proper)
        s_num = list(design.S_num)
        s_den = list(design.S_den)
        if len(s_num) >= len(s_den):
            raise ConfigError("design", "S(z) must be strictly proper")
        self._s = _DF2T(s_num + [0.0], s_den)
        self.reset(x0)

    def reset(self, x0: float = 0.0) -> None:
        """Reset to the equilibrium x = x_p = x0 with zero past commands."""
        self._fr.set_steady(float(x0), float(x0))
        self._s.set_steady(0.0, 0.0)

    def step(self, x_meas: float, u_prev: float) -> float:
        """One outer tick: return x_p[k] from x[k] and the command issued at tick k-1."""
        if self.bypass:
            return x_meas
        fr, s = self._fr, self._s
        return fr._step(fr, x_meas) + s._step(s, u_prev)
