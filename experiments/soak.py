"""Real processes under faults: the :class:`Rig` (a ground-station daemon and an emulator as
separate processes, an operator session, an optional in-process hostile UDP link on the
command path) and :func:`soak` (``mambo-lab soak``: scenario loops for a duration, checked
continuously). The fault tests (``tests/station/test_faults.py``) use the same rig.

The link: :class:`protocol.udp_relay.UdpRelay` run in a thread of this process, between the
drone's UDP command socket and the station's command port, with a
:class:`protocol.link.LinkConfig` (loss, Gilbert-Elliott bursts, jitter, reordering,
duplicates, corruption); its statistics are read live for the counter balance.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
import os
import queue
import secrets
import signal
import subprocess
import sys
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

HOSTILE: dict[str, Any] = {
    "delay": 0.01, "jitter": 0.008, "jitter_dist": "uniform", "loss": 0.05,
    "loss_model": "gilbert", "ge_p": 0.01, "ge_r": 0.3, "duplicate": 0.02,
    "reorder": 0.03, "corrupt": 0.01,
}
"""The soak's default command link: 5 % loss in bursts (Gilbert-Elliott), 10 +- 8 ms,
2 % duplicates, 3 % reordered, 1 % corrupted (one bit flipped: refused by the MAC)."""


def _free_port() -> int:
    from protocol.zenoh_transport import free_tcp_port

    return free_tcp_port()


def _write_private(path: Path, text: str) -> None:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    os.fchmod(fd, 0o600)
    with os.fdopen(fd, "w", encoding="utf-8") as fh:
        fh.write(text)


def rss_mb(pid: int) -> float | None:
    """Resident set size of a process (MB): psutil when installed, else /proc/<pid>/statm."""
    try:
        import psutil

        return float(psutil.Process(pid).memory_info().rss) / 2**20
    except ImportError:
        pass
    except Exception:  # noqa: BLE001 - the process is gone
        return None
    try:
        pages = int(Path(f"/proc/{pid}/statm").read_text().split()[1])
    except (OSError, IndexError, ValueError):
        return None
    return pages * os.sysconf("SC_PAGE_SIZE") / 2**20


class _Relay:
    """The hostile UDP link in a thread (its own asyncio loop)."""

    def __init__(self, link: dict[str, Any], upstream: tuple[str, int], seed: int, *,
                 realtime: bool = False) -> None:
        import numpy as np

        from protocol.link import LinkConfig, LinkModel
        from protocol.udp_relay import UdpRelay

        self.config = dict(link)
        self.listen = ("127.0.0.1", _free_port())
        self.relay = UdpRelay(self.listen, upstream, LinkModel(LinkConfig.from_dict(dict(link)),
                                                               np.random.default_rng(seed)))
        self._loop = asyncio.new_event_loop()
        self._stop: asyncio.Event | None = None
        ready = threading.Event()

        self.policy = "other"
        """Scheduling of the relay thread: with ``realtime`` SCHED_FIFO 50 like the processes
        (the link is the network, not this host's CPU: at stock priority the thread starved
        for 2.5 s beside real-time processes and the drone's watchdog landed it)."""

        def main() -> None:
            if realtime:
                try:
                    os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(50))  # this thread only
                    self.policy = "fifo:50"
                except (OSError, AttributeError):
                    self.policy = "other (SCHED_FIFO refused)"

            async def amain() -> None:
                self._stop = asyncio.Event()
                await self.relay.open()
                ready.set()
                await self.relay.run(self._stop)

            self._loop.run_until_complete(amain())

        self._t = threading.Thread(target=main, name="udp-relay", daemon=True)
        self._t.start()
        ready.wait(10)

    def stats(self) -> dict[str, int]:
        return dict(self.relay.link.stats.as_dict())

    def close(self) -> None:
        if self._stop is not None:
            self._loop.call_soon_threadsafe(self._stop.set)
        self._t.join(5)


