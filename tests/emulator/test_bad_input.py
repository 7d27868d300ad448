"""Bad bytes into the core: Drone.receive_command never raises, counts every reject."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drone_emulator.config import EmulatorConfig
from drone_emulator.drone import Drone
from protocol.auth import MAC_LEN, CommandCodec
from protocol.link import LinkConfig, LinkModel
from protocol.messages import Command

_DRONE = Drone(EmulatorConfig(), np.random.default_rng(0))


@settings(max_examples=400, deadline=None)
@given(st.binary(max_size=300))
def test_receive_random_bytes(data):
    before = _DRONE.rejected
    assert _DRONE.receive_command(1.0, data) is False
    assert _DRONE.rejected == before + 1


def test_receive_odd_objects_and_valid_command():
    d = Drone(EmulatorConfig(), np.random.default_rng(0))
    for junk in (None, 42, "text", bytearray(b"\x01" * 20), memoryview(b"abc"), [1, 2]):
        assert d.receive_command(0.5, junk) is False  # type: ignore[arg-type]
    c = CommandCodec(d.id, d.key)
    assert d.receive_command(0.5, c.encode(Command(1, 0.5, 0.1, 0.0)))
    assert not d.receive_command(0.51, c.encode(Command(1, 0.5, 0.1, 0.0)))  # replay
    assert d.codec.stats.replayed == 1
    assert d.rejected == 6 + 1 and d.codec.stats.accepted == 1
    assert d.jitter.stats.received == 1  # the replay stopped at the codec
    statuses = []
    for k in range(40):
        d.tick(0.5 + 0.005 * (k + 1))
        statuses.append(d.setpoint.status)
    # nothing until t_send + tau (0.62 s), fresh for one outer period (30 ms), then held
    tau = d.jitter.tau
    assert tau == EmulatorConfig().link.tau == pytest.approx(0.12)
    n_none = round(tau / 0.005) - 1
    assert statuses == ["none"] * n_none + ["fresh"] * 6 + ["held"] * (40 - n_none - 6), statuses
    sp = d.setpoint
    assert (sp.seq, sp.phi_r, sp.theta_r) == (1, 0.1, 0.0)
    assert d.jitter.stats.applied == 1 and d.jitter.stats.held == 40 - n_none - 6


JUNK = b"\x00" * 5
"""Too short to carry a MAC: malformed."""
HARSH = LinkConfig.profile("bluetooth").replace(loss=0.05, duplicate=0.05, corrupt=0.05, reorder=0.05)
"""The Bluetooth profile with every impairment switched on (loss, duplicates, bit flips,
reordering), swapped in for the drone's link stage so that every counter is exercised."""


