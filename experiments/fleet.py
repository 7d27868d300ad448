"""A fleet in virtual time (issue 14.5): N drones, each with the real station node and the
real emulator core, flying a formation tour (:mod:`groundstation.formation`).

Per drone, exactly the objects of :mod:`experiments.closed_loop`: a
:class:`groundstation.node.StationNode` (ticked by one :class:`groundstation.node.StationCore`
for the whole fleet, as the daemon does), a :class:`drone_emulator.drone.Drone` (a member of
the batched :class:`drone_emulator.fleet.Fleet`, same trajectory to 1e-9), a
:class:`drone_emulator.mocap.MocapEmulator` (batched as :class:`drone_emulator.fleet.FleetMocap`,
the same frames) and an uplink :class:`protocol.link.LinkModel` (its deliveries made at the
inner ticks, :class:`experiments.vtime.FleetUplink`, not one clock event each), each seeded from its own
child of one ``SeedSequence``; drone telemetry reaches the nodes at the fleet process's rate
(10 Hz per member, staggered over the inner ticks: :attr:`FleetCase.telemetry_rate`). The drones start on the ground on a
grid, take off together, hover, then fly the tour's plan (each drone's minimum-jerk
trajectory handed to its node as a dense linear scenario), and land.

Metrics: formation error per drone (distance between the true position and the plan's
reference at the same instant, during the tour), the closest approach between any two
drones (true positions), crashes, and the speed (simulated seconds per wall second).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numba import njit

from drone_emulator.config import EmulatorConfig
from drone_emulator.drone import Drone
from drone_emulator.fleet import Fleet, FleetMocap
from experiments.variants import ATTITUDE_WEIGHT_SCALE, designs, get_variant
from experiments.vtime import FleetUplink, VirtualClock
from groundstation.config import DroneConfig, HealthConfig
from groundstation.events import Event, SeparationAlarm
from groundstation.formation import FleetPlan, FleetScenario, Limits, check_plan, grid, plan
from groundstation.node import StationCore, StationNode
from groundstation.references import Scenario
from mambo import paper
from mambo.frozen import maker
from protocol.link import LinkConfig, LinkModel
from protocol.messages import MocapFrame, OperatorReply, OperatorRequest

FLEET_TELEMETRY_RATE = 10.0
"""Hz: the fleet process's drone-telemetry rate per member
(``drone_emulator.fleet_runtime.FLEET_TELEMETRY_RATE``, what a 64 kbit/s link carries; not
imported: that module is the zenoh shell)."""
LINE_MAX = 14.0
"""Longest rank (m) of the tour's line formation (inside the 18 m volume)."""
HALF_SIZE = 9.0
"""Smallest half-width (m) of the square flight volume given to every drone of a fleet run
(wider when the tour's circle needs it: :func:`half_size`)."""
RADIUS_MAX = HALF_SIZE - 1.0
"""Largest default circle radius (m) for neighbours ``spacing`` apart (1 m inside the
smallest volume); a larger one only when the plan's separation needs it."""


@dataclass(frozen=True, slots=True)
class FleetCase:
    """One fleet run."""

    n: int = 9
    seed: int = 1
    spacing: float = 0.8
    """Grid spacing of the home positions and of the grid and line formations (m)."""
    radius: float = 0.0
    """Circle radius (m); 0: the smallest radius giving ``spacing`` between neighbours."""
    rows: int = 0
    """Ranks of the line formation; 0: ranks of at most 25 drones."""
    dwell: float = 15.0
    """Seconds between formation steps."""
    hover: float = 4.0
    """Seconds of hover after the take-off before the tour starts."""
    delay: int = 4
    """n_tau of every drone."""
    link: str = "bluetooth"
    min_separation: float = 0.3
    """The station's separation guard (m, ``station.min_separation``)."""
    plan_margin: float = 0.1
    """Room (m) the plan keeps above the guard (``station.plan_margin``): the plan is checked
    for ``min_separation + plan_margin`` and refused when it violates it."""
    v_max: float = 0.5
    a_max: float = 0.4
    variant: str = "inner-model"
    """Design variant (:mod:`experiments.variants`; the recommended one by default)."""
    telemetry_rate: float = FLEET_TELEMETRY_RATE
    """Drone telemetry per member (Hz), staggered over the inner ticks of one period as the
    fleet process sends it (member i on inner ticks k with ``(k + i) % every == 0``)."""


