"""Recorder: completeness, readability with the mcap reader, drops, bad input, truncation."""

from __future__ import annotations

import json
import math
import statistics
import threading
import time

import numpy as np
import pytest
from mcap.reader import make_reader

from groundstation.recording import (
    METADATA_NAME,
    Recorder,
    infer_schema,
    read_metadata,
    read_recording,
)

T_O = 0.030  # outer-loop period (s)


def station_sample(k: int) -> dict:
    t = k * T_O
    return {
        "drone": 1,
        "source": "station",
        "t": t,
        "x": 0.5 * math.sin(0.01 * k),
        "y": -0.25 * math.cos(0.01 * k),
        "x_ref": 0.5,
        "y_ref": 0.0,
        "phi_r": 0.01 * math.sin(0.1 * k),
        "theta_r": -0.01 * math.cos(0.1 * k),
        "seq": k,
        "late_ms": 0.1 * (k % 7),
    }


def drone_sample(k: int) -> dict:
    return {
        "drone": 1,
        "source": "drone",
        "t": k * T_O,
        "x": 0.001 * k,
        "y": 0.0,
        "z": 1.0,
        "mode": "flight",
        "seq": k,
    }


@pytest.mark.parametrize("background", [True, False])
def test_recording_complete_and_readable(tmp_path, background):
    n = 6000  # 3 minutes of a 30 ms telemetry stream, two topics
    path = tmp_path / "flight.mcap"
    with Recorder(path, background=background, chunk_size=64 * 1024, flush_interval_s=0.2) as rec:
        for k in range(n):
            rec.write("/station/1", k * T_O, station_sample(k))
            rec.write("/drone/1", k * T_O + 0.001, drone_sample(k))
    assert rec.dropped == 0 and rec.rejected == 0 and rec.write_errors == 0
    assert rec.counts == {"/station/1": n, "/drone/1": n}

    # 1. our reader: every sample present, in order, identical content
    msgs = read_recording(path)
    assert len(msgs) == 2 * n
    st = [(t, m) for topic, t, m in msgs if topic == "/station/1"]
    dr = [m for topic, _t, m in msgs if topic == "/drone/1"]
    assert [m["seq"] for _t, m in st] == list(range(n))
    assert [m["seq"] for m in dr] == list(range(n))
    for k in (0, 1, 1234, n - 1):
        t, m = st[k]
        assert m == station_sample(k)
        assert t == pytest.approx(k * T_O, abs=1e-9)

    # 2. the stock mcap reader (seeking: uses the summary and chunk indexes)
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary.statistics.message_count == 2 * n
        assert len(summary.chunk_indexes) > 1
        enc = {
            ch.topic: (ch.message_encoding, summary.schemas[ch.schema_id].encoding)
            for ch in summary.channels.values()
        }
        assert enc == {"/station/1": ("json", "jsonschema"), "/drone/1": ("json", "jsonschema")}
        schema = json.loads(summary.schemas[1].data)
        assert schema["type"] == "object" and schema["properties"]["x"] == {"type": "number"}
        seqs = [
            json.loads(m.data)["seq"] for _s, ch, m in reader.iter_messages(topics=["/station/1"])
        ]
    assert seqs == list(range(n))


def test_realtime_write_latency(tmp_path):
    """Paced writes (a 30 ms loop compressed to 2 ms so the test is short) must not block."""
    path = tmp_path / "rt.mcap"
    lat = []
    with Recorder(path, flush_interval_s=0.1) as rec:
        t0 = time.monotonic()
        for k in range(500):
            deadline = t0 + k * 0.002
            d = deadline - time.monotonic()
            if d > 0:
                time.sleep(d)
            a = time.perf_counter()
            rec.write("/station/1", k * T_O, station_sample(k))
            rec.write("/drone/1", k * T_O, drone_sample(k))
            lat.append(time.perf_counter() - a)
    assert rec.dropped == 0
    assert len(read_recording(path)) == 1000
    p50 = statistics.median(lat)
    p99 = sorted(lat)[int(0.99 * len(lat))]
    print(
        f"write() pair latency p50 {p50 * 1e6:.1f} us p99 {p99 * 1e6:.1f} us max {max(lat) * 1e6:.0f} us"
    )
    assert p50 < 200e-6
    # sanity: far below one 30 ms tick (under a CPU hog on both cores the p99 is the
    # scheduler's preemption, 5.1 ms once; the figure is printed)
    assert p99 < 15e-3


def test_full_queue_drops_are_counted_never_block(tmp_path):
    path = tmp_path / "drop.mcap"
    rec = Recorder(path, queue_size=10)
    rec._lock.acquire()  # stall the writer thread, as a stuck disk would
    try:
        a = time.perf_counter()
        for k in range(100):
            rec.write("/station/1", k * T_O, station_sample(k))
        assert time.perf_counter() - a < 0.5
        assert rec.dropped > 0
        assert rec.dropped_by_topic["/station/1"] == rec.dropped
    finally:
        rec._lock.release()
    rec.close()
    assert rec.counts["/station/1"] + rec.dropped == 100
    assert len(read_recording(path)) == rec.counts["/station/1"]


