"""Real-time scheduling at start-up (:mod:`mambo.rt`): the ``[realtime]`` section of both
configs, the refusal paths reported in one line (a fake host, and a real child process whose
CAP_SYS_NICE / CAP_IPC_LOCK were dropped from its bounding set), and a real
``sched_setscheduler`` in a child process when this runs as root (threads created afterwards
inherit the policy, or do not with ``threads = "main"``)."""

from __future__ import annotations

import ctypes
import errno
import json
import logging
import os
import resource
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from drone_emulator.config import EmulatorConfig
from drone_emulator.config import defaults as emulator_defaults
from groundstation.config import StationConfig, load
from mambo.errors import ConfigError
from mambo.rt import CAP_IPC_LOCK, CAP_SYS_NICE, Host, RealtimeConfig, RealtimeResult, apply, start

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(autouse=True)
def _restore_loop_policy() -> Iterator[None]:
    """apply() with gc_freeze installs a one-shot event-loop policy: never leak it."""
    import asyncio

    before = asyncio.get_event_loop_policy()
    yield
    asyncio.set_event_loop_policy(before)


CALLS: list[tuple[str, object]] = []
"""The calls of the last :func:`_host`."""


def _host(**kw: object) -> Host:
    """A host that grants everything unless told otherwise; records the calls in CALLS."""
    CALLS.clear()
    calls = CALLS
    state = {"policy": os.SCHED_OTHER, "prio": 0, "cpus": {0, 1}}

    def setsched(pid: int, policy: int, param: os.sched_param) -> None:
        calls.append(("sched", (policy, param.sched_priority)))
        state["policy"], state["prio"] = policy, param.sched_priority

    def setaff(pid: int, cpus: set[int]) -> None:
        calls.append(("affinity", cpus))
        state["cpus"] = set(cpus)

    base: dict[str, object] = dict(
        sched_setscheduler=setsched,
        sched_getscheduler=lambda pid: state["policy"],
        sched_getparam=lambda pid: os.sched_param(state["prio"]),  # type: ignore[arg-type]
        sched_setaffinity=setaff,
        sched_getaffinity=lambda pid: set(state["cpus"]),  # type: ignore[call-overload]
        mlockall=lambda flags: calls.append(("mlockall", flags)) or 0,  # type: ignore[func-returns-value]
        getrlimit=lambda r: (0, 0) if r == resource.RLIMIT_RTPRIO else (8 << 20, 8 << 20),
        capabilities=lambda: (1 << CAP_SYS_NICE) | (1 << CAP_IPC_LOCK),
        container=lambda: "",
        gc_freeze=lambda: calls.append(("gc_freeze", None)),  # type: ignore[func-returns-value]
    )
    base.update(kw)
    return Host(**base)  # type: ignore[arg-type]


# -- config ------------------------------------------------------------------------------------


def test_defaults_off_in_both_configs_and_files() -> None:
    for rt in (StationConfig().realtime, load(None).realtime, EmulatorConfig().realtime,
               emulator_defaults().realtime,
               StationConfig.from_toml(ROOT / "deploy" / "groundstation.toml").realtime,
               EmulatorConfig.from_toml(ROOT / "deploy" / "emulator.toml").realtime):
        assert rt == RealtimeConfig()
        assert rt.enabled is False


def test_config_parsing(tmp_path: Path) -> None:
    p = tmp_path / "gs.toml"
    p.write_text('[realtime]\nenabled = true\npolicy = "rr"\npriority = 20\ncpus = [1]\n'
                 'threads = "main"\nlock_memory = false\n')
    rt = StationConfig.from_toml(p).realtime
    assert (rt.enabled, rt.policy, rt.priority, rt.cpus, rt.threads, rt.lock_memory) == (
        True, "rr", 20, (1,), "main", False)
    e = tmp_path / "em.toml"
    e.write_text("[realtime]\nenabled = true\ncpus = 0\n")
    assert EmulatorConfig.from_toml(e).realtime.cpus == (0,)
    with pytest.raises(ConfigError, match=r"^realtime\.priority: 0 is out of range: expected a real-time priority in \[1, 99\]$"):
        StationConfig.from_dict({"realtime": {"priority": 0}})
    with pytest.raises(ConfigError, match=r"^realtime\.polcy: unknown key \(did you mean policy\?\)"):
        EmulatorConfig.from_dict({"realtime": {"polcy": "fifo"}})


# -- apply, on a fake host ----------------------------------------------------------------------


