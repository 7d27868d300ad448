"""Flight recording to MCAP, ready for Foxglove / Lichtblick (JSON messages, JSON schemas).

Files open in Foxglove and Lichtblick (``json`` message encoding, ``jsonschema`` schemas) and
in any MCAP reader; :func:`read_recording` reads them back, including files cut short by a
crash. ``docs/recording-and-natnet.md`` section 1 has the topics, schemas and time base.

Schemas: the station's topics get explicit schemas derived from the message types
(:data:`SCHEMAS`: ``/mambo/<id>/station`` from :class:`protocol.messages.StationTelemetry`
and the station's extra fields, ``/mambo/<id>/drone`` from
:class:`~protocol.messages.DroneTelemetry`, ``/mambo/<id>/mocap`` from
:class:`~protocol.messages.MocapFrame`, ``/mambo/events`` from :mod:`groundstation.events`).
Every field has exactly one JSON type (``number``, ``integer``, ``string``, ``boolean`` or
``object``), never a union with ``null``: a value that is None or NaN/inf ("unknown") is
**omitted** from the message (:func:`clean`), which is what Foxglove's JSON-schema parser
accepts (it rejects ``null`` and union types, see ``tests/recording/foxglove_jsonschema.py``).
Other topics get a schema inferred from their first message (only what Foxglove can parse).

Foxglove channels derived from the samples (:class:`FoxgloveDerivation`, ``foxglove=True``):
``/mambo/<id>/pose`` (``foxglove.PoseInFrame``, measured pose from mocap),
``/mambo/<id>/pose_ref`` (``foxglove.PoseInFrame``, the reference position with the roll and
pitch references) and ``/mambo/<id>/tf`` (``foxglove.FrameTransform`` ``world`` ->
``mambo/<id>``), with the official Foxglove JSON schemas (vendored below).

Time: ``log_time = publish_time = round(t * 1e9) + clock_offset_ns`` (Unix ns, what Foxglove
shows); ``t`` is the caller's clock in s (station ``time.monotonic()`` in the daemon, virtual
time in experiments) and ``clock_offset`` converts it to Unix time (default: ``time.time() -
time.monotonic()`` at construction). A metadata record ``mambo-gs`` written first holds the
offset, the start wall time, the monotonic origin, the host, the version and the drone ids;
:func:`read_recording` returns ``t`` on the station clock again.

Real-time use: by default :meth:`Recorder.write` only enqueues ``(topic, t, dict)`` on a
bounded queue (``queue.Queue.put_nowait``, about a microsecond); a background thread
cleans, serialises, derives the Foxglove channels, chunks, compresses and writes. A full
queue never blocks the caller: the sample is dropped and counted in ``dropped`` (and
``dropped_by_topic``). While the disk keeps up nothing is dropped.

Crash safety: MCAP readers normally rely on the summary written by ``close()``. Here the
writer finalises the current chunk at least every ``flush_interval_s`` (and whenever it
exceeds ``chunk_size`` bytes); the MCAP writer writes into memory and each flush writes the
new records to the file with one positioned write over the previous provisional end, then a
new one (:data:`PROVISIONAL_END`: DataEnd, a Footer without summary, the magic). So after a
crash (even SIGKILL of the process) the file is a valid summary-less MCAP file holding every
sample up to the last flush, which the mcap package's own readers (``make_reader``,
``SeekingReader``, ``NonSeekingReader``) read completely. :func:`read_recording` reads the
file sequentially with the mcap non-seeking ``StreamReader`` and stops quietly at a
truncated tail (only if the process dies inside a flush's write), so it recovers every
complete chunk. (Against power loss use ``fsync=True``.) Foxglove also opens such unindexed
files by reading them sequentially; ``mcap recover`` (mcap CLI) rewrites them with an index.
"""

from __future__ import annotations

import ast
import dataclasses
import inspect
import json
import math
import os
import queue
import re
import socket
import textwrap
import threading
import time
import typing
from collections import defaultdict
from collections.abc import Callable, Generator, Iterator, Mapping, Sequence
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from mcap.data_stream import RecordBuilder
from mcap.exceptions import McapError
from mcap.records import Channel, DataEnd, Footer, Message, Metadata
from mcap.stream_reader import StreamReader
from mcap.writer import MCAP0_MAGIC, CompressionType, Writer

from groundstation import events as _events
from groundstation.station import DRONE_FIELDS, STATION_FIELDS
from mambo.frames import euler_to_quat, quat_to_euler
from protocol.messages import DroneTelemetry, MocapFrame, StationTelemetry
from protocol.schema import Bool, Real, Text, UInt

__all__ = [
    "EVENTS_TOPIC",
    "FRAME_TRANSFORM_SCHEMA",
    "METADATA_NAME",
    "POSE_IN_FRAME_SCHEMA",
    "SCHEMAS",
    "WORLD_FRAME",
    "FoxgloveDerivation",
    "Recorder",
    "builtin_schema",
    "clean",
    "drone_frame",
    "drone_of",
    "drone_topics",
    "encode_json",
    "infer_schema",
    "iter_recording",
    "read_metadata",
    "read_recording",
    "schema_for",
]

_LIBRARY = "mambo-gs recording"


def _provisional_end() -> bytes:
    b = RecordBuilder()
    DataEnd(data_section_crc=0).write(b)
    Footer(summary_start=0, summary_offset_start=0, summary_crc=0).write(b)
    return bytes(b.end()) + MCAP0_MAGIC  # type: ignore[no-untyped-call]


