"""Real-time shell of the emulator: the pure :class:`Drone` on a drift-free 5 ms schedule, over
zenoh (imperative shell around the functional core).

- **Schedule**: tick k runs at the absolute deadline ``t_0 + k T`` (T = T_s^i) of the
  runtime's clock (:class:`mambo.clock.WallClock` by default), on the same
  :class:`mambo.schedule.DeadlineSchedule` as the ground station's pacer; the drone is ticked with the *scheduled* time, so the emulated time
  never drifts. A tick that starts more than one period late is an *overrun*: it is counted
  and the missed deadlines are skipped (the plant then integrates the longer interval in
  <= 1 ms sub-steps, so physics stays exact).
- **Commands**: subscribed on ``KeySpace.cmd`` (or ``link/cmd`` behind a relay); bytes go to
  ``Drone.receive_command`` (optional in-process lossy link, then codec + jitter buffer).
  Anything undecodable is counted (``Drone.rejected``, codec stats), never fatal.
- **Telemetry**: sealed (``protocol.auth.SealCodec``) ``DroneTelemetry`` on ``KeySpace.telemetry_drone`` at ``runtime.telemetry_rate``
  (50 Hz); emulated mocap ``MocapFrame`` on ``KeySpace.mocap`` (120 Hz, direct path), the
  frame time on this process's monotonic clock.
- **Operator**: authenticated ``OperatorRequest`` (``OperatorCodec(target="drone")``: its own
  MAC domain, a request made for the station is refused here) on the queryable
  ``<prefix>/<id>/ctl/drone``; the reply is an ``OperatorReply`` (a refusal on bad input).
- **Liveliness**: token ``KeySpace.liveliness("drone")``.
- **Catch-up**: a late wake-up (a loaded host, SIGSTOP) runs the missed 5 ms ticks in
  order at their scheduled times (commands delivered at the tick after their reception,
  plant, sensors, estimator, inner loop, emulated mocap), as a drone's firmware runs at its
  own rate, up to ``CATCHUP_MAX`` (5 s) of them; older missed ticks are skipped (the
  plant integrates that interval in one call) and the log says so. Telemetry says how far
  behind the emulator was (``extra.behind_ms``: the worst lateness since the previous
  sample; ``catchup_ticks``, ``skipped_ticks``).
- **Fault injection**: SIGUSR1 pauses the emulated mocap (no frame is published), SIGUSR2
  resumes it (docs/faults.md: mocap blackouts).
- SIGINT/SIGTERM (or :meth:`EmulatorRuntime.stop`) stop the loop cleanly within one tick
  (session closed, token undeclared): the wait for the next deadline is a plain
  ``asyncio.sleep`` of at most one period followed by a check of the stop flag.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import secrets
import signal
import time
from collections import deque
from dataclasses import dataclass, field, replace

import numpy as np

from drone_emulator.config import EmulatorConfig
from drone_emulator.drone import Drone
from drone_emulator.mocap import MocapEmulator
from mambo import paper
from mambo.clock import Clock, WallClock
from mambo.errors import MamboError
from mambo.schedule import DeadlineSchedule, Wake
from protocol.auth import (
    MAX_COMMAND_BYTES,
    OperatorCodec,
    SealCodec,
    request_refusal,
    seal_counter0,
)
from protocol.keys import KeySpace
from protocol.messages import DroneTelemetry, MocapFrame, OperatorReply
from protocol.wire import encode_message
from protocol.zenoh_transport import (
    AsyncQueryable,
    AsyncSubscriber,
    declare_token,
    encoding_of,
    open_session,
    telemetry_publisher,
)

log = logging.getLogger("drone_emulator")


def drone_ctl_key(ks: KeySpace) -> str:
    """Queryable of the drone itself (the station's is ``KeySpace.ctl``)."""
    return f"{ks.root}/ctl/drone"


@dataclass
class RuntimeStats:
    ticks: int = 0
    overruns: int = 0
    skipped_ticks: int = 0
    max_late_ms: float = 0.0
    mean_late_ms: float = 0.0
    commands_in: int = 0
    commands_udp: int = 0
    """Of commands_in, those that came as UDP datagrams (protocol.command_udp)."""
    commands_dropped: int = 0
    """Command samples dropped unread because the bounded command queue was full (a flood
    faster than the 5 ms tick drains it; the oldest go first)."""
    commands_oversize: int = 0
    """Command samples refused unread for their size (over ``MAX_COMMAND_BYTES``)."""
    operator_in: int = 0
    operator_rejected: int = 0
    telemetry_out: int = 0
    mocap_out: int = 0
    publish_errors: int = 0
    tick_errors: int = 0
    extra: dict = field(default_factory=dict)


class LateStats:
    """Lateness of the 5 ms ticks (max, mean) and overruns, on :class:`mambo.schedule.Wake`s."""

    __slots__ = ("overruns", "skipped", "max_late", "sum_late", "n")

    def __init__(self) -> None:
        self.overruns = 0
        self.skipped = 0
        self.max_late = 0.0
        self.sum_late = 0.0
        self.n = 0

    def add(self, w: Wake, period: float) -> None:
        late = w.late + w.missed * period  # the whole delay of a stall
        self.sum_late += late
        self.n += 1
        if late > self.max_late:
            self.max_late = late
        if w.missed:
            self.overruns += 1
            self.skipped += w.missed

    @property
    def mean_late(self) -> float:
        return self.sum_late / self.n if self.n else 0.0


def command_udp_target(setting: str, connect: tuple[str, ...] | list[str]) -> tuple[str, int] | None:
    """The station's UDP command port from ``runtime.command_udp``: ``host:port``, ``"auto"``
    (the host of the first connect endpoint, port + 1), or ``""`` (none: zenoh only)."""
    from protocol.command_udp import endpoint_hostport, parse_hostport

    if not setting:
        return None
    if setting != "auto":
        return parse_hostport(setting, "runtime.command_udp")
    for ep in connect:
        hp = endpoint_hostport(ep)
        if hp is not None:
            return hp[0], hp[1] + 1
    return None


CATCHUP_MAX = 5.0
"""Seconds of missed 5 ms ticks a late emulator runs to catch up; older ones are skipped.
A tick costs ~70 us, so 5 s of them (1000 ticks) are caught up in ~0.1 s: a stalled host
(SIGSTOP, a swap storm) looks to the drone like what it is for a real drone, whose firmware
kept running: the missed interval flown closed loop on its own estimator, with the commands
that arrived meanwhile handed over late. (With 0.5 s, a 1 s stall left 0.5 s integrated open
loop on the held motor command without the estimator: 20-58 cm excursions and one fly-away
crash in 5 runs, docs/faults.md.)"""

QUIET_LOG = 10.0
"""Seconds between two "no ground station / no commands" log lines of a waiting emulator."""


class EmulatorRuntime:
    """One emulated drone in real time over zenoh."""

    def __init__(self, config: EmulatorConfig, key: bytes, *, seed: int | None = None,
                 natnet: int | None = None, clock: Clock | None = None,
                 natnet_options: dict[str, str] | None = None) -> None:
        self.cfg = config
        self.key = key
        self.clock: Clock = clock if clock is not None else WallClock(spin=0.0)
        self._quiet_mark = (0, 0)
        self.udp: object = None
        """The DroneCommandSocket while running with UDP commands (protocol.command_udp)."""
        seed = config.seed if seed is None else seed
        root = np.random.default_rng(seed)
        r_drone, r_mocap = root.spawn(2)
        rc = config.runtime
        self.drone = Drone(config, r_drone, clock_offset=rc.clock_offset,
                           clock_drift=rc.clock_drift, key=key,
                           boot=secrets.randbits(32))  # OS entropy, not the seed: unguessable
        """Commands recorded before this start fail the MAC (it covers the boot id)."""
        self.mocap = MocapEmulator(config, r_mocap)
        self.ks = KeySpace(config.drone.id)
        self.op_codec = OperatorCodec(config.drone.id, key, target="drone")
        c0 = seal_counter0(time.time())  # a restarted emulator continues above its old counters
        self.mocap_seal = SealCodec(MocapFrame, config.drone.id, key, counter0=c0)
        self.telemetry_seal = SealCodec(DroneTelemetry, config.drone.id, key, counter0=c0)
        self.stats = RuntimeStats()
        self.natnet_port = natnet
        # keyword arguments of natnet_server.server_from_options: bind, multicast, version, up
        self.natnet_options = dict(natnet_options or {})
        self._stop = asyncio.Event()
        self.mocap_paused = False
        """SIGUSR1 sets it (no emulated mocap published), SIGUSR2 clears it."""

    def _say_if_quiet(self, t: float, cmd_key: str, rc: object) -> None:
        """Every QUIET_LOG s: say so when no command (or none accepted) came in meanwhile."""
        st, d = self.stats, self.drone
        n_in, n_ok = st.commands_in, d.codec.stats.accepted
        last_in, last_ok = self._quiet_mark
        self._quiet_mark = (n_in, n_ok)
        if n_in == last_in:
            eps = ", ".join([*getattr(rc, "connect", ()), *getattr(rc, "listen", ())]) or "-"
            log.warning("no commands from a ground station for %.0f s (waiting on %s via %s; mode %s)",
                        QUIET_LOG, cmd_key, eps, d.mode)
        elif n_ok == last_ok:
            c = d.codec.stats
            log.warning("%d commands in %.0f s, none accepted (bad MAC %d, replayed %d, malformed %d): "
                        "key mismatch?", n_in - last_in, QUIET_LOG, c.bad_mac, c.replayed, c.malformed)

    def stop(self) -> None:
        self._stop.set()

    async def run(self, duration: float | None = None) -> RuntimeStats:
        rc = self.cfg.runtime
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            with contextlib.suppress(NotImplementedError, RuntimeError):
                loop.add_signal_handler(sig, self._stop.set)
        for sig, paused in ((signal.SIGUSR1, True), (signal.SIGUSR2, False)):
            with contextlib.suppress(NotImplementedError, RuntimeError, AttributeError):
                loop.add_signal_handler(sig, self._pause_mocap, paused)
        session = open_session(listen=list(rc.listen), connect=list(rc.connect),
                               mode=rc.zenoh_mode, config_file=rc.zenoh_config or None)
        ks = self.ks
        cmd_key = ks.cmd if rc.command_key == "cmd" else ks.link_cmd
        sub = AsyncSubscriber(session, cmd_key, maxsize=1024, max_bytes=MAX_COMMAND_BYTES)
        qbl = AsyncQueryable(session, drone_ctl_key(ks), max_bytes=16384)
        pub_tel = telemetry_publisher(session, ks.telemetry_drone, encoding_of("DroneTelemetry"))
        pub_moc = telemetry_publisher(session, ks.mocap, encoding_of("MocapFrame"))
        token = declare_token(session, ks.liveliness("drone"))
        natnet = None
        if self.natnet_port is not None:
            try:
                from drone_emulator.natnet_server import server_from_options
                natnet = server_from_options(self.natnet_port,
                                             {f"mambo{self.cfg.drone.id}": 1},
                                             **self.natnet_options).start()
                log.info("NatNet %d.%d server on %s:%d (%s, data port %d, %s up), rigid body "
                         "mambo%s (id 1)", *natnet.natnet_version, natnet.host,
                         natnet.command_port, natnet.multicast_group or "unicast",
                         natnet.data_port, natnet.up_axis, self.cfg.drone.id)
            except (ImportError, OSError, ValueError) as e:
                log.error("NatNet server not started: %s", e)
        udp_in: deque[tuple[float, bytes]] = deque(maxlen=1024)
        udp = None
        # behind a router (client mode) "auto" would point at the router: commands over zenoh
        station_udp = (None if rc.zenoh_mode == "client" and rc.command_udp == "auto"
                       else command_udp_target(rc.command_udp, rc.connect))
        if station_udp is not None:
            from protocol.command_udp import DroneCommandSocket

            udp = DroneCommandSocket(self.cfg.drone.id, self.key, station_udp,
                                     lambda data: udp_in.append((self.clock.now(), data)))
            try:
                await udp.open()
            except OSError as e:
                log.error("UDP command socket to %s:%d not opened (%s): commands over zenoh only",
                          *station_udp, e)
                udp = None
        self.udp = udp
        log.info("drone %s running: cmd %s%s, telemetry %s, mocap %s, ctl %s", self.cfg.drone.id,
                 cmd_key, f" and udp via {station_udp[0]}:{station_udp[1]}" if udp else "",
                 ks.telemetry_drone, ks.mocap, drone_ctl_key(ks))
        T = paper.T_s_i
        tel_every = max(1, round(1.0 / (rc.telemetry_rate * T)))
        clock = self.clock
        quiet_every = max(1, round(QUIET_LOG / T))
        self._quiet_mark = (0, 0)
        t0 = clock.now()
        sch = DeadlineSchedule(T, t0)
        lat = LateStats()
        st = self.stats
        d = self.drone
        catchup_n = round(CATCHUP_MAX / T)
        behind = 0.0
        caught = skipped = 0
        try:
            while not self._stop.is_set():
                # a plain sleep (no task per tick, unlike wait_for on the event); at most one
                # period, so a stop is still honoured within one tick
                await clock.sleep_until(sch.next_deadline())
                if self._stop.is_set():
                    break
                w = sch.wake(clock.now())
                lat.add(w, T)
                t = w.k * T
                if duration is not None and t >= duration:
                    # the run ends: deadlines before its end missed by this last wake-up are
                    # not run, and counted as skipped (every deadline ticked or skipped)
                    k_end = math.ceil(duration / T - 1e-9)
                    skipped += max(0, k_end - (w.k - w.missed))
                    break
                late = w.late + w.missed * T
                if late > behind:
                    behind = late
                # catch up: the missed ticks in order (at most CATCHUP_MAX s of them)
                n_run = min(w.missed, catchup_n)
                if w.missed > n_run:
                    skipped += w.missed - n_run
                    log.warning("emulator %.0f ms behind: ran the last %d missed ticks, skipped %d",
                                1e3 * late, n_run, w.missed - n_run)
                caught += n_run
                cmds = [(r.t_rx - t0, r.payload) for r in sub.drain()]
                while udp_in:
                    t_rx, payload = udp_in.popleft()
                    st.commands_udp += 1
                    cmds.append((t_rx - t0, payload))
                st.commands_in += len(cmds)
                tel_due = False
                for k in range(w.k - n_run, w.k + 1):
                    tk = k * T
                    last = k == w.k
                    while cmds and (last or cmds[0][0] <= tk):
                        t_rx, payload = cmds.pop(0)
                        d.receive_command(max(0.0, min(tk, t_rx)), payload)
                    if udp is not None:
                        udp.tick(tk)
                    try:
                        d.tick(tk)
                    except Exception as e:  # noqa: BLE001 - a bug must be loud but not fatal
                        if not st.tick_errors:
                            log.exception("tick failed: %s", e)
                        st.tick_errors += 1
                    frame = self.mocap.sample(tk, d.true_state)
                    if frame is not None and rc.mocap and not self.mocap_paused:
                        frame = replace(frame, t=frame.t + t0)
                        self._put(pub_moc, lambda f=frame: self.mocap_seal.encode(
                            f, floor=seal_counter0(time.time())), "mocap_out")  # counter = send time (µs)
                        if natnet is not None:
                            with contextlib.suppress(OSError):
                                natnet.publish_mocap(frame)
                    tel_due = tel_due or k % tel_every == 0
                if tel_due:
                    d.behind_ms = round(1e3 * behind, 2)
                    d.catchup_ticks, d.skipped_ticks = caught, skipped
                    d.commands_in = st.commands_in
                    behind = 0.0
                    enc = (self.telemetry_seal.encode_compact if rc.telemetry_form == "compact"
                           else self.telemetry_seal.encode)
                    self._put(pub_tel, lambda t=t, enc=enc: enc(
                        d.telemetry(t), floor=seal_counter0(time.time())),
                              "telemetry_out")
                for q in qbl.drain():
                    self._answer(q, t)
                st.ticks += n_run + 1
                # every QUIET_LOG s of ticks, also when the multiple fell inside a catch-up
                if w.k and w.k // quiet_every > (w.k - n_run - 1) // quiet_every:
                    self._say_if_quiet(t, cmd_key, rc)
        finally:
            st.overruns, st.skipped_ticks = lat.overruns, skipped
            st.extra["caught_up_ticks"] = caught
            st.commands_dropped, st.commands_oversize = sub.dropped, sub.oversize
            st.max_late_ms = lat.max_late * 1e3
            st.mean_late_ms = lat.mean_late * 1e3
            if udp is not None:
                udp.close()
            for closer in (sub.close, qbl.close, token.undeclare, pub_tel.undeclare,
                           pub_moc.undeclare, session.close):
                with contextlib.suppress(Exception):
                    closer()
            if natnet is not None:
                natnet.close()
            log.info("drone %s stopped: %d ticks, %d overruns (%d skipped), max late %.2f ms, "
                     "%d commands in, %d rejected", self.cfg.drone.id, st.ticks, st.overruns,
                     st.skipped_ticks, st.max_late_ms, st.commands_in, d.rejected)
        return st

    def _pause_mocap(self, paused: bool) -> None:
        """SIGUSR1 / SIGUSR2: pause / resume the emulated mocap (fault injection)."""
        if paused != self.mocap_paused:
            log.warning("emulated mocap %s", "paused (SIGUSR1)" if paused else "resumed (SIGUSR2)")
        self.mocap_paused = paused

    def _put(self, pub, make, counter: str) -> None:
        """Encode and publish; a failure is counted and logged once, never fatal."""
        try:
            pub.put(make())
            setattr(self.stats, counter, getattr(self.stats, counter) + 1)
        except Exception as e:  # noqa: BLE001 - a publish failure must not stop the drone
            if not self.stats.publish_errors:
                log.error("publish failed (%s): %s", counter, e)
            self.stats.publish_errors += 1

    def _answer(self, query, t: float) -> None:
        """Reply to one operator query; any bad input yields a refusal, never an exception."""
        st = self.stats
        st.operator_in += 1
        try:
            payload = query.payload
            data = payload.to_bytes() if payload is not None else b""
            req = self.op_codec.decode(data)
            boot = self.drone.codec.boot
            why = request_refusal(req, boot, t)  # bound to this boot of the drone, not expired
            if why is not None:
                st.operator_rejected += 1
                reply = OperatorReply(False, why[1], {"code": why[0], "boot": boot, "now": t})
            else:
                reply = self.drone.operator(t, req.op, **dict(req.args))
                if req.op == "status":  # what an operator binds its next request to
                    reply = OperatorReply(reply.ok, reply.message, {**reply.data, "boot": boot, "now": t})
        except MamboError as e:
            st.operator_rejected += 1
            reply = OperatorReply(False, f"rejected: {type(e).__name__}")
        except Exception:  # noqa: BLE001 - network input must never kill the drone
            st.operator_rejected += 1
            reply = OperatorReply(False, "rejected: bad request")
        try:
            query.reply(query.key_expr, encode_message(reply), encoding=encoding_of("OperatorReply"))
        except Exception:  # noqa: BLE001
            st.publish_errors += 1
        finally:
            with contextlib.suppress(Exception):
                query.drop()
