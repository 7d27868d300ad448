"""Attack detection must not regress (short virtual-time runs; docs/resilience.md)."""

from __future__ import annotations

import pytest

from experiments.attacks import attack_case, detection
from experiments.closed_loop import Case, run_case
from groundstation.events import AttackDetected, event_name
from groundstation.station import TRANSITIONS, StationInput
from protocol.vocab import StationMode


def _run(name: str, on_attack: str = "alert"):
    return detection(run_case(attack_case(name, on_attack=on_attack, t=46.0, run=3.0)))


@pytest.mark.parametrize("name, within", [("bias 5 cm", 0.5), ("bias 10 cm", 0.5), ("freeze", 0.5),
                                           ("jump 20 cm, 0.1 s", 0.5), ("second source (+30 cm)", 0.5)])
def test_mocap_attacks_are_detected(name, within):
    d = _run(name)
    assert d["false_before"] == 0
    assert d["delay_s"] is not None and d["delay_s"] <= within, d


def test_hold_response_lands_level():
    d = _run("bias 10 cm", on_attack="hold")
    assert d["delay_s"] is not None
    assert d["station_mode"] in ("landing", "idle")


def test_no_alarm_on_a_clean_flight():
    r = run_case(Case(delay=4, variant="inner-model", seed=7, t_end=50.0, detector=True))
    assert r.stats["attack"]["alarms"] == []


def test_attack_vocabulary():
    assert TRANSITIONS[(StationMode.FLIGHT, StationInput.ATTACK)] == StationMode.LANDING
    assert event_name(AttackDetected(0.0, "1", "residual", 1.0, 1.0, "", "alert")) == "attack"
