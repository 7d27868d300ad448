"""The ground-station daemon: the imperative shell around :class:`groundstation.node.StationCore`.

One asyncio loop serves every configured drone. The daemon holds no control logic: per tick
it drains what its transport received into the station nodes, calls
:meth:`StationCore.tick`, puts out the command and telemetry bytes, writes the recording
items and logs the typed events (level by event type, :func:`level_of`). It takes its
:class:`mambo.clock.Clock` and its :class:`groundstation.transport.StationTransport` as
parameters: ``groundstation run`` passes the wall clock and zenoh, the lab
(:mod:`experiments.vdaemon`) a virtual clock and memory queues, so the same class runs in
both.

* **tick** every T_s^o = 30 ms on absolute deadlines (:class:`groundstation.pacing.Pacer`
  on :class:`mambo.schedule.DeadlineSchedule`); a wake-up a whole period late skips the
  missed deadlines (counted as overruns, never run in a burst).
* **operator requests** on the transport's queries (zenoh: one queryable ``<prefix>/*/ctl``),
  authenticated with the drone's key; scenario names are resolved here, in the shell
  (:class:`groundstation.scenarios.ScenarioLibrary`), never by the core; a refusal carries a
  reason code (ok | refused | bad_request | auth | unknown_drone) and a fixed message.
* **mocap**: emulated frames through the transport (``mocap = "zenoh"``) or an OptiTrack
  NatNet stream (:class:`groundstation.mocap_natnet.NatNetSource`, ``"natnet"``).
* zenoh callbacks never block and never call zenoh (the protocol's bridges hand samples over
  with ``loop.call_soon_threadsafe``); all decoding happens on the loop thread, in the node.
* commands start at ``initial_seq(wall_time())`` (a restarted daemon continues above the
  seqs the drone has seen) and carry a session-relative ``t_send``.
* isolation: every sample is handled on its own; an exception in one drone's ingest or tick
  is counted, reported once and lands that drone; the other drones go on.
* commands of the members of an emulator fleet go as one sample per tick for the fleet
  (:meth:`groundstation.transport.ZenohStationTransport.put_commands`, docs/protocol.md 2b;
  ``station.batch_commands = false`` sends each on its drone's key, as
  ``bench/bench_station_fleet.py --no-batch`` does).
* after a gap in ticks the settle (:meth:`Daemon._settle`) is bounded in wall time.
* drone telemetry is re-published unchanged on ``<prefix>/<id>/telemetry/forwarded/drone``
  for clients connected to the station only.
* SIGINT/SIGTERM: every flying drone is told to land, ticks go on until all are down or
  ``station.shutdown_timeout`` (8 s) passed, then everything is closed. A second signal exits
  at once (the drone's own watchdog then levels and lands it).
"""

from __future__ import annotations

import asyncio
import contextlib
import errno
import json
import logging
import os
import secrets
import signal
import sys
import time
from collections.abc import Callable
from typing import Any

from groundstation.config import StationConfig, resolve_key
from groundstation.events import (
    BadInput,
    CommandEncodeFailed,
    Event,
    HealthWarning,
    InternalError,
    MocapIngestFailed,
    MocapTierChanged,
    ModeChanged,
    OperatorHandled,
    SeparationAlarm,
    SteppedDown,
    event_fields,
    event_name,
)
from groundstation.mocap_filter import MocapTier
from groundstation.node import StationCore, StationNode, TickOutput, scalars
from groundstation.pacing import LatenessStats, Pacer
from groundstation.scenarios import ScenarioError, ScenarioLibrary
from groundstation.transport import (
    Query,
    Sample,
    StationTransport,
    ZenohStationTransport,
    forwarded_key,
)
from mambo.clock import Clock, WallClock
from mambo.errors import ProtocolError
from protocol.auth import initial_seq, seal_floor, station_epoch
from protocol.messages import MocapFrame, OperatorReply, OperatorRequest
from protocol.vocab import Op
from protocol.wire import encode_message

log = logging.getLogger("groundstation")

__all__ = ["Daemon", "forwarded_key", "level_of", "log_event", "run_daemon"]


GIL_SWITCH_INTERVAL = 0.0005
"""``sys.setswitchinterval`` of ``groundstation run`` (s; CPython's default 0.005): how long
the loop thread waits for the GIL held by a zenoh receive thread before it asks for it. Under
a flood the receive threads run Python callbacks back to back and re-take the GIL at once, so
every wake-up of the loop waited up to the whole interval (docs/security.md, the flood row;
``bench/bench_flood.py`` measures both). The environment variable
``MAMBO_GIL_SWITCH_INTERVAL`` (s) overrides it, for that benchmark."""

LATE_EDGES_MS = (0.1, 0.2, 0.3, 0.5, 0.75, 1.0, 1.5, 2.0, 3.0, 5.0, 7.5, 10.0, 20.0, 30.0, 100.0, 1000.0)
"""Edges (ms) of the cumulative lateness counts in ``status`` (``late_below_ms``)."""


def late_below(stats: LatenessStats) -> str:
    """Ticks since start whose lateness was below each of :data:`LATE_EDGES_MS` (exact at
    the histogram's 10 us / 1 ms bins), as ``"0.1:n 0.2:n ..."`` (reply data are scalars):
    two ``status`` replies give the quantiles of the window between them
    (``bench/bench_flood.py``: the ticks during a flood)."""
    out: list[str] = []
    fine, coarse = stats.fine, stats.coarse
    nf = len(fine)
    for e in LATE_EDGES_MS:
        i = round(e * 1e-3 / stats.FINE)
        if i <= nf:
            n = sum(fine[:i])
        else:
            n = sum(fine) + sum(coarse[:round((e * 1e-3 - nf * stats.FINE) / stats.COARSE)])
        out.append(f"{e:g}:{n}")
    return " ".join(out)


