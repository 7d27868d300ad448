"""Real-time scheduling of a shell process: what Linux offers, applied once at start-up.

``start(cfg, force)`` (called by ``groundstation run`` and ``drone-emulator run``) runs
``apply(cfg)`` at the first iteration of the shell's asyncio loop: after the start-up's
imports and designs (which then do not run at real-time priority), before the zenoh session
opens (whose threads then inherit the policy). ``apply`` sets, as configured in the
``[realtime]`` section (:class:`RealtimeConfig`):

- the scheduling policy of the calling thread: ``SCHED_FIFO`` or ``SCHED_RR`` at
  ``priority`` (``os.sched_setscheduler``); with ``threads = "main"`` the flag
  ``SCHED_RESET_ON_FORK`` makes the threads created afterwards (the zenoh runtime, asyncio's
  executor) start as ``SCHED_OTHER``; with ``threads = "inherit"`` they get the same policy
  and priority (Linux: a new thread inherits its creator's policy);
- the CPU affinity (``os.sched_setaffinity``; inherited by every thread created later);
- memory locking (``mlockall(MCL_CURRENT | MCL_FUTURE | MCL_ONFAULT)`` through ctypes): no
  page of the process is ever paged out, so no fault to disk on the loop. ``MCL_ONFAULT``
  (Linux >= 4.4; without it on older kernels) locks each page when first touched instead of
  populating every mapping at once: the station's RSS stays 167 MB instead of 506 MB (the
  reserved thread stacks and malloc arenas of the zenoh runtime; measured, docs/benchmarks.md).
  Refused up front when RLIMIT_MEMLOCK is finite and the process lacks CAP_IPC_LOCK
  (``MCL_FUTURE`` would otherwise make later allocations fail);
- ``gc.freeze()``: the objects of start-up move to the permanent generation, so that the
  full collections on the loop do not walk them: at the call, and (when :func:`apply` is
  called before the shell's start-up) again at the first iteration of the next asyncio
  loop (an event-loop policy that removes itself), that is after the shell built its objects (``Daemon(cfg)`` imports scipy and python-control:
  96,000 more tracked objects, a full collection of 85-215 ms on this loaded machine when
  forced; the station's own full collections measured 54 and 92 ms without the second
  freeze, 17 and 0.9 ms with it; docs/benchmarks.md).

Nothing is fatal: every step the host refuses is reported with the reason (EPERM with
RLIMIT_RTPRIO and CAP_SYS_NICE named, a container, an RT cgroup without runtime), and the
process runs on with what was granted. :func:`apply` returns a :class:`RealtimeResult` and
logs ONE line (INFO when everything was applied, WARNING when something was refused).

The host is passed in (:class:`Host`, the real one by default), so that the refusal paths are
tested without root.
"""

from __future__ import annotations

import asyncio
import ctypes
import ctypes.util
import enum
import errno
import gc
import logging
import os
import resource
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Literal

from pydantic import BeforeValidator, Field

from mambo.settings import Expect, Settings

log = logging.getLogger("mambo.rt")

MCL_CURRENT = 1
MCL_FUTURE = 2
MCL_ONFAULT = 4
CAP_IPC_LOCK = 14
CAP_SYS_NICE = 23


class Policy(enum.StrEnum):
    """Linux scheduling policies offered in ``realtime.policy``."""

    FIFO = "fifo"
    RR = "rr"


class Threads(enum.StrEnum):
    """Which threads get the policy: ``inherit`` (every thread created after start-up, the
    zenoh runtime included) or ``main`` (the loop thread only: ``SCHED_RESET_ON_FORK``)."""

    INHERIT = "inherit"
    MAIN = "main"


def _cpus(v: object) -> object:
    """``cpus``: a list of CPU numbers (an int alone is one CPU)."""
    if isinstance(v, int) and not isinstance(v, bool):
        return (v,)
    return tuple(v) if isinstance(v, list) else v


Cpus = Annotated[
    tuple[Annotated[int, Field(ge=0, le=4095), Expect("a CPU number")], ...],
    BeforeValidator(_cpus),
    Expect("a list of CPU numbers like [1] (empty: leave the affinity)"),
]


