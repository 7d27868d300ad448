"""All designs of the paper in one summary: the ``groundstation design`` contract.

:func:`design_all` runs every design (inner LQR, outer LQR, Kalman, filtered Smith
predictors) and returns a JSON-ready dict (see ``docs/design.md`` for the keys);
:func:`format_text` renders it for people; :func:`design_table_markdown` produces the table
embedded in ``docs/design.md`` (a test checks the doc against the code).
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from mambo import paper
from mambo.design import inner_lqr, kalman, outer_lqr, smith_predictor
from mambo.errors import ConfigError
from mambo.vehicle.linear import INNER_INPUTS, INNER_STATES, OUTER_AUG_STATES, OUTER_INPUTS

WEIGHT_KEYS: tuple[str, ...] = ("Q_i", "R_i", "Q_eo", "R_eo", "delta", "w_Q", "w_R")
"""Keys a weights TOML file may set (all optional; defaults: the paper's Sec. VI)."""

NOMINALS: tuple[str, ...] = ("double_integrator", "inner_loop")
"""FSP nominal models: the paper's (11), or the closed inner loop times the double integrator."""


def load_weights(path: str | Path) -> dict[str, Any]:
    """Read a weights TOML file; unknown keys raise ConfigError naming the key."""
    p = Path(path)
    try:
        data = tomllib.loads(p.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ConfigError("--weights", f"cannot read {p}: {exc.strerror or exc}") from exc
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError("--weights", f"{p}: invalid TOML: {exc}") from exc
    return check_weights(data)


def check_weights(data: Mapping[str, Any]) -> dict[str, Any]:
    """Validate the key set of a weights mapping (values are validated by the designs)."""
    for k in data:
        if k not in WEIGHT_KEYS:
            raise ConfigError(k, f"unknown weights key (known: {', '.join(WEIGHT_KEYS)})")
    return dict(data)


def _c(z: complex) -> list[float]:
    return [float(np.real(z)), float(np.imag(z))]


def _poles(p: NDArray[np.inexact]) -> list[list[float]]:
    return [_c(z) for z in np.sort_complex(np.asarray(p, dtype=complex))]


def _mat(M: NDArray[np.float64]) -> list[list[float]]:
    return [[float(x) for x in row] for row in np.asarray(M)]


def cascade_spectral_radius(inner: inner_lqr.InnerDesign, outer: outer_lqr.OuterDesign, axis: str = "x") -> float:
    """Spectral radius of outer LQR + closed inner loop (lifted to T_s^o), no delay, one axis.

    Checks that the outer design, made for the ideal model (8), still stabilizes the plant
    when the inner loop is not infinitely fast.
    """
    A, B, _ = inner_lqr.lifted_channel(inner, axis, outer.Ts)
    row = 1 if axis == "x" else 0
    cols = [0, 2, 4] if axis == "x" else [1, 3, 5]
    kp, kv, ki = (outer.K[row, c] for c in cols)
    M = np.zeros((5, 5))
    M[:4, :4] = A - B @ np.array([[0.0, 0.0, kp, kv]])
    M[:4, 4:5] = -B * ki
    M[4, 2] = -outer.Ts
    M[4, 4] = 1.0
    return float(np.max(np.abs(np.linalg.eigvals(M))))


def fsp_cases(delays: Iterable[int] | None = None, alphas: Iterable[float] | None = None) -> list[tuple[int, float]]:
    """The paper's two FSP cases, then the requested (d, alpha) pairs (alpha broadcast if one)."""
    cases = [(d, a) for d, a, _ in paper.FSP_PAPER]
    delays = list(delays or [])
    alphas = list(alphas or [])
    if alphas and not delays:
        raise ConfigError("--alpha", "needs --delay")
    if delays:
        if not alphas:
            raise ConfigError("--alpha", "give one alpha, or one per --delay")
        if len(alphas) == 1:
            alphas = alphas * len(delays)
        if len(alphas) != len(delays):
            raise ConfigError("--alpha", f"got {len(alphas)} values for {len(delays)} delays")
        for d, a in zip(delays, alphas, strict=True):
            if (d, a) not in cases:
                cases.append((d, a))
    return cases


def design_all(
    weights: Mapping[str, Any] | None = None,
    cases: Iterable[tuple[int, float]] | None = None,
    nominal: str = "double_integrator",
) -> dict[str, Any]:
    """Run every design and return the JSON contract (plain lists/floats/str)."""
    w = check_weights(weights or {})
    if nominal not in NOMINALS:
        raise ConfigError("nominal", f"must be one of {NOMINALS}, got {nominal!r}")
    try:
        inner = inner_lqr.design_inner(w.get("Q_i", paper.Q_i), w.get("R_i", paper.R_i))
    except ConfigError as exc:
        raise ConfigError({"Q": "Q_i", "R": "R_i"}.get(exc.key, exc.key), str(exc).split(": ", 1)[-1]) from exc
    try:
        outer = outer_lqr.design_outer(w.get("Q_eo", paper.Q_eo), w.get("R_eo", paper.R_eo), w.get("delta", paper.delta))
    except ConfigError as exc:
        raise ConfigError({"Q": "Q_eo", "R": "R_eo"}.get(exc.key, exc.key), str(exc).split(": ", 1)[-1]) from exc
    kf = kalman.design_kalman(w.get("w_Q", paper.w_Q), w.get("w_R", paper.w_R))
    kf0 = kalman.design_kalman(w.get("w_Q", paper.w_Q), w.get("w_R", paper.w_R), use_ultrasound=False)
    ch = inner_lqr.channel_poles(inner)
    att = np.concatenate([ch["phi"], ch["theta"]])
    att_slow = float(np.min(np.abs(att)))
    outer_fast = float(np.max(np.abs(outer.poles_s)))
    nom_x = None if nominal == "double_integrator" else smith_predictor.nominal_from_inner(inner, "x", outer.Ts)

    fsp = []
    for d, a in (cases if cases is not None else fsp_cases()):
        f = smith_predictor.design_fsp(d, a, outer.Ts, nominal=nom_x)
        fsp.append({
            "d": f.d,
            "alpha": f.alpha,
            "a": list(f.a),
            "tau": f.d * f.Ts,
            "Fr_num": list(f.Fr_num),
            "Fr_den": list(f.Fr_den),
            "S_num": list(f.S_num),
            "S_den": list(f.S_den),
            "S_max_pole_abs": float(np.max(np.abs(f.S_poles()))) if len(f.S_den) > 1 else 0.0,
            "channel": "theta_r->x (phi_r->y: S with opposite sign)",
            "nominal": nominal,
        })
    return {
        "paper": "Networked control of a Parrot Mambo drone",
        "Ts": {"inner": inner.Ts, "outer": outer.Ts},
        "inner": {
            "K": _mat(inner.K),
            "K_continuous": _mat(inner.K_continuous),
            "poles": _poles(inner.poles_s),
            "poles_z": _poles(inner.poles_z),
            "channel_poles": {k: _poles(p) for k, p in ch.items()},
            "spectral_radius": inner.spectral_radius,
            "states": list(INNER_STATES),
            "inputs": list(INNER_INPUTS),
            "design": "discrete dlqr on ZOH of (6) at T_s^i; poles as log(z)/Ts (rad/s)",
        },
        "outer": {
            "K": _mat(outer.K),
            "K_continuous": _mat(outer.K_continuous),
            "poles": _poles(outer.poles_s),
            "poles_z": _poles(outer.poles_z),
            "spectral_radius": outer.spectral_radius,
            "delta": outer.delta,
            "N": _mat(outer.N),
            "decoupled": outer.is_decoupled,
            "decoupling_residual": outer.decoupling_residual,
            "pid_x": _pid(outer.pid_x),
            "pid_y": _pid(outer.pid_y),
            "states": list(OUTER_AUG_STATES),
            "inputs": list(OUTER_INPUTS),
            "law": "u = -K x_eo + delta N r",
            "integrator": "e_i[k+1] = e_i[k] + Ts*(r[k] - p[k])",
            "cascade_spectral_radius": {"x": cascade_spectral_radius(inner, outer, "x"),
                                        "y": cascade_spectral_radius(inner, outer, "y")},
            "design": "discrete dlqr at T_s^o on ZOH of (8) + forward-Euler integrators",
        },
        "separation": {
            "inner_attitude_slowest_rad_s": att_slow,
            "outer_fastest_rad_s": outer_fast,
            "ratio": att_slow / outer_fast,
        },
        "kalman": {
            "K": _mat(kf.K),
            "states": list(kf.states),
            "measurements": list(kf.measurements),
            "inputs": list(kf.inputs),
            "A_d": _mat(kf.A_d),
            "B_d": _mat(kf.B_d),
            "C_d": _mat(kf.C_d),
            "Q_diag": [float(x) for x in np.diag(kf.Q)],
            "R_diag": [float(x) for x in np.diag(kf.R)],
            "error_spectral_radius": kf.spectral_radius,
            "std": {s: kf.std(s) for s in kf.states},
            "form": "s_pred = A_d s + B_d u; s = s_pred + K (y - C_d s_pred)",
            "takeoff": {
                "K": _mat(kf0.K),
                "undetectable": list(kf0.undetectable),
                "detectable_error_spectral_radius": kf0.detectable_spectral_radius,
            },
        },
        "fsp": fsp,
    }


def _pid(p: outer_lqr.AxisPID) -> dict[str, float]:
    return {"kp": p.kp, "ki": p.ki, "kd": p.kd, "kff": p.kff, "sign": p.sign}


def _fmt(x: float) -> str:
    return f"{x:.4g}"


def _fmt_pole(p: list[float]) -> str:
    re, im = p
    if abs(im) < 1e-9 * max(1.0, abs(re)):
        return f"{re:.4g}"
    return f"{re:.4g}{'+' if im >= 0 else '-'}{abs(im):.4g}j"


def _fmt_mat(M: list[list[float]], indent: str = "    ") -> str:
    return "\n".join(indent + "  ".join(f"{x:11.4g}" for x in row) for row in M)


def format_text(s: Mapping[str, Any]) -> str:
    """Human-readable rendering of :func:`design_all`."""
    i, o, k = s["inner"], s["outer"], s["kalman"]
    lines = [
        f"{s['paper']} -- designs (T_s^i = {s['Ts']['inner']} s, T_s^o = {s['Ts']['outer']} s)",
        "",
        f"Inner loop LQR K_i (eq. 7), {i['design']}",
        f"  states {', '.join(i['states'])}; inputs {', '.join(i['inputs'])}",
        _fmt_mat(i["K"]),
        "  continuous LQR gain for comparison:",
        _fmt_mat(i["K_continuous"]),
        "  closed-loop poles (rad/s): " + ", ".join(_fmt_pole(p) for p in i["poles"]),
        "  per channel: " + "; ".join(f"{c}: " + ", ".join(_fmt_pole(p) for p in ps) for c, ps in i["channel_poles"].items()),
        f"  spectral radius {i['spectral_radius']:.6f}",
        "",
        f"Outer loop LQR K_eo (eq. 10), {o['design']}",
        f"  states {', '.join(o['states'])}; inputs {', '.join(o['inputs'])}",
        _fmt_mat(o["K"]),
        "  closed-loop poles (rad/s): " + ", ".join(_fmt_pole(p) for p in o["poles"]),
        f"  spectral radius {o['spectral_radius']:.6f}; decoupled: {o['decoupled']} (residual {o['decoupling_residual']:.2g})",
        f"  law {o['law']}, delta = {o['delta']}, {o['integrator']}",
        "  N (Remark 2):",
        _fmt_mat(o["N"]),
        "  continuous LQR gain for comparison:",
        _fmt_mat(o["K_continuous"]),
        "  PID form u = sign*(kp (r-p) + ki e_i - kd pdot + kff r):",
        "    x (theta_r): " + ", ".join(f"{n}={_fmt(v)}" for n, v in o["pid_x"].items()),
        "    y (phi_r):   " + ", ".join(f"{n}={_fmt(v)}" for n, v in o["pid_y"].items()),
        f"  cascade with real inner loop, no delay: spectral radius x {o['cascade_spectral_radius']['x']:.6f}, y {o['cascade_spectral_radius']['y']:.6f}",
        f"  time-scale separation: slowest attitude pole {s['separation']['inner_attitude_slowest_rad_s']:.3g} rad/s"
        f" / fastest outer pole {s['separation']['outer_fastest_rad_s']:.3g} rad/s = {s['separation']['ratio']:.2f}",
        "",
        "Kalman filter K_inf (Sec. IV)",
        f"  states {', '.join(k['states'])}",
        f"  measurements {', '.join(k['measurements'])}",
        _fmt_mat(k["K"]),
        f"  error-dynamics spectral radius {k['error_spectral_radius']:.9f}",
        "  steady-state error std: " + ", ".join(f"{n} {_fmt(v)}" for n, v in k["std"].items()),
        f"  take-off variant (no ultrasound): undetectable {k['takeoff']['undetectable']},"
        f" detectable-part spectral radius {k['takeoff']['detectable_error_spectral_radius']:.9f}",
        "",
        "Filtered Smith predictors (eq. 12), theta_r -> x channel",
    ]
    for f in s["fsp"]:
        lines.append(
            f"  d={f['d']:2d} (tau={f['tau']:.3f} s) alpha={f['alpha']:.3g}: a3..a0 = "
            + ", ".join(f"{x:.3f}" for x in f["a"])
            + f"; |S poles| max {f['S_max_pole_abs']:.4f} ({f['nominal']})"
        )
        lines.append("      F_r num " + " ".join(f"{x:.6g}" for x in f["Fr_num"]) + " / den " + " ".join(f"{x:.6g}" for x in f["Fr_den"]))
        lines.append("      S   num " + " ".join(f"{x:.6g}" for x in f["S_num"]) + " / den " + " ".join(f"{x:.6g}" for x in f["S_den"]))
    return "\n".join(lines) + "\n"


TABLE_BEGIN = "<!-- design-table:begin (generated by mambo.design.report.design_table_markdown) -->"
TABLE_END = "<!-- design-table:end -->"


def design_table_rows(s: Mapping[str, Any] | None = None) -> list[tuple[str, float]]:
    """(quantity, value) rows of the docs table; values rounded to 4 significant digits."""
    s = s if s is not None else design_all()
    i, o, k = s["inner"], s["outer"], s["kalman"]
    rows: list[tuple[str, float]] = []
    for r, inp in enumerate(i["inputs"]):
        for c, st in enumerate(i["states"]):
            if abs(i["K"][r][c]) > 1e-12:
                rows.append((f"K_i[{inp},{st}]", i["K"][r][c]))
    for ch, ps in i["channel_poles"].items():
        for n, p in enumerate(ps):
            rows.append((f"inner {ch} pole {n} re (rad/s)", p[0]))
            rows.append((f"inner {ch} pole {n} abs im (rad/s)", abs(p[1])))
    for r, inp in enumerate(o["inputs"]):
        for c, st in enumerate(o["states"]):
            if abs(o["K"][r][c]) > 1e-9:
                rows.append((f"K_eo[{inp},{st}]", o["K"][r][c]))
    outer_poles = sorted((round(p[0], 6), round(abs(p[1]), 6)) for p in o["poles"])
    for n, (re, im) in enumerate(outer_poles):
        rows.append((f"outer pole {n} re (rad/s)", re))
        rows.append((f"outer pole {n} abs im (rad/s)", im))
    rows.append(("outer spectral radius", o["spectral_radius"]))
    rows.append(("cascade spectral radius x", o["cascade_spectral_radius"]["x"]))
    rows.append(("separation ratio", s["separation"]["ratio"]))
    for gain in ("kp", "ki", "kd", "kff"):
        rows.append((f"pid_x {gain}", o["pid_x"][gain]))
    rows.append(("kalman 1 - spectral radius", 1.0 - k["error_spectral_radius"]))
    for st in ("z", "zdot", "phi", "theta", "b"):
        rows.append((f"kalman std {st}", k["std"][st]))
    rows.append(("kalman takeoff 1 - detectable spectral radius", 1.0 - k["takeoff"]["detectable_error_spectral_radius"]))
    for f in s["fsp"]:
        for name, x in zip(("a3", "a2", "a1", "a0"), f["a"], strict=False):
            rows.append((f"fsp d={f['d']} alpha={f['alpha']} {name}", x))
    return [(q, float(f"{x:.4g}") if x != 0 else 0.0) for q, x in rows]


def design_table_markdown(s: Mapping[str, Any] | None = None) -> str:
    """The marked markdown table embedded in docs/design.md."""
    lines = [TABLE_BEGIN, "", "| quantity | value |", "|---|---|"]
    for q, x in design_table_rows(s):
        lines.append(f"| {q} | {x:.4g} |")
    lines += ["", TABLE_END]
    return "\n".join(lines)


def parse_table(text: str) -> list[tuple[str, float]]:
    """Parse the marked table out of a markdown document."""
    try:
        body = text.split(TABLE_BEGIN, 1)[1].split(TABLE_END, 1)[0]
    except IndexError as exc:
        raise ConfigError("docs/design.md", "design table markers not found") from exc
    rows = []
    for line in body.splitlines():
        line = line.strip()
        if not line.startswith("|") or line.startswith("|---") or line.startswith("| quantity"):
            continue
        q, x = (c.strip() for c in line.strip("|").split("|"))
        rows.append((q, float(x)))
    return rows


def close(a: float, b: float) -> bool:
    """Equality within the table's rounding (4 significant digits)."""
    return math.isclose(a, b, rel_tol=1e-3, abs_tol=1e-12)
