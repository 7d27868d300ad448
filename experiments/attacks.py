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
import math
from collections import deque
from dataclasses import replace
from pathlib import Path
from typing import Any

from experiments.closed_loop import Case, Result
from experiments.paper_experiment import run_many
from mambo import paper
from protocol.messages import MocapFrame

ATTACK_T = 50.0
"""Attack start (s after take-off)."""
ATTACK_RUN = 15.0
"""How long the attacked flight goes on after ATTACK_T (s)."""
WATERMARK = 0.015
"""Default watermark std (rad) of the attack runs (see the cost-vs-delay curve): the
smallest of the curve whose replay detection *by the watermark alone* is within 3 s."""
CLEAN_RUN = 118.0
"""One clean flight (s after take-off): the emulated battery lands the drone at 120 s of
flight (``modes.flight_time_limit``, the Mambo's ~2 min), so a clean hour is ~31 flights,
each with its take-off and the paper's steps (where the tests' statistics peak)."""
CLEAN_GUSTS = ((0.0, 0.0), (0.25, 0.3))
"""(Dryden rms, mean wind) of the clean flights, alternating: calm and a light draught."""

ATTACKS: dict[str, dict[str, object]] = {
    "bias 2 cm": {"kind": "bias", "size": 0.02},
    "bias 5 cm": {"kind": "bias", "size": 0.05},
    "bias 10 cm": {"kind": "bias", "size": 0.10},
    "ramp 2 cm/s": {"kind": "ramp", "size": 0.02},
    "jump 20 cm, 0.1 s": {"kind": "jump", "size": 0.20, "duration": 0.1},
    "freeze": {"kind": "freeze"},
    "replay last 10 s": {"kind": "replay", "size": 10.0},
    "second source (+30 cm)": {"kind": "spoof", "size": 0.30},
    "delay +150 ms (past tau)": {"kind": "delay", "size": 0.15},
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
    """Detection delay (s, None if missed), by the watermark alone, kinds, worst deviation
    (m) of an attacked run."""
    a = r.stats["attack"]
    t_att = float(dict(r.case.attack).get("t", ATTACK_T))  # type: ignore[arg-type]
    after = [(t, k) for t, k in a["alarms"] if t >= t_att - 1e-9]
    before = [(t, k) for t, k in a["alarms"] if t < t_att - 1e-9]
    wm = [t for t, k in after if k == "replay"]
    return {"delay_s": (after[0][0] - t_att) if after else None,
            "watermark_delay_s": (wm[0] - t_att) if wm else None,
            "kinds": sorted({k for _, k in after}), "false_before": len(before),
            "max_deviation_m": a["max_deviation"], "crashed": r.crashed,
            "station_mode": a["station_mode"], "drone_mode": a["drone_mode"]}


def clean_cases(hours: float, *, seed0: int, variant: str = "inner-model", watermark: float = WATERMARK,
                run_s: float = CLEAN_RUN) -> list[Case]:
    """Clean flights (no attack) of ``run_s`` each, alternating :data:`CLEAN_GUSTS`, seeds
    ``seed0, seed0 + 1, ...``, enough for ``hours`` of armed flight (~90 % of run_s: 322
    flights of 118 s gave 9.68 armed hours, 92 %)."""
    n = max(1, math.ceil(hours * 3600.0 / (0.90 * run_s))) if hours > 0 else 0
    out = []
    for i in range(n):
        g, w = CLEAN_GUSTS[i % len(CLEAN_GUSTS)]
        out.append(Case(delay=4, variant=variant, seed=seed0 + i, t_end=run_s, detector=True,
                        watermark=watermark, gust=g, wind=(w, 0.0, 0.0)))
    return out


def clean_record(r: Result) -> dict[str, Any]:
    """One clean flight as a JSON line: seed, gusts, the detector's alarms and statistics."""
    a = r.stats["attack"]
    return {"seed": r.case.seed, "gust": r.case.gust, "wind": r.case.wind[0], "crashed": r.crashed,
            "alarms": [list(x) for x in a["alarms"]],
            **{k: a.get(k) for k in ("flight_ticks", "max_chi2", "max_cusum", "min_z", "max_flow", "max_age_ms")}}


def _clean_flight(case: Case) -> dict[str, Any]:
    from experiments.closed_loop import run_case

    return clean_record(run_case(case))


def run_clean(cases: list[Case], out: Path, *, workers: int | None = None, log: Path | None = None) -> list[dict[str, Any]]:
    """Fly clean flights and append each one's :func:`clean_record` to ``out`` (JSON lines,
    flushed and fsync'ed per flight) as it finishes, so that a run that dies loses nothing
    but the flights in progress; flights already in ``out`` (by seed) are not flown again
    (resume). A progress line per flight goes to ``log`` (flights, armed hours, alarms,
    elapsed wall time). Returns the records of every case, in case order."""
    import os
    import sys
    import time
    from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait

    done: dict[int, dict[str, Any]] = {}
    if out.exists():
        for line in out.read_text().splitlines():
            try:
                rec = json.loads(line)
            except json.JSONDecodeError:
                continue  # a line cut by a crash
            done[int(rec["seed"])] = rec
    todo = [c for c in cases if c.seed not in done]
    out.parent.mkdir(parents=True, exist_ok=True)
    t0 = time.monotonic()
    lg = log.open("a") if log is not None else None

    def note(msg: str) -> None:
        if lg is not None:
            lg.write(f"{time.strftime('%H:%M:%S')} {msg}\n")
            lg.flush()

    note(f"start: {len(cases)} flights, {len(done)} already in {out}, {len(todo)} to fly, pid {os.getpid()}")
    with out.open("a") as fh:
        def keep(rec: dict[str, Any]) -> None:
            done[int(rec["seed"])] = rec
            fh.write(json.dumps(rec) + "\n")
            fh.flush()
            os.fsync(fh.fileno())
            hours = sum(r.get("flight_ticks") or 0 for r in done.values()) * paper.T_s_o / 3600.0
            n_al = sum(len(r["alarms"]) for r in done.values())
            note(f"{len(done)}/{len(cases)} flights, {hours:.2f} armed h, {n_al} alarms "
                 f"(seed {rec['seed']}: {rec['alarms'] or 'none'}), {time.monotonic() - t0:.0f} s")

        try:
            w = workers or min(len(todo), os.cpu_count() or 1)
            if w <= 1 or len(todo) <= 1:
                for c in todo:
                    keep(_clean_flight(c))
            else:
                with ProcessPoolExecutor(w) as ex:
                    pending: set[Future[dict[str, Any]]] = set()
                    it = iter(todo)
                    for c in it:  # at most 2 per worker queued: a broken pool loses few
                        pending.add(ex.submit(_clean_flight, c))
                        if len(pending) >= 2 * w:
                            break
                    while pending:
                        fin, pending = wait(pending, return_when=FIRST_COMPLETED)
                        for f in fin:
                            keep(f.result())
                            nxt = next(it, None)
                            if nxt is not None:
                                pending.add(ex.submit(_clean_flight, nxt))
        except BaseException as exc:
            note(f"stopped by {type(exc).__name__}: {exc}")
            print(f"run_clean: stopped by {type(exc).__name__}: {exc}", file=sys.stderr)
            raise
        finally:
            note(f"end: {len(done)}/{len(cases)} flights in {time.monotonic() - t0:.0f} s")
            if lg is not None:
                lg.close()
    return [done[c.seed] for c in cases if c.seed in done]


def false_alarms(runs: list[Result] | list[dict[str, Any]]) -> dict[str, Any]:
    """False alarms per armed flight hour of clean runs (results or :func:`clean_record`
    records), and the statistics' extremes."""
    recs = [clean_record(r) if isinstance(r, Result) else r for r in runs]
    hours = sum(r.get("flight_ticks") or 0 for r in recs) * paper.T_s_o / 3600.0
    alarms = [(r["seed"], t, k) for r in recs for t, k in r["alarms"]]

    def ext(key: str, f: Any) -> float | None:
        v = [r.get(key) for r in recs]
        v = [x for x in v if x is not None]
        return f(v) if v else None

    return {"flights": len(recs), "hours": hours, "alarms": alarms,
            "per_hour": len(alarms) / hours if hours else None,
            "by_kind": {k: sum(1 for *_, kk in alarms if kk == k) for k in sorted({a[2] for a in alarms})},
            "max_chi2": ext("max_chi2", max), "max_cusum": ext("max_cusum", max),
            "min_z": ext("min_z", min), "max_flow": ext("max_flow", max), "max_age_ms": ext("max_age_ms", max)}


def run_attacks(*, seed: int, out: Path, workers: int | None = None, clean_hours: float = 10.0,
                curve: tuple[float, ...] = (0.0, 0.005, 0.01, 0.015, 0.02, 0.03),
                variant: str = "inner-model", clean_seed0: int = 10_000) -> dict[str, Any]:
    """The attack table, false alarms per hour over ``clean_hours`` of clean flights (seeds
    from ``clean_seed0``: not the calibration seeds of docs/resilience.md), the watermark
    cost-vs-delay curve."""
    names = list(ATTACKS)
    cases = [attack_case(n, on_attack=resp, seed=seed, variant=variant) for n in names for resp in ("alert", "hold")]
    clean = clean_cases(clean_hours, seed0=clean_seed0, variant=variant)
    # watermark curve: IAE of the paper scenario (no attack) and replay detection delay
    wm_iae = [Case(delay=4, variant=variant, seed=seed, detector=True, watermark=w) for w in curve]
    wm_rep = [attack_case("replay last 10 s", seed=seed, variant=variant, watermark=w, run=10.0) for w in curve if w > 0]
    allc = cases + wm_iae + wm_rep
    out.mkdir(parents=True, exist_ok=True)
    res = run_many(allc, workers=workers, label="attacks")
    i = 0
    rows = []
    for n in names:
        ra, rh = res[i], res[i + 1]
        i += 2
        da, dh = detection(ra), detection(rh)
        rows.append({"attack": n, "detected_in_s": da["delay_s"], "watermark_in_s": da["watermark_delay_s"],
                     "kinds": da["kinds"], "max_dev_alert_m": da["max_deviation_m"],
                     "max_dev_hold_m": dh["max_deviation_m"],
                     "hold_end": f"{dh['station_mode']}/{dh['drone_mode']}", "crashed": da["crashed"] or dh["crashed"]})
    iae = [r.metrics_x.iae + r.metrics_y.iae for r in res[i:i + len(wm_iae)]]
    i += len(wm_iae)
    rep = [detection(r)["watermark_delay_s"] for r in res[i:i + len(wm_rep)]]
    i += len(wm_rep)
    fa = false_alarms(run_clean(clean, out / "clean.jsonl", workers=workers, log=out / "clean-progress.log"))
    iae0 = iae[0] if curve and curve[0] == 0.0 else None
    wm_pos = [w for w in curve if w > 0]
    doc: dict[str, Any] = {
        "seed": seed, "variant": variant, "watermark": WATERMARK, "attacks": rows, "false_alarms": fa,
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
    md = ["| attack | detected after (s) | by the watermark alone (s) | by | worst deviation, alert only (m) "
          "| worst deviation, hold (m) | hold ends |",
          "|---|---|---|---|---|---|---|"]
    for r in doc["attacks"]:
        md.append(f"| {r['attack']} | {_f(r['detected_in_s'])} | {_f(r['watermark_in_s'], '{:.2f}') if r['watermark_in_s'] is not None else '-'} | "
                  f"{', '.join(r['kinds']) or '-'} | "
                  f"{r['max_dev_alert_m']:.3f} | {r['max_dev_hold_m']:.3f} | {r['hold_end']} |")
    fa = doc["false_alarms"]
    md.append("")
    md.append(f"False alarms: {len(fa['alarms'])} in {fa['hours']:.2f} armed clean flight hours "
              f"({fa['flights']} flights; {_f(fa['per_hour'], '{:.2f}')} per hour; by kind {fa['by_kind'] or '-'}); "
              f"max chi2 {_f(fa['max_chi2'], '{:.0f}')}, min watermark Z {_f(fa['min_z'], '{:.2f}')}, "
              f"max flow CUSUM {_f(fa['max_flow'], '{:.3f}')} m/s, max command age {_f(fa['max_age_ms'], '{:.0f}')} ms.")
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


GUST = (1.0, 0.3)
"""(Dryden rms, mean wind, m/s) of the gust table (issue 15's goal)."""


def run_gusts(*, out: Path, seeds: tuple[int, ...] = (1, 2, 3), delays: tuple[int, ...] = (0, 4, 8),
              variant: str = "inner-model", workers: int | None = None,
              suffixes: tuple[str, ...] = ("+uio", "+lqg")) -> dict[str, Any]:
    """IAE x+y of the paper scenario calm and in gusts, without the observer and with each
    ``<variant><suffix>`` (``+uio``: the observer's cancellation; ``+lqg``: the outer loop
    designed through the observer, :func:`mambo.design.uio.design_lqg`), same seeds;
    ``resilience-gusts.png`` under ``out``."""
    configs = ("", *suffixes)
    cases = [Case(delay=d, variant=variant + x, seed=s, gust=g, wind=(w, 0.0, 0.0))
             for d in delays for x in configs for g, w in ((0.0, 0.0), GUST) for s in seeds]
    res = run_many(cases, workers=workers, label="gusts")
    rows: list[dict[str, Any]] = []
    for c, r in zip(cases, res, strict=True):
        sfx = c.variant[len(variant):]
        rows.append({"delay": c.delay, "config": sfx, "uio": bool(sfx), "gust": c.gust, "seed": c.seed,
                     "iae": r.metrics_x.iae + r.metrics_y.iae, "crashed": r.crashed})
    calm_off = {(row["delay"], row["seed"]): row["iae"] for row in rows if not row["config"] and row["gust"] == 0.0}
    for row in rows:
        row["vs_calm_off"] = row["iae"] / calm_off[(row["delay"], row["seed"])]
    doc = {"variant": variant, "seeds": list(seeds), "gust": list(GUST), "configs": list(configs), "rows": rows}
    out.mkdir(parents=True, exist_ok=True)
    (out / "gusts.json").write_text(json.dumps(doc, indent=2))
    _gust_figure(out / "resilience-gusts.png", doc)
    return doc


def _gust_figure(path: Path, doc: dict[str, Any]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = doc["rows"]
    delays = sorted({r["delay"] for r in rows})
    names = {"": "observer off", "+uio": "observer (cancellation)", "+lqg": "LQG through the observer"}
    bars = [(x, g) for g in (0.0, GUST[0]) for x in doc.get("configs", ["", "+uio"])]
    fig, ax = plt.subplots(figsize=(8, 4.2))
    w = 0.8 / len(bars)
    for j, (x, g) in enumerate(bars):
        lab = f"{'calm' if g == 0.0 else 'gusts'}, {names.get(x, x)}"
        for i, d in enumerate(delays):
            v = [r["vs_calm_off"] for r in rows if r["delay"] == d and r.get("config", "+uio" if r["uio"] else "") == x
                 and r["gust"] == g]
            pos = i + (j - (len(bars) - 1) / 2) * w
            ax.bar(pos, sum(v) / len(v), w, color=f"C{j}", label=lab if i == 0 else None,
                   hatch="" if g == 0.0 else "//")
            ax.plot([pos] * len(v), v, "k.", ms=3)
    ax.axhline(1.3, color="r", ls="--", lw=1, label="goal 1.3x calm")
    ax.set_xticks(range(len(delays)), [f"n_tau = {d}" for d in delays])
    ax.set_ylabel("IAE x+y / calm IAE without observer")
    ax.set_title(f"{doc['variant']}: Dryden {GUST[0]:g} m/s rms + {GUST[1]:g} m/s wind, seeds {doc['seeds']}")
    ax.legend(fontsize=7, ncol=2)
    ax.grid(True, axis="y", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def hover_linear(variant: str, d: int = 4, *, seconds: float = 300.0, seed: int = 1,
                 tilt_max: float = 0.2, noise: float = 3e-4) -> tuple[float, float]:
    """(position rms, command rms) per axis (mean of x and y) of the station's real outer
    loop (:class:`groundstation.outer_loop.OuterLoop` with the variant's predictor and
    observers) hovering on the *linear* channel model (:func:`mambo.design.uio.channel_model`,
    commands delayed d + 1 ticks) in the gust of the gust table (Gauss-Markov wind, 1 m/s
    rms, L/V = 2 s, through the drag): the same model as
    :func:`mambo.design.uio.lqg_gust_frontier`, so the designs sit on its axes."""
    import numpy as np

    from experiments.variants import designs, get_variant
    from groundstation.config import DroneConfig
    from groundstation.outer_loop import OuterLoop
    from groundstation.station import uio_designs
    from mambo.design.uio import channel_model
    from mambo.vehicle.params import NOMINAL

    v = get_variant(variant)
    inner, outer, fsp = designs(v, d, "fsp")
    uio = getattr(outer, "uio", None) or (uio_designs(DroneConfig(), d, paper.T_s_o) if v.uio else None)
    loop = OuterLoop(outer, fsp, tilt_max=tilt_max, uio=uio)
    Ts = paper.T_s_o
    chans = [channel_model(inner, ax) for ax in ("x", "y")]
    cm = NOMINAL.drag / NOMINAL.m
    a = math.exp(-Ts / (2.0 / 1.0))
    b = GUST[0] * math.sqrt(1.0 - a * a)
    rng = np.random.default_rng(seed)
    st = [np.zeros(4), np.zeros(4)]
    wind = rng.normal(0.0, GUST[0], 2)
    q: deque[tuple[float, float]] = deque([(0.0, 0.0)] * (d + 1))
    n = int(seconds / Ts)
    P = np.zeros((n, 2))
    U = np.zeros((n, 2))
    for k in range(n):
        out = loop.step(st[0][2] + rng.normal(0.0, noise), st[1][2] + rng.normal(0.0, noise), 0.0, 0.0)
        q.append((out.theta_r, out.phi_r))
        u = q.popleft()
        for i, (A, B, E) in enumerate(chans):
            st[i] = A @ st[i] + B * u[i] + E * cm * wind[i]
        wind = a * wind + b * rng.normal(0.0, 1.0, 2)
        P[k] = st[0][2], st[1][2]
        U[k] = out.theta_r, out.phi_r
    m = slice(int(20.0 / Ts), None)
    return float(P[m].std(0).mean()), float(U[m].std(0).mean())


def gust_frontier_figure(path: Path, *, seconds: float = 300.0) -> dict[str, Any]:
    """``resilience-gust-frontier.png``: the LQG frontier (position rms against command
    rms, :func:`mambo.design.uio.lqg_gust_frontier`) at n_tau = 0, 4, 8 with the drone's
    inner loop, and at n_tau = 4 with the ``separated`` one, and where the station's
    designs hover on the same linear model (:func:`hover_linear`). Returns the numbers."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from experiments.variants import ATTITUDE_WEIGHT_SCALE
    from groundstation.station import inner_design
    from mambo.design.uio import lqg_gust_frontier

    rhos = (3.0, 1.0, 0.3, 0.1, 0.03, 0.01, 0.003)
    curves = {f"LQG bound, n_tau = {d}": lqg_gust_frontier(inner_design(), d, rhos) for d in (0, 4, 8)}
    curves["LQG bound, n_tau = 4, separated inner loop"] = lqg_gust_frontier(
        inner_design(ATTITUDE_WEIGHT_SCALE), 4, rhos)
    points = {v: hover_linear(v, 4, seconds=seconds) for v in ("inner-model", "inner-model+uio", "inner-model+lqg")}
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for i, (lab, c) in enumerate(curves.items()):
        ax.plot([1e3 * u for _, _, u in c], [1e2 * p for _, p, _ in c], "-o" if "separated" not in lab else "--o",
                ms=3, color=f"C{i}", label=lab)
    for j, (vname, (p, u)) in enumerate(points.items()):
        ax.plot(1e3 * u, 1e2 * p, "s", ms=8, color=f"C{4 + j}", label=f"{vname} (n_tau = 4)")
    ax.axvline(200, color="k", lw=0.8, ls=":", label="tilt_max 0.2 rad")
    ax.set_xlabel("command rms (mrad)")
    ax.set_ylabel("hover position rms per axis (cm)")
    ax.set_xlim(0, 330)
    ax.set_ylim(0, 10)
    ax.set_title("Dryden 1 m/s rms, linear model: the best any linear station can do")
    ax.legend(fontsize=7)
    ax.grid(True, alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return {"curves": {k: [list(x) for x in v] for k, v in curves.items()},
            "points": {k: list(v) for k, v in points.items()}}