class RealtimeConfig(Settings):
    """Section ``[realtime]`` of the station's and the emulator's configuration. Off by
    default (tests and laptops need no privileges); ``--realtime`` on ``run`` turns it on."""

    enabled: bool = False
    """Apply the settings below at start-up (``--realtime`` on the command line sets it)."""
    policy: Literal["fifo", "rr"] = "fifo"
    """``"fifo"`` (SCHED_FIFO: runs until it blocks) or ``"rr"`` (SCHED_RR: round robin
    among equal priorities, 100 ms slices)."""
    priority: Annotated[int, Field(ge=1, le=99), Expect("a real-time priority")] = 50
    """Real-time priority 1..99 (needs RLIMIT_RTPRIO >= it or CAP_SYS_NICE); above the
    kernel's threaded IRQ handlers (50) is not advised."""
    threads: Literal["inherit", "main"] = "inherit"
    """``"inherit"``: threads created after start-up (the zenoh runtime that receives mocap
    and telemetry) get the same policy; ``"main"``: only the loop thread (docs/benchmarks.md
    "Rhythm under load" measures both)."""
    cpus: Cpus = ()
    """CPU affinity of the process (every thread created later inherits it); empty: leave it."""
    io_cpus: Cpus = ()
    """CPU affinity of the threads the zenoh session starts (receive, transmit, timers), set
    once it is open (:func:`pin_other_threads`); the loop thread keeps ``cpus``. On a 2-core
    host ``[1]`` keeps the receive work of a flood off the CPU the loop wakes on and halves
    its cost per refused sample (docs/security.md). Applied whether or not ``enabled`` (an
    affinity needs no privilege); the ground station only (the emulator ignores it); empty:
    leave them."""
    lock_memory: bool = True
    """``mlockall(MCL_CURRENT | MCL_FUTURE | MCL_ONFAULT)``: no page is ever swapped out;
    needs CAP_IPC_LOCK or an unlimited RLIMIT_MEMLOCK (systemd ``LimitMEMLOCK=infinity``)."""
    gc_freeze: bool = True
    """``gc.freeze()`` after start-up: full collections skip the start-up objects."""


@dataclass(frozen=True, slots=True)
class RealtimeResult:
    """What :func:`apply` did. ``refused``: (step, reason) for each step the host refused."""

    enabled: bool
    policy: str = "other"
    """Policy of the calling thread after the call: ``fifo``, ``rr`` or ``other``."""
    priority: int = 0
    """Its real-time priority (0 for ``other``)."""
    threads: str = ""
    """``inherit`` or ``main`` when a real-time policy was applied."""
    cpus: tuple[int, ...] = ()
    """The CPU affinity after the call."""
    memory_locked: bool = False
    gc_frozen: bool = False
    refused: tuple[tuple[str, str], ...] = field(default_factory=tuple)

    @property
    def ok(self) -> bool:
        """Everything asked for was applied."""
        return not self.refused

    def line(self) -> str:
        """The one start-up log line."""
        if not self.enabled:
            return "realtime: off (realtime.enabled = false; --realtime turns it on)"
        applied = []
        if self.policy != "other":
            applied.append(f"SCHED_{self.policy.upper()} priority {self.priority} "
                           f"({'all threads' if self.threads == 'inherit' else 'loop thread only'})")
        applied.append(f"cpus {','.join(map(str, self.cpus)) or '-'}")
        if self.memory_locked:
            applied.append("memory locked")
        if self.gc_frozen:
            applied.append("gc frozen")
        s = "realtime: applied " + ", ".join(applied)
        if self.refused:
            s += "; REFUSED by the host: " + "; ".join(f"{what}: {why}" for what, why in self.refused)
        return s


@dataclass(frozen=True, slots=True)
class Host:
    """The operating-system calls :func:`apply` uses (the real ones by default)."""

    sched_setscheduler: Callable[[int, int, os.sched_param], None] = os.sched_setscheduler
    sched_getscheduler: Callable[[int], int] = os.sched_getscheduler
    sched_getparam: Callable[[int], os.sched_param] = os.sched_getparam
    sched_setaffinity: Callable[[int, set[int]], None] = os.sched_setaffinity
    sched_getaffinity: Callable[[int], set[int]] = os.sched_getaffinity
    mlockall: Callable[[int], int] = lambda flags: _libc_mlockall(flags)
    getrlimit: Callable[[int], tuple[int, int]] = resource.getrlimit
    capabilities: Callable[[], int] = lambda: effective_capabilities()
    container: Callable[[], str] = lambda: container_kind()
    gc_freeze: Callable[[], None] = gc.freeze


def _libc_mlockall(flags: int) -> int:
    """``mlockall(flags)``: 0, or the errno."""
    libc = ctypes.CDLL(ctypes.util.find_library("c") or None, use_errno=True)
    if libc.mlockall(ctypes.c_int(flags)) == 0:
        return 0
    return ctypes.get_errno() or errno.EPERM