@dataclass(slots=True)
class FleetTrace:
    """Per-drone samples at the outer rate during the tour (arrays after the run)."""

    t: list[float] = field(default_factory=list)
    pos: list[np.ndarray] = field(default_factory=list)
    """(n, 3) true positions."""
    ref: list[np.ndarray] = field(default_factory=list)
    """(n, 3) plan references."""
    att: list[np.ndarray] = field(default_factory=list)
    """(n, 3) true roll, pitch, yaw (rad)."""


@dataclass(slots=True)
class FleetResult:
    case: FleetCase
    plan: FleetPlan
    trace: FleetTrace
    ids: list[str]
    crashed: list[str]
    formation_error_max: list[float]
    """Per drone, worst distance to its reference during the tour (m)."""
    formation_error_rms: list[float]
    min_distance: float
    """Closest approach of two drones (true positions, m) from take-off to the end."""
    sim_seconds: float
    wall_seconds: float
    final_modes: list[str] = field(default_factory=list)
    """Each drone's own mode at the end (``landed`` after the fleet's landing)."""
    separation_alarms: int = 0
    """Times the station's measured-separation guard held a drone (0 on a safe plan)."""
    cpu_seconds: float = 0.0
    """CPU time of the process during the run (s; construction not included)."""

    @property
    def speed(self) -> float:
        """Simulated seconds per wall second."""
        return self.sim_seconds / self.wall_seconds if self.wall_seconds > 0 else math.inf

    def summary(self) -> dict[str, object]:
        worst = int(np.argmax(self.formation_error_max))
        return {
            "n": self.case.n, "seed": self.case.seed,
            "formation_error_max_m": max(self.formation_error_max),
            "formation_error_max_drone": self.ids[worst],
            "formation_error_rms_m": float(np.sqrt(np.mean(np.square(self.formation_error_rms)))),
            "min_distance_m": self.min_distance, "crashed": self.crashed,
            "final_modes": sorted(set(self.final_modes)),
            "separation_alarms": self.separation_alarms,
            "sim_s": self.sim_seconds, "wall_s": self.wall_seconds, "speed_x": self.speed,
        }


_make_frame = maker(MocapFrame)
"""``MocapFrame(...)`` without the frozen dataclass's per-field ``object.__setattr__``
(:func:`mambo.frozen.maker`: the same object; ~12 000 frames per simulated s at N = 100)."""


def _mocap_frame(seq: int, t: float, pose: list[float]) -> MocapFrame:
    """``MocapFrame(seq, t, *pose, True)``, made by :data:`_make_frame`."""
    return _make_frame(seq, t, *pose, True)


def _drone_ids(n: int) -> list[str]:
    return [f"f{i:03d}" for i in range(n)]


def tour_radius(case: FleetCase) -> float:
    """The tour's circle radius (m): ``case.radius``, or the smallest circle whose neighbours
    are ``spacing`` apart, at most RADIUS_MAX, but never with neighbours closer than sqrt(2)
    x the plan's separation: CAPT's guarantee (starts and goals 2 sqrt(2) R apart: never
    closer than 2 R on the way) then keeps the moves into and out of it at the plan's
    separation (the 8 m cap alone, at 100 drones: 0.50 m neighbours and a move passing
    0.39 m, refused at 0.4)."""
    if case.radius:
        return case.radius
    n = case.n
    if n < 2:
        return case.spacing

    def of(chord: float) -> float:
        return chord / (2.0 * math.sin(math.pi / n))

    need = of(math.sqrt(2.0) * (case.min_separation + case.plan_margin))
    return max(case.spacing, min(RADIUS_MAX, of(case.spacing)), need)