PROVISIONAL_END = _provisional_end()
"""What ends the file after every flush (50 bytes): DataEnd (no CRC), a Footer without a
summary (``summary_start = 0``) and the closing magic. The next flush writes over it."""


class _CrashSafeFile:
    """The byte sink of the MCAP writer: bytes stay in memory until :meth:`commit`, which
    writes them with one positioned write over the previous :data:`PROVISIONAL_END` and
    appends a new one. Between commits the file is a complete, valid, summary-less MCAP
    file; ``tell()`` is the logical offset the writer puts in its indexes."""

    def __init__(self, path: Path) -> None:
        self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        self._buf = bytearray()
        self._pos = 0  # bytes of records on disk before the provisional end

    def write(self, data: bytes | bytearray | memoryview) -> int:
        self._buf += data
        return len(data)

    def tell(self) -> int:
        return self._pos + len(self._buf)

    def flush(self) -> None:
        """No-op: the writer calls it; the bytes reach the file in :meth:`commit`."""

    def fileno(self) -> int:
        return self._fd

    def commit(self, final: bool = False) -> None:
        """Write what is buffered (plus the provisional end unless ``final``, when the buffer
        holds the writer's real end: DataEnd, summary, Footer, magic)."""
        if not self._buf and not final:
            return
        data = memoryview(bytes(self._buf) if final else bytes(self._buf) + PROVISIONAL_END)
        off = self._pos
        while data:
            n = os.pwrite(self._fd, data, off)
            data = data[n:]
            off += n
        self._pos += len(self._buf)
        self._buf.clear()
        if final:
            os.ftruncate(self._fd, self._pos)

    def close(self) -> None:
        os.close(self._fd)
METADATA_NAME = "mambo-gs"
"""Name of the MCAP metadata record written at the start of every recording."""
FORMAT = "mambo-gs recording 2"
"""``format`` entry of the metadata record (2: explicit schemas, Unix log times)."""
JSON_SCHEMA_DRAFT = "https://json-schema.org/draft/2020-12/schema"

EVENTS_TOPIC = "/mambo/events"
WORLD_FRAME = "world"
"""Fixed frame of the mocap (x, y horizontal, z up: :mod:`mambo.frames`)."""
RECORDED_KINDS = ("station", "drone", "mocap")
DERIVED_KINDS = ("pose", "pose_ref", "tf")
_DRONE_TOPIC = re.compile(r"^/mambo/([A-Za-z0-9_-]{1,32})/(station|drone|mocap|pose|pose_ref|tf)$")


def drone_topics(drone: str) -> list[str]:
    """Every topic of one drone: the recorded ones, then the derived Foxglove channels."""
    return [f"/mambo/{drone}/{k}" for k in (*RECORDED_KINDS, *DERIVED_KINDS)]


def drone_of(topic: str) -> str | None:
    """The drone id of one of a drone's topics (:func:`drone_topics`), else None."""
    m = _DRONE_TOPIC.match(topic)
    return m.group(1) if m else None


def drone_frame(drone: str) -> str:
    """The drone's body frame id in the Foxglove transform tree (child of ``world``)."""
    return f"mambo/{drone}"


# ------------------------------------------------------------------------------------------
# cleaning: JSON-ready values, null/NaN omitted
# ------------------------------------------------------------------------------------------


def _clean_value(v: Any) -> Any:
    t = type(v)
    if t is str or t is bool or t is int:
        return v
    if t is float:
        return v if math.isfinite(v) else None
    if v is None:
        return None
    if isinstance(v, Mapping):
        return clean(v)
    if isinstance(v, bool):  # numpy bools are not bool; subclasses of bool cannot exist
        return bool(v)
    if isinstance(v, int):  # IntEnum, IntFlag
        return int(v)
    if isinstance(v, float):  # numpy.float64 and other float subclasses
        f = float(v)
        return f if math.isfinite(f) else None
    if isinstance(v, str):  # StrEnum
        return str(v)
    if hasattr(v, "tolist"):  # numpy scalars and arrays
        return _clean_value(v.tolist())
    if isinstance(v, (list, tuple, set, frozenset)):
        return [_clean_value(x) for x in v]  # NaN/None inside a list stay null (position matters)
    return str(v)


def clean(msg: Mapping[str, Any]) -> dict[str, Any]:
    """A JSON-ready copy of ``msg``: keys of objects whose value is None or NaN/inf are
    **omitted** (a nullable field is absent rather than null, so that every schema field has
    one concrete type), NaN/inf inside lists become null, numpy values become Python
    numbers/lists, tuples and sets lists, enums their values, anything else its ``str``."""
    out: dict[str, Any] = {}
    for k, v in msg.items():
        c = _clean_value(v)
        if c is not None:
            out[str(k)] = c
    return out


def encode_json(msg: Mapping[str, Any]) -> bytes:
    """Compact JSON of :func:`clean` ``(msg)``."""
    return json.dumps(clean(msg), allow_nan=False, separators=(",", ":")).encode()


# ------------------------------------------------------------------------------------------
# schemas derived from the message types
# ------------------------------------------------------------------------------------------


def _prop(json_type: str, description: str = "") -> dict[str, Any]:
    p: dict[str, Any] = {"type": json_type}
    if description:
        p["description"] = description
    return p


def _spec_type(spec: object) -> str | None:
    """JSON type of a wire constraint (:mod:`protocol.schema`); None for other metadata."""
    if isinstance(spec, UInt):
        return "integer"  # Foxglove: uint32 (the wire's U32)
    if isinstance(spec, Real):
        return "number"  # float64
    if isinstance(spec, Bool):
        return "boolean"
    if isinstance(spec, Text):
        return "string"
    return None


