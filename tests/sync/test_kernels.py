"""The compiled per-point pass (toolkit.sync._kernels) against the NumPy reference, bit for bit."""

import numpy as np
import pytest

from tests.helpers.synth import make_capture
from toolkit.io.capture import LidarPackets, PacketSelection, lidar_packets_from_rows, open_capture
from toolkit.io.livox import POINTS_PER_PACKET, encode_livox_packets
from toolkit.sync import SyncConfig, Synchronizer
from toolkit.sync.angles import AngleTable
from toolkit.sync.pipeline import FLAG_EMPTY, FLAG_NO_ANGLE, FLAG_NOMINAL_RATE, FLAG_UNHOMED, PointJob

COUNTERS = ("points_delivered", "points_empty", "points_written", "points_no_angle", "points_unhomed",
            "points_nominal_rate")


def _both(job_args: tuple) -> tuple[dict | None, dict, dict | None, dict]:
    """(table, counters) of build() and of build_numpy() on fresh counters."""
    out = []
    for method in ("build", "build_numpy"):
        c = dict.fromkeys(COUNTERS, 0)
        job = PointJob(*job_args, c)
        out += [getattr(job, method)(), c]
    return tuple(out)


def _assert_same(a: dict | None, b: dict | None) -> None:
    assert (a is None) == (b is None)
    if a is None:
        return
    assert list(a) == list(b)
    for k in a:
        assert a[k].dtype == b[k].dtype, k
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)  # NaN == NaN here


def _packets(data_type: int, n_pk: int, rng, empty_frac: float = 0.1) -> LidarPackets:
    n = POINTS_PER_PACKET[data_type]
    xyz = rng.uniform(-40, 40, (n_pk, n, 3))
    xyz[rng.random((n_pk, n)) < empty_frac] = 0.0
    refl = rng.integers(0, 256, (n_pk, n))
    rows = encode_livox_packets(np.arange(n_pk) * 1_000_000, xyz, refl, data_type=data_type)
    return lidar_packets_from_rows(rows, np.arange(n_pk) * 1e-3)


def _table(rng, homed_from: int | None = None) -> AngleTable:
    ts = np.round(10.0 + np.cumsum(rng.uniform(0.8e-3, 1.2e-3, 400)), 6)
    rev = 3.3 * (ts - 10.0) + 0.37 + rng.normal(0, 1e-4, ts.size)
    bad = np.array([50, 51, 200, 398])  # intervals without an angle (a gap, a homing change)
    homed = np.ones(ts.size, bool) if homed_from is None else np.arange(ts.size) >= homed_from
    return AngleTable(ts, rev, bad, homed_from is None, homed)


@pytest.mark.parametrize("data_type", [0, 2])
@pytest.mark.parametrize("drop_empty", [True, False])
@pytest.mark.parametrize("homed_from", [None, 120])
def test_compiled_pass_equals_numpy_on_edge_cases(data_type, drop_empty, homed_from):
    rng = np.random.default_rng(data_type * 10 + drop_empty + (homed_from or 0))
    pk = _packets(data_type, 300, rng)
    tab = _table(rng, homed_from)
    # packet times: before the first sample, on samples exactly, inside bad intervals, after the
    # last sample, and out of order (the interval search must restart)
    t0 = np.sort(rng.uniform(tab.ts[0] - 0.01, tab.ts[-1] + 0.01, len(pk)))
    t0[:20] = tab.ts[rng.integers(0, tab.ts.size, 20)]
    t0[20:30] = t0[20:30][::-1]
    t0[30] = tab.ts[-1]
    rate = 1 + rng.uniform(-5e-5, 5e-5, len(pk))
    pflags = np.where(rng.random(len(pk)) < 0.2, FLAG_NOMINAL_RATE, 0).astype(np.uint16)
    a, ca, b, cb = _both((pk, t0, rate, pflags, tab, drop_empty))
    _assert_same(a, b)
    assert ca == cb
    flags = a["flags"]
    assert ((flags & FLAG_EMPTY) != 0).any() != drop_empty
    assert ((flags & FLAG_NO_ANGLE) != 0).sum() == ca["points_no_angle"] > 0
    assert ((flags & FLAG_UNHOMED) != 0).any() == (homed_from is not None)
    assert ca["points_nominal_rate"] > 0


def test_compiled_pass_on_a_selection_across_parts_and_without_encoder():
    rng = np.random.default_rng(5)
    parts = [_packets(0, n, rng) for n in (70, 1, 130)]
    idx = np.r_[rng.permutation(np.arange(60, 150)), np.arange(0, 10)]
    sel = PacketSelection(parts, idx)
    t0 = np.sort(rng.uniform(10.0, 10.3, idx.size))
    args = (np.ones(idx.size), np.zeros(idx.size, np.uint16))
    for tab in (_table(rng), AngleTable(np.zeros(0), np.zeros(0), np.zeros(0, np.int64), False, np.zeros(0, bool))):
        a, ca, b, cb = _both((sel, t0, *args, tab, True))
        _assert_same(a, b)
        assert ca == cb
    assert np.isnan(a["angle"]).all() and ca["points_no_angle"] == ca["points_written"]
    # one part, rows selected in place (a strided view of the packet rows)
    a, ca, b, cb = _both((PacketSelection(parts[2:], np.arange(129, -1, -1)), np.linspace(10.0, 10.3, 130), np.ones(130),
                          np.zeros(130, np.uint16), _table(rng), False))
    _assert_same(a, b)
    assert ca == cb


def test_all_empty_packets_give_no_table():
    rng = np.random.default_rng(1)
    pk = _packets(0, 5, rng, empty_frac=1.0)
    a, ca, b, cb = _both((pk, np.full(5, 10.1), np.ones(5), np.zeros(5, np.uint16), _table(rng), True))
    assert a is None and b is None and ca == cb and ca["points_empty"] == 500


def test_compiled_pass_equals_numpy_on_a_synthetic_capture(tmp_path):
    """Every job of a capture with drift, drops, duplicates, overtaking and empty returns."""
    path = tmp_path / "c.pcap"
    make_capture(path, seconds=2.5, seed=11)
    sync = Synchronizer(SyncConfig(), deferred=True)
    jobs = []
    for chunk in open_capture(path, chunk_bytes=300_000).iter_chunks():
        jobs += sync.feed(chunk)
    jobs += sync.finish()
    assert len(jobs) >= 3
    assert any(len(job.pk.parts) > 1 for job in jobs if isinstance(job.pk, PacketSelection))
    n = 0
    for job in jobs:
        a, ca, b, cb = _both((job.pk, job.t0, job.rate, job.pflags, job.table, job.drop_empty))
        _assert_same(a, b)
        assert ca == cb
        n += ca["points_written"]
    assert n > 200_000