def half_size(case: FleetCase) -> float:
    """Half-width (m) of every drone's square flight volume: HALF_SIZE, or 1 m beyond the
    tour's circle (a virtual room as large as the fleet's tour needs)."""
    return max(HALF_SIZE, tour_radius(case) + 1.0)


def tour_for(case: FleetCase) -> FleetScenario:
    """The formation tour of a case (grid -> circle -> line -> grid)."""
    n = case.n
    radius = tour_radius(case)
    # a line of ranks of at most 25, no longer than LINE_MAX
    rows = case.rows or max(1, math.ceil(n / 25))
    per = math.ceil(n / rows)
    line_spacing = min(case.spacing, LINE_MAX / max(1, per - 1))
    return FleetScenario.tour(spacing=case.spacing, radius=radius, dwell=case.dwell, rows=rows,
                              line_spacing=line_spacing)


class FleetSim:
    """The fleet of a case in virtual time, ready to fly: ``request`` (an operator request
    the way the daemon applies it: the separation guard, then the drone's node), ``at``
    (an action at the first station tick at or after t), ``run_until``. ``on_tick``
    callbacks see every station tick; ``events`` collects the core's events."""

    def __init__(self, case: FleetCase, flight_time_limit: float | None = None) -> None:
        """``flight_time_limit``: every drone's battery limit (s, ``modes.flight_time_limit``;
        None: the emulator's default, 120 s as the paper's Mambo)."""
        n = case.n
        self.case = case
        half = half_size(case)
        self.ids = ids = _drone_ids(n)
        self.homes = homes = grid(n, case.spacing)
        variant = get_variant(case.variant)
        _, outer, fsp = designs(variant, case.delay, "fsp")
        children = np.random.SeedSequence(case.seed).spawn(n)
        self.clock = clock = VirtualClock()
        lc = LinkConfig.profile(case.link)
        cfgs: list[EmulatorConfig] = []
        r_drones, r_links = [], []
        for i, did in enumerate(ids):
            r_drone, r_link = (np.random.default_rng(s) for s in children[i].spawn(2))
            r_drones.append(r_drone)
            r_links.append(r_link)
            cfgs.append(EmulatorConfig.from_dict({
                **({"inner": {"attitude_weight_scale": ATTITUDE_WEIGHT_SCALE}} if variant.separated else {}),
                "drone": {"id": did},
                **({"modes": {"flight_time_limit": flight_time_limit}} if flight_time_limit else {}),
                "plant": {"x0": float(homes[i, 0]), "y0": float(homes[i, 1]),
                          "x_range": [-half - 1, half + 1],
                          "y_range": [-half - 1, half + 1]},
                "link": {"tau": case.delay * paper.T_s_o, "profile": ""},
            }))
        # the batched fleet core (drone_emulator.fleet): each member is the single-drone Drone,
        # its numerics batched across the fleet (same trajectories to 1e-9)
        self.fleet = fleet = Fleet(cfgs, r_drones)
        self.drones: list[Drone] = list(fleet.drones)
        # every member's MocapEmulator (each on its own generator, spawned as a lone drone's
        # closed loop spawns it) batched as the fleet process does (drone_emulator.fleet.FleetMocap:
        # member i's frames are MocapEmulator(cfgs[i], rng_i)'s, tests/emulator/test_fleet.py)
        self.mocap = FleetMocap(cfgs, [r.spawn(1)[0] for r in r_drones])
        self.nodes: list[StationNode] = []
        links: list[LinkModel] = []
        for i, (did, d) in enumerate(zip(ids, self.drones, strict=True)):
            extra: dict[str, object] = {}
            if variant.uio:
                extra = {"uio": True, "inner_attitude_weight_scale":
                         ATTITUDE_WEIGHT_SCALE if variant.separated else 1.0}
            scfg = DroneConfig(id=did, n_tau=case.delay, fsp=True, tilt_max=0.2,
                               volume={"x": [-half, half], "y": [-half, half]},
                               **extra)
            self.nodes.append(StationNode(scfg, d.key, outer, HealthConfig(), period=paper.T_s_o,
                                          fsp=fsp, redundancy=0, telemetry_every=0))
            links.append(LinkModel(lc, r_links[i]))
        self.uplink = FleetUplink(links, [d.receive_command for d in self.drones])  # type: ignore[arg-type]
        """Every drone's uplink, delivered at the inner ticks (experiments.vtime.FleetUplink:
        the calls of one clock event per delivery, experiments.vtime.link_sender)."""
        self._sends = [self.uplink.sender(i) for i in range(n)]
        self._send_of = dict(zip(ids, self._sends, strict=True))
        """Drone id -> its uplink sender (a command of the core's output to its drone)."""
        self._index = {did: i for i, did in enumerate(ids)}
        self.core = StationCore(self.nodes, HealthConfig(), min_separation=case.min_separation,
                                plan_margin=case.plan_margin)
        self.events: list[Event] = []
        self.on_tick: list[Callable[[float], None]] = []
        self._actions: list[tuple[float, Callable[[float], None]]] = []
        self._seq = 0
        clock.every(paper.T_s_i, self._drone_tick, priority=10)
        clock.every(paper.T_s_o, self._station_tick, t0=0.0011, priority=30)
        self._k = 0
        """Index of the next inner tick (telemetry staggering)."""
        self._tel_every = max(1, round(1.0 / (case.telemetry_rate * paper.T_s_i)))

    def request(self, t: float, i: int, op: str, args: dict[str, object] | None = None,
                scenario: Scenario | None = None) -> OperatorReply:
        """Apply an operator request to drone ``i`` as the daemon does (guard, then node)."""
        args = args or {}
        why = self.core.guard_request(t, self.ids[i], op, args, scenario)
        if why is not None:
            return OperatorReply(False, why, {"code": "refused"})
        self._seq += 1
        return self.nodes[i].apply_request(t, OperatorRequest(self._seq, t, op, args), scenario=scenario)  # type: ignore[arg-type]

    def at(self, t: float, fn: Callable[[float], None]) -> None:
        self._actions.append((t, fn))
        self._actions.sort(key=lambda a: a[0])

    def positions(self) -> np.ndarray:
        """(n, 3) true positions (m)."""
        return np.array([row[:3] for row in self.fleet.true_state_rows()])

    def run_until(self, t: float) -> None:
        self.clock.run_until(t)
        self.uplink.deliver(t + 1e-12)  # what the clock's delivery events up to t would do

    def _drone_tick(self, t: float) -> None:
        self.uplink.deliver(t)  # the packets due by now, before the tick (priority 5 < 10)
        fl = self.fleet
        fl.tick(t)
        frames = self.mocap.sample(t, fl.S if fl.batched else fl.true_states().T)
        if frames:
            nodes, make = self.nodes, _make_frame
            for i, seq, tc, pose in frames:
                nodes[i].on_mocap(t, make(seq, tc, *pose, True))
        self._downlink(t, self._k)
        self._k += 1

    def _downlink(self, t: float, k: int) -> None:
        drones, nodes = self.drones, self.nodes
        every = self._tel_every
        for i in range((-k) % every, len(drones), every):
            nodes[i].on_telemetry(t, drones[i].telemetry(t))

    def _station_tick(self, t: float) -> None:
        while self._actions and self._actions[0][0] <= t:
            _, fn = self._actions.pop(0)
            fn(t)
        outs, events = self.core.tick(t)
        self.events.extend(events)
        index, send = self._index, self.uplink.send
        for o in outs:
            if o.command is not None:
                send(index[o.drone], t, o.command)
        for cb in self.on_tick:
            cb(t)


