"""The real ground-station daemon in virtual time, with the emulator core as its drone.

:func:`fly_daemon` builds :class:`groundstation.daemon.Daemon` itself (not a copy of its
logic) with a :class:`VirtualAsyncClock` and a
:class:`groundstation.transport.MemoryStationTransport`, and the drone side from the
emulator's pure cores (:class:`drone_emulator.drone.Drone`,
:class:`drone_emulator.mocap.MocapEmulator`) behind a lossy uplink
(:class:`protocol.link.LinkModel`). Bytes cross between the two exactly as on the network:
authenticated command packets down, sealed mocap frames and drone telemetry up (``protocol.auth.SealCodec``),
authenticated operator requests to the daemon's query handler.

Time: the daemon's pacer awaits ``clock.sleep_until(deadline)``; the virtual clock then
runs every drone-side event up to the deadline (5 ms inner ticks, mocap frames, telemetry at
50 Hz, link deliveries, the operator script) and returns. One asyncio loop, no wall clock.
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from drone_emulator.config import EmulatorConfig
from drone_emulator.drone import Drone
from drone_emulator.mocap import MocapEmulator
from experiments.vtime import VirtualClock, link_sender
from groundstation.config import StationConfig
from groundstation.daemon import Daemon
from groundstation.transport import MemoryQuery, MemoryStationTransport
from mambo import paper
from protocol.auth import OperatorCodec, SealCodec, seal_counter0
from protocol.link import LinkConfig, LinkModel
from protocol.messages import (
    DroneTelemetry,
    MocapFrame,
    OperatorReply,
    OperatorRequest,
    StationTelemetry,
)
from protocol.wire import decode_message


class VirtualAsyncClock:
    """A :class:`mambo.clock.Clock` on a :class:`VirtualClock`: ``sleep_until(t)`` runs the
    simulated world up to ``t`` and returns at once (after one yield to the event loop, so
    the daemon's other tasks, e.g. its query server, get their turn).

    ``gaps``: (at, seconds) pairs: the first ``sleep_until(t)`` with ``t >= at`` oversleeps
    by ``seconds`` (the world runs on, the daemon does not: a stalled station, as SIGSTOP
    or a loaded host make it)."""

    def __init__(self, vclock: VirtualClock, gaps: list[tuple[float, float]] | None = None) -> None:
        self.v = vclock
        self.gaps = sorted(gaps or [])

    def now(self) -> float:
        return self.v.now

    async def sleep_until(self, t: float) -> None:
        if self.gaps and t >= self.gaps[0][0]:
            t += self.gaps.pop(0)[1]
        if t > self.v.now:
            self.v.run_until(t)
        await asyncio.sleep(0)


@dataclass(frozen=True, slots=True)
class Step:
    """One operator request of a script: at ``t`` (s), ``op`` with ``args``."""

    t: float
    op: str
    args: dict[str, Any] = field(default_factory=dict)


def flights(n: int, *, period: float = 60.0, t_first: float = 1.0, scenario_at: float = 3.0,
            land_at: float = 45.0) -> list[Step]:
    """``n`` flights of the paper scenario, one every ``period`` s: take-off, scenario,
    land (the drone's 120 s battery limit is never reached)."""
    out: list[Step] = []
    for i in range(n):
        t0 = t_first + i * period
        out += [Step(t0, "takeoff"), Step(t0 + scenario_at, "scenario", {"name": "paper"}),
                Step(t0 + land_at, "land"), Step(t0 + land_at + 0.5, "status")]
    return out


@dataclass(slots=True)
class VResult:
    """What a virtual-time daemon run did."""

    t_end: float
    replies: list[tuple[float, str, OperatorReply]]
    """(time, op, reply) of every scripted request."""
    trace: dict[str, list[float]]
    """t, x, y, z (true), x_ref, y_ref, mode code, phi_r, theta_r, x_pred, y_pred per
    station tick (from its telemetry)."""
    drone_modes: list[tuple[float, str]]
    """(time, mode) at every change of the drone's own mode."""
    crashed: bool
    stats: dict[str, Any]


def fly_daemon(
    steps: list[Step],
    t_end: float,
    *,
    seed: int = 1,
    n_tau: int = 4,
    link: str = "bluetooth",
    station: dict[str, Any] | None = None,
    station_key: bytes | None = None,
    on_tick: Callable[[float], None] | None = None,
    gaps: list[tuple[float, float]] | None = None,
) -> VResult:
    """Run the real :class:`Daemon` for ``t_end`` virtual seconds against the emulator core,
    following the operator ``steps``; returns what happened (see :class:`VResult`).
    ``station_key``: give the station another key than the drone's (a key mismatch; the
    operator requests are signed with the station's key). ``gaps``: stalls of the daemon,
    (at, seconds) pairs (:class:`VirtualAsyncClock`)."""
    ss = np.random.SeedSequence(seed)
    r_drone, r_link, r_mocap = (np.random.default_rng(s) for s in ss.spawn(3))
    tau = n_tau * paper.T_s_o
    ecfg = EmulatorConfig.from_dict({"link": {"tau": tau, "grace": paper.T_s_o if n_tau == 0 else 0.0}})
    drone = Drone(ecfg, r_drone)
    mocap = MocapEmulator(ecfg, r_mocap)
    uplink = LinkModel(LinkConfig.profile(link), r_link)
    did = drone.id
    scfg = StationConfig.from_dict({
        "station": {"status_every": 0.0, **(station or {})},
        "drones": {did: {"key": (station_key or drone.key).hex(), "n_tau": n_tau}},
    })

    vclock = VirtualClock()
    clock = VirtualAsyncClock(vclock, gaps)
    send = link_sender(vclock, uplink, drone.receive_command)

    trace: dict[str, list[float]] = {k: [] for k in ("t", "x", "y", "z", "x_ref", "y_ref", "mode",
                                                     "phi_r", "theta_r", "x_pred", "y_pred")}
    mode_codes = {"idle": 0.0, "takeoff": 1.0, "flight": 2.0, "landing": 3.0, "estop": 4.0}

    def on_command(_did: str, data: bytes) -> None:
        send(vclock.now, data)

    def on_telemetry(_did: str, data: bytes) -> None:
        tel = decode_message(StationTelemetry, data)
        s = drone.true_state
        trace["t"].append(tel.t)
        trace["x"].append(s[0])
        trace["y"].append(s[1])
        trace["z"].append(s[2])
        trace["x_ref"].append(tel.x_ref)
        trace["y_ref"].append(tel.y_ref)
        trace["mode"].append(mode_codes.get(tel.mode, -1.0))
        for k in ("phi_r", "theta_r", "x_pred", "y_pred"):
            trace[k].append(getattr(tel, k))
        if on_tick is not None:
            on_tick(tel.t)

    transport = MemoryStationTransport(on_command=on_command, on_telemetry=on_telemetry)
    daemon = Daemon(scfg, clock=clock, transport=transport, wall_time=lambda: 1.7e9, handle_signals=False)

    drone_modes: list[tuple[float, str]] = []
    c0 = seal_counter0(1.7e9)  # the daemon's (fake) wall time: above its freshness floor
    mocap_seal = SealCodec(MocapFrame, did, drone.key, counter0=c0)  # signed as the emulator runtime does
    tel_seal = SealCodec(DroneTelemetry, did, drone.key, counter0=c0)

    def drone_tick(t: float) -> None:
        drone.tick(t)
        m = str(drone.mode)
        if not drone_modes or drone_modes[-1][1] != m:
            drone_modes.append((t, m))
        f = mocap.sample(t, drone.true_state)
        if f is not None:
            transport.push_mocap(did, t, mocap_seal.encode(f))

    def downlink(t: float) -> None:
        transport.push_telemetry(did, t, tel_seal.encode(drone.telemetry(t)))

    ops = OperatorCodec(did, station_key or drone.key)
    replies: list[tuple[float, str, OperatorReply]] = []

    def request(step: Step, seq: int) -> Callable[[float], None]:
        def send(t: float) -> None:
            # bound to the daemon's epoch, expiring 10 s later on its clock (issue 12)
            payload = ops.encode(OperatorRequest(seq, t, step.op, step.args, daemon.epoch, t + 10.0))

            def got(p: bytes | None) -> None:
                if p is not None:
                    replies.append((t, step.op, decode_message(OperatorReply, p)))

            transport.submit(MemoryQuery(f"mambo/{did}/ctl", payload, got))
        return send

    vclock.every(paper.T_s_i, drone_tick, t0=0.0, priority=10)
    vclock.every(0.02, downlink, t0=0.0012, priority=20)
    for i, st in enumerate(steps):
        vclock.at(st.t, request(st, i + 1), priority=40)
    vclock.at(t_end, lambda _t: daemon.request_stop("end of the virtual run"), priority=90)

    async def main() -> int:
        return await daemon.run()

    rc = asyncio.run(main())
    node = daemon.nodes[did]
    stats = {
        "rc": rc,
        "pacer": daemon.pacer.stats(),
        "work": daemon.work_stats(),
        "station_mode": str(node.station.mode),
        "sent": node.station.sent,
        "bad_mocap": node.bad_mocap,
        "bad_telemetry": node.bad_telemetry,
        "bad_requests": node.bad_requests,
        "errors": node.errors,
        "jitter_buffer": drone.jitter.stats.as_dict(),
        "drone_rejected": drone.rejected,
        "link": uplink.stats.as_dict(),
    }
    return VResult(vclock.now, replies, trace, drone_modes, bool(drone.crashed), stats)


def flight_iae(res: VResult, t_from: float, t_to: float) -> tuple[float, float]:
    """IAE of x and y (m s) between two times of a run (from the station telemetry trace)."""
    tr = res.trace
    ix = iy = 0.0
    dt = paper.T_s_o
    for t, x, y, xr, yr in zip(tr["t"], tr["x"], tr["y"], tr["x_ref"], tr["y_ref"], strict=True):
        if t_from <= t < t_to and math.isfinite(xr):
            ix += abs(x - xr) * dt
            iy += abs(y - yr) * dt
    return ix, iy
