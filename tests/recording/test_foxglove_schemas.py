"""Recordings open in Foxglove / Lichtblick: every schema passes Foxglove's own JSON-schema
parser (ported in ``foxglove_jsonschema.py`` from foxglove/studio
``packages/mcap-support/src/parseJsonSchema.ts`` and ``parseChannel.ts``), every message
matches its schema, the pose/transform channels carry the official Foxglove schemas, log
times are Unix time and the metadata record describes the session.

The recording is a real one: the real daemon (:class:`groundstation.daemon.Daemon`) flies the
emulated drone in virtual time (:func:`experiments.vdaemon.fly_daemon`) with recording on,
from idle (unknown position, no references: the fields that broke inferred schemas) through
take-off, a scenario and landing.
"""

from __future__ import annotations

import json
import math
from collections import defaultdict
from pathlib import Path
from typing import Any

import pytest
from flight_fixture import DRONE, channels_of
from foxglove_jsonschema import (
    FoxgloveSchemaError,
    check_message,
    parse_channel,
    parse_json_schema,
)
from mcap.reader import make_reader

from groundstation.recording import (
    DRONE_LINK_KEYS,
    FRAME_TRANSFORM_JSON,
    POSE_IN_FRAME_JSON,
    SCHEMAS,
    infer_schema,
    read_metadata,
    read_recording,
)
from groundstation.station import station_line
from protocol.jitter_buffer import JitterStats
from protocol.link import LinkStats
from protocol.messages import StationTelemetry
from protocol.wire import CodecStats

TOPICS = {
    f"/mambo/{DRONE}/station": "mambo.StationSample",
    f"/mambo/{DRONE}/drone": "mambo.DroneSample",
    f"/mambo/{DRONE}/mocap": "mambo.MocapSample",
    f"/mambo/{DRONE}/pose": "foxglove.PoseInFrame",
    f"/mambo/{DRONE}/pose_ref": "foxglove.PoseInFrame",
    f"/mambo/{DRONE}/tf": "foxglove.FrameTransform",
    "/mambo/events": "mambo.Event",
}




# ------------------------------------------------------------------------------------------
# the port rejects what Foxglove rejects
# ------------------------------------------------------------------------------------------


def _root(**props: Any) -> dict[str, Any]:
    return {"type": "object", "properties": props}


@pytest.mark.parametrize(("schema", "error"), [
    (_root(x={}), "Unsupported type undefined for x"),  # what inferring from a null gave
    (_root(x={"type": ["number", "null"]}), 'Unsupported type ["number","null"] for x'),
    (_root(x={"type": "null"}), 'Unsupported type "null" for x'),
    (_root(a={"type": "object", "properties": {"b": {"type": "array", "items": {}}}}),
     "Unsupported type undefined for array item a.b"),
    (_root(a={"type": "array"}), "Cannot read properties of undefined (reading 'type')"),
    (_root(a={"type": "array", "items": {"type": "array", "items": {"type": "number"}}}),
     'Unsupported type "array" for array item a'),
    (_root(a={"type": "object"}), "Cannot convert undefined or null to object"),
    ({"type": "array", "items": {"type": "number"}}, 'Expected "type": "object" for schema T, got "array"'),
    (_root(m={"oneOf": [{"const": "a"}, {"const": "b"}]}), "oneOf alternatives must have number values"),
    (_root(s={"type": "string", "contentEncoding": "hex"}), 'Unsupported contentEncoding "hex" in s'),
])
def test_port_rejects_what_foxglove_rejects(schema: dict[str, Any], error: str) -> None:
    with pytest.raises(FoxgloveSchemaError) as e:
        parse_json_schema(schema, "T")
    assert error in str(e.value)