def _field_docs(cls: type) -> dict[str, str]:
    """First sentence of each field's docstring (the string after its annotation)."""
    try:
        tree = ast.parse(textwrap.dedent(inspect.getsource(cls)))
    except (OSError, TypeError, SyntaxError):
        return {}
    body = tree.body[0].body if tree.body and isinstance(tree.body[0], ast.ClassDef) else []
    out: dict[str, str] = {}
    for a, b in zip(body, body[1:], strict=False):
        if (isinstance(a, ast.AnnAssign) and isinstance(a.target, ast.Name)
                and isinstance(b, ast.Expr) and isinstance(b.value, ast.Constant)
                and isinstance(b.value.value, str)):
            text = " ".join(b.value.value.split())
            out[a.target.id] = text.split(". ")[0].rstrip(".")[:160]
    return out


def message_properties(cls: type, names: Sequence[str]) -> dict[str, dict[str, Any]]:
    """JSON-schema properties of the scalar fields ``names`` of a message dataclass, from
    their ``Annotated`` wire constraints (UInt -> integer, Real -> number, Bool -> boolean,
    Text -> string) and their docstrings (description)."""
    hints = typing.get_type_hints(cls, include_extras=True)
    docs = _field_docs(cls)
    out: dict[str, dict[str, Any]] = {}
    for n in names:
        found = [t for t in (_spec_type(m) for m in getattr(hints[n], "__metadata__", ())) if t]
        if len(found) != 1:
            raise TypeError(f"{cls.__name__}.{n}: no scalar wire constraint")
        out[n] = _prop(found[0], docs.get(n, ""))
    return out


STATION_EXTRA: dict[str, dict[str, Any]] = {
    "mocap": _prop("string", "mocap staleness tier (groundstation.mocap_filter.MocapTier)"),
    "mocap_age_ms": _prop("number", "age of the newest mocap frame (ms)"),
    "mocap_rate": _prop("number", "mocap frame rate (Hz)"),
    "rejected": _prop("integer", "mocap frames rejected by the filter"),
    "flags": _prop("integer", "command flags sent (protocol.vocab.CommandFlags)"),
    "sent": _prop("boolean", "a command was sent this tick"),
    "e_ix": _prop("number", "outer-loop integrator x (m s)"),
    "e_iy": _prop("number", "outer-loop integrator y (m s)"),
    "sat": _prop("boolean", "an attitude reference is saturated"),
    "fsp": _prop("boolean", "the filtered Smith predictor is on"),
    "drone_mode": _prop("string", "the drone's reported mode"),
}
"""The ``extra`` entries of the station's telemetry (built by
:meth:`groundstation.station.DroneStation.tick`)."""

DRONE_EXTRA: dict[str, dict[str, Any]] = {
    "armed": _prop("boolean"),
    "failsafe": _prop("string", "why commands are not applied (none, level, land)"),
    "crashed": _prop("boolean"),
    "crash_time": _prop("number", "drone clock at the crash (s)"),
    "crash_reason": _prop("string"),
    "b_est": _prop("number", "estimated roll-rate gyro bias (rad/s)"),
    "temperature": _prop("number", "(deg C)"),
    "baro": _prop("number", "barometric altitude (m)"),
    "z_us": _prop("number", "ultrasound altitude (m)"),
    "filter": _prop("string", "altitude filter variant"),
    "spikes_rejected": _prop("integer"),
    "setpoint": _prop("string", "setpoint status (protocol.vocab.SetpointStatus)"),
    "zdot_est": _prop("number", "estimated vertical speed (m/s)"),
    "u_coll": _prop("number", "collective thrust (N)"),
    "saturated": _prop("integer", "saturated inner-loop commands"),
    "cmd_seq": _prop("integer", "seq of the command in force"),
    "cmd_t_send": _prop("number", "its send time (s, station session clock)"),
    "cmd_t_apply": _prop("number", "drone-clock time it took effect (s)"),
    "cmd_delay_ms": _prop("number", "its applied delay (ms)"),
    "behind_ms": _prop("number", "how far behind its 5 ms schedule the emulator ran since the last sample (ms)"),
    "catchup_ticks": _prop("integer", "missed 5 ms ticks run late to catch up"),
    "skipped_ticks": _prop("integer", "missed 5 ms ticks skipped (beyond the catch-up bound)"),
    "commands_in": _prop("integer", "command packets received"),
    "vx_est": _prop("number", "onboard (optical-flow aided) velocity estimate, world x (m/s)"),
    "vy_est": _prop("number", "onboard (optical-flow aided) velocity estimate, world y (m/s)"),
}
"""The ``extra`` entries of the emulator's drone telemetry
(:meth:`drone_emulator.drone.Drone.telemetry`)."""

_JB_KEYS = ("received", "applied", "recovered", "late", "lost", "held", "duplicates",
            "rejected", "jitter", "tick_error_max", "delay_ms_mean", "delay_ms_min",
            "delay_ms_max")  # fmt: skip
_CODEC_KEYS = ("accepted", "malformed", "bad_mac", "replayed")
_LINK_KEYS = ("sent", "delivered", "duplicated", "reordered", "corrupted", "bytes_sent",
              "queue_peak", "drop_loss", "drop_queue")  # fmt: skip