SHUTDOWN_TIMEOUT = 8.0
"""Default seconds the daemon keeps ticking after SIGINT/SIGTERM so that drones land
(``station.shutdown_timeout``)."""


# ------------------------------------------------------------------------------------------
# structured logs
# ------------------------------------------------------------------------------------------


class JsonFormatter(logging.Formatter):
    """One JSON object per line: ts, level, logger, event, and the event's fields."""

    def format(self, record: logging.LogRecord) -> str:
        d = {
            "ts": round(record.created, 3),
            "level": record.levelname,
            "logger": record.name,
            "event": getattr(record, "event", record.getMessage()),
        }
        d.update(getattr(record, "fields", {}))
        return json.dumps(d, default=str)


def log_event(level: int, event: str, **fields: Any) -> None:
    """Structured log line: ``event key=value ...`` (text) or a JSON object (json format)."""
    if not log.isEnabledFor(level):
        return
    kv = " ".join(f"{k}={_fmt(v)}" for k, v in fields.items())
    log.log(level, f"{event} {kv}".rstrip(), extra={"event": event, "fields": fields})


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    s = str(v)
    return json.dumps(s) if (" " in s or not s) else s


def use_json_logs() -> None:
    root = logging.getLogger()
    if not root.handlers:
        logging.basicConfig(level=logging.INFO)
    for h in root.handlers:
        h.setFormatter(JsonFormatter())


# ------------------------------------------------------------------------------------------
# the daemon
# ------------------------------------------------------------------------------------------


def command_udp_address(cfg: StationConfig) -> tuple[str, int] | None:
    """Where the command datagrams go out from: ``station.command_udp`` ("auto": the host of
    the first listen endpoint, its port + 1), or None (zenoh only)."""
    from protocol.command_udp import endpoint_hostport, parse_hostport

    v = cfg.command_udp
    if not v:
        return None
    if v != "auto":
        return parse_hostport(v, "station.command_udp")
    for ep in cfg.listen:
        hp = endpoint_hostport(ep)
        if hp is not None:
            return hp[0], hp[1] + 1
    return None


def level_of(ev: Event) -> int:
    """The log level of an event, by type (and, for mode and tier changes, by what they mean)."""
    if isinstance(ev, InternalError):
        return logging.ERROR
    if isinstance(ev, (CommandEncodeFailed, MocapIngestFailed, BadInput, HealthWarning)):
        return logging.WARNING
    if isinstance(ev, ModeChanged):
        return logging.WARNING if ev.alarming else logging.INFO
    if isinstance(ev, MocapTierChanged):
        return logging.WARNING if ev.new in (MocapTier.LEVEL, MocapTier.LAND) else logging.INFO
    if isinstance(ev, OperatorHandled):
        return logging.INFO if ev.ok else logging.WARNING
    if isinstance(ev, (SteppedDown, SeparationAlarm)):
        return logging.WARNING
    return logging.INFO


def newest_fleet_frames(frames: list[Sample]) -> list[Sample]:
    """Of queued fleet mocap frames, those of each fleet's newest capture instant (per
    sample key: the last received, and the frames of the same instant: a fleet of more than
    FLEET_BODIES_MAX members sends an instant as several frames), in arrival order."""
    from protocol.auth import fleet_frame_seq

    last: dict[str, int] = {}
    for s in frames:
        last[s.key] = fleet_frame_seq(s.payload)
    return [s for s in frames if fleet_frame_seq(s.payload) == last[s.key]]