def run_fleet(case: FleetCase, t_stop: float | None = None) -> FleetResult:
    """Fly ``case`` in virtual time; see the module docstring. ``t_stop``: end the run at
    that simulated time (s) instead of after the landing (a truncated run, for benches)."""
    n = case.n
    ids = _drone_ids(n)
    start = np.column_stack([grid(n, case.spacing), np.full(n, paper.z_r)])
    fplan = plan(tour_for(case), start, Limits(v_max=case.v_max, a_max=case.a_max))
    conflicts = check_plan(fplan, case.min_separation + case.plan_margin)
    if conflicts:
        raise ValueError(f"fleet plan refused: {conflicts[0].describe(ids)} (min_separation "
                         f"{case.min_separation:g} m + plan_margin {case.plan_margin:g} m)")
    t_takeoff = 0.5
    t_tour = t_takeoff + case.hover + 3.0
    t_land = t_tour + fplan.end + 3.0
    # the battery (paper.MAX_FLIGHT_TIME, the paper's Mambo) would land a long tour before its
    # end (at --dwell 40, mid-tour): flown on a battery long enough for the run
    sim = FleetSim(case, flight_time_limit=max(paper.MAX_FLIGHT_TIME, t_land + 30.0))
    t_end = t_land + 6.0 if t_stop is None else min(t_land + 6.0, t_stop)
    tr = FleetTrace()
    phase = {"now": "ground"}
    min_dist = [math.inf]

    t_retry_end = t_tour - 3.0
    """Last time a refused take-off is retried (a drone then still has the climb before the tour)."""

    def takeoff_some(t: float, which: list[int]) -> None:
        # a take-off is refused while a drone's mocap is not fresh (its emulated marker drops
        # out now and then: 2 of 100 drones at t = 0.5 s on seed 1): retried at the next
        # station tick, as an operator would, until t_retry_end
        refused = [i for i in which if not sim.request(t, i, "takeoff").ok]
        if refused and t + paper.T_s_o <= t_retry_end:
            sim.at(t + paper.T_s_o, lambda tt: takeoff_some(tt, refused))

    def takeoff(t: float) -> None:
        takeoff_some(t, list(range(n)))
        phase["now"] = "hover"

    def tour(t: float) -> None:
        # the formation move as one request to the separation guard (synchronised moves are
        # safe together, not one drone at a time), then each drone's scenario
        why = sim.core.guard_scenarios(t, {ids[i]: _scenario_of(fplan, i) for i in range(n)})
        if why is not None:
            raise RuntimeError(f"the station refused the planned tour: {why}")
        for i in range(n):
            rep = sim.nodes[i].apply_request(t, OperatorRequest(20_000 + i, t, "scenario", {}),
                                             scenario=_scenario_of(fplan, i))
            if not rep.ok:
                raise RuntimeError(f"drone {ids[i]} refused its part of the tour: {rep.message}")
        phase["now"] = "tour"

    def land(t: float) -> None:
        sim.core.land_all(t)
        phase["now"] = "landing"

    def record(t: float) -> None:
        if phase["now"] == "ground":
            return
        states = sim.fleet.true_states()  # (n, 12), one conversion for positions and attitudes
        p = states[:, :3]
        if n > 1:
            min_dist[0] = min(min_dist[0], _closest_airborne(p))
        if phase["now"] == "tour":
            tr.t.append(t - t_tour)
            tr.pos.append(p)
            tr.ref.append(fplan.at(t - t_tour))
            tr.att.append(states[:, 3:6])

    sim.at(t_takeoff, takeoff)
    sim.at(t_tour, tour)
    sim.at(t_land, land)
    sim.on_tick.append(record)
    w0, c0 = time.perf_counter(), time.process_time()
    sim.run_until(t_end)
    wall = time.perf_counter() - w0
    cpu = time.process_time() - c0
    pos = np.array(tr.pos)
    ref = np.array(tr.ref)
    err = np.linalg.norm(pos - ref, axis=2) if len(tr.t) else np.zeros((0, n))
    return FleetResult(
        case, fplan, tr, ids, [d.id for d in sim.drones if d.crashed],
        [float(e) for e in err.max(axis=0)] if len(err) else [0.0] * n,
        [float(e) for e in np.sqrt((err**2).mean(axis=0))] if len(err) else [0.0] * n,
        min_dist[0], t_end, wall, [str(d.mode) for d in sim.drones],
        sum(isinstance(e, SeparationAlarm) for e in sim.events), cpu)


