"""Attacks on the control loop, in virtual time (issue 15; docs/resilience.md).

:func:`make_attack` builds one injected attack for :func:`experiments.closed_loop.run_case`
(``Case.attack``): on the mocap stream (what a spoofed, frozen or replayed OptiTrack stream
would deliver to the station) or on the command link (a delay pushed past tau). Times are
seconds from take-off; the paper scenario ends at 45 s and the drone then hovers at its last
reference, so attacks start at ``ATTACK_T`` = 50 s after 10 s of steady hover (the replay
attacker records exactly those 10 s).

:func:`run_attacks` (``mambo-lab experiment attacks``) runs every attack with the station's
response ``alert`` (the drone keeps flying on what it is fed: the deviation *without*
detection) and ``hold`` (level and land on the drone's own estimate), the clean flights for
the false-alarm rate, and the watermark cost-vs-delay curve; it writes tables, JSON and
figures under ``out``.
"""

from __future__ import annotations

import json
from collections import deque
from dataclasses import replace
from pathlib import Path
from typing import Any

from experiments.closed_loop import Case, Result
from experiments.paper_experiment import run_many
from protocol.messages import MocapFrame

ATTACK_T = 50.0
"""Attack start (s after take-off)."""
ATTACK_RUN = 15.0
"""How long the attacked flight goes on after ATTACK_T (s)."""
WATERMARK = 0.004
"""Default watermark std (rad) of the attack runs (see the cost-vs-delay curve)."""

ATTACKS: dict[str, dict[str, object]] = {
    "bias 2 cm": {"kind": "bias", "size": 0.02},
    "bias 5 cm": {"kind": "bias", "size": 0.05},
    "bias 10 cm": {"kind": "bias", "size": 0.10},
    "ramp 2 cm/s": {"kind": "ramp", "size": 0.02},
    "jump 20 cm, 0.1 s": {"kind": "jump", "size": 0.20, "duration": 0.1},
    "freeze": {"kind": "freeze"},
    "replay last 10 s": {"kind": "replay", "size": 10.0},
    "second source (+30 cm)": {"kind": "spoof", "size": 0.30},
    "delay +90 ms past tau": {"kind": "delay", "size": 0.09},
}
"""The attack table (name -> make_attack parameters; ``t`` defaults to ATTACK_T)."""


class Attack:
    """One injected attack: ``mocap(t, frame) -> frames to deliver`` every emulator tick
    with a frame, ``extra_delay(t)`` (s) added to each command sent at station time t."""

    def __init__(self, kind: str, t: float, size: float = 0.0, duration: float = 0.1, *,
                 t_offset: float = 0.0) -> None:
        if kind not in ("bias", "ramp", "jump", "freeze", "replay", "spoof", "delay"):
            raise ValueError(f"unknown attack kind {kind!r}")
        self.kind = kind
        self.t = float(t)
        """Start, s from take-off."""
        self.t0 = float(t) + t_offset
        """Start on the station clock."""
        self.size = float(size)
        self.duration = float(duration)
        self._rec: deque[MocapFrame] = deque()
        self._frozen: MocapFrame | None = None
        self._seq = 0
        self._play: list[MocapFrame] = []
        self._i = 0
        self._spoof_seq = 1_000_000

    def extra_delay(self, t: float) -> float:
        return self.size if self.kind == "delay" and t >= self.t0 else 0.0

    def mocap(self, t: float, f: MocapFrame) -> list[MocapFrame]:
        k = self.kind
        if k == "replay" and t < self.t0:
            self._rec.append(f)
            while self._rec and self._rec[0].t < t - self.size:
                self._rec.popleft()
        if t < self.t0 or k == "delay":
            self._frozen = f
            return [f]
        dt = t - self.t0
        if k == "bias":
            return [replace(f, x=f.x + self.size)]
        if k == "ramp":
            return [replace(f, x=f.x + self.size * dt)]
        if k == "jump":
            return [replace(f, x=f.x + self.size)] if dt < self.duration else [f]
        if k == "freeze":  # the last good pose, with fresh frame numbers and times
            fr = self._frozen or f
            return [replace(fr, seq=f.seq, t=f.t)]
        if k == "replay":  # the recording, looped, re-stamped
            if not self._play:
                self._play = list(self._rec) or [f]
                self._i = 0
            g = self._play[self._i % len(self._play)]
            self._i += 1
            return [replace(g, seq=f.seq, t=f.t)]
        # spoof: a second publisher with its own frame numbers and an offset pose
        self._spoof_seq += 1
        return [f, replace(f, seq=self._spoof_seq, x=f.x + self.size)]


