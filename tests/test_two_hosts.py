"""Two hosts for real: the station and the emulator in two network namespaces joined by a
veth pair, the station's command datagrams through the project's lossy relay (10 % random
loss, 40 +- 15 ms jitter, 5 % reordering; the kernel here has no sch_netem), hovering;
deploy/two_hosts.py does the work. Needs root (ip netns): CI runs as root."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(os.geteuid() != 0 or shutil.which("ip") is None,
                       reason="needs root and iproute2 (ip netns) for two network namespaces"),
]


def test_commands_survive_loss_jitter_and_reordering_between_two_namespaces():
    r = subprocess.run([sys.executable, str(ROOT / "deploy" / "two_hosts.py"), "--only", "udp-relay-random",
                        "--hover", "15", "--json"], capture_output=True, text=True, timeout=400)
    assert r.returncode == 0, r.stderr[-3000:]
    (row,) = [json.loads(x) for x in r.stdout.splitlines() if x.startswith("{")]
    print(f"\n{row}")
    assert "error" not in row, row
    assert row["command_path"].startswith("udp 10.211.0.2:")  # through the relay, across the veth
    assert row["redundancy"] >= 2  # chosen from the measured 10 % loss
    assert row["missing_pct"] <= 1.0  # the goal: <= 1 % of commands missing at their deadline
    assert row["recovered"] > 0  # redundancy did the work
    assert row["modes"] == ["flight"] and row["hover_rms_mm"] < 20.0
