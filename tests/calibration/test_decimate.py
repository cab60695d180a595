"""Decimation keeps raw rows: min range, one row per voxel, caps."""

from __future__ import annotations

import numpy as np

from toolkit.calibration.decimate import range_mask, subsample, voxel_rows


def test_range_mask():
    raw = np.array([[1.0, 0, 0], [0, 3.0, 0], [0, 0, 10.0], [np.nan, 0, 0], [0, 0, 0]])
    assert range_mask(raw, 3.0).tolist() == [False, True, True, False, False]
    assert range_mask(raw, 3.0, 5.0).tolist() == [False, True, False, False, False]


def test_voxel_rows_one_per_voxel_and_indices_into_rows():
    rng = np.random.default_rng(0)
    P = rng.uniform(0, 1, (5000, 3))
    rows = np.arange(5000) + 1000  # pretend these are rows of a longer log
    keep = voxel_rows(P, 0.25, rows, rng)
    assert len(keep) == 64  # 4×4×4 voxels, all occupied
    keys = np.floor(P[keep - 1000] / 0.25).astype(int)
    assert len(np.unique(keys, axis=0)) == 64
    assert np.all(np.diff(keep) > 0) and keep.min() >= 1000
    first = voxel_rows(P, 0.25)
    assert len(first) == 64 and first[0] == 0  # deterministic: first row of each voxel


def test_subsample():
    rng = np.random.default_rng(1)
    rows = np.arange(100) * 3
    s = subsample(rows, 10, rng)
    assert len(s) == 10 and set(s) <= set(rows) and np.all(np.diff(s) > 0)
    assert subsample(rows, 500, rng) is rows