def _closest_airborne(p: np.ndarray) -> float:
    """The smallest distance (m) between two of the drones above 0.2 m (true positions
    ``p``, (n, 3)); inf with fewer than two, NaN when a position is. Each pair's squared
    distance is (dx^2 + dy^2) + dz^2, the same float as the sum over an (n, n, 3) array of
    differences (tests/emulator/test_fleet_uplink.py), compiled over the pairs i < j (~30x
    less than the (n, n, 3) array at N = 100)."""
    air = p[:, 2] > 0.2
    q = p if air.all() else p[air]
    if len(q) < 2:
        return math.inf
    return math.sqrt(_min_sq_distance(np.ascontiguousarray(q, dtype=np.float64)))


@njit(cache=True)
def _min_sq_distance(q: np.ndarray) -> float:
    """The smallest (dx^2 + dy^2) + dz^2 over the pairs of rows of ``q`` (n >= 2, 3); NaN
    as soon as one is NaN (what the min of a NumPy array with a NaN is)."""
    best = math.inf
    n = q.shape[0]
    for i in range(n - 1):
        xi, yi, zi = q[i, 0], q[i, 1], q[i, 2]
        for j in range(i + 1, n):
            dx = xi - q[j, 0]
            dy = yi - q[j, 1]
            dz = zi - q[j, 2]
            d2 = dx * dx + dy * dy + dz * dz
            if d2 != d2:
                return d2
            if d2 < best:
                best = d2
    return best


