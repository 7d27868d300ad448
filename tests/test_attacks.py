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