def test_off_does_nothing_and_says_so(caplog: pytest.LogCaptureFixture) -> None:
    h = _host()
    with caplog.at_level(logging.INFO, logger="mambo.rt"):
        res = apply(RealtimeConfig(), h)
    assert res == RealtimeResult(enabled=False)
    assert CALLS == []
    assert [r.getMessage() for r in caplog.records] == [
        "realtime: off (realtime.enabled = false; --realtime turns it on)"]


def test_force_flag_turns_it_on() -> None:
    res = start(RealtimeConfig(), True, _host(), defer=False)
    assert res is not None and res.enabled and res.policy == "fifo" and res.priority == 50 and res.ok


def test_start_defers_to_the_first_loop_iteration(caplog: pytest.LogCaptureFixture) -> None:
    """The shells' start(): nothing applied (no log line) until the asyncio loop's first
    iteration, then everything, before the shell's coroutine runs; off is logged at once."""
    import asyncio

    assert start(RealtimeConfig(), False, _host()) == RealtimeResult(enabled=False)
    with caplog.at_level(logging.INFO, logger="mambo.rt"):
        assert start(RealtimeConfig(), True, _host()) is None
        assert CALLS == [] and caplog.records == []

        async def shell() -> list[tuple[str, object]]:
            return list(CALLS)

        seen = asyncio.run(shell())
    assert ("sched", (os.SCHED_FIFO, 50)) in seen and ("gc_freeze", None) in seen
    assert [c for c in seen if c[0] == "gc_freeze"] == [("gc_freeze", None)]  # once, not deferred again
    (rec,) = caplog.records
    assert rec.getMessage().startswith("realtime: applied SCHED_FIFO priority 50")


def test_everything_granted(caplog: pytest.LogCaptureFixture) -> None:
    h = _host()
    with caplog.at_level(logging.INFO, logger="mambo.rt"):
        res = apply(RealtimeConfig(enabled=True, policy="rr", priority=30, cpus=(1,), threads="main"), h)
    assert res.ok and (res.policy, res.priority, res.threads) == ("rr", 30, "main")
    calls = CALLS
    assert ("affinity", {1}) in calls
    assert ("sched", (os.SCHED_RR | os.SCHED_RESET_ON_FORK, 30)) in calls
    assert ("mlockall", 1 | 2 | 4) in calls and ("gc_freeze", None) in calls
    assert res.cpus == (1,) and res.memory_locked and res.gc_frozen and res.refused == ()
    (rec,) = caplog.records
    assert rec.levelno == logging.INFO and rec.getMessage().startswith("realtime: applied ")


def test_refusals_named_one_line_never_raise(caplog: pytest.LogCaptureFixture) -> None:
    def eperm(*a: object) -> None:
        raise PermissionError(errno.EPERM, "Operation not permitted")

    def einval(*a: object) -> None:
        raise OSError(errno.EINVAL, "Invalid argument")

    h = _host(sched_setscheduler=eperm, sched_setaffinity=einval, capabilities=lambda: 0,
              container=lambda: "docker")
    with caplog.at_level(logging.INFO, logger="mambo.rt"):
        res = apply(RealtimeConfig(enabled=True, cpus=(7,)), h)
    assert not res.ok and res.policy == "other" and not res.memory_locked
    why = dict(res.refused)
    assert why["SCHED_FIFO priority 50"].startswith("EPERM: RLIMIT_RTPRIO 0 < 50 and no CAP_SYS_NICE; in a docker container")
    assert why["cpus 7"].startswith("EINVAL (CPUs not in this host's or cgroup's set 0,1)")
    assert why["lock_memory"] == ("RLIMIT_MEMLOCK 8388608 B and no CAP_IPC_LOCK "
                                  "(set LimitMEMLOCK=infinity in the systemd unit)")
    (rec,) = caplog.records
    line = rec.getMessage()
    assert rec.levelno == logging.WARNING and "\n" not in line
    assert "REFUSED by the host: " in line and "no CAP_SYS_NICE" in line and "RLIMIT_MEMLOCK" in line


def test_eperm_with_the_capability_blames_the_cgroup() -> None:
    def eperm(*a: object) -> None:
        raise PermissionError(errno.EPERM, "Operation not permitted")

    res = apply(RealtimeConfig(enabled=True, lock_memory=False), _host(sched_setscheduler=eperm))
    (what, why), = res.refused
    assert "cgroup has no real-time runtime" in why and "LimitRTPRIO" in why


def test_mlockall_without_onfault_falls_back() -> None:
    seen: list[int] = []

    def ml(flags: int) -> int:
        seen.append(flags)
        return errno.EINVAL if flags & 4 else 0

    res = apply(RealtimeConfig(enabled=True), _host(mlockall=ml))
    assert seen == [7, 3] and res.memory_locked and res.ok