def _scenario_of(fp: FleetPlan, i: int) -> Scenario:
    """Drone ``i``'s part of the plan as a ``minjerk`` scenario: the points are the starts
    and ends of its transitions, so the scenario is the plan's own law (same s(t)), with
    its velocity and acceleration."""
    pts: list[tuple[float, float, float, float]] = []
    for tr in fp.transitions:
        for t, p in ((tr.t0, tr.start[i]), (tr.t0 + tr.duration, tr.goal[i])):
            q = (float(t), float(p[0]), float(p[1]), float(p[2]))
            if not pts:
                pts.append(q)
            elif q[0] > pts[-1][0] + 1e-9:
                pts.append(q)
    return Scenario(tuple(pts), kind="minjerk", name=f"formation-{i}")


def fleet_figures(res: FleetResult, prefix: str) -> list[str]:
    """A top-down figure (plan and flown paths) and an error-vs-time figure; their paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    pos = np.array(res.trace.pos)
    ref = np.array(res.trace.ref)
    t = np.array(res.trace.t)
    out = []
    fig, ax = plt.subplots(figsize=(7, 7))
    for i in range(res.case.n):
        ax.plot(ref[:, i, 0], ref[:, i, 1], color="0.75", lw=0.8)
        ax.plot(pos[:, i, 0], pos[:, i, 1], lw=0.9)
    for k, trn in enumerate(res.plan.transitions):
        ax.scatter(trn.goal[:, 0], trn.goal[:, 1], s=10, marker="x", label=f"step {k}")
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(f"{res.case.n} drones, formation tour (grey: plan; colour: flown)")
    ax.legend(loc="upper right", fontsize=8)
    p1 = f"{prefix}-topdown.png"
    fig.savefig(p1, dpi=110, bbox_inches="tight")
    plt.close(fig)
    out.append(p1)
    fig, ax = plt.subplots(figsize=(9, 3.5))
    err = np.linalg.norm(pos - ref, axis=2) * 100
    ax.plot(t, err, color="0.6", lw=0.5)
    ax.plot(t, err.max(axis=1), color="C3", lw=1.2, label="worst drone")
    ax.plot(t, np.median(err, axis=1), color="C0", lw=1.2, label="median drone")
    ax.set_xlabel("time in the tour (s)")
    ax.set_ylabel("formation error (cm)")
    ax.legend()
    ax.grid(alpha=0.3)
    p2 = f"{prefix}-error.png"
    fig.savefig(p2, dpi=110, bbox_inches="tight")
    plt.close(fig)
    out.append(p2)
    return out