def effective_capabilities() -> int:
    """The effective capability mask of this process (``CapEff`` of /proc/self/status); 0
    when unknown."""
    try:
        for ln in Path("/proc/self/status").read_text().splitlines():
            if ln.startswith("CapEff:"):
                return int(ln.split()[1], 16)
    except (OSError, ValueError, IndexError):
        pass
    return 0


def container_kind() -> str:
    """``docker``, ``podman``, ``kubernetes``, ``lxc`` or ``container`` when this process
    looks like it runs in one; "" otherwise (best effort)."""
    if Path("/.dockerenv").exists():
        return "docker"
    if Path("/run/.containerenv").exists():
        return "podman"
    try:
        env = Path("/proc/1/environ").read_bytes()
        if b"container=" in env:
            return env.split(b"container=")[1].split(b"\0")[0].decode(errors="replace") or "container"
    except OSError:
        pass
    try:
        cg = Path("/proc/self/cgroup").read_text()
    except OSError:
        return ""
    for kind in ("kubepods", "docker", "lxc", "libpod"):
        if kind in cg:
            return {"kubepods": "kubernetes", "libpod": "podman"}.get(kind, kind)
    return ""


def _limit(v: int) -> str:
    return "unlimited" if v == resource.RLIM_INFINITY else str(v)


def _why_sched(host: Host, priority: int, err: OSError) -> str:
    """Why sched_setscheduler was refused, naming the limit that decides it."""
    name = errno.errorcode.get(err.errno or 0, str(err.errno))
    if err.errno != errno.EPERM:
        return f"{name} ({err.strerror or err})"
    nice = bool(host.capabilities() >> CAP_SYS_NICE & 1)
    soft, _hard = host.getrlimit(resource.RLIMIT_RTPRIO)
    allowed = soft == resource.RLIM_INFINITY or soft >= priority
    if nice or allowed:
        why = (f"EPERM although {'CAP_SYS_NICE' if nice else f'RLIMIT_RTPRIO {_limit(soft)}'} "
               "allows it: the cgroup has no real-time runtime (cpu.rt_runtime_us = 0)")
    else:
        why = f"EPERM: RLIMIT_RTPRIO {_limit(soft)} < {priority} and no CAP_SYS_NICE"
    kind = host.container()
    if kind:
        return why + f"; in a {kind} container (grant --cap-add=SYS_NICE and --ulimit rtprio=99)"
    return why + "; set LimitRTPRIO= in the systemd unit (deploy/systemd/) or run as root"


def apply(cfg: RealtimeConfig, host: Host | None = None, *, logger: logging.Logger | None = None,
          freeze_later: bool = True) -> RealtimeResult:
    """Apply ``cfg`` to the calling thread/process (see the module docstring); never raises
    for what the host refuses. Logs one line; returns what was applied. ``freeze_later``:
    ``gc.freeze`` again at the first iteration of the next asyncio loop."""
    lg = logger or log
    if not cfg.enabled:
        res = RealtimeResult(enabled=False)
        lg.info(res.line())
        return res
    h = host or Host()
    refused: list[tuple[str, str]] = []
    # affinity first: a real-time thread should not start on a CPU it is about to leave
    if cfg.cpus:
        try:
            h.sched_setaffinity(0, set(cfg.cpus))
        except OSError as e:
            name = errno.errorcode.get(e.errno or 0, str(e.errno))
            refused.append((f"cpus {','.join(map(str, cfg.cpus))}",
                            f"{name} (CPUs not in this host's or cgroup's set "
                            f"{','.join(map(str, sorted(h.sched_getaffinity(0))))})"))
    base = os.SCHED_FIFO if Policy(cfg.policy) is Policy.FIFO else os.SCHED_RR
    flags = os.SCHED_RESET_ON_FORK if Threads(cfg.threads) is Threads.MAIN else 0
    try:
        h.sched_setscheduler(0, base | flags, os.sched_param(cfg.priority))
    except OSError as e:
        refused.append((f"SCHED_{cfg.policy.upper()} priority {cfg.priority}",
                        _why_sched(h, cfg.priority, e)))
    locked = False
    if cfg.lock_memory:
        soft, _hard = h.getrlimit(resource.RLIMIT_MEMLOCK)
        if not (h.capabilities() >> CAP_IPC_LOCK & 1) and soft != resource.RLIM_INFINITY:
            refused.append(("lock_memory", f"RLIMIT_MEMLOCK {_limit(soft)} B and no CAP_IPC_LOCK "
                            "(set LimitMEMLOCK=infinity in the systemd unit)"))
        else:
            rc = h.mlockall(MCL_CURRENT | MCL_FUTURE | MCL_ONFAULT)
            if rc == errno.EINVAL:  # a kernel before 4.4: no MCL_ONFAULT
                rc = h.mlockall(MCL_CURRENT | MCL_FUTURE)
            if rc == 0:
                locked = True
            else:
                refused.append(("lock_memory", f"mlockall: {errno.errorcode.get(rc, str(rc))} "
                                f"({os.strerror(rc)})"))
    frozen = False
    if cfg.gc_freeze:
        h.gc_freeze()
        if freeze_later:
            at_loop_start(h.gc_freeze)
        frozen = True
    pol = h.sched_getscheduler(0) & ~os.SCHED_RESET_ON_FORK
    name = {os.SCHED_FIFO: "fifo", os.SCHED_RR: "rr"}.get(pol, "other")
    prio = h.sched_getparam(0).sched_priority if name != "other" else 0
    res = RealtimeResult(
        enabled=True, policy=name, priority=prio,
        threads=cfg.threads if name != "other" else "",
        cpus=tuple(sorted(h.sched_getaffinity(0))), memory_locked=locked, gc_frozen=frozen,
        refused=tuple(refused),
    )
    lg.log(logging.WARNING if refused else logging.INFO, res.line())
    return res