def make_attack(params: dict[str, object], *, t_offset: float = 0.0) -> Attack:
    """An :class:`Attack` from ``{"kind": ..., "t": s from take-off, "size": ...}``."""
    p = dict(params)
    kind = str(p.pop("kind"))
    t = float(p.pop("t", ATTACK_T))  # type: ignore[arg-type]
    size = float(p.pop("size", 0.0))  # type: ignore[arg-type]
    duration = float(p.pop("duration", 0.1))  # type: ignore[arg-type]
    if p:
        raise ValueError(f"unknown attack parameters {sorted(p)}")
    return Attack(kind, t, size, duration, t_offset=t_offset)


def attack_case(name: str, *, on_attack: str = "alert", seed: int = 1, variant: str = "inner-model",
                watermark: float = WATERMARK, t: float = ATTACK_T, run: float = ATTACK_RUN) -> Case:
    params = {**ATTACKS[name], "t": t}
    return Case(delay=4, variant=variant, seed=seed, t_end=t + run, detector=True, on_attack=on_attack,
                watermark=watermark, attack=tuple(params.items()))


def detection(r: Result) -> dict[str, Any]:
    """Detection delay (s, None if missed), kinds, worst deviation (m) of an attacked run."""
    a = r.stats["attack"]
    t_att = dict(r.case.attack).get("t", ATTACK_T)
    after = [(t, k) for t, k in a["alarms"] if t >= float(t_att) - 1e-9]  # type: ignore[arg-type]
    before = [(t, k) for t, k in a["alarms"] if t < float(t_att) - 1e-9]  # type: ignore[arg-type]
    return {"delay_s": (after[0][0] - float(t_att)) if after else None,  # type: ignore[arg-type]
            "kinds": sorted({k for _, k in after}), "false_before": len(before),
            "max_deviation_m": a["max_deviation"], "crashed": r.crashed,
            "station_mode": a["station_mode"], "drone_mode": a["drone_mode"]}


def run_attacks(*, seed: int, out: Path, workers: int | None = None, clean_hours: float = 10.0,
                clean_run_s: float = 3600.0, curve: tuple[float, ...] = (0.0, 0.002, 0.004, 0.006, 0.01),
                variant: str = "inner-model") -> dict[str, Any]:
    """The attack table, false alarms per hour over ``clean_hours``, the watermark curve."""
    names = list(ATTACKS)
    cases = [attack_case(n, on_attack=resp, seed=seed, variant=variant) for n in names for resp in ("alert", "hold")]
    n_clean = max(1, round(clean_hours * 3600.0 / clean_run_s)) if clean_hours > 0 else 0
    clean = [Case(delay=4, variant=variant, seed=seed + 100 + i, t_end=clean_run_s, detector=True,
                  watermark=WATERMARK, gust=0.25, wind=(0.3, 0.0, 0.0)) for i in range(n_clean)]
    # watermark curve: IAE of the paper scenario (no attack) and replay detection delay
    wm_iae = [Case(delay=4, variant=variant, seed=seed, detector=True, watermark=w) for w in curve]
    wm_rep = [attack_case("replay last 10 s", seed=seed, variant=variant, watermark=w, run=20.0) for w in curve if w > 0]
    allc = cases + wm_iae + wm_rep + clean
    res = run_many(allc, workers=workers, label="attacks")
    i = 0
    rows = []
    for n in names:
        ra, rh = res[i], res[i + 1]
        i += 2
        da, dh = detection(ra), detection(rh)
        rows.append({"attack": n, "detected_in_s": da["delay_s"], "kinds": da["kinds"],
                     "max_dev_alert_m": da["max_deviation_m"], "max_dev_hold_m": dh["max_deviation_m"],
                     "hold_end": f"{dh['station_mode']}/{dh['drone_mode']}", "crashed": da["crashed"] or dh["crashed"]})
    iae = [r.metrics_x.iae + r.metrics_y.iae for r in res[i:i + len(wm_iae)]]
    i += len(wm_iae)
    rep = [detection(r)["delay_s"] for r in res[i:i + len(wm_rep)]]
    i += len(wm_rep)
    fa_runs = res[i:]
    hours = sum(r.case.t_end for r in fa_runs) / 3600.0
    fa_alarms = [(r.case.seed, t, k) for r in fa_runs for t, k in r.stats["attack"]["alarms"]]
    iae0 = iae[0] if curve and curve[0] == 0.0 else None
    wm_pos = [w for w in curve if w > 0]
    doc: dict[str, Any] = {
        "seed": seed, "variant": variant, "watermark": WATERMARK, "attacks": rows,
        "false_alarms": {"hours": hours, "alarms": fa_alarms, "per_hour": len(fa_alarms) / hours if hours else None,
                         "max_chi2": max((r.stats["attack"]["max_chi2"] or 0.0) for r in fa_runs) if fa_runs else None,
                         "max_z": max((r.stats["attack"]["max_z"] or 0.0) for r in fa_runs) if fa_runs else None},
        "watermark_curve": [{"watermark": w, "iae": a, "iae_increase_pct": (100.0 * (a / iae0 - 1.0)) if iae0 else None,
                             "replay_delay_s": (rep[wm_pos.index(w)] if w in wm_pos else None)}
                            for w, a in zip(curve, iae, strict=True)],
    }
    out.mkdir(parents=True, exist_ok=True)
    (out / "attacks.json").write_text(json.dumps(doc, indent=2))
    doc["markdown"] = attacks_markdown(doc)
    (out / "attacks.md").write_text(doc["markdown"])
    _curve_figure(out / "resilience-watermark.png", doc["watermark_curve"])
    return doc


