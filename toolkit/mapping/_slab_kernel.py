"""Compiled rasterisation of the correlative search: rotate points about the origin and count
them in height slabs of horizontal cells, in one pass (issue 16).

The search rasterises the frame and its free-space samples once per heading (180 headings, some
10⁵ points each, per frame). In NumPy that is a matrix product, a floor, an in-range mask and a
`bincount`, five passes over the points and four temporaries; it was 1.3 s of a 5 s IMM frame.
Hand-written because no library bins rotated points into a 3-D count grid in one pass.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, nogil=True)
def slab_counts(points: np.ndarray, rotation: np.ndarray, cell_m: float, slab_m: float, n: int,
                n_slabs: int, z0: float) -> np.ndarray:
    """(n_slabs, n, n) float32 counts of `points @ rotation.T`: horizontal cell
    ``floor(x / cell_m) + n // 2`` (centred on the origin), slab ``floor((z - z0) / slab_m)``;
    points outside the grid are dropped."""
    out = np.zeros((n_slabs, n, n), dtype=np.float32)
    half = n // 2
    for p in range(points.shape[0]):
        px, py, pz = points[p, 0], points[p, 1], points[p, 2]
        x = rotation[0, 0] * px + rotation[0, 1] * py + rotation[0, 2] * pz
        y = rotation[1, 0] * px + rotation[1, 1] * py + rotation[1, 2] * pz
        z = rotation[2, 0] * px + rotation[2, 1] * py + rotation[2, 2] * pz
        fi, fj, fk = np.floor(x / cell_m), np.floor(y / cell_m), np.floor((z - z0) / slab_m)
        if not (np.isfinite(fi) and np.isfinite(fj) and np.isfinite(fk)):
            continue
        i, j, k = int(fi) + half, int(fj) + half, int(fk)
        if 0 <= i < n and 0 <= j < n and 0 <= k < n_slabs:
            out[k, i, j] += 1.0
    return out
