"""Run many command lines as ``python -m MODULE ARGV...`` would, each in a process of its own,
without paying a fresh interpreter and the third-party imports for each (tests/test_cli_errors.py).

``python tests/cli_fork_server.py JOBS.json RESULTS.json``: JOBS is a list of
``{"module", "argv", "out", "err"}``. The server imports the heavy third-party packages the
command lines use (numpy, scipy, control, numba, pydantic, zenoh: never a module of the project),
then forks one child per job, at most ``MAMBO_CLI_FORKS`` (2) at a time. Each child points its
file descriptors 0, 1, 2 at /dev/null, ``out`` and ``err`` (the real descriptors: whatever
the command or a library writes reaches the files, as it would reach a terminal), sets
``sys.argv`` and ``sys.path[0]`` as ``-m`` does and runs the module as ``__main__`` with
``runpy._run_module_as_main`` (the function behind ``python -m``) at the top level of this
script: an exception or ``SystemExit`` ends the child exactly as it ends ``python -m``
(traceback, exit code, interpreter shutdown). Every module of the project is imported in the
child, fresh. RESULTS gets one ``{"rc", "seconds"}`` per job: the exit code (negative: killed by
that signal; a job running longer than ``MAMBO_CLI_TIMEOUT`` seconds, 120, is killed) and the
wall time. The server's own stdout and
stderr stay empty (the caller checks: nothing printed while importing).
"""

from __future__ import annotations

import gc
import json
import os
import signal
import sys
import time

PREIMPORT = ("asyncio", "concurrent.futures", "multiprocessing", "tomllib", "numpy", "scipy.linalg",
             "scipy.signal", "scipy.stats", "control", "numba", "pydantic", "pydantic.main",
             "pydantic.fields", "pydantic.types", "pydantic.json_schema", "pydantic.dataclasses",
             "pydantic.functional_validators", "zenoh", "msgpack")
PROJECT = ("mambo", "protocol", "groundstation", "drone_emulator", "experiments", "bench", "deploy")


def _serve(jobs: list[dict[str, object]], width: int, timeout: float
           ) -> tuple[list[dict[str, float | int | None]], dict[str, object] | None]:
    """Fork the jobs; in the parent return (one {"rc", "seconds"} per job, None), in a child
    ([], its job)."""
    codes: list[int | None] = [None] * len(jobs)
    seconds: list[float | None] = [None] * len(jobs)
    running: dict[int, tuple[int, float]] = {}  # pid -> (job index, started)
    todo = list(range(len(jobs)))
    while todo or running:
        while todo and len(running) < width:
            i = todo.pop(0)
            sys.stdout.flush()
            sys.stderr.flush()
            pid = os.fork()
            if pid == 0:
                return [], jobs[i]
            running[pid] = (i, time.monotonic())
        pid, status = os.waitpid(-1, os.WNOHANG)
        if pid == 0:
            now = time.monotonic()
            for p, (_i, t0) in running.items():
                if now - t0 > timeout:
                    os.kill(p, signal.SIGKILL)
            time.sleep(0.005)
            continue
        i, t0 = running.pop(pid)
        codes[i] = os.waitstatus_to_exitcode(status)
        seconds[i] = round(time.monotonic() - t0, 3)
    return [{"rc": c, "seconds": t} for c, t in zip(codes, seconds, strict=True)], None


def _child(job: dict[str, object]) -> None:
    """Become ``python -m MODULE ARGV...`` with the job's descriptors (returns into it)."""
    for fd, path, flags in ((0, os.devnull, os.O_RDONLY), (1, job["out"], os.O_WRONLY | os.O_CREAT | os.O_TRUNC),
                            (2, job["err"], os.O_WRONLY | os.O_CREAT | os.O_TRUNC)):
        new = os.open(str(path), flags, 0o600)
        os.dup2(new, fd)
        os.close(new)
    signal.signal(signal.SIGINT, signal.default_int_handler)
    sys.argv = [str(job["module"]), *[str(a) for a in job["argv"]]]  # type: ignore[attr-defined]
    sys.path.insert(0, os.getcwd())  # -m puts the working directory first


def main() -> None:
    jobs_path, results_path = sys.argv[1], sys.argv[2]
    with open(jobs_path, encoding="utf-8") as f:
        jobs = json.load(f)
    sys.path.pop(0)  # this script's directory: not on the path of a real `python -m`
    import importlib

    for name in PREIMPORT:
        importlib.import_module(name)
    gc.freeze()  # the children's collections skip (and do not copy) the server's objects
    leaked = sorted(m for m in sys.modules if m.split(".")[0] in PROJECT)
    if leaked:
        raise SystemExit(f"cli_fork_server: project modules imported before the fork: {leaked}")
    results, job = _serve(jobs, int(os.environ.get("MAMBO_CLI_FORKS", "2")),
                        float(os.environ.get("MAMBO_CLI_TIMEOUT", "120")))
    if job is None:
        with open(results_path, "w", encoding="utf-8") as f:
            json.dump(results, f)
        return
    _child(job)
    import builtins
    import runpy

    main_globals = sys.modules["__main__"].__dict__  # the module runs in it, as with -m: empty it
    main_globals.clear()
    main_globals["__builtins__"] = builtins
    runpy._run_module_as_main(str(job["module"]))  # type: ignore[attr-defined]


if __name__ == "__main__":
    main()