def test_port_accepts_the_official_schemas_and_names_nested_types() -> None:
    dt = parse_json_schema(json.loads(POSE_IN_FRAME_JSON), "foxglove.PoseInFrame")
    assert set(dt) == {"foxglove.PoseInFrame", "foxglove.PoseInFrame.timestamp", "foxglove.PoseInFrame.pose",
                       "foxglove.PoseInFrame.pose.position", "foxglove.PoseInFrame.pose.orientation"}
    assert {"name": "sec", "type": "uint32"} in dt["foxglove.PoseInFrame.timestamp"]
    lb = parse_json_schema(json.loads(POSE_IN_FRAME_JSON), "P", integer="float64")  # Lichtblick
    assert {"name": "sec", "type": "float64"} in lb["P.timestamp"]
    assert parse_channel("json", "x", "jsonschema", b"") == ("x", {})  # schemaless JSON
    with pytest.raises(FoxgloveSchemaError, match="expected jsonschema"):
        parse_channel("json", "x", "protobuf", b"{}")


def test_the_old_inferred_schema_of_an_idle_sample_is_what_foxglove_rejected() -> None:
    """The bug: an idle station sample has unknown values (NaN -> null); inferring its
    schema typed them as ``{}``. Our inference now omits nulls (and the station topics have
    explicit schemas), so Foxglove's parser accepts both."""
    nan = math.nan
    idle = station_line(DRONE, StationTelemetry(0.0, nan, nan, nan, 0.0, 0.0, 1.0, nan, nan, nan, nan,
                                                7, 0.0, "idle", {"mocap_age_ms": None}))
    assert idle["x"] is None and idle["phi_r"] is None and idle["mocap_age_ms"] is None

    def old_schema_of(v: object) -> dict[str, Any]:  # the previous recorder's inference
        if isinstance(v, bool):
            return {"type": "boolean"}
        if isinstance(v, (int, float)):
            return {"type": "number"}
        if isinstance(v, str):
            return {"type": "string"}
        if isinstance(v, dict):
            return {"type": "object", "properties": {k: old_schema_of(x) for k, x in v.items()}}
        return {}

    with pytest.raises(FoxgloveSchemaError, match="Unsupported type undefined for x"):
        parse_json_schema(old_schema_of(idle), "/mambo/1/station")
    inferred = infer_schema("/mambo/1/station", idle)
    assert "x" not in inferred["properties"]
    parse_json_schema(inferred, "/mambo/1/station")


# ------------------------------------------------------------------------------------------
# a real recording
# ------------------------------------------------------------------------------------------


def test_every_channel_of_a_real_recording_passes_foxglove_parser(flight: Path) -> None:
    channels = channels_of(flight)
    assert {t: c[1] for t, c in channels.items()} == TOPICS
    for topic, (menc, name, senc, data) in channels.items():
        assert (menc, senc) == ("json", "jsonschema"), topic
        for integer in ("uint32", "float64"):  # Foxglove, Lichtblick
            full_name, dt = parse_channel(menc, name, senc, data, integer=integer)
            assert full_name == name and name in dt, topic
    for schema in SCHEMAS.values():  # every built-in schema, used or not
        parse_json_schema(schema, schema["title"])


def test_every_message_matches_its_schema(flight: Path) -> None:
    """Each field is declared (so Foxglove's message paths know it), of its declared type
    (integers within uint32), never null; unknown values are absent instead."""
    channels = channels_of(flight)
    dts = {t: parse_channel(*c) for t, c in channels.items()}
    counts: dict[str, int] = defaultdict(int)
    violations: list[str] = []
    missing_x = present_x = 0
    for topic, _t, msg in read_recording(flight):
        name, dt = dts[topic]
        counts[topic] += 1
        v = check_message(dt, name, msg)
        violations += [f"{topic}: {x}" for x in v[:3]]
        if topic.endswith("/station"):
            if "x" in msg:
                present_x += 1
            else:
                missing_x += 1
    assert violations == []
    assert set(counts) == set(TOPICS) and min(counts.values()) >= 3, dict(counts)
    assert missing_x > 0 and present_x > 100  # idle ticks before the first mocap frame omit x
    print(f"\nmessages per topic: {dict(counts)}")


