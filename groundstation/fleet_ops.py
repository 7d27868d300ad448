"""Operator requests about the whole fleet (``Op.FORMATION``, ``Op.FLEET_STATUS``), answered
by the daemon for the drone whose queryable received them (issue 14; in progress)."""

from __future__ import annotations

from typing import TYPE_CHECKING

from protocol.messages import OperatorReply, OperatorRequest

if TYPE_CHECKING:
    from groundstation.daemon import Daemon
    from groundstation.node import StationNode


def apply_fleet_op(daemon: Daemon, node: StationNode, now: float, req: OperatorRequest) -> OperatorReply:
    """Answer a fleet request (not built yet: refused, naming the op)."""
    return OperatorReply(False, f"{req.op} is not supported by this ground station yet",
                         {"by": "groundstation", "code": "unsupported"})
