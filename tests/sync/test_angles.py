"""Encoder-angle association: unwrapping, interpolation, smoothing, gaps, homing (paper §4)."""

import numpy as np

from toolkit.constants import COUNTS_PER_REV
from toolkit.io.encoder import FLAG_HOMED, decode_encoder_packets, encode_encoder_packets
from toolkit.sync.angles import EncoderTrack, local_quadratic

N = COUNTS_PER_REV


def _samples(theta_fn, t0=5.0, seconds=2.0, drop=0.0, seed=0, flags=FLAG_HOMED):
    rng = np.random.default_rng(seed)
    t_us = np.arange(int(t0 * 1e3), int((t0 + seconds) * 1e3)) * 1000
    keep = rng.random(t_us.size) >= drop
    pos = np.floor(theta_fn(t_us * 1e-6) / (2 * np.pi) * N).astype(np.int64)
    fl = np.broadcast_to(np.asarray(flags), t_us.shape)
    pk = encode_encoder_packets(np.arange(t_us.size), t_us, np.mod(pos, N), fl)[keep]
    return decode_encoder_packets(pk, host_time=t_us[keep] * 1e-6), t_us


def _err_deg(a, b):
    return np.degrees(np.angle(np.exp(1j * (a - b))))


def test_local_quadratic_exact_on_quadratic():
    rng = np.random.default_rng(0)
    t = np.cumsum(rng.uniform(0.5, 1.5, 50))
    y = 3.0 - 2.0 * t + 0.25 * t**2
    np.testing.assert_allclose(local_quadratic(t, y, 9), y, rtol=0, atol=1e-9)
    # and it averages noise down
    noisy = y + rng.normal(0, 1, y.size)
    assert np.std(local_quadratic(t, noisy, 9) - y) < 0.75 * np.std(noisy - y)


def test_interpolated_angle_accuracy_with_ripple_and_wrap():
    def theta(t):
        w0 = 2 * np.pi * 200 / 60
        return 0.3 + w0 * (t - 5.0) + 0.004 / 3 * (1 - np.cos(3 * w0 * (t - 5.0)))

    s, _ = _samples(theta, drop=0.003)
    tr = EncoderTrack()
    tr.add(s)
    t = np.sort(np.random.default_rng(1).uniform(5.01, 6.99, 200_000))
    ang, ok, homed = tr.angle_at(t)
    assert ok.all() and homed.all()
    e = _err_deg(ang, np.mod(theta(t), 2 * np.pi))
    assert np.sqrt(np.mean(e**2)) < 0.005 and np.percentile(np.abs(e), 99) < 0.012
    assert abs(np.mean(e)) < 0.002  # count = floor(position): the cell centre is unbiased
    # nearest sample, as in the paper, is far worse at 200 RPM
    ts = s.time_us.astype(float) * 1e-6
    near = np.clip(np.rint((t - ts[0]) * 1e3).astype(int), 0, ts.size - 1)
    naive = 2 * np.pi * s.count[np.searchsorted(ts, ts[0] + near * 1e-3).clip(0, ts.size - 1)] / N
    assert np.sqrt(np.mean(_err_deg(naive, np.mod(theta(t), 2 * np.pi)) ** 2)) > 0.1
    # unsmoothed interpolation is still within the target, smoothing makes it better
    raw = EncoderTrack(smooth_window=0)
    raw.add(s)
    e0 = _err_deg(raw.angle_at(t)[0], np.mod(theta(t), 2 * np.pi))
    assert np.sqrt(np.mean(e**2)) < np.sqrt(np.mean(e0**2)) < 0.01


def test_reverse_rotation_and_arrival_order():
    def theta(t):
        return 2.0 - 2 * np.pi * 100 / 60 * (t - 5.0)

    s, _ = _samples(theta, seconds=1.5)
    perm = np.random.default_rng(2).permutation(len(s))
    tr = EncoderTrack()
    tr.add(s.select(perm[: len(s) // 2]))
    tr.add(s.select(perm[len(s) // 2:]))
    tr.add(s.select(np.arange(10)))  # duplicates
    assert tr.stats.duplicates == 10 and tr.stats.reorders > 0
    t = np.linspace(5.01, 6.49, 5000)
    ang, ok, _ = tr.angle_at(t)
    assert ok.all()
    assert np.sqrt(np.mean(_err_deg(ang, np.mod(theta(t), 2 * np.pi)) ** 2)) < 0.01


def test_gap_and_homing_change_are_not_bridged():
    def theta(t):
        return 2 * np.pi * 3 * t

    s, t_us = _samples(theta)
    keep = (s.time_us < 5_500_000) | (s.time_us >= 5_520_000)  # 20 ms without samples
    flags = np.where(s.time_us < 6_000_000, 0, FLAG_HOMED).astype(np.uint8)  # homed at 6.0 s
    s.flags = flags
    tr = EncoderTrack(max_gap_s=0.005)
    tr.add(s.select(keep))
    t = np.array([5.4985, 5.505, 5.519, 5.5205, 5.9995, 6.0005, 6.5])
    ang, ok, homed = tr.angle_at(t)
    np.testing.assert_array_equal(ok, [True, False, False, True, False, True, True])
    assert np.isnan(ang[[1, 2, 4]]).all() and np.isfinite(ang[[0, 3, 5, 6]]).all()
    np.testing.assert_array_equal(homed, [False, False, False, False, False, True, True])
    tr.finalise(np.inf)
    assert tr.stats.gaps == 1 and tr.stats.drops == 20 and abs(tr.stats.longest_gap_s - 0.021) < 1e-9
    assert tr.stats.unhomed == int(np.sum(s.select(keep).time_us < 6_000_000))