def _f(v: object, fmt: str = "{:.2f}") -> str:
    return "missed" if v is None else fmt.format(v)


def attacks_markdown(doc: dict[str, Any]) -> str:
    md = ["| attack | detected after (s) | by | worst deviation, alert only (m) | worst deviation, hold (m) | hold ends |",
          "|---|---|---|---|---|---|"]
    for r in doc["attacks"]:
        md.append(f"| {r['attack']} | {_f(r['detected_in_s'])} | {', '.join(r['kinds']) or '-'} | "
                  f"{r['max_dev_alert_m']:.3f} | {r['max_dev_hold_m']:.3f} | {r['hold_end']} |")
    fa = doc["false_alarms"]
    md.append("")
    md.append(f"False alarms: {len(fa['alarms'])} in {fa['hours']:.1f} clean hours "
              f"({_f(fa['per_hour'], '{:.2f}')} per hour); max chi2 {_f(fa['max_chi2'], '{:.1f}')}, max watermark Z "
              f"{_f(fa['max_z'], '{:.2f}')}.")
    md.append("")
    md.append("| watermark std (rad) | IAE x+y | IAE increase % | replay detected after (s) |")
    md.append("|---|---|---|---|")
    for c in doc["watermark_curve"]:
        md.append(f"| {c['watermark']:g} | {c['iae']:.3f} | {_f(c['iae_increase_pct'], '{:+.1f}')} | "
                  f"{_f(c['replay_delay_s']) if c['watermark'] > 0 else '-'} |")
    return "\n".join(md) + "\n"


def _curve_figure(path: Path, curve: list[dict[str, Any]]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    pts = [(c["iae_increase_pct"], c["replay_delay_s"], c["watermark"]) for c in curve
           if c["watermark"] > 0 and c["replay_delay_s"] is not None and c["iae_increase_pct"] is not None]
    fig, ax = plt.subplots(figsize=(6, 4))
    if pts:
        ax.plot([p[0] for p in pts], [p[1] for p in pts], "o-")
        for x, y, w in pts:
            ax.annotate(f"{w * 1e3:g} mrad", (x, y), textcoords="offset points", xytext=(5, 5))
    ax.set_xlabel("control cost: IAE x+y increase of the paper scenario (%)")
    ax.set_ylabel("replay detection delay (s)")
    ax.set_title("physical watermark: cost vs replay detection delay (n_tau = 4)")
    ax.grid(True, alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