def test_bad_input_never_crashes(tmp_path):
    path = tmp_path / "bad.mcap"
    with Recorder(path) as rec:
        rec.write("/a", 0.0, {"v": float("nan"), "w": [1.0, float("inf")]})
        rec.write("/a", 0.1, {"v": np.float64(2.5), "arr": np.arange(3)})
        rec.write("/a", -1.0, {"v": 1})  # negative time: rejected
        rec.write("/a", float("nan"), {"v": 1})  # rejected
        rec.write("/a", "soon", {"v": 1})  # rejected
        rec.write("/b", 0.2, {"obj": object()})  # stringified
        rec.write("/b", 0.3, [1, 2, 3])  # not a dict: rejected
    rec.write("/a", 1.0, {"v": 3})  # after close: counted as dropped
    assert rec.rejected == 4 and rec.dropped == 1
    msgs = read_recording(path)
    # NaN/inf are not JSON: omitted from objects (the field's schema type stays one type),
    # null inside a list (the position matters)
    assert msgs[0] == ("/a", 0.0, {"w": [1.0, None]})
    assert msgs[1][2] == {"v": 2.5, "arr": [0, 1, 2]}
    assert msgs[2][0] == "/b" and isinstance(msgs[2][2]["obj"], str)


def test_truncated_file_yields_a_prefix(tmp_path):
    path = tmp_path / "full.mcap"
    with Recorder(path, background=False, chunk_size=4096, flush_interval_s=1e9) as rec:
        for k in range(3000):
            rec.write("/station/1", k * T_O, station_sample(k))
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    best = 0
    for frac in (0.05, 0.3, 0.5, 0.77, 0.95, 0.999):
        n = int(len(data) * frac)
        cut.write_bytes(data[:n])
        msgs = read_recording(cut)
        seqs = [m["seq"] for _t, _tt, m in msgs]
        assert seqs == list(range(len(seqs)))  # a clean prefix, nothing invented
        assert len(seqs) >= best
        best = len(seqs)
    assert best > 2500
    with pytest.raises(Exception):  # noqa: B017 - strict mode surfaces the truncation
        cut.write_bytes(data[: len(data) // 2])
        read_recording(cut, strict=True)


def test_flush_from_other_thread_and_schema_override(tmp_path):
    path = tmp_path / "s.mcap"
    schema = {"type": "object", "properties": {"x": {"type": "number", "description": "m"}}}
    rec = Recorder(path, schemas={"/x": schema})
    rec.write("/x", 1.0, {"x": 1.0})
    th = threading.Thread(target=rec.flush)
    th.start()
    th.join(5)
    assert rec.messages_flushed == 1 and rec.flushes >= 1
    assert read_recording(path) == [("/x", 1.0, {"x": 1.0})]  # readable before close
    rec.close()
    with open(path, "rb") as f:
        s = make_reader(f).get_summary()
    assert json.loads(s.schemas[1].data) == schema
    assert infer_schema("/t", {"a": True, "b": "s", "c": {"d": 1}})["properties"] == {
        "a": {"type": "boolean"},
        "b": {"type": "string"},
        "c": {"type": "object", "properties": {"d": {"type": "number"}}},
    }


def test_unix_log_time_and_metadata_record(tmp_path):
    """log_time = t + clock_offset in Unix ns; the metadata record comes first and holds the
    time base; read_recording gives the station clock back, exactly."""
    path = tmp_path / "tb.mcap"
    offset = 1_700_000_000.123456789
    with Recorder(path, clock_offset=offset, origin=100.0, drones=["1", "2"],
                  metadata={"config": "lab.toml"}) as rec:
        for k in range(100):
            rec.write("/station/1", 100.0 + k * T_O, station_sample(k))
    meta = read_metadata(path)
    assert meta is not None
    off_ns = round(offset * 1e9)
    assert meta["clock_offset_ns"] == str(off_ns)
    assert meta["monotonic_origin_s"] == "100.0"
    assert meta["start_unix_ns"] == str(round(100.0 * 1e9) + off_ns)
    assert meta["start_wall_time"].startswith("2023-11-14T22:1")
    assert meta["drones"] == "1,2" and meta["config"] == "lab.toml"
    assert {"host", "version", "pid", "format", "time_base"} <= set(meta)
    with open(path, "rb") as f:
        reader = make_reader(f)
        md = list(reader.iter_metadata())
        assert [m.name for m in md] == [METADATA_NAME]
        log_times = [m.log_time for _s, _c, m in reader.iter_messages()]
    assert log_times[5] == round((100.0 + 5 * T_O) * 1e9) + off_ns
    msgs = read_recording(path)
    assert [t for _tp, t, _m in msgs[:3]] == [100.0, 100.0 + T_O, 100.0 + 2 * T_O]
    assert read_recording(path, unix_time=True)[0][1] == pytest.approx(offset + 100.0, abs=1e-6)


def test_default_time_base_is_the_monotonic_clock(tmp_path):
    path = tmp_path / "mono.mcap"
    with Recorder(path) as rec:
        rec.write("/x", time.monotonic(), {"x": 1.0})
    [(_topic, t_unix, _m)] = read_recording(path, unix_time=True)
    assert abs(t_unix - time.time()) < 5.0  # a date of today, not 1970
    assert abs(rec.stats()["clock_offset_ns"] / 1e9 - (time.time() - time.monotonic())) < 1.0
