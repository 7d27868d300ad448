"""A recording survives SIGKILL of the writing process up to its last flushed chunk."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

from groundstation.recording import read_recording

REPO = Path(__file__).resolve().parents[2]

WRITER = textwrap.dedent(
    """
    import sys, time
    from groundstation.recording import Recorder
    rec = Recorder(sys.argv[1], flush_interval_s=0.05, chunk_size=1 << 20)
    last = -1
    k = 0
    while True:
        rec.write("/station/1", k * 0.03, {"seq": k, "t": k * 0.03, "x": 0.001 * k})
        k += 1
        if k % 20 == 0:
            time.sleep(0.001)
        if rec.messages_flushed != last:
            last = rec.messages_flushed
            print(last, flush=True)
    """
)


def test_sigkill_keeps_everything_up_to_last_flush(tmp_path):
    path = tmp_path / "crash.mcap"
    proc = subprocess.Popen(
        [sys.executable, "-c", WRITER, str(path)],
        cwd=REPO,
        stdout=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONPATH": str(REPO)},
    )
    flushed = 0
    deadline = time.monotonic() + 20
    try:
        while flushed < 3000 and time.monotonic() < deadline:
            line = proc.stdout.readline()
            if not line:
                break
            flushed = int(line)
        # no clean shutdown: the summary/footer is never written
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait(5)
        proc.stdout.close()
    assert proc.returncode == -signal.SIGKILL
    assert flushed >= 3000, "writer did not report enough flushes in time"
    msgs = read_recording(path)
    seqs = [m["seq"] for _topic, _t, m in msgs]
    assert len(seqs) >= flushed  # every sample up to the last reported flush
    assert seqs == list(range(len(seqs)))  # in order, no gaps, nothing invented
    _topic, t, m = msgs[flushed - 1]
    assert m == {"seq": flushed - 1, "t": (flushed - 1) * 0.03, "x": 0.001 * (flushed - 1)}
    print(f"killed after {flushed} flushed samples; recovered {len(seqs)}")


# -- the stock mcap readers on a file cut by SIGKILL ---------------------------------------
SYNC_WRITER = textwrap.dedent(
    """
    import sys
    from groundstation.recording import Recorder
    rec = Recorder(sys.argv[1], background=False, flush_interval_s=3600.0, chunk_size=1 << 20)
    k = 0
    while True:
        for _ in range(7):
            rec.write("/station/1", k * 0.03, {"seq": k, "t": k * 0.03, "x": 0.001 * k})
            k += 1
        print("pre", rec.written, flush=True)
        rec.flush()
        print("post", rec.messages_flushed, flush=True)
    """
)


def _stock_counts(path):
    """Messages read by each of the mcap library's own readers (an exception propagates)."""
    from mcap.reader import NonSeekingReader, SeekingReader, make_reader

    out = {}
    for name, make in (("make_reader", make_reader), ("NonSeekingReader", NonSeekingReader),
                       ("SeekingReader", SeekingReader)):
        with open(path, "rb") as f:
            reader = make(f, validate_crcs=True)
            seqs = [json.loads(m.data)["seq"] for _s, _c, m in reader.iter_messages()]
        assert seqs == list(range(len(seqs))), name
        out[name] = len(seqs)
    return out


def test_stock_mcap_readers_read_everything_flushed_after_sigkill(tmp_path):
    """After every flush the file ends with a provisional DataEnd + Footer (no summary) +
    magic, so the file cut by SIGKILL is a valid summary-less MCAP file: NonSeekingReader
    reads it to the footer, SeekingReader (what make_reader picks for a file) finds the
    footer, no summary, and falls back to the linear read. Every reader returns exactly the
    messages of the last completed flush."""
    path = tmp_path / "crash.mcap"
    proc = subprocess.Popen(
        [sys.executable, "-c", SYNC_WRITER, str(path)],
        cwd=REPO, stdout=subprocess.PIPE, text=True,
        env={**os.environ, "PYTHONPATH": str(REPO)},
    )
    posts = 0
    lines = []
    deadline = time.monotonic() + 20
    try:
        while posts < 300 and time.monotonic() < deadline:
            line = proc.stdout.readline()
            if not line.endswith("\n"):
                break
            lines.append(line.split())
            posts += line.startswith("post")
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(5)
        # printed before the kill; a last line cut by the kill (no newline) is not a report
        lines += [ln.split() for ln in proc.stdout.read().split("\n")[:-1]]
    finally:
        proc.stdout.close()
    assert proc.returncode == -signal.SIGKILL
    assert posts >= 300, "writer did not flush enough in time"
    done = [int(n) for tag, n in lines if tag == "post"]
    last = lines[-1] if lines else ["post", "0"]
    flushed = done[-1] if done else None
    if last[0] == "post":
        expected = {int(last[1])}  # killed between flushes
    else:  # killed during a flush: before or after its write reached the file
        expected = {int(last[1]), flushed if flushed is not None else int(last[1]) - 7}
    counts = _stock_counts(path)
    mine = len(read_recording(path))
    print(f"killed after {last}: stock readers {counts}, read_recording {mine}")
    for name, n in counts.items():
        assert n in expected, (name, n, expected)
    assert mine == counts["NonSeekingReader"]


def test_stock_mcap_readers_background_writer_sigkill(tmp_path):
    """The background writer of the daemon, killed mid-stream: the stock readers read at
    least everything the writer reported flushed, in order."""
    path = tmp_path / "crash.mcap"
    proc = subprocess.Popen(
        [sys.executable, "-c", WRITER, str(path)],
        cwd=REPO, stdout=subprocess.PIPE, text=True,
        env={**os.environ, "PYTHONPATH": str(REPO)},
    )
    flushed = 0
    deadline = time.monotonic() + 20
    try:
        while flushed < 3000 and time.monotonic() < deadline:
            line = proc.stdout.readline()
            if not line:
                break
            flushed = int(line)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(5)
        rest = proc.stdout.read().split()
    finally:
        proc.stdout.close()
    reported = int(rest[-1]) if rest else flushed
    assert flushed >= 3000
    counts = _stock_counts(path)
    print(f"killed after {reported} reported flushed: stock readers {counts}")
    for name, n in counts.items():
        assert n >= reported, (name, n, reported)
    assert len(set(counts.values())) == 1


def test_provisional_end_is_a_summaryless_footer(tmp_path):
    """What a cut file ends with; a cleanly closed file has the real summary instead."""
    from mcap.reader import SeekingReader

    from groundstation.recording import PROVISIONAL_END, Recorder

    path = tmp_path / "r.mcap"
    rec = Recorder(path, background=False)
    rec.write("/station/1", 0.0, {"seq": 0})
    rec.flush()
    assert path.read_bytes().endswith(PROVISIONAL_END) and len(PROVISIONAL_END) == 50
    with open(path, "rb") as f:
        assert SeekingReader(f).get_summary() is None
    rec.close()
    with open(path, "rb") as f:
        s = SeekingReader(f).get_summary()
        assert s is not None and len(s.chunk_indexes) == 1
        assert [json.loads(m.data) for _s, _c, m in SeekingReader(f).iter_messages()] == [{"seq": 0}]
    assert not path.read_bytes().endswith(PROVISIONAL_END)
