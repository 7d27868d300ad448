"""A fleet in virtual time (issue 14.5): N drones, each with the real station node and the
real emulator core, flying a formation tour (:mod:`groundstation.formation`).

Per drone, exactly the objects of :mod:`experiments.closed_loop`: a
:class:`groundstation.node.StationNode` (ticked by one :class:`groundstation.node.StationCore`
for the whole fleet, as the daemon does), a :class:`drone_emulator.drone.Drone` (a member of
the batched :class:`drone_emulator.fleet.Fleet`, same trajectory to 1e-9), a
:class:`drone_emulator.mocap.MocapEmulator` and an uplink :class:`protocol.link.LinkModel`,
each seeded from its own child of one ``SeedSequence``. The drones start on the ground on a
grid, take off together, hover, then fly the tour's plan (each drone's minimum-jerk
trajectory handed to its node as a dense linear scenario), and land.

Metrics: formation error per drone (distance between the true position and the plan's
reference at the same instant, during the tour), the closest approach between any two
drones (true positions), crashes, and the speed (simulated seconds per wall second).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from drone_emulator.config import EmulatorConfig
from drone_emulator.drone import Drone
from drone_emulator.fleet import Fleet
from drone_emulator.mocap import MocapEmulator
from experiments.variants import ATTITUDE_WEIGHT_SCALE, designs, get_variant
from experiments.vtime import VirtualClock, link_sender
from groundstation.config import DroneConfig, HealthConfig
from groundstation.formation import FleetPlan, FleetScenario, Limits, check_plan, grid, plan
from groundstation.node import StationCore, StationNode
from groundstation.references import Scenario
from mambo import paper
from protocol.link import LinkConfig, LinkModel
from protocol.messages import OperatorRequest

HALF_SIZE = 9.0
"""Half-width (m) of the square flight volume given to every drone of a fleet run."""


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
    """Ranks of the line formation; 0: ``ceil(sqrt(n))``."""
    dwell: float = 15.0
    """Seconds between formation steps."""
    hover: float = 4.0
    """Seconds of hover after the take-off before the tour starts."""
    delay: int = 4
    """n_tau of every drone."""
    link: str = "bluetooth"
    min_separation: float = 0.3
    """Separation (m) the plan is checked against (refused when violated)."""
    v_max: float = 0.5
    a_max: float = 0.4
    variant: str = "inner-model"
    """Design variant (:mod:`experiments.variants`; the recommended one by default)."""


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
            "sim_s": self.sim_seconds, "wall_s": self.wall_seconds, "speed_x": self.speed,
        }


def _drone_ids(n: int) -> list[str]:
    return [f"f{i:03d}" for i in range(n)]


def tour_for(case: FleetCase) -> FleetScenario:
    """The formation tour of a case (grid -> circle -> line -> grid)."""
    n = case.n
    radius = case.radius or max(case.spacing, case.spacing / (2.0 * math.sin(math.pi / n)) if n > 1 else 0.0)
    rows = case.rows or math.ceil(math.sqrt(n))
    return FleetScenario.tour(spacing=case.spacing, radius=radius, dwell=case.dwell, rows=rows)


def run_fleet(case: FleetCase) -> FleetResult:
    """Fly ``case`` in virtual time; see the module docstring."""
    n = case.n
    ids = _drone_ids(n)
    homes = grid(n, case.spacing)
    tour = tour_for(case)
    start = np.column_stack([homes, np.full(n, paper.z_r)])
    fplan = plan(tour, start, Limits(v_max=case.v_max, a_max=case.a_max))
    conflicts = check_plan(fplan, case.min_separation)
    if conflicts:
        raise ValueError(f"fleet plan refused: {conflicts[0].describe(ids)}")

    variant = get_variant(case.variant)
    _, outer, fsp = designs(variant, case.delay, "fsp")
    children = np.random.SeedSequence(case.seed).spawn(n)
    nodes: list[StationNode] = []
    clock = VirtualClock()
    sends = []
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
            "plant": {"x0": float(homes[i, 0]), "y0": float(homes[i, 1]),
                      "x_range": [-HALF_SIZE - 1, HALF_SIZE + 1],
                      "y_range": [-HALF_SIZE - 1, HALF_SIZE + 1]},
            "link": {"tau": case.delay * paper.T_s_o, "profile": ""},
        }))
    # the batched fleet core (drone_emulator.fleet): each member is the single-drone Drone,
    # its numerics batched across the fleet (same trajectories to 1e-9)
    fleet = Fleet(cfgs, r_drones)
    drones: list[Drone] = list(fleet.drones)
    mocaps = [MocapEmulator(c, r.spawn(1)[0]) for c, r in zip(cfgs, r_drones, strict=True)]
    for i, (did, d) in enumerate(zip(ids, drones, strict=True)):
        extra: dict[str, object] = {}
        if variant.uio:
            extra = {"uio": True, "inner_attitude_weight_scale":
                     ATTITUDE_WEIGHT_SCALE if variant.separated else 1.0}
        scfg = DroneConfig(id=did, n_tau=case.delay, fsp=True, tilt_max=0.2,
                           volume={"x": [-HALF_SIZE, HALF_SIZE], "y": [-HALF_SIZE, HALF_SIZE]},
                           **extra)
        nodes.append(StationNode(scfg, d.key, outer, HealthConfig(), period=paper.T_s_o, fsp=fsp,
                                 redundancy=0, telemetry_every=0))
        sends.append(link_sender(clock, LinkModel(lc, r_links[i]), d.receive_command))
    core = StationCore(nodes, HealthConfig())

    t_takeoff = 0.5
    t_tour = t_takeoff + case.hover + 3.0
    t_land = t_tour + fplan.end + 3.0
    t_end = t_land + 6.0
    tr = FleetTrace()
    state = {"phase": "ground"}
    min_dist = [math.inf]

    def drone_tick(t: float) -> None:
        fleet.tick(t)
        for m, node, row in zip(mocaps, nodes, fleet.true_state_rows(), strict=True):
            f = m.sample(t, row)
            if f is not None:
                node.on_mocap(t, f)

    def downlink(t: float) -> None:
        for d, node in zip(drones, nodes, strict=True):
            node.on_telemetry(t, d.telemetry(t))

    def station_tick(t: float) -> None:
        if state["phase"] == "ground" and t >= t_takeoff:
            for k, node in enumerate(nodes):
                node.apply_request(t, OperatorRequest(k + 1, t, "takeoff", {}))
            state["phase"] = "hover"
        elif state["phase"] == "hover" and t >= t_tour:
            for i, node in enumerate(nodes):
                node.apply_request(t, OperatorRequest(10_000 + i, t, "scenario", {}),
                                   scenario=_scenario_of(fplan, i))
            state["phase"] = "tour"
        elif state["phase"] == "tour" and t >= t_land:
            core.land_all(t)
            state["phase"] = "landing"
        outs, _ = core.tick(t)
        for o in outs:
            if o.command is not None:
                sends[ids.index(o.drone)](t, o.command)
        if state["phase"] != "ground":
            p = np.array([d.true_state[:3] for d in drones])
            if n > 1:
                air = p[:, 2] > 0.2
                if air.sum() > 1:
                    q = p[air]
                    dd = np.linalg.norm(q[:, None] - q[None], axis=2) + np.eye(len(q)) * 1e9
                    min_dist[0] = min(min_dist[0], float(dd.min()))
            if state["phase"] == "tour":
                tr.t.append(t - t_tour)
                tr.pos.append(p)
                tr.ref.append(fplan.at(t - t_tour))
                tr.att.append(np.array([d.true_state[3:6] for d in drones]))

    clock.every(paper.T_s_i, drone_tick, priority=10)
    clock.every(paper.T_s_o, station_tick, t0=0.0011, priority=30)
    clock.every(0.02, downlink, t0=0.0012, priority=20)
    w0 = time.perf_counter()
    clock.run_until(t_end)
    wall = time.perf_counter() - w0
    pos = np.array(tr.pos)
    ref = np.array(tr.ref)
    err = np.linalg.norm(pos - ref, axis=2) if len(tr.t) else np.zeros((0, n))
    return FleetResult(
        case, fplan, tr, ids, [d.id for d in drones if d.crashed],
        [float(e) for e in err.max(axis=0)] if len(err) else [0.0] * n,
        [float(e) for e in np.sqrt((err**2).mean(axis=0))] if len(err) else [0.0] * n,
        min_dist[0], t_end, wall, [str(d.mode) for d in drones])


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
