"""Attack detection must not regress (short virtual-time runs; docs/resilience.md).

Every attack of ``experiments.attacks.ATTACKS`` is flown here (the real station, codec,
link, jitter buffer and emulator in virtual time) and must be detected within its bound:
the bounds are the issue's goals where it sets one (5 cm bias in 0.5 s, replay in 3 s by
the watermark alone) and otherwise about twice what docs/resilience.md measured.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from experiments.attacks import ATTACKS, WATERMARK, attack_case, detection
from experiments.closed_loop import Case, run_case
from groundstation.config import DroneConfig
from groundstation.detector import AttackDetector, _euler
from groundstation.events import AttackDetected, event_name
from groundstation.station import TRANSITIONS, StationInput, uio_designs
from protocol.vocab import StationMode


def _run(name: str, on_attack: str = "alert", run: float = 3.0, **kw: object) -> dict:
    return detection(run_case(attack_case(name, on_attack=on_attack, t=46.0, run=run, **kw)))


@pytest.mark.parametrize("name, within", [("bias 2 cm", 0.5), ("bias 5 cm", 0.5), ("bias 10 cm", 0.5),
                                           ("freeze", 0.5), ("jump 20 cm, 0.1 s", 0.5),
                                           ("second source (+30 cm)", 0.5), ("delay +150 ms (past tau)", 1.5)])
def test_attacks_are_detected(name, within):
    d = _run(name)
    assert d["false_before"] == 0
    assert d["delay_s"] is not None and d["delay_s"] <= within, d


def test_replay_is_detected_by_the_watermark_alone_within_3_s():
    d = _run("replay last 10 s", run=4.0)
    assert d["false_before"] == 0
    assert d["watermark_delay_s"] is not None and d["watermark_delay_s"] <= 3.0, d


def test_bias_ramp_is_detected_by_the_onboard_velocity():
    d = _run("ramp 2 cm/s", run=16.0)
    assert d["false_before"] == 0
    assert "flow" in d["kinds"] and d["delay_s"] is not None and d["delay_s"] <= 15.0, d


def test_every_attack_of_the_table_is_covered():
    assert set(ATTACKS) == {"bias 2 cm", "bias 5 cm", "bias 10 cm", "ramp 2 cm/s", "jump 20 cm, 0.1 s", "freeze",
                            "replay last 10 s", "second source (+30 cm)", "delay +150 ms (past tau)"}


def test_hold_response_lands_level():
    d = _run("bias 10 cm", on_attack="hold")
    assert d["delay_s"] is not None
    assert d["station_mode"] in ("landing", "idle")


@pytest.mark.parametrize("seed, gust", [(7, 0.0), (202, 0.0), (8, 0.25)])
def test_no_alarm_on_a_clean_flight(seed, gust):
    """Seed 202 has a 0.2 s mocap dropout at 37.3 s (the tests re-arm after it; without that
    the innovation after the drone's own hold gave chi2 ~6000); the watermark statistic
    stays well above its threshold."""
    r = run_case(Case(delay=4, variant="inner-model", seed=seed, t_end=50.0, detector=True, watermark=WATERMARK,
                      gust=gust, wind=(0.3 if gust else 0.0, 0.0, 0.0)))
    a = r.stats["attack"]
    assert a["alarms"] == []
    assert a["min_z"] is not None and a["min_z"] > 3.0
    assert a["flight_ticks"] > 1000


def test_watermark_residual_is_the_signature_without_the_plant():
    """Unit: an attitude stream that does not respond to the commands (a replay: here noise
    around level) carries no signature of the watermark sent, so Z falls below its threshold."""
    det = AttackDetector(uio_designs(DroneConfig(), 4, 0.03), np.random.default_rng(1), tau_ms=120.0,
                         watermark=0.015)
    det.reset(0.0, 0.0)
    rng = np.random.default_rng(2)
    for k in range(400):  # "replay": attitude and position frozen at level hover, fresh numbers
        xyz = (float(rng.normal(0, 3e-4)), float(rng.normal(0, 3e-4)), 1.0)
        a = float(rng.normal(0, 0.002))
        det.step(0.03 * k, xyz, True, k + 1, (math.cos(a / 2), math.sin(a / 2), 0.0, 0.0))
        e = det.watermark()
        det.sent(e[0], e[1], e)
    assert "replay" in det.kinds


def test_euler_from_quaternion():
    phi, theta = _euler((math.cos(0.05), math.sin(0.05), 0.0, 0.0))
    assert phi == pytest.approx(0.1) and theta == pytest.approx(0.0, abs=1e-12)
    phi, theta = _euler((math.cos(0.05), 0.0, math.sin(0.05), 0.0))
    assert theta == pytest.approx(0.1) and phi == pytest.approx(0.0, abs=1e-12)


def test_attack_vocabulary():
    assert TRANSITIONS[(StationMode.FLIGHT, StationInput.ATTACK)] == StationMode.LANDING
    assert event_name(AttackDetected(0.0, "1", "residual", 1.0, 1.0, "", "alert")) == "attack"


def _moving_stream(det: AttackDetector, v: float = 1.0, seconds: float = 20.0) -> float:
    """Feed a drone moving at v m/s along x, mocap at 120 Hz (5 ms latency) sampled at the
    33.3 Hz tick with every 7th frame lost; the largest armed chi-square."""
    det.reset(0.0, 0.0)
    k_frame = 0
    worst = 0.0
    for k in range(int(seconds / 0.03)):
        now = 0.03 * k
        last = None
        while k_frame / 120.0 + 0.005 <= now + 1e-12:
            tc = k_frame / 120.0
            if k_frame % 7 != 3:
                last = (k_frame, tc)
                det.frame(tc + 0.005, k_frame, v * tc, 0.0, 1.0)
            k_frame += 1
        if last is None:
            continue
        seq, tc = last
        det.step(now, (v * tc, 0.0, 1.0), True, seq, None)
        det.sent(0.0, 0.0)
        if k > 200:
            worst = max(worst, det.chi2)
    return worst


def test_frame_age_correction_keeps_the_residual_nominal_at_speed():
    """At 1 m/s the frame age seen at the tick (0-8 ms, +8 ms after a lost frame) is
    millimetres of apparent error, many innovation sigmas: the clean-flight false alarms of
    the residual test. Corrected to the mean age from the frames' receipt times, the
    statistic stays near its nominal chi-square(8)."""
    from dataclasses import replace

    from groundstation.detector import DetectorConfig

    designs = uio_designs(DroneConfig(), 4, 0.03)
    raw = _moving_stream(AttackDetector(designs, np.random.default_rng(1), tau_ms=120.0,
                                        config=replace(DetectorConfig(), age_correct=False)))
    fixed = _moving_stream(AttackDetector(designs, np.random.default_rng(1), tau_ms=120.0))
    assert raw > 100.0
    assert fixed < 30.0, (raw, fixed)


def test_watermark_statistic_ignores_an_attitude_trim():
    """A live attitude that follows the commands (the identified ARX) plus a trim the ARX
    constant does not know (a steady wind, a battery): Z stays at its live level; a replayed
    one (no response to the watermark) with the same trim falls below the threshold."""
    from groundstation.detector import ARX_X, ARX_Y
    from mambo.frames import euler_to_quat

    for live in (True, False):
        det = AttackDetector(uio_designs(DroneConfig(), 4, 0.03), np.random.default_rng(1), tau_ms=120.0,
                             watermark=WATERMARK)
        det.reset(0.0, 0.0)
        rng = np.random.default_rng(3)
        ang = {0: [0.0] * 4, 1: [0.0] * 4}
        us = {0: [0.0] * 12, 1: [0.0] * 12}
        zs = []
        for k in range(1200):
            out = []
            for ax, arx in ((0, ARX_Y), (1, ARX_X)):
                a, b, c = arx[:4], arx[4:10], arx[10]
                resp = sum(b[j] * us[ax][-1 - 4 - j] for j in range(6)) if live else 0.0
                x = sum(a[i] * ang[ax][-1 - i] for i in range(4)) + resp + c + 0.004 + float(rng.normal(0, 0.0022))
                ang[ax].append(x)
                out.append(x)
            q = euler_to_quat(out[0], out[1], 0.0)
            xyz = (float(rng.normal(0, 3e-4)), float(rng.normal(0, 3e-4)), 1.0)
            det.frame(0.03 * k, k + 1, *xyz)
            det.step(0.03 * k, xyz, True, k + 1, q)
            e = det.watermark()
            det.sent(e[0], e[1], e)
            us[0].append(e[0])
            us[1].append(e[1])
            if k > 300 and math.isfinite(det.z):
                zs.append(det.z)
        if live:
            assert min(zs) > 3.0 and "replay" not in det.kinds
        else:
            assert "replay" in det.kinds


def test_clean_run_writes_each_flight_as_it_lands_and_resumes(tmp_path, monkeypatch):
    """run_clean appends one JSON line per finished flight (a run that dies keeps them) and
    does not fly again the seeds already in the file."""
    import json

    import experiments.attacks as A

    flown = []

    def fake(case):
        flown.append(case.seed)
        if case.seed == 12:
            raise RuntimeError("worker died")
        return {"seed": case.seed, "gust": case.gust, "wind": 0.0, "crashed": False,
                "alarms": [[5.0, "residual"]] if case.seed == 11 else [], "flight_ticks": 120000,
                "max_chi2": 20.0, "max_cusum": 1.0, "min_z": 5.0, "max_flow": 0.01, "max_age_ms": 120.0}

    monkeypatch.setattr(A, "_clean_flight", fake)
    cases = A.clean_cases(0.1, seed0=10)
    assert [c.seed for c in cases] == [10, 11, 12, 13]
    out, log = tmp_path / "clean.jsonl", tmp_path / "progress.log"
    with pytest.raises(RuntimeError):
        A.run_clean(cases, out, workers=1, log=log)
    assert [json.loads(x)["seed"] for x in out.read_text().splitlines()] == [10, 11]
    assert "stopped by RuntimeError" in log.read_text()
    monkeypatch.setattr(A, "_clean_flight", lambda c: {**fake(c), "seed": c.seed} if c.seed != 12 else
                        {"seed": 12, "gust": 0.0, "wind": 0.0, "crashed": False, "alarms": [], "flight_ticks": 120000,
                         "max_chi2": 1.0, "max_cusum": 0.0, "min_z": 6.0, "max_flow": 0.0, "max_age_ms": 120.0})
    flown.clear()
    recs = A.run_clean(cases, out, workers=1, log=log)
    assert [r["seed"] for r in recs] == [10, 11, 12, 13] and flown == [13]
    fa = A.false_alarms(recs)
    assert fa["flights"] == 4 and fa["hours"] == pytest.approx(4 * 1.0) and fa["per_hour"] == pytest.approx(0.25)
