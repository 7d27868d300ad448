"""Run OptiTrack's NatNet SDK Python client (``natnetsdk`` = the SDK's ``NatNetClient.py``,
unmodified) against a NatNet server and print what it received as one JSON object.

    python tests/natnet/official_client.py --server-ip 127.0.0.1 --local-ip 127.0.0.1
        --command-port P [--data-port D] [--multicast GROUP] [--frames N] [--timeout S]

Uses only the client's public API: its setters/attributes, ``rigid_body_listener`` (called
per rigid body with ``(id, (x, y, z), (qx, qy, qz, qw))``) and ``new_frame_listener``
(called after the bodies of each frame with a dict holding ``frame_number`` etc.). The
client prints a line per frame; that goes to /dev/null, the JSON to the real stdout. Exits
with ``os._exit`` (the client's shutdown can block on its unicast data socket).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import threading
from typing import Any


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--server-ip", default="127.0.0.1")
    p.add_argument("--local-ip", default="127.0.0.1")
    p.add_argument("--command-port", type=int, required=True)
    p.add_argument("--data-port", type=int, default=1511)
    p.add_argument("--multicast", default=None, metavar="GROUP")
    p.add_argument("--frames", type=int, default=120)
    p.add_argument("--timeout", type=float, default=20.0)
    a = p.parse_args()
    out = os.fdopen(os.dup(1), "w")
    sys.stdout = open(os.devnull, "w")  # noqa: SIM115 - the client's per-frame prints

    from natnetsdk.NatNetClient import NatNetClient

    c = NatNetClient()
    c.set_server_address(a.server_ip)
    c.set_client_address(a.local_ip)
    c.set_use_multicast(a.multicast is not None)
    if a.multicast is not None:
        c.multicast_address = a.multicast
    c.command_port = a.command_port
    c.data_port = a.data_port
    c.set_print_level(0)

    frames: list[dict[str, Any]] = []
    pending: list[list[Any]] = []
    done = threading.Event()
    known = threading.Event()
    skipped: list[int] = []

    def on_body(rb_id: int, pos: tuple[float, ...], rot: tuple[float, ...]) -> None:
        pending.append([rb_id, list(pos), list(rot)])

    def on_frame(d: dict[str, Any]) -> None:
        # A multicast frame can arrive before the client has the SERVERINFO reply; the
        # client then parses it as NatNet "0.0" (garbage). Keep frames from the second one
        # parsed after the client knew the version (the first may straddle the reply).
        if c.get_major() == 0 or not known.is_set():
            if c.get_major() != 0:
                known.set()
            skipped.append(d["frame_number"])
            pending.clear()
            return
        frames.append(
            {
                "frame": d["frame_number"],
                "bodies": list(pending),
                "rigid_body_count": d["rigid_body_count"],
                "timestamp": d["timestamp"],
            }
        )
        pending.clear()
        if len(frames) >= a.frames:
            done.set()

    c.rigid_body_listener = on_body
    c.new_frame_listener = on_frame
    ok = c.run()
    done.wait(a.timeout)
    got = list(frames)
    result = {
        "run": ok,
        "frames": got,
        "skipped": skipped,
        "connected": c.connected(),
        "application": c.get_application_name(),
        "server_version": list(c.get_server_version()),
        "natnet_version": list(c.get_nat_net_version_server()),
        "stream_version": list(c.get_nat_net_requested_version()),
        "command_thread_alive": bool(c.command_thread and c.command_thread.is_alive()),
        "data_thread_alive": bool(c.data_thread and c.data_thread.is_alive()),
        "command_socket": list(c.command_socket.getsockname()) if c.command_socket else None,
    }
    out.write(json.dumps(result) + "\n")
    out.flush()
    os._exit(0)


if __name__ == "__main__":
    main()