# -- real processes -----------------------------------------------------------------------------

CHILD = """
import json, threading
from mambo.rt import RealtimeConfig, apply, describe_thread
r = apply(RealtimeConfig(enabled=True, priority=10, threads={threads!r}, lock_memory={lock}))
out = {{}}
t = threading.Thread(target=lambda: out.update(thread=describe_thread()))
t.start(); t.join()
print(json.dumps({{"ok": r.ok, "policy": r.policy, "priority": r.priority, "main": describe_thread(),
                  "thread": out["thread"], "locked": r.memory_locked, "refused": r.refused,
                  "line": r.line()}}))
"""


def _child(threads: str, lock: bool, preexec: object = None) -> dict[str, object]:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    r = subprocess.run([sys.executable, "-c", CHILD.format(threads=threads, lock=lock)], env=env,
                       capture_output=True, text=True, timeout=30, preexec_fn=preexec)  # type: ignore[arg-type]
    assert r.returncode == 0, r.stderr
    return dict(json.loads(r.stdout))


def _can_rt() -> bool:
    """This process may use SCHED_FIFO (root, CAP_SYS_NICE or RLIMIT_RTPRIO), checked in a child."""
    r = subprocess.run([sys.executable, "-c", "import os; os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(10))"],
                       capture_output=True, timeout=30)
    return r.returncode == 0


def test_real_sched_fifo_and_thread_inheritance() -> None:
    if not _can_rt():  # a laptop without privileges: the real refusal, named
        r = _child("inherit", False)
        assert not r["ok"] and r["main"] == "other" and "EPERM" in str(r["line"])
        return
    inherit = _child("inherit", True)
    assert inherit["ok"] and inherit["policy"] == "fifo" and inherit["priority"] == 10
    assert inherit["main"] == "fifo:10" and inherit["thread"] == "fifo:10" and inherit["locked"]
    main = _child("main", False)
    assert main["ok"] and main["main"] == "fifo:10" and main["thread"] == "other"


def _drop_caps() -> None:
    """In the child before exec: no CAP_SYS_NICE / CAP_IPC_LOCK (PR_CAPBSET_DROP: root's
    capabilities after exec come from the bounding set; without CAP_SETPCAP there are none to
    drop), RLIMIT_RTPRIO 0, RLIMIT_MEMLOCK 1 MiB."""
    libc = ctypes.CDLL(None, use_errno=True)
    for cap in (CAP_IPC_LOCK, CAP_SYS_NICE):
        libc.prctl(24, cap, 0, 0, 0)
    resource.setrlimit(resource.RLIMIT_RTPRIO, (0, 0))
    resource.setrlimit(resource.RLIMIT_MEMLOCK, (1 << 20, 1 << 20))


DEFERRED = """
import asyncio, json, threading
from mambo.rt import RealtimeConfig, describe_thread, start
start(RealtimeConfig(priority=10, lock_memory=False), True)
before = describe_thread()
async def shell():
    out = {}
    t = threading.Thread(target=lambda: out.update(thread=describe_thread()))
    t.start(); t.join()
    return {"before": before, "main": describe_thread(), "thread": out["thread"]}
print(json.dumps(asyncio.run(shell())))
"""


def test_real_deferred_start_then_threads_inherit() -> None:
    """As the shells run it: start-up at SCHED_OTHER, real time from the loop's first
    iteration, a thread created then (the zenoh session opens in the loop) inherits it."""
    r = subprocess.run([sys.executable, "-c", DEFERRED], env={**os.environ, "PYTHONPATH": str(ROOT)},
                       capture_output=True, text=True, timeout=30)
    assert r.returncode == 0, r.stderr
    got = json.loads(r.stdout)
    if not _can_rt():
        assert got == {"before": "other", "main": "other", "thread": "other"}
        return
    assert got == {"before": "other", "main": "fifo:10", "thread": "fifo:10"}


def test_real_refusal_without_capabilities() -> None:
    r = _child("inherit", True, _drop_caps)
    assert not r["ok"] and r["policy"] == "other" and r["main"] == "other" and not r["locked"]
    line = str(r["line"])
    assert "SCHED_FIFO priority 10: EPERM: RLIMIT_RTPRIO 0 < 10 and no CAP_SYS_NICE" in line
    assert "lock_memory: RLIMIT_MEMLOCK 1048576 B and no CAP_IPC_LOCK" in line