DRONE_LINK_KEYS: tuple[str, ...] = (
    *(f"jb_{k}" for k in _JB_KEYS), *(f"codec_{k}" for k in _CODEC_KEYS), "rejected",
    *(f"link_{k}" for k in _LINK_KEYS),
)
"""Keys of ``DroneTelemetry.link`` sent by the emulator: jitter buffer (``jb_``), command
codec (``codec_``), rejected packets, emulated link model (``link_``). All numbers."""


def _object(title: str, properties: Mapping[str, dict[str, Any]], description: str = "") -> dict[str, Any]:
    s: dict[str, Any] = {"$schema": JSON_SCHEMA_DRAFT, "title": title}
    if description:
        s["description"] = description
    s["type"] = "object"
    s["properties"] = dict(properties)
    return s


def _station_schema() -> dict[str, Any]:
    props = {"drone": _prop("string", "drone id"), "source": _prop("string", '"station"')}
    props.update(message_properties(StationTelemetry, STATION_FIELDS))
    for k, v in STATION_EXTRA.items():
        props.setdefault(k, v)
    return _object("mambo.StationSample", props,
                   "Station tick of one drone (groundstation.station.station_line); "
                   "unknown values are omitted")


def _drone_schema() -> dict[str, Any]:
    props = {"drone": _prop("string", "drone id"), "source": _prop("string", '"drone"')}
    props.update(message_properties(DroneTelemetry, DRONE_FIELDS))
    props["link"] = {"type": "object", "description": "jitter-buffer / link statistics",
                     "properties": {k: _prop("number") for k in DRONE_LINK_KEYS}}
    for k, v in DRONE_EXTRA.items():
        props.setdefault(k, v)
    return _object("mambo.DroneSample", props,
                   "Drone telemetry as received (groundstation.station.drone_line); unknown "
                   "values are omitted")


def _mocap_schema() -> dict[str, Any]:
    names = [f.name for f in dataclasses.fields(MocapFrame)]
    return _object("mambo.MocapSample", message_properties(MocapFrame, names),
                   "Mocap frame as received (protocol.messages.MocapFrame; quaternion w, x, "
                   "y, z, R_WB)")


_PY_JSON = {str: "string", bool: "boolean", int: "integer", float: "number"}


def _events_schema() -> dict[str, Any]:
    props: dict[str, dict[str, Any]] = {"event": _prop("string", "event name (groundstation.events.event_name)")}
    for cls in typing.get_args(_events.Event):
        hints = typing.get_type_hints(cls)
        for f in dataclasses.fields(cls):
            if f.name in ("t", "traceback"):  # not recorded (groundstation.events.event_fields)
                continue
            jt = _PY_JSON[hints[f.name]]
            have = props.setdefault(f.name, _prop(jt))
            if have["type"] != jt:
                raise TypeError(f"event field {f.name!r} is {have['type']} and {jt}")
    return _object("mambo.Event", props,
                   "Typed event of the station core (groundstation.events); the fields of "
                   "every event type, each present on the events that have it")


# Official Foxglove JSON schemas, verbatim (MIT licence):
#   foxglove/schemas, schemas/jsonschema/PoseInFrame.json (commit 1660613958c2)
#   foxglove/schemas, schemas/jsonschema/FrameTransform.json (commit ad820c517cf4)
POSE_IN_FRAME_JSON = """{
  "title": "foxglove.PoseInFrame",
  "description": "A timestamped pose for an object or reference frame in 3D space",
  "$comment": "Generated by https://github.com/foxglove/schemas",
  "type": "object",
  "properties": {
    "timestamp": {
      "type": "object",
      "title": "time",
      "properties": {
        "sec": {
          "type": "integer",
          "minimum": 0
        },
        "nsec": {
          "type": "integer",
          "minimum": 0,
          "maximum": 999999999
        }
      },
      "description": "Timestamp of pose"
    },
    "frame_id": {
      "type": "string",
      "description": "Frame of reference for pose position and orientation"
    },
    "pose": {
      "title": "foxglove.Pose",
      "description": "Pose in 3D space",
      "type": "object",
      "properties": {
        "position": {
          "title": "foxglove.Vector3",
          "description": "Point denoting position in 3D space",
          "type": "object",
          "properties": {
            "x": {
              "type": "number",
              "description": "x coordinate length"
            },
            "y": {
              "type": "number",
              "description": "y coordinate length"
            },
            "z": {
              "type": "number",
              "description": "z coordinate length"
            }
          }
        },
        "orientation": {
          "title": "foxglove.Quaternion",
          "description": "Quaternion denoting orientation in 3D space",
          "type": "object",
          "properties": {
            "x": {
              "type": "number",
              "description": "x value"
            },
            "y": {
              "type": "number",
              "description": "y value"
            },
            "z": {
              "type": "number",
              "description": "z value"
            },
            "w": {
              "type": "number",
              "description": "w value"
            }
          }
        }
      }
    }
  }
}
"""

