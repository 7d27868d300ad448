"""Design variants of the experiment, selectable with ``--variant``.

``paper`` is the literal design of Sec. VI. The others exist because the literal design does
not reproduce the paper's claims in the emulator; :mod:`experiments.analysis` and
``docs/paper-reproduction.md`` explain why. Every variant keeps the paper's outer-loop
weights (Q_eo, R_eo, delta) and the paper's alpha for each delay.

- ``paper``: Q_i, R_i of Sec. VI; FSP nominal model = the double integrator (11).
- ``inner-model``: same gains; the FSP nominal model includes the closed inner attitude loop
  (:func:`mambo.design.smith_predictor.nominal_from_inner`), i.e. what the outer loop really
  drives.
- ``separated``: the inner-loop attitude weights Q_i(phi), Q_i(theta) multiplied by
  ``ATTITUDE_WEIGHT_SCALE`` so that the inner attitude loop is again much faster than the outer
  loop (the assumption of Sec. III); FSP nominal = double integrator (11).
- ``separated-inner-model``: both changes.

Any of them with ``+uio`` (e.g. ``inner-model+uio``): the same design plus the station's
unknown-input observer (:mod:`mambo.design.uio`, ``drones.<id>.uio = true``), which
estimates and cancels the unknown horizontal acceleration (wind, drag, mass error).

Any of them with ``+lqg`` (e.g. ``inner-model+lqg``): the same drone, and the station's outer
loop designed on the cascade (:func:`mambo.design.uio.design_lqg`): the observer (a
Gauss-Markov gust model) predicts the whole channel state through the delay and law (10)
plus the observer's compensation feed it back (LQG; docs/resilience.md, section 1). The
observer is on (as ``+uio``); the attack detector keeps its default observer.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mambo import paper
from mambo.design.inner_lqr import InnerDesign, design_inner
from mambo.design.outer_lqr import OuterDesign, design_outer
from mambo.design.smith_predictor import FSPDesign, design_fsp, nominal_from_inner
from mambo.errors import ConfigError

ATTITUDE_WEIGHT_SCALE = 100.0
"""Scale on Q_i(phi), Q_i(theta) of the ``separated`` variants (moves the slow attitude pole
from -3.6 rad/s to about -26 rad/s, 14x the outer-loop bandwidth)."""

ALPHA_BY_DELAY = {d: a for d, a, _ in paper.FSP_PAPER}
"""The paper's alpha per n_tau (Sec. VI); other delays use :data:`DEFAULT_ALPHA`."""
DEFAULT_ALPHA = 0.8


@dataclass(frozen=True, slots=True)
class Variant:
    """A named design choice."""

    name: str
    separated: bool
    """Inner attitude weights scaled by ATTITUDE_WEIGHT_SCALE."""
    inner_model: bool
    """FSP nominal model includes the closed inner loop."""
    description: str
    uio: bool = False
    """The station's unknown-input observer is on (``<name>+uio`` or ``+lqg``)."""
    lqg: bool = False
    """The outer loop is the LQG of :func:`mambo.design.uio.design_lqg` (``<name>+lqg``)."""


VARIANTS: dict[str, Variant] = {
    "paper": Variant("paper", False, False, "literal Sec. VI design"),
    "inner-model": Variant("inner-model", False, True,
                           "paper gains; Smith predictor models the closed inner loop"),
    "separated": Variant("separated", True, False,
                         f"Q_i(phi, theta) x{ATTITUDE_WEIGHT_SCALE:g} (time-scale separation); paper predictor"),
    "separated-inner-model": Variant("separated-inner-model", True, True,
                                     "time-scale separation and inner-loop-aware predictor"),
}
RECOMMENDED = "inner-model"
UIO_SUFFIX = "+uio"
"""``<variant>+uio``: the variant with the station's unknown-input observer."""
LQG_SUFFIX = "+lqg"
"""``<variant>+lqg``: the variant with the LQG outer loop through the observer."""
LQG_WEIGHTS: dict[str, float] = {"rho": 0.02, "q_i": 1.0, "q_vel": 0.3, "delta": 0.85, "q_v": 0.07}
"""Weights of the ``+lqg`` outer loop (:func:`mambo.design.uio.design_lqg`; the gust model
is the Dryden of the gust table, 1 m/s rms, L/V = 2 s) and its observer's ``q_v``: chosen on
seed 1 from a grid (docs/resilience.md) as the one that keeps gusts <= 1.3x today's calm IAE
*and* every delay-mismatch point no worse than today (q_v = 0.01, rho = 0.1 had 1.21x but
2.7 / 6.9 for a delay over-estimated by 2 samples at n_tau = 4 / 8)."""


def variant_names() -> list[str]:
    """Every selectable name: the variants, then each with ``+uio``."""
    return [*VARIANTS, *(k + UIO_SUFFIX for k in VARIANTS), *(k + LQG_SUFFIX for k in VARIANTS)]


def get_variant(name: str) -> Variant:
    base, uio, lqg = name, False, False
    if name.endswith(UIO_SUFFIX):
        base, uio = name[: -len(UIO_SUFFIX)], True
    elif name.endswith(LQG_SUFFIX):
        base, uio, lqg = name[: -len(LQG_SUFFIX)], True, True
    try:
        v = VARIANTS[base]
    except KeyError:
        raise ConfigError("variant", f"unknown variant {name!r}; known: {', '.join(variant_names())}") from None
    if lqg:
        return Variant(name, v.separated, v.inner_model, v.description + "; LQG outer loop through the observer",
                       uio=True, lqg=True)
    if not uio:
        return v
    return Variant(name, v.separated, v.inner_model, v.description + "; unknown-input observer", uio=True)


def inner_weights(variant: Variant) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """(Q_i diagonal, R_i diagonal) of the variant."""
    q = list(paper.Q_i)
    if variant.separated:
        q[1] *= ATTITUDE_WEIGHT_SCALE
        q[2] *= ATTITUDE_WEIGHT_SCALE
    return tuple(q), tuple(paper.R_i)


def designs(variant: Variant, delay: int, compensation: str, *, d_predictor: int | None = None,
            alpha: float | None = None) -> tuple[InnerDesign, OuterDesign, FSPDesign | None]:
    """Inner, outer and predictor designs of a case (predictor None without compensation)."""
    if compensation not in ("fsp", "none"):
        raise ConfigError("compensation", f"must be 'fsp' or 'none', got {compensation!r}")
    q, r = inner_weights(variant)
    inner = design_inner(Q=np.diag(q), R=np.diag(r))
    outer = design_outer()
    d = delay if d_predictor is None else d_predictor
    if variant.lqg:
        from mambo.design.uio import design_lqg, outer_with_lqg

        w = LQG_WEIGHTS
        outer = outer_with_lqg(outer, design_lqg(inner, d if compensation == "fsp" else 0, outer.Ts, rho=w["rho"],
                                                 q_i=w["q_i"], q_vel=w.get("q_vel", 0.0), delta=w["delta"],
                                                 q_v=w.get("q_v", 0.01)))
    if compensation == "none" or d <= 0:
        return inner, outer, None
    a = alpha if alpha is not None else ALPHA_BY_DELAY.get(d, DEFAULT_ALPHA)
    nominal = nominal_from_inner(inner, "x") if variant.inner_model else None
    return inner, outer, design_fsp(d, a, nominal=nominal)
