"""Decimation of a station's raw log before matching (step 1 of eq. 13).

Points are filtered by the measured range |P^l| (the reference calibrator drops everything
closer than 3 m: the rig itself and the mirror edge) and thinned on a voxel grid of the points
as currently projected. The result is a set of *row indices* into the raw log, so the solver
always works on the raw Livox points and their encoder angles.
"""

from __future__ import annotations

import numpy as np


def range_mask(raw: np.ndarray, min_range_m: float, max_range_m: float = np.inf) -> np.ndarray:
    """Boolean mask of raw points with min_range ≤ |P^l| ≤ max_range and finite coordinates."""
    raw = np.asarray(raw, dtype=float)
    r = np.linalg.norm(raw, axis=1)
    return np.isfinite(r) & (r >= min_range_m) & (r <= max_range_m)


def voxel_rows(points: np.ndarray, voxel_m: float, rows: np.ndarray | None = None,
               rng: np.random.Generator | None = None) -> np.ndarray:
    """One row per occupied voxel of `points` (N,3): indices into `rows` (or into `points`).

    With `rng` the representative of each voxel is random (unbiased over the voxel);
    without, it is the first row of the voxel in log order.
    """
    points = np.asarray(points, dtype=float)
    idx = np.arange(len(points)) if rows is None else np.asarray(rows)
    if len(points) == 0:
        return idx[:0]
    order = rng.permutation(len(points)) if rng is not None else np.arange(len(points))
    cells = np.floor(points[order] / voxel_m).astype(np.int64)
    cells -= cells.min(axis=0)
    span = cells.max(axis=0) + 1
    if float(np.prod(span.astype(float))) < 2.0**62:  # pack (i, j, k) into one int64: a 1-D unique
        keys = (cells[:, 0] * span[1] + cells[:, 1]) * span[2] + cells[:, 2]
        _, first = np.unique(keys, return_index=True)
    else:
        _, first = np.unique(cells, axis=0, return_index=True)
    return np.sort(idx[order[first]])


def subsample(rows: np.ndarray, max_rows: int, rng: np.random.Generator) -> np.ndarray:
    """At most `max_rows` of `rows`, drawn without replacement, kept in order."""
    rows = np.asarray(rows)
    if len(rows) <= max_rows:
        return rows
    return np.sort(rng.choice(rows, size=max_rows, replace=False))