@dataclass
class Rig:
    """A daemon and an emulator as processes, on one free TCP endpoint, with their own key.

    ``out``: a folder for the configs and logs; ``link``: a LinkConfig mapping for the UDP
    command path (None: straight); ``record``: the daemon records to ``out/flight.mcap`` (or
    ``record_path``); ``station``: extra ``[station]`` lines; ``standby``: a standby station
    too (``sb``: ``groundstation run --standby``, the same config with its own listen endpoint,
    connected to the active one and to the emulator)."""

    out: Path
    link: dict[str, Any] | None = None
    record: bool = False
    record_path: str = ""
    station: str = ""
    seed: int = 1
    gs: subprocess.Popen[bytes] | None = None
    em: subprocess.Popen[bytes] | None = None
    standby: bool = False
    sb: subprocess.Popen[bytes] | None = None
    samples: deque[tuple[float, str, dict[str, Any]]] = field(default_factory=lambda: deque(maxlen=30_000))
    listeners: list[Callable[[float, str, dict[str, Any]], None]] = field(default_factory=list)
    """Called with every parsed sample (t received, source, line) as :meth:`pump` collects it."""
    realtime: bool = field(default_factory=lambda: os.environ.get("MAMBO_RIG_REALTIME", "") == "1")
    """Run both processes with ``--realtime`` (their ``[realtime]`` defaults: SCHED_FIFO 50,
    memory locked); default from the environment, ``MAMBO_RIG_REALTIME=1``."""

    def __post_init__(self) -> None:
        self.out.mkdir(parents=True, exist_ok=True)
        self.key = secrets.token_hex(32)
        port = _free_port()
        self.ep = f"tcp/127.0.0.1:{port}"
        self.ep_drone = f"tcp/127.0.0.1:{_free_port()}"
        self.ep_sb = f"tcp/127.0.0.1:{_free_port()}"
        """The standby station listens here (operator requests reach it after a takeover)."""
        """The emulator also listens here: the rig sees its telemetry even while the station
        is stopped (peers do not route for each other)."""
        self.relay: _Relay | None = None
        cmd_udp = "auto"
        if self.link is not None:
            self.relay = _Relay(self.link, ("127.0.0.1", port + 1), self.seed, realtime=self.realtime)
            cmd_udp = f"{self.relay.listen[0]}:{self.relay.listen[1]}"
        self.emu_cfg = self.out / "emulator.toml"
        _write_private(self.emu_cfg, f"seed = {self.seed}\n[drone]\nid = \"1\"\nkey = \"{self.key}\"\n"
                       f"[runtime]\nconnect = [\"{self.ep}\"]\nlisten = [\"{self.ep_drone}\"]\ncommand_udp = \"{cmd_udp}\"\n")
        self.gs_cfg = self.out / "groundstation.toml"
        rec = ""
        if self.record:
            rec = f"record = true\nrecord_path = \"{self.record_path or self.out / 'flight.mcap'}\"\n"
        _write_private(self.gs_cfg, f"[station]\nlisten = [\"{self.ep}\"]\nstatus_every = 0.0\n{rec}"
                       f"{self.station}\n[drones.1]\nkey = \"{self.key}\"\n")
        env = {k: v for k, v in os.environ.items() if not k.startswith("MAMBO_")}
        env["MAMBO_KEY_DIR"] = str(self.out / "keys")
        import groundstation

        root = Path(groundstation.__file__).resolve().parents[1]
        env["PYTHONPATH"] = str(root) + os.pathsep + env.get("PYTHONPATH", "")
        self.env = env
        self.restarts = {"gs": 0, "em": 0, "sb": 0}
        self._q: queue.SimpleQueue[tuple[str, bytes, float]] = queue.SimpleQueue()
        self.session: Any = None
        self._sub: Any = None
        self._cfg: Any = None
        self.latest: dict[str, dict[str, Any]] = {}

    # -- processes --------------------------------------------------------------------------

    def _log(self, name: str) -> Any:
        return open(self.out / f"{name}.log", "a")  # noqa: SIM115 - kept by the process

    def start_station(self, *, standby: bool = False) -> None:
        self.gs = subprocess.Popen([sys.executable, "-m", "groundstation.cli", "run", "--config", str(self.gs_cfg),
                                    *(["--realtime"] if self.realtime else []), *(["--standby"] if standby else [])],
                                   env=self.env, stdout=self._log("groundstation"), stderr=subprocess.STDOUT)

    def start_emulator(self) -> None:
        self.em = subprocess.Popen([sys.executable, "-m", "drone_emulator", "run", "--config", str(self.emu_cfg),
                                    "--log-level", "WARNING", *(["--realtime"] if self.realtime else [])],
                                   env=self.env, stdout=self._log("emulator"), stderr=subprocess.STDOUT)

    def start_standby(self) -> None:
        rec = ["--record", str(self.out / "standby.mcap")] if self.record else []
        self.sb = subprocess.Popen([sys.executable, "-m", "groundstation.cli", "run", "--config", str(self.gs_cfg),
                                    "--standby", "--listen", self.ep_sb, "--connect", self.ep,
                                    "--connect", self.ep_drone, *rec, *(["--realtime"] if self.realtime else [])],
                                   env=self.env, stdout=self._log("standby"), stderr=subprocess.STDOUT)

    def start(self) -> None:
        self.start_station()
        if self.standby:
            self.start_standby()
        self.start_emulator()
        from groundstation.config import load
        from protocol.zenoh_transport import open_session

        self._cfg = load(self.gs_cfg)
        self.session = open_session(connect=[self.ep, self.ep_drone, *([self.ep_sb] if self.standby else [])])

        def cb(sample: Any) -> None:  # zenoh thread: hand over only
            self._q.put((str(sample.key_expr), sample.payload.to_bytes(), time.monotonic()))

        self._sub = self.session.declare_subscriber("mambo/1/telemetry/**", cb)

    def _proc(self, who: str) -> subprocess.Popen[bytes] | None:
        return {"gs": self.gs, "em": self.em, "sb": self.sb}[who]

    def signal(self, who: str, sig: int) -> None:
        p = self._proc(who)
        assert p is not None
        p.send_signal(sig)

    def stall(self, who: str, seconds: float) -> None:
        """SIGSTOP, ``seconds`` of wall time (collecting telemetry meanwhile), SIGCONT."""
        self.signal(who, signal.SIGSTOP)
        try:
            self.pump(seconds)
        finally:
            self.signal(who, signal.SIGCONT)

    def kill(self, who: str) -> None:
        p = self._proc(who)
        assert p is not None
        p.kill()
        p.wait(10)

    def restart(self, who: str) -> None:
        {"gs": self.start_station, "em": self.start_emulator, "sb": self.start_standby}[who]()
        self.restarts[who] += 1

    def alive(self) -> dict[str, bool]:
        out = {"gs": self.gs is not None and self.gs.poll() is None,
               "em": self.em is not None and self.em.poll() is None}
        if self.standby:
            out["sb"] = self.sb is not None and self.sb.poll() is None
        return out

    def close(self) -> None:
        with contextlib.suppress(Exception):
            if self._sub is not None:
                self._sub.undeclare()
            if self.session is not None:
                self.session.close()
        for p in (self.gs, self.sb, self.em):  # the daemons first: with nothing flying they exit at once
            if p is not None and p.poll() is None:
                with contextlib.suppress(ProcessLookupError):
                    p.send_signal(signal.SIGCONT)
                    p.send_signal(signal.SIGTERM)
                try:
                    p.wait(15)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait(5)
        if self.relay is not None:
            self.relay.close()

    def __enter__(self) -> Rig:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- telemetry and requests -------------------------------------------------------------

    def pump(self, seconds: float = 0.0) -> None:
        """Collect telemetry for ``seconds`` (at least what is queued now)."""
        from groundstation.commands.telemetry import parse_sample

        end = time.monotonic() + seconds
        while True:
            try:
                k, payload, t_rx = self._q.get(timeout=max(0.0, min(0.05, end - time.monotonic())))
            except queue.Empty:
                if time.monotonic() >= end:
                    return
                continue
            if "forwarded" in k:
                continue
            try:
                line = parse_sample(k, payload)
            except Exception:  # noqa: BLE001 - malformed sample: skipped
                continue
            if line is None:
                continue
            if line["source"] == "drone":  # the station epoch the drone follows (fencing)
                line["epoch"] = _drone_epoch(payload)
            self.latest[line["source"]] = line
            self.samples.append((t_rx, line["source"], line))
            for fn in self.listeners:
                fn(t_rx, line["source"], line)

    def ask(self, op: str, args: dict[str, Any] | None = None, timeout: float = 3.0) -> tuple[int, Any]:
        from groundstation.commands.operator import request

        return request("1", op, args or {}, cfg=self._cfg, connect=[self.ep], timeout=timeout,
                       session=self.session)

    def status(self) -> dict[str, Any]:
        code, rep = self.ask("status")
        return dict(rep.data) if code == 0 and hasattr(rep, "data") else {}

    def wait(self, pred: Callable[[], bool], timeout: float, step: float = 0.1) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            self.pump(step)
            if pred():
                return True
        return pred()

    def drone_mode(self) -> str:
        return str(self.latest.get("drone", {}).get("mode", ""))

    def station_mode(self) -> str:
        return str(self.latest.get("station", {}).get("mode", ""))

    def takeoff(self, timeout: float = 90.0) -> dict[str, Any]:
        """Take off (retrying while the station is not up or mocap not yet fresh) and wait
        until the drone reports flight and its altitude is within 5 cm; the reply data."""
        end = time.monotonic() + timeout
        while True:
            self.pump(0.0)
            code, rep = self.ask("takeoff")
            if code == 0:
                break
            if time.monotonic() > end:
                raise RuntimeError(f"take-off refused: {getattr(rep, 'message', rep)}")
            self.pump(0.3)
        data = dict(rep.data)

        def up() -> bool:
            d = self.latest.get("drone", {})
            return d.get("mode") == "flight" and abs(float(d.get("z") or 0.0) - float(data["z"])) < 0.05

        if not self.wait(up, max(5.0, end - time.monotonic())):
            raise RuntimeError(f"not airborne: drone {self.drone_mode()}, station {self.station_mode()}")
        return data

    def land(self, timeout: float = 40.0) -> bool:
        self.ask("land")
        return self.wait(lambda: self.drone_mode() in ("landed", "idle") and self.station_mode() == "idle",
                         timeout)

    def drone_window(self, t0: float, t1: float = math.inf) -> list[dict[str, Any]]:
        return [ln for t, src, ln in self.samples if src == "drone" and t0 <= t <= t1]

    def deviation(self, x: float, y: float, z: float, t0: float, t1: float = math.inf) -> float:
        """Worst distance (m) of the true position from (x, y, z) in drone telemetry
        received between t0 and t1."""
        w = self.drone_window(t0, t1)
        return max((math.dist((x, y, z), (float(d["x"]), float(d["y"]), float(d["z"]))) for d in w),
                   default=math.nan)

    def failsafes(self, t0: float, t1: float = math.inf) -> set[str]:
        """The drone's watchdog tiers (``failsafe``: "" none, "level", "land", ...) in its
        telemetry received between t0 and t1."""
        return {str(d.get("failsafe") or "") for d in self.drone_window(t0, t1)}

    def attitude_error(self, t0: float, t1: float = math.inf) -> float:
        """Worst |true - estimated| roll or pitch (deg) in drone telemetry since t0."""
        w = self.drone_window(t0, t1)
        return max((math.degrees(max(abs(float(d["phi"]) - float(d["phi_est"])),
                                     abs(float(d["theta"]) - float(d["theta_est"]))))
                    for d in w if d.get("phi_est") is not None), default=math.nan)

    def recovery_time(self, x: float, y: float, z: float, t0: float, band: float = 0.05) -> float:
        """Seconds after t0 until the true position stays within ``band`` of (x, y, z) (the
        last sample outside the band), nan without samples."""
        w = [(t, ln) for t, src, ln in self.samples if src == "drone" and t >= t0]
        if not w:
            return math.nan
        last_out = t0
        for t, d in w:
            if math.dist((x, y, z), (float(d["x"]), float(d["y"]), float(d["z"]))) > band:
                last_out = t
        return last_out - t0


    def recovered(self, x: float, y: float, z: float, t0: float, band: float = 0.02,
                  t1: float = math.inf) -> float:
        """Seconds from ``t0`` until the true position is back within ``band`` of (x, y, z)
        after its worst deviation (the first drone sample after the peak inside the band;
        0 when it never left it; nan when it is not back by ``t1`` or without samples)."""
        w = [(t, math.dist((x, y, z), (float(d["x"]), float(d["y"]), float(d["z"]))))
             for t, src, d in self.samples if src == "drone" and t0 <= t <= t1]
        if not w:
            return math.nan
        i_peak = max(range(len(w)), key=lambda i: w[i][1])
        if w[i_peak][1] <= band:
            return 0.0
        return next((t - t0 for t, e in w[i_peak:] if e <= band), math.nan)

    def log_events(self, name: str, event: str) -> list[str]:
        """Lines of ``<name>.log`` (groundstation, standby, emulator) with ``event``."""
        try:
            text = (self.out / f"{name}.log").read_text(errors="replace")
        except OSError:
            return []
        return [ln for ln in text.splitlines() if event in ln]

    def active_station(self) -> str:
        """``"gs"`` or ``"sb"``: which station flies now: the one that logged the latest
        ``takeover`` (log lines start with their time), the first station before any. On a
        loaded host a stall of the active one beyond ``takeover_after`` is a real takeover
        too."""
        last = {who: max((ln[:23] for ln in self.log_events(name, " takeover ")), default="")
                for who, name in (("gs", "groundstation"), ("sb", "standby"))}
        return "sb" if last["sb"] > last["gs"] else "gs"

    def takeover(self, x: float, y: float, z: float, t0: float, *, settle: float = 3.0,
                 band: float = 0.02) -> dict[str, float]:
        """After the active station stopped at ``t0`` (monotonic): seconds until the drone
        followed a new epoch, the worst 3-D deviation from (x, y, z) over ``settle`` s after
        t0, the time until it is back within ``band``, the epochs before/after. nan where
        not seen.

        ``takeover_s`` is timed on the drone's own clock: the drone time (``t``) of its first
        telemetry sample with the new epoch, mapped to this process's clock by the smallest
        receive delay seen over the samples before ``t0`` (the telemetry comes at 50 Hz: up
        to 20 ms late). ``takeover_rx_s`` is the same instant as received here: under load
        this process (stock priority) receives it up to ~0.4 s late (seen at load 12).

        ``command_age_s`` is what the drone's watchdog counts, on the drone's clock: the worst
        age of the command in force (telemetry ``t`` - ``cmd_t_apply``) over the drone samples
        of the ``settle`` window (nan without them); with the telemetry at 50 Hz it misses the
        true worst age by up to one sample period (the tier itself is in :meth:`failsafes`)."""
        before = [(t, ln) for t, src, ln in self.samples if src == "drone" and t < t0]
        e0 = int(before[-1][1].get("epoch") or 0) if before else 0
        self.wait(lambda: int(self.latest.get("drone", {}).get("epoch") or 0) > e0, 5.0, 0.02)
        self.pump(max(0.0, t0 + settle - time.monotonic()))
        new = next(((t, ln) for t, src, ln in self.samples
                    if src == "drone" and t >= t0 and int(ln.get("epoch") or 0) > e0), None)
        offsets = [t - float(ln["t"]) for t, ln in before[-200:] if ln.get("t") is not None]
        t_rx = new[0] if new is not None else math.nan
        t_drone = math.nan
        if new is not None and offsets and new[1].get("t") is not None:
            t_drone = float(new[1]["t"]) + min(offsets)
        e1 = int(self.latest.get("drone", {}).get("epoch") or 0)
        ages = [float(d["t"]) - float(d["cmd_t_apply"]) for d in self.drone_window(t0, t0 + settle)
                if d.get("t") is not None and d.get("cmd_t_apply") is not None]
        return {"takeover_s": t_drone - t0, "takeover_rx_s": t_rx - t0,
                "command_age_s": max(ages, default=math.nan),
                "deviation_m": self.deviation(x, y, z, t0, t0 + settle),
                "recovered_s": self.recovered(x, y, z, t0, band, t0 + settle), "epoch_before": float(e0),
                "epoch_after": float(e1)}


