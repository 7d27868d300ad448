"""Emulated OptiTrack: rate, sub-mm noise, latency, lost frames and marker dropouts."""

from __future__ import annotations

import numpy as np
from emulator_sim import report

from drone_emulator.config import EmulatorConfig
from drone_emulator.mocap import MocapEmulator
from mambo.frames import quat_to_euler


def test_rate_noise_latency_loss():
    cfg = EmulatorConfig()
    m = MocapEmulator(cfg, np.random.default_rng(0))
    frames = []
    for k in range(1, 60 * 200 + 1):
        t = k * 0.005
        s = (0.1 * t, 0.2, 1.0, 0.01, -0.02, 0.3) + (0.0,) * 6
        f = m.sample(t, s)
        if f is not None:
            frames.append((t, f))
    n = len(frames)
    rate = (frames[-1][1].seq - frames[0][1].seq) / (frames[-1][1].t - frames[0][1].t)
    lost = 1 - n / m.captured
    ex = np.array([f.x - 0.1 * f.t for _, f in frames])
    lat = np.array([t - f.t for t, f in frames])
    e = np.array([quat_to_euler(f.qw, f.qx, f.qy, f.qz) for _, f in frames])
    report(f"mocap: {n} frames in 60 s, seq rate {rate:.1f} Hz, lost {100 * lost:.2f} %, "
          f"x noise {1000 * ex.std():.3f} mm, latency {1000 * lat.min():.1f}..{1000 * lat.max():.1f} ms")
    assert abs(rate - 120.0) < 0.01
    assert ex.std() < 1e-3 and abs(ex.mean()) < 1e-4
    assert lat.min() >= cfg.mocap.latency - 1e-9 and lat.max() <= cfg.mocap.latency + 0.005 + 1e-9
    assert 0.002 < lost < 0.05
    assert np.allclose(e.mean(axis=0), (0.01, -0.02, 0.3), atol=5e-4)
    assert m.dropped_overrun == 0


def test_marker_dropout_bursts():
    cfg = EmulatorConfig()
    cfg = cfg.replace(mocap=cfg.mocap.replace(dropout_prob=0.01, dropout_mean=0.2, loss_prob=0.0))
    m = MocapEmulator(cfg, np.random.default_rng(1))
    seqs = [f.seq for k in range(1, 20000) if (f := m.sample(k * 0.005, (0.0,) * 12)) is not None]
    gaps = [b - a for a, b in zip(seqs, seqs[1:], strict=False) if b - a > 1]
    assert gaps and max(gaps) > 10  # bursts of tens of frames (~0.1 s and more)
