"""Live view for Foxglove: a Foxglove WebSocket server publishing the recording's channels.

:class:`FoxgloveLive` starts the server of the ``foxglove-sdk`` package
(``foxglove.start_server``, in its own :class:`foxglove.Context`) and publishes what the
daemon records, with the same topics, JSON schemas and derived channels as the MCAP file
(:mod:`groundstation.recording`): ``/mambo/<id>/station``, ``/drone``, ``/mocap``,
``/pose``, ``/pose_ref``, ``/tf`` and ``/mambo/events``. Connect Foxglove with *Open
connection* -> *Foxglove WebSocket* -> ``ws://<station host>:<port>`` and load the layout
``deploy/foxglove/mambo-gs.json``.

The WebSocket subprotocol of foxglove-sdk (0.30) is ``foxglove.sdk.v1`` (the
``foxglove.websocket.v1`` protocol under a new name; a client offering only the old name is
refused with HTTP 400): current Foxglove and Lichtblick releases offer both names.

:meth:`FoxgloveLive.write` never raises and never blocks: nothing is serialised for a topic
no client subscribes to; otherwise the message is cleaned and serialised in the caller's
thread (tens of microseconds) and handed to the SDK, which queues it per client (the oldest
message is dropped for a slow client, ``message_backlog_size``). Times are converted to Unix
ns with ``clock_offset`` as in the recording.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from typing import Any

import foxglove

from groundstation.recording import (
    EVENTS_TOPIC,
    FoxgloveDerivation,
    clean,
    drone_of,
    drone_topics,
    schema_for,
    time_base,
)

__all__ = ["FoxgloveLive"]


class FoxgloveLive:
    """A Foxglove WebSocket server for the station's samples.

    Parameters
    ----------
    port : int
        TCP port (0: any free port; the bound one is :attr:`port`).
    host : str
        Address to bind: ``127.0.0.1`` (default, this machine only) or ``0.0.0.0`` for the
        lab network. Nothing authenticates viewers: bind to a trusted network only.
    drones : sequence of str
        Drone ids whose channels are advertised at start (a drone seen later gets its
        channels on its first sample).
    clock_offset, origin : float, optional
        Station clock -> Unix time, as :class:`groundstation.recording.Recorder`.
    derive : bool
        Publish the pose / reference pose / transform channels.
    name : str
        Server name shown by Foxglove.
    message_backlog_size : int, optional
        Messages buffered per client before the oldest is dropped (SDK default 1024).
    """

    def __init__(
        self,
        port: int = 8765,
        *,
        host: str = "127.0.0.1",
        drones: Sequence[str] = (),
        clock_offset: float | None = None,
        origin: float | None = None,
        derive: bool = True,
        name: str = "mambo-gs",
        schemas: Mapping[str, dict[str, Any]] | None = None,
        message_backlog_size: int | None = None,
    ) -> None:
        self.clock_offset_ns, self.origin = time_base(clock_offset, origin)
        self._schemas = dict(schemas or {})
        self._ctx = foxglove.Context()
        self._server = foxglove.start_server(
            name=name, host=host, port=int(port), context=self._ctx,
            message_backlog_size=message_backlog_size,
        )
        self.port: int = self._server.port
        self.host = host
        self._derive = FoxgloveDerivation() if derive else None
        self._channels: dict[str, foxglove.Channel] = {}
        self._drones: set[str] = set()
        self._closed = False
        self.published = 0
        """Messages handed to the server (derived ones included)."""
        self.unsubscribed = 0
        """Samples skipped because no client subscribed to them (or their derived channels)."""
        self.rejected = 0
        """Samples with a bad time or unserialisable content."""
        self.errors = 0
        """Exceptions from the SDK (counted, never raised)."""
        for d in drones:
            self._add_drone(str(d))
        self._channel(EVENTS_TOPIC, {})

    # -- API ---------------------------------------------------------------------------------

    def write(self, topic: str, t: float, data: Mapping[str, Any]) -> None:
        """Publish one sample (``t``: station clock, s). Never raises, never blocks."""
        if self._closed:
            return
        try:
            tf = float(t)
            ns = round(tf * 1e9) + self.clock_offset_ns
            if not math.isfinite(tf) or ns < 0:
                raise ValueError(t)
        except (TypeError, ValueError, OverflowError):
            self.rejected += 1
            return
        try:
            topic = str(topic)
            drone = drone_of(topic)
            if drone is not None and drone not in self._drones:
                self._add_drone(drone)
            ch = self._channels.get(topic)
            derive = self._derive if drone is not None and topic.endswith(("/mocap", "/station")) else None
            if ch is not None and not ch.has_sinks() and not (
                drone is not None and derive is not None and self._any_sink(drone)
            ):
                self.unsubscribed += 1
                return
            msg = clean(data)
            self._log(topic, ns, msg)
            if derive is not None:
                for topic2, msg2 in derive.derive(topic, ns, msg):
                    self._log(topic2, ns, msg2)
        except (TypeError, ValueError, RecursionError):
            self.rejected += 1
        except Exception:  # noqa: BLE001 - the SDK must never stop the station's loop
            self.errors += 1

    def close(self) -> None:
        """Stop the server (idempotent)."""
        if self._closed:
            return
        self._closed = True
        for ch in self._channels.values():
            try:
                ch.close()
            except Exception:  # noqa: BLE001
                self.errors += 1
        try:
            self._server.stop()
        except Exception:  # noqa: BLE001
            self.errors += 1

    def __enter__(self) -> FoxgloveLive:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def stats(self) -> dict[str, Any]:
        return {
            "port": self.port,
            "channels": len(self._channels),
            "published": self.published,
            "unsubscribed": self.unsubscribed,
            "rejected": self.rejected,
            "errors": self.errors,
        }

    @property
    def topics(self) -> list[str]:
        """Advertised topics."""
        return list(self._channels)

    def has_subscribers(self, topic: str) -> bool:
        ch = self._channels.get(topic)
        return ch is not None and ch.has_sinks()

    # -- internals ---------------------------------------------------------------------------

    def _add_drone(self, drone: str) -> None:
        self._drones.add(drone)
        for topic in drone_topics(drone):
            self._channel(topic, {})

    def _any_sink(self, drone: str) -> bool:
        return any(self.has_subscribers(t) for t in drone_topics(drone))

    def _channel(self, topic: str, msg: Mapping[str, Any]) -> foxglove.Channel:
        ch = self._channels.get(topic)
        if ch is None:
            name, schema = schema_for(topic, msg, self._schemas)
            ch = foxglove.Channel(
                topic,
                schema=foxglove.Schema(name=name, encoding="jsonschema", data=json.dumps(schema).encode()),
                message_encoding="json",
                context=self._ctx,
            )
            self._channels[topic] = ch
        return ch

    def _log(self, topic: str, ns: int, msg: dict[str, Any]) -> None:
        ch = self._channel(topic, msg)
        if not ch.has_sinks():
            return
        ch.log(json.dumps(msg, allow_nan=False, separators=(",", ":")).encode(), log_time=ns)
        self.published += 1
