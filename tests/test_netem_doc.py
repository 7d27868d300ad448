"""deploy/netem.md: every ``tc`` / ``ip`` command of the page parses, run in a fresh network
namespace on a veth device. Where the kernel lacks ``sch_netem`` (or ``sch_prio``) the tc
tool still parses all options before the kernel refuses the qdisc kind, so a syntax error
(an unknown keyword such as ``packetoverhead``) fails either way."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
from pathlib import Path

import pytest

DOC = Path(__file__).resolve().parents[1] / "deploy" / "netem.md"
NS = "mgs-netem-doc"
KERNEL_SIDE = ("Specified qdisc kind is unknown", "Failed to find specified qdisc", "Parent Qdisc doesn't exists",
               "Cannot delete qdisc with handle of zero", "We have an error talking to the kernel",
               "Cannot find specified qdisc", "Invalid handle", "Qdisc not found")
SYNTAX = ("What is", "Usage:", "Illegal", "Unknown filter", "garbage", "Option", "Error: argument")

pytestmark = pytest.mark.skipif(os.geteuid() != 0 or shutil.which("tc") is None,
                                reason="needs root and iproute2 (tc, ip netns)")


def commands() -> list[str]:
    text = DOC.read_text(encoding="utf-8")
    out = []
    for block in re.findall(r"```sh\n(.*?)```", text, re.S):
        for line in block.replace("\\\n", " ").splitlines():
            line = line.strip()
            if line.startswith("sudo "):
                line = line[5:]
            if line.startswith(("tc ", "ip ")) and " -s " not in line:
                out.append(line.replace("$IF", "mgsdoc0"))
    return out


def test_the_page_has_the_commands_users_need():
    cmds = commands()
    assert len(cmds) >= 20
    joined = "\n".join(cmds)
    assert "packetoverhead" not in joined
    assert "dport 7447" in joined and "sport 7448" in joined and "dport 7448" in joined  # TCP and UDP, both ways


def test_every_command_parses():
    subprocess.run(["ip", "netns", "del", NS], capture_output=True)
    subprocess.run(["ip", "netns", "add", NS], check=True)
    try:
        ex = ["ip", "netns", "exec", NS]
        subprocess.run([*ex, "ip", "link", "add", "mgsdoc0", "type", "veth", "peer", "name", "mgsdoc1"], check=True)
        subprocess.run([*ex, "ip", "link", "set", "mgsdoc0", "up"], check=True)
        bad = []
        for c in commands():
            r = subprocess.run([*ex, *c.split()], capture_output=True, text=True, timeout=20)
            err = (r.stderr + r.stdout).strip()
            if any(s in err for s in SYNTAX) or (r.returncode != 0 and not any(k in err for k in KERNEL_SIDE)):
                bad.append(f"{c}\n    -> rc {r.returncode}: {err[:300]}")
        assert not bad, "\n".join(bad)
    finally:
        subprocess.run(["ip", "netns", "del", NS], capture_output=True)