def _drone_epoch(payload: bytes) -> int | None:
    """The ``epoch`` of a sealed drone telemetry sample, unverified (the rig's view)."""
    from protocol.auth import sealed_body
    from protocol.messages import DroneTelemetry
    from protocol.wire import decode_message

    try:
        return int(decode_message(DroneTelemetry, sealed_body(payload)).epoch)
    except Exception:  # noqa: BLE001 - shown as unknown
        return None


# ------------------------------------------------------------------------------------------
# the soak
# ------------------------------------------------------------------------------------------


HOVER_SETTLE: float = 4.0
"""Seconds after the scenario starts or its reference last changed before the drone counts as
hovering settled (the paper's steps settle in ~3 s)."""


class HoverError:
    """Streaming hover error of the true position (drone telemetry ``x, y, z``) against the
    station's reference, over the *hover* segments only: while a scenario plays (``start``)
    and its reference (station telemetry ``x_ref, y_ref``; altitude ``z_ref`` of the
    take-off) has been constant for at least ``settle`` s (since the scenario started or the
    reference last changed). In the paper scenario: 4-25 s, 29-30 s, 34-35 s, 39-45 s of
    each cycle (29 s). Bounded memory: sums and the worst only."""

    def __init__(self, settle: float = HOVER_SETTLE) -> None:
        self.settle = settle
        self.n = 0
        self.sq = 0.0
        self.worst = 0.0
        self.seconds = 0.0
        self._ref: tuple[float, float] | None = None
        self._since = math.inf
        self._z = math.nan
        self._last_t: float | None = None

    def start(self, t: float, z_ref: float) -> None:
        """A scenario starts at ``t`` (s, monotonic) with altitude reference ``z_ref`` (m)."""
        self._since, self._z, self._ref, self._last_t = t, float(z_ref), None, None

    def stop(self) -> None:
        self._since, self._last_t = math.inf, None

    def feed(self, t: float, source: str, line: dict[str, Any]) -> None:
        """One sample (t s received, 'station' or 'drone', the parsed line)."""
        if source == "station":
            try:
                ref = (float(line["x_ref"]), float(line["y_ref"]))
            except (KeyError, TypeError, ValueError):
                return
            if self._ref is not None and math.dist(ref, self._ref) > 1e-6 and self._since != math.inf:
                self._since = t  # the reference stepped: settle again
            self._ref = ref
            return
        if source != "drone" or self._ref is None or t - self._since < self.settle:
            self._last_t = None
            return
        try:
            e = math.dist((self._ref[0], self._ref[1], self._z), (float(line["x"]), float(line["y"]), float(line["z"])))
        except (KeyError, TypeError, ValueError):
            return
        self.n += 1
        self.sq += e * e
        self.worst = max(self.worst, e)
        if self._last_t is not None:
            self.seconds += min(t - self._last_t, 0.5)
        self._last_t = t

    @property
    def rms(self) -> float:
        return math.sqrt(self.sq / self.n) if self.n else math.nan