def test_systemd_units_grant_what_realtime_needs() -> None:
    """Both units run with --realtime and grant it without root: LimitRTPRIO at least the
    default priority, LimitMEMLOCK=infinity (mlockall)."""
    for unit in ("mambo-groundstation@.service", "mambo-emulator@.service"):
        text = (ROOT / "deploy" / "systemd" / unit).read_text()
        keys = dict(ln.split("=", 1) for ln in text.splitlines() if "=" in ln and not ln.startswith("#"))
        assert keys["ExecStart"].endswith(" --realtime"), unit
        assert int(keys["LimitRTPRIO"]) >= RealtimeConfig().priority, unit
        assert keys["LimitMEMLOCK"] == "infinity", unit
        assert "CPUSchedulingPolicy" not in keys, unit  # one place decides: the config's [realtime]


def test_gc_freeze_again_when_the_loop_starts() -> None:
    """gc.freeze at the call and at the first iteration of the next asyncio loop (after the
    shell built its objects); the policy removes itself."""
    import asyncio

    frozen: list[str] = []
    before = asyncio.get_event_loop_policy()
    res = apply(RealtimeConfig(enabled=True), _host(gc_freeze=lambda: frozen.append("x")))
    assert res.gc_frozen and frozen == ["x"]

    async def main() -> int:
        await asyncio.sleep(0)
        return len(frozen)

    assert asyncio.run(main()) == 2  # frozen before the shell's first await returned
    assert asyncio.run(main()) == 2  # once only
    assert type(asyncio.get_event_loop_policy()) is type(before)


def test_pin_other_threads_pins_all_but_the_caller() -> None:
    import threading

    from mambo.rt import pin_other_threads

    calls: list[tuple[int, set[int]]] = []
    host = _host(sched_setaffinity=lambda tid, cpus: calls.append((tid, set(cpus))))
    stop = threading.Event()
    t = threading.Thread(target=stop.wait)
    t.start()
    try:
        n = pin_other_threads((0,), host=host)
    finally:
        stop.set()
        t.join()
    me = threading.get_native_id()
    assert n == len(calls) >= 1 and all(c == {0} for _tid, c in calls)
    assert me not in [tid for tid, _ in calls] and t.native_id in [tid for tid, _ in calls]


def test_station_pins_its_zenoh_threads_to_io_cpus(tmp_path: Path) -> None:
    """``realtime.io_cpus``: a real ``groundstation run`` pins the threads its zenoh session
    started; its loop thread keeps the process's CPUs."""
    import signal

    from protocol.zenoh_transport import free_tcp_port

    cpus = sorted(os.sched_getaffinity(0))
    io = cpus[-1]
    root = Path(__file__).resolve().parents[1]
    cfg = tmp_path / "gs.toml"
    cfg.write_text(f"[station]\nstatus_every = 0.0\n[realtime]\nio_cpus = [{io}]\n[drones.1]\nkey = \"{'ab' * 32}\"\n")
    env = dict(os.environ, MAMBO_KEY_DIR=str(tmp_path / "keys"),
               PYTHONPATH=str(root) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    log = tmp_path / "gs.log"
    with open(log, "w") as f:
        p = subprocess.Popen([sys.executable, "-m", "groundstation.cli", "run", "--config", str(cfg),
                              "--listen", f"tcp/127.0.0.1:{free_tcp_port()}"],
                             env=env, cwd=root, stdout=f, stderr=subprocess.STDOUT)
    try:
        t_end = time.monotonic() + 60
        while "io_cpus" not in log.read_text():
            assert p.poll() is None and time.monotonic() < t_end, log.read_text()
            time.sleep(0.2)

        def allowed(tid: str) -> str:
            for line in Path(f"/proc/{p.pid}/task/{tid}/status").read_text().splitlines():
                if line.startswith("Cpus_allowed_list:"):
                    return line.split(":", 1)[1].strip()
            return ""

        t_end = time.monotonic() + 15  # threads started later are pinned by a pass 1 s later
        while True:
            others = {allowed(t) for t in os.listdir(f"/proc/{p.pid}/task") if int(t) != p.pid}
            if others == {str(io)} or time.monotonic() > t_end:
                break
            time.sleep(0.5)
        assert others == {str(io)}, (others, log.read_text())
        if len(cpus) > 1:
            assert allowed(str(p.pid)) != str(io)  # the loop thread keeps every CPU
        assert "io_cpus_refused" not in log.read_text()
    finally:
        p.send_signal(signal.SIGTERM)
        try:
            p.wait(20)
        except subprocess.TimeoutExpired:
            p.kill()