class _AtLoopStart(asyncio.DefaultEventLoopPolicy):
    """Event-loop policy for one loop: its first iteration calls ``actions`` in order; then
    the policy that was in place is restored."""

    def __init__(self, actions: list[Callable[[], object]], previous: asyncio.AbstractEventLoopPolicy | None) -> None:
        super().__init__()
        self.actions = actions
        self._previous = previous

    def new_event_loop(self) -> asyncio.AbstractEventLoop:
        loop = super().new_event_loop()
        for action in self.actions:
            loop.call_soon(action)
        asyncio.set_event_loop_policy(self._previous)
        return loop


def at_loop_start(action: Callable[[], object]) -> None:
    """Call ``action`` at the first iteration of the next asyncio loop created with
    ``asyncio.run`` / ``new_event_loop`` (after the shell's start-up: ``Daemon(cfg)`` and
    ``EmulatorRuntime(...)`` are built before ``asyncio.run``, their zenoh sessions opened
    in it), once; before the loop's first task runs."""
    current = asyncio.get_event_loop_policy()
    if isinstance(current, _AtLoopStart):
        current.actions.append(action)
        return
    asyncio.set_event_loop_policy(_AtLoopStart([action], current))


def pin_other_threads(cpus: tuple[int, ...], keep: int | None = None, host: Host | None = None) -> int:
    """Set the CPU affinity of every thread of this process but ``keep`` (default: the
    caller, the loop thread) to ``cpus``; returns how many were pinned. A thread that ended
    meanwhile is skipped; a CPU outside the host's set raises OSError (the caller logs it)."""
    h = host or Host()
    me = threading.get_native_id() if keep is None else keep
    n = 0
    for name in os.listdir("/proc/self/task"):
        tid = int(name)
        if tid == me:
            continue
        try:
            h.sched_setaffinity(tid, set(cpus))
        except ProcessLookupError:
            continue
        n += 1
    return n


def describe_thread(tid: int = 0) -> str:
    """``fifo:50``, ``rr:10`` or ``other`` for a thread (0: the caller)."""
    pol = os.sched_getscheduler(tid) & ~os.SCHED_RESET_ON_FORK
    name = {os.SCHED_FIFO: "fifo", os.SCHED_RR: "rr"}.get(pol, "other")
    return f"{name}:{os.sched_getparam(tid).sched_priority}" if name != "other" else name


def start(cfg: RealtimeConfig, force: bool = False, host: Host | None = None, *,
          defer: bool = True) -> RealtimeResult | None:
    """The one call of ``groundstation run`` / ``drone-emulator run`` at start-up: ``force``
    (the ``--realtime`` flag) turns ``cfg`` on. ``defer`` (the shells): applied at the first
    iteration of the shell's asyncio loop, that is after its start-up (imports, the LQR and
    Kalman designs: ~1 s of CPU that would otherwise run at SCHED_FIFO and hold a core from
    every other process, measured: a neighbouring real-time station stalled ~100 ms) and
    before its zenoh session opens (so that the zenoh threads inherit the policy); returns
    None then (the one line is logged when it is applied). Off: logged at once."""
    if force and not cfg.enabled:
        cfg = cfg.replace(enabled=True)
    if not cfg.enabled or not defer:
        return apply(cfg, host)
    at_loop_start(lambda: apply(cfg, host, freeze_later=False))
    return None

