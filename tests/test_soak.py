"""``mambo-lab soak`` (experiments.soak): scenario loops through a hostile command link with
real processes, checked continuously. A short one in the default suite (~70 s: one cycle), a
longer one under the ``soak`` marker (``pytest -m soak``)."""

from __future__ import annotations

import pytest

from experiments.soak import HOSTILE, soak, summary_table


def _check(tmp_path, duration: float) -> None:
    # as deployed (--realtime, the link relay thread too): at stock priority a station tick
    # ran 262 ms late beside other real-time processes on the 2-core host
    res = soak(tmp_path / "soak", duration, link=HOSTILE, realtime=True, say=print)
    print("\n" + summary_table(res))
    assert not res.violations, res.violations
    assert res.cycles >= 1
    rows = {a: b for a, b, _c in res.rows}
    assert rows["processes alive"] == "yes" and rows["drone crashed"] == "no"
    assert rows["drone balance (worst difference)"] == "0"
    hover = next(v for k, v in rows.items() if k.startswith("hover error RMS"))
    assert res.hover_s > 10.0 and res.hover_rms < 0.5, (hover, res.hover_s)  # measured: the figure is in docs


def test_a_short_soak_passes(tmp_path):
    _check(tmp_path, 10.0)  # one cycle: take-off, the paper scenario, land


@pytest.mark.soak
def test_a_ten_minute_soak_passes(tmp_path):
    _check(tmp_path, 600.0)
