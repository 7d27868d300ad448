"""Session fixtures of the emulator tests (the expensive hover runs are shared)."""

from __future__ import annotations

import pytest
from emulator_sim import FIGURES, HoverResult, hover_run


def pytest_terminal_summary(terminalreporter):
    if FIGURES:
        terminalreporter.section("drone emulator figures")
        for line in FIGURES:
            terminalreporter.write_line(line.strip())


@pytest.fixture(scope="session")
def hover_default() -> HoverResult:
    return hover_run("flow-aided")


@pytest.fixture(scope="session")
def hover_held() -> HoverResult:
    return hover_run("flow-aided", hold=True)


@pytest.fixture(scope="session")
def hover_paper() -> HoverResult:
    return hover_run("paper")


@pytest.fixture(scope="session", autouse=True)
def compiled_kernels() -> None:
    """The numba kernels compiled (or loaded from the cache) in this process before any
    test, so that an emulator subprocess started by a test loads them from the cache instead
    of compiling them itself (~10 s in a fresh checkout) inside the test's time bounds."""
    from drone_emulator import kernels

    kernels.warm_up()
