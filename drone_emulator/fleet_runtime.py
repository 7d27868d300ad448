"""Real-time shell of a fleet: N emulated drones in one process (``drone-emulator run --fleet N``).

The pure :class:`drone_emulator.fleet.Fleet` on the 5 ms schedule of the single-drone shell
(:mod:`drone_emulator.runtime`: the same :class:`mambo.schedule.DeadlineSchedule`,
:class:`~drone_emulator.runtime.LateStats`, catch-up of at most ``FLEET_CATCHUP_MAX`` (0.5 s;
a fleet tick costs ~N lone ones, so seconds of them would keep a loaded fleet behind) of
missed ticks in order, the rest skipped), over one zenoh session:

- **Ids**: ``<id>-000`` .. ``<id>-<N-1>`` (``drone.id`` of the config as the base); home
  positions on a square grid of ``spacing`` (m) centred on the config's ``plant.x0, y0``,
  one flight volume for all: the config's widened by the grid (one room).
- **Keys**: with a fleet key (``--fleet-key-file``, else the config's ``drone.key`` /
  ``drone.key_file``, else ``MAMBO_DRONE_KEY_<ID>`` / ``MAMBO_DRONE_KEY`` for the base id),
  each member's key is :func:`member_key` (BLAKE2b keyed by the fleet key, personalised,
  over the member id: a station needs the same derivation, or the members' keys); without
  one, each member's key comes by the one rule of :mod:`protocol.auth_keys` for its own id
  (``MAMBO_DRONE_KEY_<MEMBER>``, else the per-user key file ``drone-<member>.key``, created
  if absent: the file the ground station reads for that id).
- **Commands**: one wildcard subscriber (``<prefix>/<id>-$*/cmd``, or ``link/cmd``), drained
  once per tick and dispatched by key to the member's ``Drone.receive_command``; samples for
  unknown ids are counted (``unknown_in``). And the fleet's batch key
  ``<prefix>/fleet/<id>/cmd`` (:func:`protocol.keys.fleet_cmd_key`): a station that knows
  the members (from their bodies in the fleet's mocap frames) sends one sample per tick
  with every member's command, each sealed with that member's key as alone
  (:func:`protocol.auth.pack_fleet_commands`); it is split here and each command goes
  through its member's ``receive_command`` (link stage, codec, jitter buffer) like one on
  its own key: a bad entry is that member's counted rejection, an entry for an unknown id
  counts in ``unknown_in``, a sample that is not one in ``cmd_batches_malformed``
  (``cmd_batches_in``: accepted samples). No UDP command path in the fleet shell (yet).
- **NatNet** (``natnet=PORT``): one NatNet server streaming every member as a rigid body
  (name = member id, NatNet id = index + 1), one NatNet frame per capture instant with all
  the bodies captured in it, as Motive streams a capture volume.
- **Telemetry**: each member's sealed ``DroneTelemetry``, compact by default
  (``runtime.telemetry_form = "auto"``: ~270 B, at most ``FLEET_COMPACT_RATE``, 20 Hz) or
  full (``"full"``: ~730 B, at most ``FLEET_TELEMETRY_RATE``, 10 Hz: ~58 kbit/s, what the
  64 kbit/s Bluetooth profile carries; 50 Hz for 100 drones was ~26 % of a core alone), at
  ``runtime.telemetry_rate`` within those caps, staggered over the ticks of one period
  (member i on ticks with ``(k + i) % every == 0``) so the encoding load is spread.
- **Mocap**: emulated frames per member (``runtime.mocap``, ``[mocap]`` rate, 120 Hz by
  default), generated for the whole fleet at once (:class:`drone_emulator.fleet.FleetMocap`).
  ``runtime.fleet_mocap = "frame"`` (default): one fleet mocap frame per capture instant on
  ``<prefix>/fleet/<id>/mocap`` carrying every member's body, each body tagged with its
  member's key (:class:`protocol.auth.FleetMocapSealer`, docs/protocol.md 3b); a fleet of
  more than ``FLEET_BODIES_MAX`` (256) members sends each instant as several frames.
  ``"members"``: one sealed ``MocapFrame`` per member and frame on its own key,
  sealed without building message objects (:class:`MocapSealer`, byte-identical to
  ``SealCodec.encode``).
- **Operator**: one wildcard queryable ``<prefix>/<id>-$*/ctl/drone``, each request checked
  by the member's own ``OperatorCodec(target="drone")`` and bound to its boot id.
- **Liveliness**: one token per member.

SIGINT/SIGTERM (or :meth:`FleetRuntime.stop`) stop the loop within one tick.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import os
import secrets
import signal
import time
from collections import deque
from typing import Any

import msgpack
import numpy as np

from drone_emulator.config import EmulatorConfig
from drone_emulator.drone import Drone
from drone_emulator.fleet import Fleet, FleetMocap
from drone_emulator.runtime import CATCHUP_MAX, LateStats, RuntimeStats, drone_ctl_key
from mambo import paper
from mambo.clock import Clock, WallClock
from mambo.errors import ConfigError, MamboError
from mambo.schedule import DeadlineSchedule
from protocol.auth import (
    FLEET_CMD_MAX_BYTES,
    MAX_COMMAND_BYTES,
    FleetMocapSealer,
    OperatorCodec,
    SealCodec,
    open_fleet_commands,
    request_refusal,
    seal_counter0,
)
from protocol.auth_keys import resolve_drone_key
from protocol.keys import (  # noqa: F401 - FLEET_MAX, read_fleet_key re-exported
    FLEET_MAX,
    KeySpace,
    fleet_cmd_key,
    grid_offsets,
    member_ids,
    member_key,
    read_fleet_key,
)
from protocol.messages import MOCAP_POS_MAX, SEQ_MAX, DroneTelemetry, MocapFrame, OperatorReply
from protocol.wire import VERSION, encode_message, schema
from protocol.zenoh_transport import (
    AsyncQueryable,
    AsyncSubscriber,
    declare_token,
    encoding_of,
    open_session,
    telemetry_publisher,
)

FLEET_CATCHUP_MAX = 0.5
"""Seconds of missed ticks a late fleet runs to catch up (a lone drone: ``CATCHUP_MAX``)."""
FLEET_TELEMETRY_RATE = 10.0
"""Hz, the highest drone-telemetry rate of a fleet member (the link's budget, above)."""
FLEET_COMPACT_RATE = 20.0
"""Hz, the highest rate of a member's compact telemetry (``runtime.telemetry_form =
"compact"``: ~270 B + ~60 B of headers per sample, 53 kbit/s at 20 Hz)."""
_MOCAP_WIRE = ("seq", "t", "x", "y", "z", "qw", "qx", "qy", "qz", "valid")


class MocapSealer:
    """``SealCodec(MocapFrame, id_i, key_i).encode(MocapFrame(seq, t, *pose, True))`` for
    the members of a fleet, straight from the numbers (no message object, no per-field
    schema pass): the same bytes (tests/emulator/test_fleet.py). A pose the receiver would
    refuse (non-finite, |position| > MOCAP_POS_MAX, quaternion norm outside [0.9, 1.1])
    goes through the checked ``SealCodec`` path instead, which raises ``ProtocolError``."""

    def __init__(self, ids: list[str], keys: list[bytes], counter0: int) -> None:
        self.codecs = [SealCodec(MocapFrame, i, k, counter0=counter0) for i, k in zip(ids, keys, strict=True)]
        sch = schema(MocapFrame)
        self._tid = sch.type_id
        self._fast = tuple(sch.wire_names) == _MOCAP_WIRE
        """False if the wire order ever changes: then every frame takes the checked path."""

    def encode(self, i: int, seq: int, t: float, pose: list[float], floor: int = 0) -> bytes:
        x, y, z, qw, qx, qy, qz = pose
        n2 = qw * qw + qx * qx + qy * qy + qz * qz
        pm = MOCAP_POS_MAX
        c = self.codecs[i]
        if not (self._fast and abs(x) <= pm and abs(y) <= pm and abs(z) <= pm
                and 0.81 <= n2 <= 1.21 and math.isfinite(t) and 0 <= seq <= SEQ_MAX):
            return c.encode(MocapFrame(seq, t, x, y, z, qw, qx, qy, qz, True), floor=floor)
        body: bytes = msgpack.packb([VERSION, self._tid, seq, t, x, y, z, qw, qx, qy, qz, True],
                                    use_bin_type=True)
        return c.seal_body(body, floor=floor)


log = logging.getLogger("drone_emulator.fleet")


def _t_rx(c: tuple[float, int, bytes]) -> float:
    return c[0]


def member_keys(cfg: EmulatorConfig, ids: list[str], fleet_key: bytes | None = None,
                env: dict[str, str] | None = None) -> list[bytes]:
    """Members' keys: derived (:func:`member_key`) from ``fleet_key``, else from the fleet
    key the config or the environment gives for the base id (``drone.key``,
    ``drone.key_file``, ``MAMBO_DRONE_KEY_<ID>``, ``MAMBO_DRONE_KEY``); with none of those,
    each member's own key by the one rule of :mod:`protocol.auth_keys` for its id
    (``MAMBO_DRONE_KEY_<MEMBER>``, else its per-user key file, created if absent)."""
    env = dict(os.environ) if env is None else dict(env)
    d = cfg.drone
    base_env = f"MAMBO_DRONE_KEY_{d.id.upper().replace('-', '_')}"
    if fleet_key is None and (d.key or d.key_file or env.get(base_env) or env.get("MAMBO_DRONE_KEY")):
        fleet_key = resolve_drone_key(d.id, key=d.key, key_file=d.key_file, prefix="drone", env=env)
    if fleet_key is not None:
        return [member_key(fleet_key, i) for i in ids]
    env.pop("MAMBO_DRONE_KEY", None)
    return [resolve_drone_key(i, prefix=f"fleet.{i}", env=env, create=True) for i in ids]


def member_configs(cfg: EmulatorConfig, n: int, spacing: float = 1.0) -> list[EmulatorConfig]:
    """The members' configurations: ids, home positions on a grid of ``spacing`` m around
    the config's start position, and one flight volume shared by all (one room, one capture
    volume): the config's, widened by the grid's extent so that every member has the
    config's margins around its home. (Each member's own box shifted with its home, as
    before, made a drone that flew a formation into a neighbour's part of the room leave
    "its" volume: 11 of 100 "crashed" in the first tour of a real-process flight.)"""
    if not (math.isfinite(spacing) and spacing > 0.0):
        raise ConfigError("--fleet-spacing", f"must be a length > 0 m, got {spacing!r}")
    ids = member_ids(cfg.drone.id, n)
    pc = cfg.plant
    offsets = grid_offsets(n, spacing)
    dxs, dys = [o[0] for o in offsets], [o[1] for o in offsets]
    x_range = (pc.x_range[0] + min(dxs), pc.x_range[1] + max(dxs))
    y_range = (pc.y_range[0] + min(dys), pc.y_range[1] + max(dys))
    out = []
    for drone_id, (dx, dy) in zip(ids, offsets, strict=True):
        plant = pc.replace(x0=pc.x0 + dx, y0=pc.y0 + dy, x_range=x_range, y_range=y_range)
        out.append(cfg.replace(drone=cfg.drone.replace(id=drone_id, key="", key_file=""),
                               plant=plant))
    return out


class FleetRuntime:
    """N emulated drones in real time over one zenoh session."""

    def __init__(self, config: EmulatorConfig, n: int, *, keys: list[bytes] | None = None,
                 fleet_key: bytes | None = None, spacing: float = 1.0, seed: int | None = None,
                 clock: Clock | None = None, natnet: int | None = None,
                 natnet_options: dict[str, str] | None = None) -> None:
        self.cfg = config
        self.configs = member_configs(config, n, spacing)
        self.ids = [c.drone.id for c in self.configs]
        self.keys = keys if keys is not None else member_keys(config, self.ids, fleet_key)
        if len(self.keys) != n:
            raise ConfigError("fleet", f"{n} members but {len(self.keys)} keys")
        self.clock: Clock = clock if clock is not None else WallClock(spin=0.0)
        seed = config.seed if seed is None else seed
        r_drones, r_mocaps = [], []
        for r in np.random.default_rng(seed).spawn(n):  # member i: as EmulatorRuntime's root
            a, b = r.spawn(2)
            r_drones.append(a)
            r_mocaps.append(b)
        rc = config.runtime
        self.fleet = Fleet(self.configs, r_drones, clock_offsets=[rc.clock_offset] * n,
                           clock_drifts=[rc.clock_drift] * n, keys=list(self.keys),
                           boots=[secrets.randbits(32) for _ in range(n)])
        self.drones: list[Drone] = self.fleet.drones
        self.mocap = FleetMocap(self.configs, r_mocaps)
        self.ks = [KeySpace(i) for i in self.ids]
        self.op_codecs = [OperatorCodec(i, k, target="drone") for i, k in zip(self.ids, self.keys, strict=True)]
        c0 = seal_counter0(time.time())
        self.mocap_seal = MocapSealer(self.ids, list(self.keys), c0)
        self.fleet_seal = FleetMocapSealer(self.ids, list(self.keys), c0)
        self.frame_mocap = rc.fleet_mocap == "frame"
        self.natnet_port = natnet
        self.natnet_options = dict(natnet_options or {})
        """Keyword arguments of :func:`drone_emulator.natnet_server.server_from_options`."""
        self.natnet: Any = None
        self.tel_seals = [SealCodec(DroneTelemetry, i, k, counter0=c0)
                          for i, k in zip(self.ids, self.keys, strict=True)]
        self.stats = RuntimeStats()
        self.stats.extra.update(unknown_in=0, members=n, cmd_batches_in=0, cmd_batches_malformed=0)
        self._stop = asyncio.Event()
        # key -> member index (commands and operator requests)
        cmd_sfx = "cmd" if rc.command_key == "cmd" else "link/cmd"
        self._cmd_of = {f"{ks.root}/{cmd_sfx}": i for i, ks in enumerate(self.ks)}
        self._ctl_of = {drone_ctl_key(ks): i for i, ks in enumerate(self.ks)}
        prefix = self.ks[0].root.rsplit("/", 1)[0]
        base = config.drone.id
        self.cmd_key = f"{prefix}/{base}-$*/{cmd_sfx}"
        self.ctl_key = f"{prefix}/{base}-$*/ctl/drone"
        self.fleet_mocap_key = f"{prefix}/fleet/{base}/mocap"
        """Where the fleet mocap frames go (``runtime.fleet_mocap = "frame"``)."""
        self.fleet_cmd_key = fleet_cmd_key(prefix, base)
        """Where a station sends the fleet's commands of one tick in one sample."""
        self._index_of = {d: i for i, d in enumerate(self.ids)}

    def stop(self) -> None:
        self._stop.set()

    async def run(self, duration: float | None = None) -> RuntimeStats:
        rc = self.cfg.runtime
        n = len(self.drones)
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            with contextlib.suppress(NotImplementedError, RuntimeError):
                loop.add_signal_handler(sig, self._stop.set)
        session = open_session(listen=list(rc.listen), connect=list(rc.connect),
                               mode=rc.zenoh_mode, config_file=rc.zenoh_config or None)
        sub = AsyncSubscriber(session, self.cmd_key, maxsize=64 * n, max_bytes=MAX_COMMAND_BYTES)
        batch_sub = AsyncSubscriber(session, self.fleet_cmd_key, maxsize=64, max_bytes=FLEET_CMD_MAX_BYTES)
        qbl = AsyncQueryable(session, self.ctl_key, max_bytes=16384)
        pub_tel = [telemetry_publisher(session, ks.telemetry_drone, encoding_of("DroneTelemetry"))
                   for ks in self.ks]
        pub_moc = ([] if self.frame_mocap else
                   [telemetry_publisher(session, ks.mocap, encoding_of("MocapFrame")) for ks in self.ks])
        pub_fleet = (telemetry_publisher(session, self.fleet_mocap_key, encoding_of("FleetMocap"))
                     if self.frame_mocap else None)
        tokens = [declare_token(session, ks.liveliness("drone")) for ks in self.ks]
        if self.natnet_port is not None:
            try:
                from drone_emulator.natnet_server import server_from_options

                self.natnet = server_from_options(self.natnet_port, {d: k + 1 for k, d in enumerate(self.ids)},
                                                  **self.natnet_options).start()
                log.info("NatNet server on %s:%d (%s), %d rigid bodies", self.natnet.host,
                         self.natnet.command_port, self.natnet.multicast_group or "unicast", n)
            except (ImportError, OSError, ValueError) as e:
                log.error("NatNet server not started: %s", e)
        log.info("fleet of %d drones (%s .. %s) running: cmd %s, ctl %s", n, self.ids[0],
                 self.ids[-1], self.cmd_key, self.ctl_key)
        T = paper.T_s_i
        self.compact = rc.telemetry_form != "full"  # "auto": compact for a fleet
        self.telemetry_rate = min(rc.telemetry_rate, FLEET_COMPACT_RATE if self.compact else FLEET_TELEMETRY_RATE)
        every = max(1, round(1.0 / (self.telemetry_rate * T)))
        log.info("fleet telemetry %.1f Hz per member (runtime.telemetry_rate %.1f Hz, fleet cap %.0f Hz), "
                 "mocap %s", self.telemetry_rate, rc.telemetry_rate, FLEET_TELEMETRY_RATE,
                 f"{self.cfg.mocap.rate:g} Hz" if rc.mocap else "off")
        clock = self.clock
        t0 = clock.now()
        sch = DeadlineSchedule(T, t0)
        lat = LateStats()
        st = self.stats
        f = self.fleet
        drones = self.drones
        # a fleet tick costs ~N times a lone one: catching up seconds of them would keep a
        # loaded fleet behind real time; the fleet keeps the former 0.5 s bound
        catchup_n = round(min(CATCHUP_MAX, FLEET_CATCHUP_MAX) / T)
        lates: deque[float] = deque(maxlen=every)  # lateness of the ticks of one period
        caught = skipped = 0
        fm, seal = self.mocap, self.mocap_seal
        cmd_of = self._cmd_of
        try:
            while not self._stop.is_set():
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
                n_run = min(w.missed, catchup_n)
                if w.missed > n_run:
                    skipped += w.missed - n_run
                    log.warning("fleet %.0f ms behind: ran the last %d missed ticks, skipped %d",
                                1e3 * late, n_run, w.missed - n_run)
                caught += n_run
                cmds: deque[tuple[float, int, bytes]] = deque()
                for r in sub.drain():
                    i = cmd_of.get(r.key)
                    if i is None:
                        st.extra["unknown_in"] += 1
                        continue
                    cmds.append((r.t_rx - t0, i, r.payload))
                batched = self._split_batches(batch_sub.drain(), t0)
                if batched:
                    cmds = deque(sorted((*cmds, *batched), key=_t_rx)) if cmds else deque(batched)
                st.commands_in += len(cmds)
                for k in range(w.k - n_run, w.k + 1):
                    tk = k * T
                    last = k == w.k
                    while cmds and (last or cmds[0][0] <= tk):
                        t_rx, i, payload = cmds.popleft()
                        drones[i].receive_command(max(0.0, min(tk, t_rx)), payload)
                    try:
                        f.tick(tk)
                    except Exception as e:  # noqa: BLE001 - a bug must be loud but not fatal
                        if not st.tick_errors:
                            log.exception("fleet tick failed: %s", e)
                        st.tick_errors += 1
                    floor = seal_counter0(time.time())
                    if rc.mocap:
                        frames = fm.sample(tk, f.S if f.batched else f.true_states().T)
                        if self.natnet is not None and frames:
                            self._publish_natnet(frames, t0)
                        if pub_fleet is not None:
                            if frames:
                                self._put_fleet_mocap(pub_fleet, frames, t0, floor)
                        else:
                            for i, seq, tc, pose in frames:
                                self._put(pub_moc[i], "mocap_out", seal.encode, i, seq, tc + t0, pose, floor)
                    lates.append(late)
                    members = range((-k) % every, n, every)  # staggered telemetry
                    if members:
                        behind_ms = round(1e3 * max(lates), 2)
                    for i in members:
                        d = drones[i]
                        d.behind_ms = behind_ms
                        d.catchup_ticks, d.skipped_ticks = caught, skipped
                        self._put(pub_tel[i], "telemetry_out", self._telemetry, i, tk, floor)
                for q in qbl.drain():
                    self._answer(q, t)
                st.ticks += n_run + 1
                errs = sum(f.tick_errors)
                if errs > st.tick_errors:
                    if not st.tick_errors:
                        log.error("a fleet member's tick failed (members: %s)",
                                  [self.ids[i] for i, e in enumerate(f.tick_errors) if e][:10])
                    st.tick_errors = errs
        finally:
            st.overruns, st.skipped_ticks = lat.overruns, skipped
            st.extra["caught_up_ticks"] = caught
            st.max_late_ms = lat.max_late * 1e3
            st.mean_late_ms = lat.mean_late * 1e3
            closers: list[Any] = [sub.close, batch_sub.close, qbl.close]
            closers += [tk.undeclare for tk in tokens]
            closers += [p.undeclare for p in pub_tel + pub_moc]
            if pub_fleet is not None:
                closers.append(pub_fleet.undeclare)
            if self.natnet is not None:
                closers.append(self.natnet.close)
            st.extra["mocap_frames_out"] = st.extra.get("mocap_frames_out", 0)
            st.extra["mocap_bodies_refused"] = self.fleet_seal.refused
            st.commands_dropped = sub.dropped + batch_sub.dropped
            st.commands_oversize = sub.oversize + batch_sub.oversize
            closers.append(session.close)
            for closer in closers:
                with contextlib.suppress(Exception):
                    closer()
            log.info("fleet stopped: %d ticks, %d overruns (%d skipped), max late %.2f ms, "
                     "%d commands in, %d rejected", st.ticks, st.overruns, st.skipped_ticks,
                     st.max_late_ms, st.commands_in, sum(d.rejected for d in drones))
        return st

    def _split_batches(self, samples: list[Any], t0: float) -> list[tuple[float, int, bytes]]:
        """Fleet command samples -> (t_rx - t0, member index, command bytes) in order; a
        sample that is not one is counted once (``cmd_batches_malformed``), an entry for an
        id not of this fleet in ``unknown_in``."""
        out: list[tuple[float, int, bytes]] = []
        ex = self.stats.extra
        index_of = self._index_of
        for r in samples:
            try:
                entries = open_fleet_commands(r.payload)
            except Exception:  # noqa: BLE001 - network input must never kill the fleet
                ex["cmd_batches_malformed"] += 1
                continue
            ex["cmd_batches_in"] += 1
            t = r.t_rx - t0
            for did, data in entries:
                i = index_of.get(did)
                if i is None:
                    ex["unknown_in"] += 1
                    continue
                out.append((t, i, data))
        return out

    def _put_fleet_mocap(self, pub: Any, frames: list[tuple[int, int, float, list[float]]], t0: float,
                         floor: int) -> None:
        """The bodies due now, one frame per capture instant (bodies of an older instant, when
        a newer one lost them, go in that instant's own frame, first); ``mocap_out`` counts
        bodies, ``mocap_frames_out`` frames."""
        by_seq: dict[int, tuple[float, list[tuple[int, list[float]]]]] = {}
        for i, seq, tc, pose in frames:
            by_seq.setdefault(seq, (tc, []))[1].append((i, pose))
        st = self.stats
        for seq in sorted(by_seq):
            tc, bodies = by_seq[seq]
            try:
                for data in self.fleet_seal.encode_all(seq, tc + t0, bodies, floor=floor):
                    pub.put(data)
                    st.extra["mocap_frames_out"] = st.extra.get("mocap_frames_out", 0) + 1
                st.mocap_out += len(bodies)
            except Exception as e:  # noqa: BLE001 - a publish failure must not stop the fleet
                if not st.publish_errors:
                    log.error("publish failed (fleet mocap): %s", e)
                st.publish_errors += 1

    def _publish_natnet(self, frames: list[tuple[int, int, float, list[float]]], t0: float) -> None:
        """One NatNet frame per capture instant: every member captured in it as a rigid body
        (NatNet order x, y, z, qx, qy, qz, qw); a send failure is counted, never fatal."""
        by_seq: dict[int, tuple[float, list[tuple[Any, ...]]]] = {}
        for i, seq, tc, (x, y, z, qw, qx, qy, qz) in frames:
            by_seq.setdefault(seq, (tc, []))[1].append((i + 1, x, y, z, qx, qy, qz, qw, True))
        for seq in sorted(by_seq):
            tc, bodies = by_seq[seq]
            try:
                self.natnet.publish(seq, tc + t0, bodies)
            except Exception as e:  # noqa: BLE001 - mocap output must not stop the fleet
                if not self.stats.publish_errors:
                    log.error("NatNet publish failed: %s", e)
                self.stats.publish_errors += 1

    def _telemetry(self, i: int, t: float, floor: int) -> bytes:
        if self.compact:
            return self.tel_seals[i].encode_compact(self.drones[i].telemetry(t), floor=floor)
        return self.tel_seals[i].encode(self.drones[i].telemetry(t), floor=floor)

    def _put(self, pub: Any, counter: str, make: Any, *args: Any) -> None:
        """Encode (``make(*args)``) and publish; a failure is counted and logged once, never fatal."""
        try:
            pub.put(make(*args))
            setattr(self.stats, counter, getattr(self.stats, counter) + 1)
        except Exception as e:  # noqa: BLE001 - a publish failure must not stop the fleet
            if not self.stats.publish_errors:
                log.error("publish failed (%s): %s", counter, e)
            self.stats.publish_errors += 1

    def _answer(self, query: Any, t: float) -> None:
        """One operator query to one member; bad input yields a refusal, never an exception."""
        st = self.stats
        st.operator_in += 1
        try:
            i = self._ctl_of.get(str(query.key_expr))
            if i is None:
                raise MamboError("unknown drone")
            payload = query.payload
            data = payload.to_bytes() if payload is not None else b""
            req = self.op_codecs[i].decode(data)
            d = self.drones[i]
            boot = d.codec.boot
            why = request_refusal(req, boot, t)
            if why is not None:
                st.operator_rejected += 1
                reply = OperatorReply(False, why[1], {"code": why[0], "boot": boot, "now": t})
            else:
                reply = d.operator(t, req.op, **dict(req.args))
                if req.op == "status":
                    reply = OperatorReply(reply.ok, reply.message, {**reply.data, "boot": boot, "now": t})
        except MamboError as e:
            st.operator_rejected += 1
            reply = OperatorReply(False, f"rejected: {type(e).__name__}")
        except Exception:  # noqa: BLE001 - network input must never kill the fleet
            st.operator_rejected += 1
            reply = OperatorReply(False, "rejected: bad request")
        try:
            query.reply(query.key_expr, encode_message(reply), encoding=encoding_of("OperatorReply"))
        except Exception:  # noqa: BLE001
            st.publish_errors += 1
        finally:
            with contextlib.suppress(Exception):
                query.drop()