FRAME_TRANSFORM_JSON = """{
  "title": "foxglove.FrameTransform",
  "description": "A transform between two reference frames in 3D space",
  "$comment": "Generated by https://github.com/foxglove/schemas",
  "type": "object",
  "properties": {
    "timestamp": {
      "type": "object",
      "title": "time",
      "properties": {
        "sec": {
          "type": "integer",
          "minimum": 0
        },
        "nsec": {
          "type": "integer",
          "minimum": 0,
          "maximum": 999999999
        }
      },
      "description": "Timestamp of transform"
    },
    "parent_frame_id": {
      "type": "string",
      "description": "Name of the parent frame"
    },
    "child_frame_id": {
      "type": "string",
      "description": "Name of the child frame"
    },
    "translation": {
      "title": "foxglove.Vector3",
      "description": "Translation component of the transform",
      "type": "object",
      "properties": {
        "x": {
          "type": "number",
          "description": "x coordinate length"
        },
        "y": {
          "type": "number",
          "description": "y coordinate length"
        },
        "z": {
          "type": "number",
          "description": "z coordinate length"
        }
      }
    },
    "rotation": {
      "title": "foxglove.Quaternion",
      "description": "Rotation component of the transform",
      "type": "object",
      "properties": {
        "x": {
          "type": "number",
          "description": "x value"
        },
        "y": {
          "type": "number",
          "description": "y value"
        },
        "z": {
          "type": "number",
          "description": "z value"
        },
        "w": {
          "type": "number",
          "description": "w value"
        }
      }
    }
  }
}
"""

POSE_IN_FRAME_SCHEMA: dict[str, Any] = json.loads(POSE_IN_FRAME_JSON)
FRAME_TRANSFORM_SCHEMA: dict[str, Any] = json.loads(FRAME_TRANSFORM_JSON)

SCHEMAS: dict[str, dict[str, Any]] = {
    "station": _station_schema(),
    "drone": _drone_schema(),
    "mocap": _mocap_schema(),
    "events": _events_schema(),
    "pose": POSE_IN_FRAME_SCHEMA,
    "pose_ref": POSE_IN_FRAME_SCHEMA,
    "tf": FRAME_TRANSFORM_SCHEMA,
}
"""The schema of each kind of topic (``/mambo/<id>/<kind>``, ``events`` = ``/mambo/events``).
The schema name in the MCAP file / WebSocket advertisement is the schema's ``title``
(``mambo.StationSample``, ``foxglove.PoseInFrame``, ...): Foxglove's 3D panel recognises
poses and transforms by that name."""


def builtin_schema(topic: str) -> dict[str, Any] | None:
    """The schema of one of the station's topics, or None for another topic."""
    if topic == EVENTS_TOPIC:
        return SCHEMAS["events"]
    m = _DRONE_TOPIC.match(topic)
    return SCHEMAS[m.group(2)] if m else None


def _infer(v: Any) -> dict[str, Any] | None:
    """Schema of a cleaned value, None when Foxglove could not parse one (nested arrays,
    empty or all-null lists): such a field is left out of the schema."""
    if isinstance(v, bool):
        return {"type": "boolean"}
    if isinstance(v, (int, float)):
        return {"type": "number"}  # ints too: Foxglove reads "integer" as uint32
    if isinstance(v, str):
        return {"type": "string"}
    if isinstance(v, Mapping):
        props = {}
        for k, x in v.items():
            s = _infer(x)
            if s is not None:
                props[str(k)] = s
        return {"type": "object", "properties": props}
    if isinstance(v, list):
        first = next((x for x in v if x is not None), None)
        item = _infer(first) if first is not None else None
        if item is None or item["type"] == "array":
            return None
        return {"type": "array", "items": item}
    return None


def infer_schema(topic: str, msg: Mapping[str, Any]) -> dict[str, Any]:
    """JSON schema (draft 2020-12, ``title`` = topic) of :func:`clean` ``(msg)``: numbers
    (ints too) are ``number``; fields that are null in ``msg`` are not in it (pass an explicit
    schema for topics whose first message lacks fields)."""
    s = _infer(clean(msg))
    assert s is not None
    return {"$schema": JSON_SCHEMA_DRAFT, "title": topic, **s}


def schema_for(
    topic: str, msg: Mapping[str, Any], given: Mapping[str, dict[str, Any]] | None = None
) -> tuple[str, dict[str, Any]]:
    """``(schema name, schema)`` of a topic: ``given[topic]``, else the built-in schema of
    the station's topics, else inferred from ``msg`` (its first message). The name is the
    schema's ``title``, else the topic."""
    s = (given or {}).get(topic) or builtin_schema(topic) or infer_schema(topic, msg)
    title = s.get("title")
    return (title if isinstance(title, str) and title else topic), s


# ------------------------------------------------------------------------------------------
# Foxglove pose and transform channels
# ------------------------------------------------------------------------------------------


def _stamp(ns: int) -> dict[str, int]:
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def _num(d: Mapping[str, Any], *keys: str) -> tuple[float, ...] | None:
    out = []
    for k in keys:
        v = d.get(k)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            return None
        out.append(float(v))
    return tuple(out)


