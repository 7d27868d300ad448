"""The station's fleet-wide shortcuts equal the one-drone path exactly (issue 14.5).

* :meth:`StationCore._predicted` (the separation guard's prediction) interpolates every
  playing drone's reference at once: each drone's rows equal those of a core holding that
  drone alone, bit for bit, through take-off, hover and the formation tour of a small fleet
  in virtual time.
* :meth:`DroneStation.step` + :meth:`DroneStation.telemetry` (what a node ticks: telemetry
  built only when it is asked for) equal :meth:`DroneStation.tick`.
"""

from __future__ import annotations

import numpy as np

from experiments.fleet import FleetCase, FleetSim, run_fleet
from groundstation.config import DroneConfig, HealthConfig
from groundstation.node import StationCore
from groundstation.station import DroneStation
from protocol.auth import CommandCodec

KEY = bytes(range(32))


def test_fleet_prediction_equals_each_drone_alone(monkeypatch) -> None:  # type: ignore[no-untyped-def]
    sims: list[FleetSim] = []
    real_init = FleetSim.__init__

    def init(self, *a, **k):  # type: ignore[no-untyped-def]
        real_init(self, *a, **k)
        sims.append(self)

    monkeypatch.setattr(FleetSim, "__init__", init)
    checked = {"ticks": 0, "moving": 0}
    real_tick = FleetSim._station_tick

    def tick(self, t):  # type: ignore[no-untyped-def]
        core = self.core
        if round(t / 0.03) % 5 == 0:
            ids, paths, ok = core._predicted(t)
            for i, did in enumerate(ids):
                lone = StationCore([core.nodes[did]], HealthConfig(), min_separation=core.min_separation)
                _, p1, ok1 = lone._predicted(t)
                assert bool(ok1[0]) == bool(ok[i])
                assert np.array_equal(p1[0], paths[i]), (did, t, float(np.abs(p1[0] - paths[i]).max()))
            checked["ticks"] += 1
            checked["moving"] += sum(1 for did in ids if did in core._grids)
        real_tick(self, t)

    monkeypatch.setattr(FleetSim, "_station_tick", tick)
    res = run_fleet(FleetCase(n=6, dwell=15.0), t_stop=10.0)
    assert sims and not res.crashed
    assert checked["ticks"] > 40
    assert checked["moving"] > 50  # the tour's moves were compared, not only the hover


def test_step_and_lazy_telemetry_equal_tick(design, frame, hear) -> None:  # type: ignore[no-untyped-def]
    cfg = DroneConfig(id="a", n_tau=4, fsp=True)
    a = DroneStation(cfg, CommandCodec("a", KEY, 2), design)
    b = DroneStation(cfg, CommandCodec("a", KEY, 2), design)
    t, seq = 0.0, 0
    for st in (a, b):
        for i in range(120):
            st.on_mocap(i / 120, frame(i, i / 120))
        hear(st, 1.0)
        st.operator(1.0, "takeoff")
    seq, t = 120, 1.0
    for k in range(60):
        for j in range(4):
            f = frame(seq, t + j * 0.0075, x=0.01 * k, y=-0.005 * k, z=min(1.0, 0.02 * k))
            a.on_mocap(t + j * 0.0075, f)
            b.on_mocap(t + j * 0.0075, f)
            seq += 1
        t += 0.03
        hear(a, t)
        hear(b, t)
        da, ta = a.tick(t, late=0.001 * (k % 3))
        db = b.step(t, late=0.001 * (k % 3))
        assert da == db
        assert b.telemetry() == ta