@pytest.mark.parametrize("harsh", [False, True], ids=["bluetooth", "harsh"])
def test_link_stage_in_front_of_the_jitter_buffer(harsh):
    """Exact accounting of 200 commands plus injected bad input through the drone's link
    stage: what the link loses, what the codec rejects (and why, classified from the bytes
    the link delivered), what reaches the jitter buffer and what it applies."""
    cfg = EmulatorConfig()
    cfg = cfg.replace(link=cfg.link.replace(profile="bluetooth"))
    d = Drone(cfg, np.random.default_rng(3))
    if harsh:
        d.link = LinkModel(HARSH, np.random.default_rng(4))
    delivered: list[bytes] = []
    poll = d.link.poll

    def recording_poll(now: float) -> list[bytes]:
        out = poll(now)
        delivered.extend(out)
        return out

    d.link.poll = recording_poll  # type: ignore[method-assign]
    c = CommandCodec(d.id, d.key)
    valid: dict[bytes, int] = {}  # encoding -> seq
    tampered: set[bytes] = set()
    encodings: list[bytes] = []
    injected = {"tampered": 0, "replay": 0, "junk": 0, "not_bytes": 0}
    for k in range(1, 201):
        t = 0.03 * k
        data = c.encode(Command(k, t, 0.0, 0.0))
        valid[data] = k
        encodings.append(data)
        if k % 50 == 10:  # a tampered copy first: one bit flipped in the body or in the tag
            bad = bytearray(data)
            bad[3 if k < 100 else -1] ^= 0x10
            tampered.add(bytes(bad))
            assert d.receive_command(t, bytes(bad))  # taken by the link stage
            injected["tampered"] += 1
        assert d.receive_command(t, data)
        if k % 50 == 20:  # the previous command's bytes again
            assert d.receive_command(t, encodings[-2])
            injected["replay"] += 1
        if k % 50 == 30:  # too short to carry a MAC
            assert d.receive_command(t, JUNK)
            injected["junk"] += 1
        if k % 50 == 40:  # not bytes at all: refused before the link
            assert d.receive_command(t, None) is False  # type: ignore[arg-type]
            injected["not_bytes"] += 1
        for j in range(6):
            d.tick(t + 0.005 * (j + 1))
    for j in range(1, 101):  # flush the link and the jitter buffer (tau = 120 ms)
        d.tick(6.0 + 0.005 * j)
    ls, cs, js = d.link.stats, d.codec.stats, d.jitter.stats
    assert len(d.link) == 0 and d.jitter.pending == 0

    # the link: every byte string offered (the non-bytes never were), minus its losses
    sent = 200 + injected["tampered"] + injected["replay"] + injected["junk"]
    assert ls.sent == sent
    lost = ls.dropped["loss"] + ls.dropped["queue"]
    assert ls.delivered == len(delivered) == sent + ls.duplicated - lost
    # the codec, predicted from the delivered bytes: an intact encoding is accepted the first
    # time its seq arrives and a replay afterwards; a tampered copy, or a packet whose bit the
    # link flipped, fails the MAC, or is malformed if too short to carry one (the junk)
    expect = {"accepted": 0, "malformed": 0, "bad_mac": 0, "replayed": 0}
    origin = {"intact": 0, "tampered": 0, "junk": 0, "flipped": 0}
    seen: set[int] = set()
    for p in delivered:
        if p in valid:
            origin["intact"] += 1
            expect["replayed" if valid[p] in seen else "accepted"] += 1
            seen.add(valid[p])
        else:
            origin["tampered" if p in tampered else "junk" if p == JUNK else "flipped"] += 1
            expect["malformed" if len(p) <= MAC_LEN else "bad_mac"] += 1
    assert origin["flipped"] == ls.corrupted  # nothing else arrives altered
    assert cs.as_dict() == expect
    rejected = cs.malformed + cs.bad_mac + cs.replayed
    assert d.rejected == rejected + injected["not_bytes"]
    assert cs.accepted == sent + ls.duplicated - lost - rejected
    # the jitter buffer: exactly the accepted commands, each seq once
    assert js.received == cs.accepted == len(seen)
    assert js.duplicates == 0 and js.recovered == 0
    # all within tau (the link's delay floor and jitter are far below 120 ms): every one applied
    assert js.late == js.rejected == 0 and js.applied == js.received
    # the seqs that never arrived intact, between the first and the last applied, are lost
    assert js.lost == len(set(range(min(seen), max(seen) + 1)) - seen)
    if harsh:  # every mechanism really happened
        assert lost and ls.duplicated and ls.corrupted and ls.reordered
        assert cs.replayed > injected["replay"] and cs.bad_mac > injected["tampered"]
    else:
        assert ls.dropped["loss"] >= 1 and ls.duplicated == ls.corrupted == 0
    print(f"\n  {'harsh' if harsh else 'bluetooth'}: sent {sent}, lost {lost}, duplicated "
          f"{ls.duplicated}, corrupted {ls.corrupted}, codec {cs.as_dict()}, jitter applied "
          f"{js.applied} late {js.late} rejected {js.rejected} lost {js.lost}; delivered {origin}")
    tel = d.telemetry(d.t)
    assert tel.link["link_sent"] == sent and tel.link["codec_accepted"] == cs.accepted
    assert tel.link["rejected"] == d.rejected