class FoxgloveDerivation:
    """Derives the Foxglove channels of a drone from its cleaned samples.

    * ``/mambo/<id>/mocap`` -> ``/mambo/<id>/pose`` (``foxglove.PoseInFrame`` in ``world``:
      the measured position and attitude) and ``/mambo/<id>/tf`` (``foxglove.FrameTransform``
      ``world`` -> ``mambo/<id>``), for frames with a finite position and quaternion;
    * ``/mambo/<id>/station`` -> ``/mambo/<id>/pose_ref`` (``foxglove.PoseInFrame``: position
      ``(x_ref, y_ref, z_ref)``, attitude from the roll/pitch references ``phi_r``,
      ``theta_r`` (0 when not commanding) and the last measured yaw), when the reference
      position is known.

    Timestamps are the sample's log time (Unix ns). Keeps the last measured yaw per drone.
    """

    def __init__(self) -> None:
        self._yaw: dict[str, float] = {}

    def derive(self, topic: str, ns: int, msg: Mapping[str, Any]) -> list[tuple[str, dict[str, Any]]]:
        m = _DRONE_TOPIC.match(topic)
        if m is None:
            return []
        drone, kind = m.group(1), m.group(2)
        if kind == "mocap":
            p = _num(msg, "x", "y", "z")
            q = _num(msg, "qw", "qx", "qy", "qz")
            if p is None or q is None:
                return []
            self._yaw[drone] = quat_to_euler(*q)[2]
            stamp = _stamp(ns)
            position = {"x": p[0], "y": p[1], "z": p[2]}
            orientation = {"x": q[1], "y": q[2], "z": q[3], "w": q[0]}
            return [
                (f"/mambo/{drone}/pose", {"timestamp": stamp, "frame_id": WORLD_FRAME,
                                          "pose": {"position": position, "orientation": orientation}}),
                (f"/mambo/{drone}/tf", {"timestamp": stamp, "parent_frame_id": WORLD_FRAME,
                                        "child_frame_id": drone_frame(drone),
                                        "translation": position, "rotation": orientation}),
            ]
        if kind == "station":
            p = _num(msg, "x_ref", "y_ref", "z_ref")
            if p is None:
                return []
            att = _num(msg, "phi_r", "theta_r") or (0.0, 0.0)
            w, x, y, z = euler_to_quat(att[0], att[1], self._yaw.get(drone, 0.0))
            return [(f"/mambo/{drone}/pose_ref", {
                "timestamp": _stamp(ns), "frame_id": WORLD_FRAME,
                "pose": {"position": {"x": p[0], "y": p[1], "z": p[2]},
                         "orientation": {"x": x, "y": y, "z": z, "w": w}},
            })]
        return []


# ------------------------------------------------------------------------------------------
# time base and metadata
# ------------------------------------------------------------------------------------------


def _version() -> str:
    try:
        from importlib.metadata import PackageNotFoundError, version

        try:
            return version("mambo-gs")
        except PackageNotFoundError:
            return "unknown"
    except ImportError:  # pragma: no cover
        return "unknown"


def time_base(clock_offset: float | None, origin: float | None) -> tuple[int, float]:
    """``(clock_offset_ns, origin)``: the offset station clock -> Unix time (default: the
    monotonic clock's, ``time.time() - time.monotonic()`` now) and the station-clock time of
    the start (default: now on that clock)."""
    if clock_offset is None:
        wall, mono = time.time(), time.monotonic()
        clock_offset = wall - mono
        if origin is None:
            origin = mono
    elif origin is None:
        origin = time.time() - clock_offset
    return round(float(clock_offset) * 1e9), float(origin)


def session_metadata(
    offset_ns: int, origin: float, drones: Sequence[str], extra: Mapping[str, Any] | None = None
) -> dict[str, str]:
    """The ``mambo-gs`` metadata record (every value a string, as MCAP requires)."""
    start_ns = round(origin * 1e9) + offset_ns
    d = {
        "format": FORMAT,
        "time_base": "log_time = publish_time = round(t * 1e9) + clock_offset_ns (Unix ns); "
                     "t = station clock (s), also each message's t field where it has one",
        "clock_offset_ns": str(offset_ns),
        "clock_offset_s": repr(offset_ns / 1e9),
        "monotonic_origin_s": repr(origin),
        "start_unix_ns": str(start_ns),
        "start_wall_time": datetime.fromtimestamp(start_ns / 1e9, UTC).isoformat(timespec="milliseconds"),
        "host": socket.gethostname(),
        "pid": str(os.getpid()),
        "version": _version(),
        "drones": ",".join(str(x) for x in drones),
        "topics": "/mambo/<id>/station, /mambo/<id>/drone, /mambo/<id>/mocap, /mambo/<id>/pose, "
                  "/mambo/<id>/pose_ref, /mambo/<id>/tf, /mambo/events",
    }
    for k, v in (extra or {}).items():
        d[str(k)] = str(v)
    return d


# ------------------------------------------------------------------------------------------
# the recorder
# ------------------------------------------------------------------------------------------