@dataclass
class SoakResult:
    duration: float
    cycles: int
    violations: list[str]
    rows: list[tuple[str, str, str]]
    """(check, value, bound) of the summary table."""
    link: dict[str, Any]
    hover_rms: float = math.nan
    """RMS (m) of the 3-D hover error (:class:`HoverError`), NaN without hover samples."""
    hover_max: float = math.nan
    hover_s: float = 0.0

    def to_json(self) -> dict[str, Any]:
        return {"duration": self.duration, "cycles": self.cycles, "violations": self.violations,
                "rows": [list(r) for r in self.rows], "link": self.link, "hover_rms": self.hover_rms,
                "hover_max": self.hover_max, "hover_s": self.hover_s}


def _slope(points: list[tuple[float, float]]) -> float:
    """Least-squares slope (per hour) of (t s, value) points (0 with fewer than 3)."""
    if len(points) < 3:
        return 0.0
    n = len(points)
    mt = sum(t for t, _ in points) / n
    mv = sum(v for _, v in points) / n
    den = sum((t - mt) ** 2 for t, _ in points)
    return 3600.0 * sum((t - mt) * (v - mv) for t, v in points) / den if den > 0 else 0.0


def soak(out: Path, duration: float, *, link: dict[str, Any] | None = None, seed: int = 1,
         rss_slope_max: float = 20.0, late_max_ms: float = 250.0, track_max: float = 1.2,
         track_mean_max: float = 0.25, realtime: bool | None = None,
         say: Callable[[str], None] = print) -> SoakResult:
    """Fly take-off, the paper scenario, land, again and again for ``duration`` s through a
    hostile command link; check continuously (see the module docstring of
    experiments.commands.soak). Returns the summary and the violations."""
    from mambo import paper

    link = dict(HOSTILE if link is None else link)
    violations: list[str] = []
    rss: dict[str, list[tuple[float, float]]] = {"gs": [], "em": []}
    worst_track = 0.0
    worst_mean = 0.0
    worst_balance_link = 0
    worst_balance_drone = 0
    crashed = False
    cycles = 0
    st: dict[str, Any] = {}
    t_start = time.monotonic()

    def violate(msg: str) -> None:
        if msg not in violations:
            violations.append(msg)
            say(f"soak: VIOLATION {msg}")

    hover = HoverError()
    rt = {} if realtime is None else {"realtime": realtime}  # None: MAMBO_RIG_REALTIME decides
    with Rig(out, link=link, seed=seed, **rt) as rig:
        rig.listeners.append(hover.feed)

        def check() -> None:
            nonlocal worst_balance_link, worst_balance_drone, crashed
            for who, ok in rig.alive().items():
                if not ok:
                    violate(f"{who} process died")
            now = time.monotonic() - t_start
            for who, p in (("gs", rig.gs), ("em", rig.em)):
                if p is not None:
                    v = rss_mb(p.pid)
                    if v is not None:
                        rss[who].append((now, v))
            d = rig.latest.get("drone", {})
            lk = d.get("link", {})
            if rig.relay is not None:
                s = rig.relay.stats()
                in_flight = s["sent"] - (s["delivered"] - s["duplicated"] + s["drop_loss"] + s["drop_queue"])
                if in_flight < 0 or in_flight > max(20, s["queue_peak"]):
                    violate(f"link counters do not balance: sent {s['sent']} != delivered - duplicated "
                            f"+ lost ({in_flight} unaccounted)")
                worst_balance_link = max(worst_balance_link, abs(in_flight))
            if lk and "commands_in" in d:
                handled = sum(int(lk.get(f"codec_{k}", 0)) for k in ("accepted", "bad_mac", "replayed", "malformed"))
                diff = int(d["commands_in"]) - handled
                worst_balance_drone = max(worst_balance_drone, abs(diff))
                if diff != 0:
                    violate(f"drone counters do not balance: {d['commands_in']} received != accepted + "
                            f"bad MAC + replayed + malformed ({handled})")
            if d.get("mode") == "crashed":
                crashed = True
                violate(f"the drone crashed: {d.get('crash_reason')}")

        end = t_start + duration
        while time.monotonic() < end and not violations:
            try:
                z_ref = float(rig.takeoff()["z"])
            except RuntimeError as exc:
                violate(str(exc))
                break
            code, rep = rig.ask("scenario", {"name": "paper"})
            if code != 0:
                violate(f"scenario refused: {getattr(rep, 'message', rep)}")
                break
            t_sc = time.monotonic()
            hover.start(t_sc, z_ref)
            errs: list[float] = []
            while time.monotonic() < t_sc + paper.SCENARIO_END and not violations:
                rig.pump(min(2.0, max(0.0, t_sc + paper.SCENARIO_END - time.monotonic())))
                check()
                s = rig.latest.get("station", {})
                if s.get("x_ref") is not None and s.get("x") is not None and time.monotonic() > t_sc + 3:
                    e = math.hypot(float(s["x"]) - float(s["x_ref"]), float(s["y"]) - float(s["y_ref"]))
                    worst_track = max(worst_track, e)
                    errs.append(e)
                    if e > track_max:
                        violate(f"tracking error {e:.2f} m > {track_max} m")
            hover.stop()
            if not rig.land():
                violate(f"did not land: drone {rig.drone_mode()}, station {rig.station_mode()}")
                break
            cycles += 1
            if errs:
                m = sum(errs) / len(errs)
                worst_mean = max(worst_mean, m)
                if m > track_mean_max:
                    violate(f"mean tracking error {m:.3f} m > {track_mean_max} m in cycle {cycles}")
            st = rig.status()
            check()
            if float(st.get("late_max_ms") or 0.0) > late_max_ms:
                violate(f"station tick {st.get('late_max_ms')} ms late > {late_max_ms} ms")
            say(f"soak: cycle {cycles} done at {time.monotonic() - t_start:.0f} s: late p99 "
                f"{st.get('late_p99_ms')} ms, max {st.get('late_max_ms')} ms, worst tracking "
                f"{worst_track:.3f} m, rss gs {rss['gs'][-1][1] if rss['gs'] else 0:.0f} MB "
                f"em {rss['em'][-1][1] if rss['em'] else 0:.0f} MB")
        link_stats = rig.relay.stats() if rig.relay is not None else {}
        sched = {who: _policy_of(p) for who, p in (("gs", rig.gs), ("em", rig.em))}
        relay_policy = rig.relay.policy if rig.relay is not None else "-"
        drone_link = dict(rig.latest.get("drone", {}).get("link", {}))
        extra = rig.latest.get("drone", {})
    elapsed = time.monotonic() - t_start
    slopes = {who: _slope(pts[len(pts) // 4:]) for who, pts in rss.items()}  # after warm-up
    for who, sl in slopes.items():
        if elapsed > 600 and sl > rss_slope_max:
            violate(f"{who} RSS grows {sl:.1f} MB/h > {rss_slope_max} MB/h")
    rows = [
        ("duration", f"{elapsed:.0f} s", f">= {duration:.0f} s"),
        ("scenario cycles (take-off, paper, land)", str(cycles), ">= 1"),
        ("processes alive", "yes" if not any("died" in v for v in violations) else "NO", "both"),
        ("drone crashed", "yes" if crashed else "no", "no"),
        ("RSS station (first -> last)", _rss_range(rss["gs"]), ""),
        ("RSS emulator (first -> last)", _rss_range(rss["em"]), ""),
        ("RSS slope station / emulator", f"{slopes['gs']:.1f} / {slopes['em']:.1f} MB/h",
         f"<= {rss_slope_max} MB/h (checked after 10 min)"),
        ("station tick late p99 / p99.9 / max", f"{st.get('late_p99_ms')} / {st.get('late_p999_ms')} / "
         f"{st.get('late_max_ms')} ms", f"max <= {late_max_ms} ms"),
        ("station overruns / gaps", f"{st.get('overruns')} / {st.get('gaps')}", ""),
        ("worst tracking error (after 3 s of scenario; steps of the reference included)",
         f"{worst_track:.3f} m", f"<= {track_max} m"),
        ("worst per-cycle mean tracking error", f"{worst_mean:.3f} m", f"<= {track_mean_max} m"),
        (f"hover error RMS / max (true 3-D position vs reference, {hover.settle:g} s settled; "
         f"{hover.seconds:.0f} s of hover)", f"{100 * hover.rms:.2f} / {100 * hover.worst:.2f} cm", ""),
        ("link sent / delivered / duplicated / lost (loss, queue)",
         f"{link_stats.get('sent')} / {link_stats.get('delivered')} / {link_stats.get('duplicated')} / "
         f"{link_stats.get('drop_loss')}, {link_stats.get('drop_queue')}", "sent = delivered - dup + lost"),
        ("link balance (worst unaccounted = in flight)", str(worst_balance_link), "<= queue peak"),
        ("drone accepted / bad MAC / replayed / malformed",
         f"{drone_link.get('codec_accepted')} / {drone_link.get('codec_bad_mac')} / "
         f"{drone_link.get('codec_replayed')} / {drone_link.get('codec_malformed')}",
         f"sum = received ({extra.get('commands_in')})"),
        ("drone balance (worst difference)", str(worst_balance_drone), "0"),
        ("drone jitter buffer lost / late", f"{drone_link.get('jb_lost')} / {drone_link.get('jb_late')}", ""),
        ("emulator catch-up / skipped ticks", f"{extra.get('catchup_ticks')} / {extra.get('skipped_ticks')}", ""),
        ("scheduling station / emulator (main thread) / link relay thread",
         f"{sched['gs']} / {sched['em']} / {relay_policy}", ""),
    ]
    return SoakResult(elapsed, cycles, violations, rows, link, hover.rms, hover.worst, hover.seconds)


def _policy_of(p: subprocess.Popen[bytes] | None) -> str:
    """``fifo:50``, ``rr:N`` or ``other`` of a process's main thread (``MAMBO_RIG_REALTIME``)."""
    if p is None or p.poll() is not None:
        return "gone"
    try:
        pol = os.sched_getscheduler(p.pid)
        prio = os.sched_getparam(p.pid).sched_priority
    except OSError:
        return "?"
    name = {os.SCHED_FIFO: "fifo", os.SCHED_RR: "rr"}.get(pol & ~os.SCHED_RESET_ON_FORK, "other")
    return f"{name}:{prio}" if name != "other" else name


def _rss_range(pts: list[tuple[float, float]]) -> str:
    return f"{pts[0][1]:.1f} -> {pts[-1][1]:.1f} MB" if pts else "n/a"


def summary_table(res: SoakResult, against: dict[str, Any] | None = None) -> str:
    """The markdown summary; ``against``: a clean-link run's :meth:`SoakResult.to_json`
    (``mambo-lab soak --clean-link`` writes it to ``summary.json``), shown as a column."""
    if against is None:
        lines = ["| check | value | bound |", "|---|---|---|"]
        lines += [f"| {a} | {b} | {c} |" for a, b, c in res.rows]
    else:
        other = {str(r[0]): str(r[1]) for r in against.get("rows", [])}
        lines = ["| check | value | clean link | bound |", "|---|---|---|---|"]
        for a, b, c in res.rows:
            key = a.split(" (true 3-D")[0]
            o = next((v for k, v in other.items() if k.split(" (true 3-D")[0] == key), "")
            if key.startswith("hover error RMS"):
                o = f"{o} ({against.get('hover_s', 0):.0f} s of hover)"
            lines.append(f"| {a} | {b} | {o} | {c} |")
        h, hc = res.hover_rms, float(against.get("hover_rms", math.nan))
        lines.append(f"| hover RMS hostile / clean | {h / hc:.2f} x | | |" if hc > 0 else "| hover RMS hostile / clean | n/a | | |")
        lines.append(f"| clean-link run: duration / cycles / violations | {against.get('duration', 0):.0f} s / "
                     f"{against.get('cycles')} / {len(against.get('violations', []))} | | |")
    lines.append(f"| violations | {len(res.violations)} | 0 |" if against is None
                 else f"| violations | {len(res.violations)} | {len(against.get('violations', []))} | 0 |")
    lines.append("")
    lines.append("link: " + json.dumps(res.link, sort_keys=True))
    return "\n".join(lines)