class Daemon:
    """``groundstation run``: see the module docstring. ``run()`` returns the exit code.

    Parameters
    ----------
    cfg : StationConfig
    clock : Clock
        Wall clock by default (``WallClock(cfg.spin, cfg.spin_yield)``).
    transport : StationTransport
        Zenoh by default (``cfg.listen`` / ``cfg.connect``).
    wall_time : callable
        Unix time (s), for the first command seq only (``time.time``).
    design : OuterDesign
        Outer LQR design shared by the nodes (default: designed for ``cfg.period``).
    handle_signals : bool
        Install SIGINT/SIGTERM handlers (wall-time daemon).
    epoch : int, optional
        This station's epoch, the fencing token in every command (uint32; default: the whole
        seconds of ``wall_time()`` at start, :func:`protocol.auth.station_epoch`). A standby
        taking over passes ``station_epoch(now, active=<the active's epoch>)`` or calls
        :meth:`set_epoch`. A drone following a higher epoch makes this station step down
        (``SteppedDown`` event, ``stepped_down`` in status).
    """

    def __init__(
        self,
        cfg: StationConfig,
        *,
        prefix: str = "mambo",
        design: Any = None,
        clock: Clock | None = None,
        transport: StationTransport | None = None,
        wall_time: Callable[[], float] = time.time,
        handle_signals: bool = True,
        epoch: int | None = None,
        standby: bool = False,
    ) -> None:
        self.cfg = cfg
        self.prefix = prefix
        self.clock: Clock = clock if clock is not None else WallClock(cfg.spin, cfg.spin_yield)
        self._keys = {did: resolve_key(d, create=True) for did, d in cfg.drones.items()}
        self.transport: StationTransport = (
            transport if transport is not None
            else ZenohStationTransport(listen=cfg.listen, connect=cfg.connect, prefix=prefix,
                                       command_udp=command_udp_address(cfg), keys=self._keys,
                                       mode=cfg.zenoh_mode, zenoh_config=cfg.zenoh_config,
                                       batch_commands=cfg.batch_commands)
        )
        self.handle_signals = handle_signals
        self.pacer = Pacer(cfg.period, self.clock)
        self.stopping = False
        self.stop_time: float | None = None
        self._signals = 0
        self.recorder: Any = None
        self.recording_error = ""
        """Why the recording could not be opened ('' when it could, or none was asked for)."""
        self.live: Any = None
        self.wall_time = wall_time
        self.natnet: dict[str, Any] = {}
        self.publish_errors: dict[str, int] = {}
        if design is None:
            from mambo.design.outer_lqr import design_outer

            design = design_outer(Ts=cfg.period)
        self.design = design
        self.started = self.clock.now()
        """Session origin: commands carry t_send = now - started (protocol session_clock)."""
        seq0 = initial_seq(wall_time(), cfg.period)  # a restart continues above the old seqs
        nodes = []
        for did, dcfg in cfg.drones.items():
            nodes.append(StationNode(
                dcfg, self._keys[did], self.design, cfg.health, period=cfg.period,
                initial_seq=seq0, t0=self.started, telemetry_every=cfg.telemetry_every,
                record=bool(cfg.record or cfg.foxglove_port),
            ))
            self.publish_errors[did] = 0
        self.core = StationCore(nodes, cfg.health, min_separation=cfg.min_separation,
                                plan_margin=cfg.plan_margin)
        self.epoch = station_epoch(wall_time()) if epoch is None else int(epoch)
        """This station's epoch (fencing token, uint32): :meth:`set_epoch` changes it."""
        floor = seal_floor(wall_time())  # issue 12: mocap/telemetry sealed before our start: refused
        for n in nodes:
            n.set_epoch(self.epoch)
            n.mocap_codec.min_counter = n.telemetry_codec.min_counter = floor
        self.scenarios = ScenarioLibrary(cfg.scenario_dir or None)
        self.fleet_mocap = {"frames": 0, "malformed": 0, "foreign": 0}
        """Fleet mocap frames ingested, refused as not one, bodies for drones not ours."""
        self._fleet_nodes = {did: n for did, n in self.nodes.items() if n.config.mocap == "zenoh"}
        self._put_commands: Callable[[list[tuple[str, bytes]], float], list[tuple[str, Exception]]] | None = \
            getattr(self.transport, "put_commands", None)
        self._note_member: Callable[[str, str, float], None] | None = getattr(self.transport, "note_fleet_member",
                                                                              None)
        self._tick_cost = 0.0
        """A decaying maximum of the ticks' wall cost (s): what a settle leaves room for."""
        self.work = LatenessStats()
        """Wall time of each tick's own work (s: from the wake-up, after any settle, to the
        tick's end; preemption included): ``work_*_ms`` in ``status``. Lateness says when a
        tick started late; this says whether the ticks themselves fill the period."""
        self._work_max_recent = 0.0
        self._superseded = 0
        self.gc_full: dict[str, float] = {"gc_full": 0, "gc_full_max_ms": 0.0}
        """Full collections of the interpreter since start and the longest (ms)."""
        self._gc_cb: Any = None
        self.settles = {"settles": 0, "superseded": 0, "over_budget": 0}
        """Settles after a gap, queued inputs they left out as superseded by a newer one of
        the same drone (or fleet), settles that overran their budget (:meth:`_settle`)."""
        self._init_standby(standby)

    @property
    def nodes(self) -> dict[str, StationNode]:
        return self.core.nodes

    def set_epoch(self, epoch: int) -> None:
        """Use ``epoch`` (uint32) as this station's fencing token from the next command on (a
        standby taking over: ``protocol.auth.station_epoch(now, active=...)``)."""
        for n in self.nodes.values():
            n.set_epoch(epoch)
        self.epoch = int(epoch)

    # -- lifecycle --------------------------------------------------------------------------

    def request_stop(self, reason: str = "signal") -> None:
        """First call: land every flying drone, stop once all are down (or after
        ``station.shutdown_timeout``). A second call stops at once."""
        self._signals += 1
        if self._signals > 1 or not self.core.flying():
            log_event(logging.INFO, "shutdown", reason=reason, landing=False)
            self.stopping = True
            return
        now = self.clock.now()
        self.stopping = True
        self.stop_time = now
        self.core.land_all(now)
        log_event(logging.INFO, "shutdown", reason=reason, landing=True, timeout_s=self.cfg.shutdown_timeout)

    async def _open(self) -> None:
        zenoh_mocap = [did for did, n in self.nodes.items() if n.config.mocap == "zenoh"]
        await self.transport.open(list(self.nodes), zenoh_mocap)
        self._pin_io_threads()
        udp = getattr(self.transport, "udp", None)
        if udp is not None:
            log_event(logging.INFO, "command_udp", local=f"{udp.local[0]}:{udp.local[1]}")
        elif getattr(self.transport, "udp_error", ""):
            log_event(logging.WARNING, "command_udp_unavailable", error=self.transport.udp_error,  # type: ignore[attr-defined]
                      fallback="zenoh")
        if self.cfg.record:
            self._open_recorder()
        if self.cfg.foxglove_port:
            self._open_live()
        self._open_mirror()

    def _pin_io_threads(self, quiet: bool = False) -> bool:
        """``realtime.io_cpus``: every thread but the loop's (the zenoh session's, started by
        ``open``, and any started later) to those CPUs. False when off or refused."""
        cpus = self.cfg.realtime.io_cpus
        if not cpus or not isinstance(self.transport, ZenohStationTransport):
            return False
        from mambo.rt import pin_other_threads

        try:
            n = pin_other_threads(cpus)
        except OSError as exc:
            log_event(logging.WARNING, "io_cpus_refused", cpus=",".join(map(str, cpus)),
                      error=errno.errorcode.get(exc.errno or 0, str(exc.errno)))
            return False
        if not quiet:
            log_event(logging.INFO, "io_cpus", cpus=",".join(map(str, cpus)), threads=n)
        return True

    async def _repin_io_threads(self) -> None:
        """Threads started after ``open`` (a link's receive thread, an executor's) are pinned
        too: the same pass 1 s after start, then every 5 s (~12 threads, tens of us)."""
        delay = 1.0
        while True:
            await asyncio.sleep(delay)
            if not self._pin_io_threads(quiet=True):
                return
            delay = 5.0

    def _open_recorder(self) -> None:
        from pathlib import Path

        from groundstation.recording import Recorder

        path = Path(time.strftime(self.cfg.record_path))
        now = self.clock.now()  # log times in Unix time: wall minus the daemon's clock
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            self.recorder = Recorder(path, clock_offset=self.wall_time() - now, origin=now, drones=list(self.nodes))
        except OSError as exc:  # a full disk (ENOSPC), a read-only mount: fly without recording
            self.recording_error = f"{type(exc).__name__}: {exc}"[:200]
            log_event(logging.ERROR, "recording_unavailable", path=str(path), error=self.recording_error)
            return
        log_event(logging.INFO, "recording", path=str(path))

    def _open_live(self) -> None:
        from groundstation.foxglove_live import FoxgloveLive

        now = self.clock.now()
        cfg = self.cfg
        self.live = FoxgloveLive(cfg.foxglove_port, host=cfg.foxglove_host, drones=list(self.nodes),
                                 clock_offset=self.wall_time() - now, origin=now)
        log_event(logging.INFO, "foxglove_live", url=f"ws://{cfg.foxglove_host}:{cfg.foxglove_port}")

    async def _start_natnet(self, nodes: list[StationNode]) -> None:
        """Connect one NatNet source for ``nodes`` (drones of one server: same host, port, up
        axis and interface), every drone's rigid body in it, each NatNet frame routed to the
        drones by body name (blocking probe in a thread), retrying every 5 s."""
        from groundstation.mocap_natnet import NatNetError, NatNetSource

        d = nodes[0].config
        loop = asyncio.get_running_loop()
        bodies: list[str | int] = []
        for n in nodes:
            body: str | int = n.config.rigid_body or n.id
            bodies.append(int(body) if isinstance(body, str) and body.isdigit() else body)
        ids = ",".join(n.id for n in nodes)
        by_name: dict[str, StationNode] = {}

        def on_bodies(frames: list[tuple[str, MocapFrame]]) -> None:  # on the loop thread
            for name, f in frames:
                node = by_name.get(name)
                if node is not None:
                    node.on_mocap(f.t, f)

        while not self.stopping:
            src = NatNetSource(
                d.natnet_host, bodies, command_port=d.natnet_port, up_axis=d.natnet_up,
                on_bodies=on_bodies, loop=loop, interface_ip=d.natnet_interface,
            )
            try:
                await loop.run_in_executor(None, src.start)
                by_name.update(zip(src.body_names, nodes, strict=True))
                for n in nodes:
                    self.natnet[n.id] = src
                log_event(logging.INFO, "natnet_connected", drone=ids, host=d.natnet_host,
                          body=",".join(src.body_names))
                return
            except (NatNetError, OSError, RuntimeError, ImportError, ValueError) as exc:
                log_event(logging.WARNING, "natnet_unavailable", drone=ids, host=d.natnet_host, error=str(exc))
                await asyncio.sleep(5.0)

    def _close(self) -> None:
        for src in {id(s): s for s in self.natnet.values()}.values():  # a source may serve several
            src.close()
        self.transport.close()
        if self.recorder is not None:
            self.recorder.close()
            log_event(logging.INFO, "recording_closed", **scalars(self.recorder.stats()))
        if self.live is not None:
            self.live.close()
            log_event(logging.INFO, "foxglove_live_closed", **scalars(self.live.stats()))

    def _watch_gc(self) -> None:
        """Time the interpreter's full (generation 2) collections: they stop the loop thread
        (with 100 drones, tens of ms); counted in ``gc_full`` / ``gc_full_max_ms`` of
        ``status``, one ``gc_pause`` line each above 5 ms."""
        import gc

        t0 = [0.0]

        def cb(phase: str, info: dict[str, int]) -> None:
            if info.get("generation") != 2:
                return
            if phase == "start":
                t0[0] = time.perf_counter()
                return
            ms = 1e3 * (time.perf_counter() - t0[0])
            g = self.gc_full
            g["gc_full"] += 1
            g["gc_full_max_ms"] = round(max(g["gc_full_max_ms"], ms), 2)
            if ms > 5.0:
                log_event(logging.WARNING, "gc_pause", generation=2, ms=round(ms, 2),
                          collected=info.get("collected", 0))

        gc.callbacks.append(cb)
        self._gc_cb = cb

    async def run(self) -> int:
        loop = asyncio.get_running_loop()
        self._watch_gc()
        await self._open()
        if self.handle_signals:
            for sig in (signal.SIGINT, signal.SIGTERM):
                try:
                    loop.add_signal_handler(sig, self.request_stop, sig.name)
                except (NotImplementedError, RuntimeError):
                    pass
        log_event(
            logging.INFO, "started", drones=",".join(self.nodes), listen=",".join(self.cfg.listen),
            connect=",".join(self.cfg.connect) or "-", period_ms=1e3 * self.cfg.period,
        )
        tasks = self._tasks = [asyncio.create_task(self._serve_queries(), name="queries")]
        if self.cfg.realtime.io_cpus:
            tasks.append(asyncio.create_task(self._repin_io_threads(), name="io-cpus"))
        servers: dict[tuple[str, int, str, str], list[StationNode]] = {}
        for node in self.nodes.values():  # one NatNet client per server, all its bodies
            c = node.config
            if c.mocap == "natnet":
                servers.setdefault((c.natnet_host, c.natnet_port, c.natnet_up, c.natnet_interface), []).append(node)
        for group in servers.values():
            tasks.append(asyncio.create_task(self._start_natnet(group), name=f"natnet-{group[0].id}"))
        try:
            await self._tick_loop()
        finally:
            for t in tasks:
                t.cancel()
            await asyncio.gather(*tasks, return_exceptions=True)
            if self.handle_signals:
                for sig in (signal.SIGINT, signal.SIGTERM):
                    try:
                        loop.remove_signal_handler(sig)
                    except (NotImplementedError, RuntimeError):
                        pass
            log_event(logging.INFO, "stopped", **self.pacer.stats())
            self._close()
            import gc

            with contextlib.suppress(ValueError):
                gc.callbacks.remove(self._gc_cb)
        return 0

    # -- the tick ---------------------------------------------------------------------------

    def _done(self) -> bool:
        """While stopping: True once every drone is down, the timeout passed or a second
        signal came."""
        if self.stop_time is None or self._signals > 1:
            return True
        if not self.core.flying():
            log_event(logging.INFO, "all_landed")
            return True
        if self.clock.now() - self.stop_time > self.cfg.shutdown_timeout:
            log_event(logging.WARNING, "shutdown_timeout", still_flying=",".join(self.core.flying()))
            return True
        return False

    async def _tick_loop(self) -> None:
        status_every = self.cfg.status_every
        next_status = self.clock.now() + (status_every or float("inf"))
        while not (self.stopping and self._done()):
            now, late = await self.pacer.wait()
            if self.pacer.after_gap():
                now, late = await self._settle(now, late)
            self.tick(now, late)
            cost = self.clock.now() - now  # the tick's own cost: what the settle leaves room for
            self._tick_cost = max(cost, self._tick_cost * self.TICK_COST_DECAY)
            self.work.add(cost)
            if cost > self._work_max_recent:
                self._work_max_recent = cost
            if now >= next_status:
                next_status = now + status_every
                log_event(logging.INFO, "status", **self.pacer.stats(), **self.work_stats(),
                          work_max_recent_ms=round(1e3 * self._work_max_recent, 3),
                          **{f"d{did}_mode": str(n.station.mode) for did, n in self.nodes.items()})
                self._work_max_recent = 0.0

    def work_stats(self) -> dict[str, float]:
        """The ticks' own wall time p50 / p99 / max (ms) over the run (:attr:`work`)."""
        w = self.work
        return {"work_p50_ms": round(1e3 * w.quantile(0.50), 3),
                "work_p99_ms": round(1e3 * w.quantile(0.99), 3),
                "work_max_ms": round(1e3 * w.max, 3)}

    SETTLE_ROUNDS = 5
    SETTLE_STEP = 0.002
    """After a gap in ticks: up to SETTLE_ROUNDS short sleeps of SETTLE_STEP s (<= 10 ms)
    for the receive threads to hand over what queued meanwhile (:meth:`_settle`)."""
    SETTLE_MIN = 2 * SETTLE_STEP
    """Seconds the settle may always take (two rounds: a lone drone's settle as before)."""
    SETTLE_MARGIN = 0.2
    """Part of the period the settle leaves free besides the tick's own cost."""
    TICK_COST_DECAY = 0.98
    """Per tick, the decay of the remembered tick cost (a decaying maximum, s)."""

    def settle_budget(self, late: float) -> float:
        """Wall seconds a settle may take after a wake-up ``late`` s after its deadline: what
        is left before the next deadline once the tick's own cost (a decaying maximum of the
        recent ticks') and SETTLE_MARGIN of the period are set aside, within
        [SETTLE_MIN, SETTLE_ROUNDS x SETTLE_STEP]. At N = 100 a settle that drained 85-191
        queued inputs took 15-38 ms and made the next tick late too (docs/fleet.md)."""
        p = self.pacer.period
        left = p - min(max(late, 0.0), p) - self._tick_cost - self.SETTLE_MARGIN * p
        return min(max(left, self.SETTLE_MIN), self.SETTLE_ROUNDS * self.SETTLE_STEP)

    async def _settle(self, now: float, late: float) -> tuple[float, float]:
        """The loop stalled (a gap in ticks: SIGSTOP, a loaded host): the receive threads
        resumed with it and are still handing over what queued during the gap. Give them a
        few short yields (at most SETTLE_ROUNDS x SETTLE_STEP), draining every input into
        the nodes after each one, until a round brings nothing new; the node then decides on
        the newest mocap, never on the frame from before the gap. Bounded in wall time by
        :meth:`settle_budget`: once the budget is spent, what is still queued is ingested
        newest only (per drone its last mocap and telemetry sample, per fleet its last
        frame; the older ones counted as ``superseded``, as if lost on the way), and no
        further round starts (none at all when the first drain already overran it: the
        receive threads had that time to hand over; at N = 100 the two rounds' 4 ms were
        the settle's idle part). Returns the tick's time and lateness, taken after the
        settling; logs ``tick_gap`` (stall, settle time, budget, inputs drained and
        superseded, rounds)."""
        budget = self.settle_budget(late)
        end = now + budget
        self._superseded = 0
        n = self._ingest(end)
        rounds = 0
        spent = self._superseded > 0  # the backlog alone overran the budget: no round
        for i in range(self.SETTLE_ROUNDS):
            if spent or (self.clock.now() + self.SETTLE_STEP > end and i >= 2):
                break  # a lone drone always gets two rounds (SETTLE_MIN)
            await asyncio.sleep(self.SETTLE_STEP)  # real time: the threads are real
            rounds += 1
            got = self._ingest(end)
            n += got
            if got == 0 and i >= 1:
                break
        t = self.clock.now()
        w = self.pacer.wake
        stall = late + (w.missed * self.pacer.period if w is not None else 0.0)
        self.settles["settles"] += 1
        self.settles["superseded"] += self._superseded
        if t - now > budget:
            self.settles["over_budget"] += 1
        log_event(logging.WARNING, "tick_gap", stall_ms=round(1e3 * stall, 1),
                  settle_ms=round(1e3 * (t - now), 2), budget_ms=round(1e3 * budget, 2),
                  drained=n, superseded=self._superseded, rounds=rounds)
        return t, late + (t - now)

    def _ingest(self, deadline: float | None = None) -> int:
        """Drain the transport into the nodes (once: every input of every drone); the number
        of samples. Per drone in the order of the nodes: its mocap, then its telemetry; then
        the fleet mocap frames, each body handed to its own drone's node
        (:meth:`_ingest_fleet_mocap`). With ``deadline`` (the daemon's clock, a settle's):
        once it passed, the rest is ingested newest only (:meth:`_settle`)."""
        tr = self.transport
        got = tr.drain_inputs()
        n = 0
        mocap, tel = got.mocap, got.telemetry
        clock = self.clock
        late = False
        if mocap or tel:
            for did, node in self.nodes.items():
                ms, ts = mocap.get(did, ()), tel.get(did, ())
                if not (ms or ts):
                    continue
                if deadline is not None and not late and clock.now() > deadline:
                    late = True
                if late:  # over a settle's budget: the newest of each only
                    self._superseded += max(0, len(ms) - 1) + max(0, len(ts) - 1)
                    ms, ts = ms[-1:], ts[-1:]
                for s in ms:
                    n += 1
                    node.on_mocap_payload(s.t_rx, s.payload)
                for s in ts:
                    n += 1
                    if node.on_telemetry_payload(s.t_rx, s.payload):
                        self._put(did, tr.forward_telemetry, s.payload)
        frames = got.fleet_mocap
        if deadline is not None and len(frames) > 1 and (late or clock.now() > deadline):
            frames = newest_fleet_frames(frames)
            self._superseded += len(got.fleet_mocap) - len(frames)
        for s in frames:
            n += 1
            self._ingest_fleet_mocap(s.t_rx, s.payload, s.key)
        return n

    def _ingest_fleet_mocap(self, t_rx: float, payload: bytes, key: str = "") -> None:
        """One fleet mocap frame: every body to its drone's node as that drone's mocap
        (:meth:`StationNode.on_fleet_mocap`: its own key, freshness and replay window, so a
        forged, stale or malformed body is a counted rejection for that drone alone). A frame
        that is not one is counted (``fleet_mocap_malformed``); bodies of drones not served
        here, or whose mocap is not ``zenoh``, are counted (``fleet_mocap_foreign``). A body
        accepted tells the transport that drone is a member of that fleet (its commands may go
        in the fleet's batch: ``ZenohStationTransport.note_fleet_member``)."""
        from protocol.auth import parse_fleet_mocap

        try:
            frame = parse_fleet_mocap(payload)
        except ProtocolError:
            self.fleet_mocap["malformed"] += 1
            return
        self.fleet_mocap["frames"] += 1
        nodes = self._fleet_nodes
        note = self._note_member if key else None
        for k, did in enumerate(frame.ids):
            node = nodes.get(did)
            if node is None:
                self.fleet_mocap["foreign"] += 1
                continue
            if node.on_fleet_mocap(t_rx, frame, k) and note is not None:
                note(did, key, t_rx)

    def tick(self, now: float, late: float) -> list[TickOutput]:
        """One tick: drain the transport into the nodes, tick the core, send, record, log."""
        if self.mirror is not None and self._mirror_in(now):
            return []  # a standby: ingest only, the active station flies
        tr = self.transport
        self._ingest()
        outs, loop_events = self.core.tick(now, late)
        rec, live = self.recorder, self.live
        put_many = self._put_commands
        if put_many is not None:  # one sample per fleet (ZenohStationTransport.put_commands)
            cmds = [(out.drone, out.command) for out in outs if out.command is not None]
            if cmds:
                for did, exc in put_many(cmds, now):
                    self._publish_failed(did, exc)
        for out in outs:
            if out.command is not None and put_many is None:
                self._put(out.drone, tr.put_command, out.command)
            if out.telemetry_payload is not None:
                self._put(out.drone, tr.put_telemetry, out.telemetry_payload)
            if rec is not None:
                for r in out.records:
                    rec.write(r.topic, r.t, r.data)
            if live is not None:
                for r in out.records:
                    live.write(r.topic, r.t, r.data)
            self._log_events(out.events)
        self._log_events(loop_events)
        if self.mirror is not None:
            self._mirror_out(now)
        return outs

    def _put(self, did: str, put: Callable[[str, bytes], None], data: bytes) -> None:
        try:
            put(did, data)
        except Exception as exc:  # noqa: BLE001 - transport errors: counted, never fatal
            self._publish_failed(did, exc)

    def _publish_failed(self, did: str, exc: Exception) -> None:
        self.publish_errors[did] += 1
        if self.publish_errors[did] == 1:
            log_event(logging.WARNING, "publish_error", drone=did, error=str(exc))

    def _log_events(self, events: tuple[Event, ...] | list[Event]) -> None:
        rec = self.recorder
        for ev in events:
            fields = event_fields(ev)
            name = event_name(ev)
            if isinstance(ev, InternalError) and ev.traceback:
                log.error("drone_error drone=%s where=%s\n%s", ev.drone, ev.where, ev.traceback,
                          extra={"event": name, "fields": fields})
            else:
                log_event(level_of(ev), name, **fields)
            if rec is not None:
                rec.write("/mambo/events", ev.t, {"event": name, **scalars(fields)})
            if self.live is not None:
                self.live.write("/mambo/events", ev.t, {"event": name, **scalars(fields)})

    # -- operator requests ------------------------------------------------------------------

    async def _serve_queries(self) -> None:
        while True:
            q = await self.transport.next_query()
            if q is None:
                return
            try:
                self.handle_query(q)
            except Exception as exc:  # noqa: BLE001 - a request must never kill the daemon
                log_event(logging.ERROR, "query_error", error=repr(exc))
                try:
                    q.drop()
                except Exception:  # noqa: BLE001
                    pass

    def handle_query(self, q: Query) -> None:
        """Answer one operator query (authenticate, resolve, apply, reply)."""
        parts = q.key.split("/")
        did = parts[-2] if len(parts) >= 2 else ""
        node = self.nodes.get(did)
        if node is None:
            served = ", ".join(self.nodes)
            q.reply(encode_message(OperatorReply(
                False, f"drone {did[:64]!r} is not served by this ground station (serves: {served})"[:256],
                {"by": "groundstation", "code": "unknown_drone"})))
            return
        now = self.clock.now()
        opened = node.open_request(now, q.payload)
        reply = self._apply(node, now, opened) if isinstance(opened, OperatorRequest) else opened
        self._log_events(node.take_events())
        q.reply(encode_message(reply))

    def _apply(self, node: StationNode, now: float, req: OperatorRequest) -> OperatorReply:
        if req.op in (Op.FORMATION, Op.FLEET_STATUS):  # requests about the whole fleet
            from groundstation.fleet_ops import apply_fleet_op

            return apply_fleet_op(self, node, now, req)
        scenario = None
        if req.op == Op.SCENARIO:
            try:
                scenario = self.scenarios.resolve(dict(req.args), node.config.scenario, node.config.z_r)
            except ScenarioError as exc:
                if exc.detail:
                    log_event(logging.WARNING, "scenario_unusable", drone=node.id, detail=exc.detail)
                return OperatorReply(False, exc.message[:256], {"by": "groundstation", "code": exc.code})
        extra: dict[str, Any] | None = None
        if req.op == Op.STATUS:
            extra = dict(self.pacer.stats())
            extra["late_below_ms"] = late_below(self.pacer.late)
            extra.update(self.work_stats())
            extra["uptime_s"] = round(now - self.started, 1)
            extra["recording"] = self.recorder is not None
            err = getattr(self.recorder, "error", None)
            if err is not None:  # e.g. ENOSPC: the station flies on without its recording
                extra["recording_error"] = f"{type(err).__name__}: {err}"[:200]
            elif self.recording_error:
                extra["recording_error"] = self.recording_error
            extra["publish_errors"] = self.publish_errors[node.id]
            extra.update(self.gc_full)
            if self.settles["settles"]:
                extra.update({f"settle_{k}" if k != "settles" else k: v for k, v in self.settles.items()})
            if self.fleet_mocap["frames"] or self.fleet_mocap["malformed"]:
                extra.update({f"fleet_mocap_{k}": v for k, v in self.fleet_mocap.items()})
            extra["command_path"] = self.transport.command_path(node.id)
            extra["redundancy"] = node.station.codec.history
            extra["role"] = self.role if not self.takeovers else f"{self.role} (takeovers: {self.takeovers})"
        stats = getattr(self.transport, "input_stats", None)  # refused before queueing
        node.upstream = stats(node.id) if stats is not None else {}
        if extra is not None:
            extra.update(node.upstream)
        why = self.core.guard_request(now, node.id, str(req.op), req.args, scenario)
        if why is not None:  # the fleet's separation guard (station.min_separation)
            log_event(logging.WARNING, "separation_refused", drone=node.id, op=str(req.op), reason=why)
            return OperatorReply(False, why[:256], {"by": "groundstation", "code": "refused"})
        return node.apply_request(now, req, scenario=scenario, stopping=self.stopping, status_extra=extra)

    # -- standby and mirrored state (groundstation.standby) ---------------------------------

    def _init_standby(self, standby: bool) -> None:
        from groundstation.standby import Follower

        self.role = "standby" if standby else "active"
        """'active' (ticks, sends, serves requests) or 'standby' (follows the active station's
        mirrored state and takes over when it stops)."""
        self.station_id = secrets.token_hex(4)
        """Random id of this process in its state samples."""
        self.mirror: Any = None
        self.follower = Follower(self.station_id, self.cfg.takeover_after)
        self.takeovers = 0
        self._tasks: list[asyncio.Task[None]] = []

    def _open_mirror(self) -> None:
        session = getattr(self.transport, "session", None)
        if session is None or not (self.cfg.mirror or self.role == "standby"):
            if self.role == "standby":
                log_event(logging.ERROR, "standby_unavailable", reason="no zenoh session: running as active")
                self.role = "active"
            return
        from groundstation.standby import Mirror, withdraw

        self.mirror = Mirror(session, self.prefix, self._keys, asyncio.get_running_loop(),
                             wall_time=self.wall_time())
        if self.role == "standby":
            withdraw(self.transport)
            log_event(logging.INFO, "standby", station=self.station_id,
                      takeover_after_ms=round(1e3 * self.cfg.takeover_after, 1))

    def _mirror_in(self, now: float) -> bool:
        """Before a tick: the state samples of other stations. Active: one of a higher epoch
        makes this station step down. Standby: follow them, ingest inputs without ticking,
        take over once they stopped. True when this tick is a standby's (nothing to tick)."""
        states = self.mirror.drain()
        if self.role == "active":
            for _t, st in states:  # an idle station of a higher epoch (started later) flies nothing
                if (st.station != self.station_id and st.drone in self.nodes and st.epoch > self.epoch
                        and st.mode != "idle"):
                    self._step_down(now, f"station {st.station} flies with epoch {st.epoch} > ours {self.epoch}",
                                    st.epoch)
                    break
            if self.role == "active":
                return False
        for t_rx, st in states:
            self.follower.on_state(t_rx, st)
        self._ingest()
        rec = self.recorder
        for node in self.nodes.values():
            records, events = node.shadow()
            if rec is not None:
                for r in records:
                    rec.write(r.topic, r.t, r.data)
            # a standby sees the drone follow the active station's epoch: expected, not news
            self._log_events([e for e in events if not isinstance(e, SteppedDown)])
        if self.follower.due(now) and not self.pacer.after_gap():  # our own stall: look again next tick
            self._take_over(now)
            return False
        return True

    def _mirror_out(self, now: float) -> None:
        """After an active tick: publish every drone's state (one fleet state sample,
        :meth:`groundstation.standby.Mirror.publish_all`); step down if a drone follows a
        newer station (its telemetry reported a higher epoch)."""
        if self.role != "active":
            return
        fenced = [n for n in self.nodes.values() if n.station.stepped_down]
        if fenced:
            st = fenced[0].station
            self._step_down(now, f"drone {st.drone_id} follows epoch {st.stepped_down} > ours {st.epoch}",
                            st.stepped_down)
            return
        sid = self.station_id
        self.mirror.publish_all([node.snapshot(now, sid, node.station.epoch) for node in self.nodes.values()])

    def _step_down(self, now: float, reason: str, epoch: int) -> None:
        """A newer station flies: stop sending (every drone fenced), serve no request, follow it."""
        from groundstation.standby import withdraw

        for node in self.nodes.values():
            node.station._fenced(now, epoch)
            self._log_events(node.take_events() + node.station.take_events())
        self.role = "standby"
        self.follower.reset()
        withdraw(self.transport)
        log_event(logging.WARNING, "stepped_down", reason=reason, station=self.station_id,
                  note="standby now: follows the newer station")

    def _take_over(self, now: float) -> None:
        """The active station's state samples stopped: restore every drone from its last
        mirrored state, a higher epoch, serve requests, fly on."""
        from groundstation.standby import SEQ_JUMP, reinstate

        f = self.follower
        silent = f.silent(now)
        epoch = station_epoch(self.wall_time(), f.epoch())
        done = []
        for did, st in f.latest.items():
            node = self.nodes.get(did)
            if node is None:
                continue
            try:
                node.restore(now, st, now - f.t_rx[did], seq_jump=SEQ_JUMP)
                done.append(f"{did}:{st.mode}")
            except ValueError as exc:  # another configuration: that drone stays idle here
                log_event(logging.ERROR, "takeover_restore_failed", drone=did, error=str(exc)[:200])
        self.set_epoch(epoch)
        for codec in self.mirror.codecs.values():
            codec.continue_above()
        src = ",".join(sorted({st.station for st in f.latest.values()}))
        f.reset()
        self.role = "active"
        self.takeovers += 1
        reinstate(self.transport, list(self.nodes), asyncio.get_running_loop())
        self._tasks.append(asyncio.create_task(self._serve_queries(), name=f"queries-{self.takeovers}"))
        log_event(logging.WARNING, "takeover", epoch=epoch, silent_ms=round(1e3 * silent, 1),
                  from_station=src, station=self.station_id, drones=",".join(done) or "-")


def run_daemon(cfg: StationConfig, *, standby: bool = False) -> int:
    """Build and run the daemon in a fresh asyncio loop (``standby``: groundstation.standby)."""
    if cfg.log_format == "json":
        use_json_logs()
    try:
        switch = float(os.environ.get("MAMBO_GIL_SWITCH_INTERVAL", "") or GIL_SWITCH_INTERVAL)
    except ValueError:
        switch = GIL_SWITCH_INTERVAL
    sys.setswitchinterval(switch)
    d = Daemon(cfg, standby=standby)
    return asyncio.run(d.run())