class Recorder:
    """MCAP recorder; see the module docstring.

    ``write(topic, t, msg)`` records ``msg`` (a JSON-able dict; shallow-copied) at time ``t``
    (s, station clock). The schema of a topic is ``schemas[topic]`` if given, else the
    built-in schema of the station's topics (:data:`SCHEMAS`), else inferred from the topic's
    first message.

    ``clock_offset`` (s): Unix time minus station clock; default ``time.time() -
    time.monotonic()`` (the daemon's clock). ``origin``: the station-clock time of the start
    (default: now). ``drones``: the drone ids (metadata). ``metadata``: more entries for the
    ``mambo-gs`` metadata record. ``foxglove``: also write the derived pose and transform
    channels (:class:`FoxgloveDerivation`).

    Counters: ``counts`` (messages handed to the MCAP writer, per topic, derived channels
    included), ``dropped``/``dropped_by_topic`` (queue full or writer failed), ``rejected``
    (bad ``t`` or unserialisable message), ``messages_flushed`` (messages covered by the last
    completed flush), ``flushes``, ``queue_high_water``, ``write_errors`` / ``error``, and
    ``fields_not_in_schema`` (top-level fields written that the topic's schema lacks).
    """

    def __init__(
        self,
        path: str | Path,
        *,
        chunk_size: int = 256 * 1024,
        flush_interval_s: float = 1.0,
        background: bool = True,
        queue_size: int = 100_000,
        compression: str = "zstd",
        fsync: bool = False,
        schemas: Mapping[str, dict[str, Any]] | None = None,
        metadata: Mapping[str, Any] | None = None,
        clock: Callable[[], float] = time.monotonic,
        clock_offset: float | None = None,
        origin: float | None = None,
        drones: Sequence[str] = (),
        foxglove: bool = True,
    ) -> None:
        if flush_interval_s <= 0:
            raise ValueError("flush_interval_s must be > 0")
        self.path = Path(path)
        self.flush_interval_s = float(flush_interval_s)
        self.background = bool(background)
        self.fsync = bool(fsync)
        self._clock = clock
        self._schemas_given = dict(schemas or {})
        comp = {
            "zstd": CompressionType.ZSTD,
            "lz4": CompressionType.LZ4,
            "none": CompressionType.NONE,
        }
        if compression not in comp:
            raise ValueError(f"compression must be one of {sorted(comp)}")
        self.clock_offset_ns, self.origin = time_base(clock_offset, origin)
        self.metadata = session_metadata(self.clock_offset_ns, self.origin, drones, metadata)
        self._file = _CrashSafeFile(self.path)
        self._writer = Writer(typing.cast(typing.IO[Any], self._file), chunk_size=int(chunk_size),
                              compression=comp[compression])
        self._writer.start(profile="", library=_LIBRARY)
        self._writer.add_metadata(METADATA_NAME, self.metadata)
        self._file.commit()  # a valid (empty) MCAP file from the start
        self._derive = FoxgloveDerivation() if foxglove else None
        self._channels: dict[str, int] = {}
        self._props: dict[str, frozenset[str]] = {}
        self._seq: dict[str, int] = defaultdict(int)
        self.counts: dict[str, int] = defaultdict(int)
        self.dropped = 0
        self.dropped_by_topic: dict[str, int] = defaultdict(int)
        self.rejected = 0
        self.written = 0
        self.messages_flushed = 0
        self.flushes = 0
        self.queue_high_water = 0
        self.write_errors = 0
        self.fields_not_in_schema: dict[str, set[str]] = defaultdict(set)
        self.error: BaseException | None = None
        self._closed = False
        self._lock = threading.Lock()  # guards the MCAP writer
        self._last_flush = self._clock()
        self._queue: queue.Queue[Any] | None = None
        self._thread: threading.Thread | None = None
        if self.background:
            self._queue = queue.Queue(maxsize=int(queue_size))
            self._thread = threading.Thread(target=self._run, name="mcap-recorder", daemon=True)
            self._thread.start()

    # ------------------------------------------------------------------ API
    def write(self, topic: str, t: float, msg: Mapping[str, Any]) -> None:
        """Record one message. Never raises for bad data and, in background mode, never blocks."""
        if self._closed:
            self.dropped += 1
            self.dropped_by_topic[topic] += 1
            return
        try:
            tf = float(t)
        except (TypeError, ValueError):
            tf = math.nan
        if not math.isfinite(tf) or tf < 0 or tf * 1e9 + self.clock_offset_ns < 0:
            self.rejected += 1
            return
        try:
            item = (str(topic), tf, dict(msg))
        except (TypeError, ValueError):
            self.rejected += 1
            return
        if self._queue is None:
            self._write_now(*item)
            if self._clock() - self._last_flush >= self.flush_interval_s:
                self._flush_now()
            return
        try:
            self._queue.put_nowait(item)
        except queue.Full:
            self.dropped += 1
            self.dropped_by_topic[topic] += 1
            return
        n = self._queue.qsize()
        if n > self.queue_high_water:
            self.queue_high_water = n

    def flush(self, timeout: float | None = 10.0) -> bool:
        """Finish the current chunk and push it to the OS (waits for the writer thread to drain
        what was queued before the call). Returns False on timeout."""
        if self._closed:
            return True
        if self._queue is None:
            self._flush_now()
            return True
        done = threading.Event()
        try:
            self._queue.put(("__flush__", done), timeout=timeout)
        except queue.Full:
            return False
        return done.wait(timeout)

    def close(self) -> None:
        """Drain the queue, write the MCAP summary and close the file (idempotent)."""
        if self._closed:
            return
        self._closed = True  # later writes are counted as dropped
        if self._thread is not None and self._queue is not None:
            while self._thread.is_alive():
                try:
                    self._queue.put(("__close__", None), timeout=0.1)
                    break
                except queue.Full:
                    continue
            self._thread.join()
            self._thread = None
        with self._lock:
            try:
                self._writer.finish()  # type: ignore[no-untyped-call]
                self._file.commit(final=True)
                if self.fsync:
                    os.fsync(self._file.fileno())
                self.messages_flushed = self.written
            except Exception as e:  # disk trouble at close: keep what is there
                self.write_errors += 1
                self.error = e
            finally:
                self._file.close()

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def stats(self) -> dict[str, Any]:
        return {
            "path": str(self.path),
            "written": self.written,
            "counts": dict(self.counts),
            "dropped": self.dropped,
            "dropped_by_topic": dict(self.dropped_by_topic),
            "rejected": self.rejected,
            "messages_flushed": self.messages_flushed,
            "flushes": self.flushes,
            "queue_depth": self._queue.qsize() if self._queue is not None else 0,
            "queue_high_water": self.queue_high_water,
            "write_errors": self.write_errors,
            "clock_offset_ns": self.clock_offset_ns,
            # copied first: the writer thread may add topics meanwhile
            "fields_not_in_schema": {k: sorted(v) for k, v in dict(self.fields_not_in_schema).items()},
        }

    # ------------------------------------------------------------------ internals
    def _channel(self, topic: str, msg: Mapping[str, Any]) -> int:
        ch = self._channels.get(topic)
        if ch is None:
            name, schema = schema_for(topic, msg, self._schemas_given)
            sid = self._writer.register_schema(
                name=name, encoding="jsonschema", data=json.dumps(schema).encode()
            )
            ch = self._writer.register_channel(topic=topic, message_encoding="json", schema_id=sid)
            self._channels[topic] = ch
            props = schema.get("properties")
            self._props[topic] = frozenset(props) if isinstance(props, Mapping) else frozenset()
        return ch

    def _write_now(self, topic: str, t: float, msg: dict[str, Any]) -> None:
        if self.error is not None:
            self.dropped += 1
            self.dropped_by_topic[topic] += 1
            return
        try:
            data = clean(msg)
            ns = round(t * 1e9) + self.clock_offset_ns
            self._add(topic, ns, data)
            if self._derive is not None:
                for topic2, data2 in self._derive.derive(topic, ns, data):
                    self._add(topic2, ns, data2)
        except (TypeError, ValueError, RecursionError):  # unserialisable message
            self.rejected += 1
        except OSError as e:
            self.write_errors += 1
            self.error = e
            self.dropped += 1
            self.dropped_by_topic[topic] += 1

    def _add(self, topic: str, ns: int, data: dict[str, Any]) -> None:
        raw = json.dumps(data, allow_nan=False, separators=(",", ":")).encode()
        with self._lock:
            ch = self._channel(topic, data)
            seq = self._seq[topic]
            self._writer.add_message(
                channel_id=ch, log_time=ns, data=raw, publish_time=ns, sequence=seq
            )
        self._seq[topic] = seq + 1
        self.counts[topic] += 1
        self.written += 1
        unknown = data.keys() - self._props[topic]
        if unknown:
            self.fields_not_in_schema[topic].update(unknown)

    def _flush_now(self) -> None:
        try:
            with self._lock:
                n = self.written
                self._writer.flush()  # type: ignore[no-untyped-call]  # finalises the chunk
                self._file.commit()
                if self.fsync:
                    os.fsync(self._file.fileno())
            self.messages_flushed = n
            self.flushes += 1
        except OSError as e:
            self.write_errors += 1
            self.error = e
        self._last_flush = self._clock()

    def _run(self) -> None:
        q = self._queue
        assert q is not None
        while True:
            wait = self._last_flush + self.flush_interval_s - self._clock()
            if wait <= 0:
                self._flush_now()
                continue
            try:
                item = q.get(timeout=wait)
            except queue.Empty:
                continue
            topic = item[0]
            try:
                if topic == "__flush__":
                    self._flush_now()
                    item[1].set()
                elif topic == "__close__":
                    return
                else:
                    self._write_now(*item)
            except Exception as e:  # never let the writer thread die silently
                self.write_errors += 1
                self.error = e