def test_pose_channels_carry_the_official_schemas_and_the_measured_pose(flight: Path) -> None:
    channels = channels_of(flight)
    assert json.loads(channels[f"/mambo/{DRONE}/pose"][3]) == json.loads(POSE_IN_FRAME_JSON)
    assert json.loads(channels[f"/mambo/{DRONE}/pose_ref"][3]) == json.loads(POSE_IN_FRAME_JSON)
    assert json.loads(channels[f"/mambo/{DRONE}/tf"][3]) == json.loads(FRAME_TRANSFORM_JSON)
    by_time: dict[tuple[str, int], dict[str, Any]] = {}
    with open(flight, "rb") as f:
        for _s, ch, m in make_reader(f).iter_messages():
            by_time[(ch.topic, m.log_time)] = json.loads(m.data)
    n_pose = n_ref = 0
    for (topic, ns), msg in by_time.items():
        if topic == f"/mambo/{DRONE}/pose":
            n_pose += 1
            mocap = by_time[(f"/mambo/{DRONE}/mocap", ns)]
            tf = by_time[(f"/mambo/{DRONE}/tf", ns)]
            assert msg["timestamp"] == {"sec": ns // 10**9, "nsec": ns % 10**9}
            assert msg["frame_id"] == "world"
            assert msg["pose"]["position"] == {"x": mocap["x"], "y": mocap["y"], "z": mocap["z"]}
            assert msg["pose"]["orientation"] == {"x": mocap["qx"], "y": mocap["qy"], "z": mocap["qz"], "w": mocap["qw"]}
            assert (tf["parent_frame_id"], tf["child_frame_id"]) == ("world", f"mambo/{DRONE}")
            assert tf["translation"] == msg["pose"]["position"] and tf["rotation"] == msg["pose"]["orientation"]
        elif topic == f"/mambo/{DRONE}/pose_ref":
            n_ref += 1
            st = by_time[(f"/mambo/{DRONE}/station", ns)]
            assert msg["pose"]["position"] == {"x": st["x_ref"], "y": st["y_ref"], "z": st["z_ref"]}
            q = msg["pose"]["orientation"]
            assert abs(q["w"] ** 2 + q["x"] ** 2 + q["y"] ** 2 + q["z"] ** 2 - 1) < 1e-9
    assert n_pose > 500 and n_ref > 200


def test_log_time_is_unix_time_and_the_metadata_record_describes_the_session(flight: Path) -> None:
    meta = read_metadata(flight)
    assert meta is not None
    assert {"clock_offset_ns", "monotonic_origin_s", "start_unix_ns", "start_wall_time", "host",
            "version", "drones", "format", "time_base"} <= set(meta)
    offset = int(meta["clock_offset_ns"])
    assert offset > 1_500_000_000 * 10**9  # after 2017: a date Foxglove shows as today's, not 1970
    with open(flight, "rb") as f:
        for _s, _ch, m in make_reader(f).iter_messages(topics=[f"/mambo/{DRONE}/station"]):
            d = json.loads(m.data)
            assert m.log_time == round(d["t"] * 1e9) + offset  # station tick time + offset
    st = [(t, m) for topic, t, m in read_recording(flight) if topic == f"/mambo/{DRONE}/station"]
    assert max(abs(t - m["t"]) for t, m in st) < 1e-9  # read back on the station clock (ns)


def test_declared_link_keys_cover_the_emulator_statistics() -> None:
    """The drone's ``link`` map is built from these statistics (drone_emulator.drone)."""
    jb = JitterStats()
    keys = {f"jb_{k}" for k in jb.as_dict()} | {"jb_delay_ms_mean", "jb_delay_ms_min", "jb_delay_ms_max"}
    keys |= {f"codec_{k}" for k in CodecStats().as_dict()} | {"rejected"}
    keys |= {f"link_{k}" for k in LinkStats().as_dict()}
    assert keys == set(DRONE_LINK_KEYS)
