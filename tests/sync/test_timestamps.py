"""PPS whole-second reconstruction: the paper's helper register, the robust estimator, the Livox rate."""

import numpy as np

from toolkit.sync.timestamps import NS, UNKNOWN, HelperRegister, HostClockMap, LidarRate, robust_whole_seconds


def _stream(seconds=4, start=17, rate=1 + 25e-6, seed=0):
    """Packets every 1 ms of Livox clock: (true second, fraction ns, controller time)."""
    k = np.arange(int(start * 1000 * rate) + 1, int((start + seconds) * 1000 * rate))
    t = k * 1e-3 / rate
    return np.floor(t).astype(np.int64), np.rint((t - np.floor(t)) * rate * 1e9).astype(np.int64), t


def test_helper_register_in_order():
    s, f, t = _stream()
    h = HelperRegister()
    got, falls = h.update(f, np.floor(t + 0.0003).astype(np.int64))  # controller second at arrival
    first = np.flatnonzero(got != UNKNOWN)[0]
    assert f[first] >= NS // 2 and np.all(got[:first] == UNKNOWN)
    np.testing.assert_array_equal(got[first:], s[first:])
    np.testing.assert_array_equal(h.backfill(falls[:first]), s[:first])
    assert h.corrections == 0 and h.loads == 4


def test_helper_register_is_fragile_to_overtaking_across_a_wrap():
    s, f, t = _stream()
    order = np.arange(f.size)
    w = np.flatnonzero(np.diff(s))[1]  # second wrap: packet w-1 overtaken by w, w+1
    order[w - 1:w + 2] = [w, w + 1, w - 1]
    h = HelperRegister()
    got, _ = h.update(f[order], np.floor(t[order]).astype(np.int64))
    wrong = (got != s[order]) & (got != UNKNOWN)
    assert wrong.sum() > 400  # one spurious edge: ~0.5 s off by a whole second until the next reload
    assert h.corrections == 1  # the supervision at the next 0.5 s crossing finds and fixes it
    # the robust estimator is not affected
    clock = HostClockMap()
    host = 1.7e9 + t * (1 - 8e-6)
    enc_t = np.arange(17.0, 21.0, 1e-3)
    clock.add(1.7e9 + (enc_t + 0.0002) * (1 - 8e-6), enc_t)
    rs, resid, _ = robust_whole_seconds(host[order] + 0.0013, f[order] * 1e-9, clock)
    np.testing.assert_array_equal(rs, s[order])
    assert np.abs(resid).max() < 1e-3


def test_robust_with_missed_pps_and_host_drift():
    s, f, t = _stream(seconds=6)
    f = np.where(s == 19, f + int(NS * (1 + 25e-6)), f)  # PPS at 19 s missed: timer keeps counting
    s = np.where(s == 19, 18, s)
    clock = HostClockMap()
    enc_t = np.arange(17.0, 23.0, 1e-3)
    drift = 1 + 50e-6
    rng = np.random.default_rng(1)
    clock.add(1.7e9 + (enc_t + 0.0002 + rng.exponential(0.0003, enc_t.size)) * drift, enc_t)
    host = 1.7e9 + (t + 0.0013 + rng.exponential(0.0003, t.size)) * drift
    rs, _, lag = robust_whole_seconds(host, f * 1e-9, clock)
    np.testing.assert_array_equal(rs, s)
    assert 0.0005 < lag < 0.003


def test_lidar_rate_from_wraps_with_drops_and_missed_pps():
    rate = 1 + 37e-6
    s, f, _ = _stream(seconds=6, rate=rate)
    keep = np.ones(f.size, bool)
    w = np.flatnonzero(np.diff(s))
    keep[w[0] - 2:w[0] + 3] = False  # packets lost around the first wrap
    f2 = np.where(s == 20, f + int(round(NS * rate)), f)  # missed PPS at 20 s
    s2 = np.where(s == 20, 19, s)
    lr = LidarRate(packet_interval_ns=1e6)
    lr.observe(s2[keep], f2[keep])
    lr.finalize(23)
    for sec in (17, 18, 19, 21):
        assert abs(lr.rates[sec] - rate) < 1e-9, sec
    assert lr.span[19] == 21
    r, measured = lr.rate_for(np.array([17, 19, 22]))
    assert measured.all() and np.allclose(r, rate, atol=1e-9)