# ---------------------------------------------------------------------- reading
def _records(path: str | Path, strict: bool) -> Generator[object, None, None]:
    with open(path, "rb") as f:
        reader = StreamReader(f, validate_crcs=True, record_size_limit=1 << 30)
        it = reader.records
        while True:
            try:
                rec = next(it)
            except StopIteration:
                return
            except Exception:
                # truncated or corrupt tail: EndOfFile / short read / bad CRC / zstd error
                if strict:
                    raise
                return
            yield rec


def read_metadata(path: str | Path, name: str = METADATA_NAME) -> dict[str, str] | None:
    """The metadata record ``name`` of a recording (written at its start), or None."""
    recs = _records(path, strict=False)
    try:
        for rec in recs:
            if isinstance(rec, Metadata) and rec.name == name:
                return dict(rec.metadata)
            if isinstance(rec, Message):  # ours is written before any message
                return None
        return None
    finally:
        recs.close()


def iter_recording(
    path: str | Path, *, strict: bool = False, unix_time: bool = False
) -> Iterator[tuple[str, float, dict[str, Any]]]:
    """Yield ``(topic, t, dict)`` in file order from a recording, complete or truncated.

    Reads sequentially (mcap ``StreamReader``, no summary needed); a truncated or corrupt
    tail ends the iteration quietly unless ``strict``. ``t`` is the station clock, ``(log_time
    - clock_offset_ns) / 1e9`` with the offset of the ``mambo-gs`` metadata record (0 for
    files without one); ``unix_time=True`` gives ``log_time / 1e9`` instead.
    """
    channels: dict[int, Channel] = {}
    offset = 0
    for rec in _records(path, strict):
        if isinstance(rec, Metadata) and rec.name == METADATA_NAME and not unix_time:
            try:
                offset = int(rec.metadata.get("clock_offset_ns", "0"))
            except ValueError:
                offset = 0
        elif isinstance(rec, Channel):
            channels[rec.id] = rec
        elif isinstance(rec, Message):
            ch = channels.get(rec.channel_id)
            if ch is None:
                if strict:
                    raise McapError(f"message on unknown channel {rec.channel_id}")
                continue
            try:
                obj = json.loads(rec.data)
            except ValueError:
                if strict:
                    raise
                continue
            yield ch.topic, (rec.log_time - offset) / 1e9, obj


def read_recording(
    path: str | Path, *, strict: bool = False, unix_time: bool = False
) -> list[tuple[str, float, dict[str, Any]]]:
    """All messages of a recording as ``[(topic, t, dict), ...]`` in file order (see
    :func:`iter_recording`); recovers every complete chunk of a file truncated by a crash."""
    return list(iter_recording(path, strict=strict, unix_time=unix_time))
