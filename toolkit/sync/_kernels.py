"""Compiled per-point pass of the sync stage: decode, point time, mirror angle and flags at once.

`PointJob` (``toolkit.sync.pipeline``) builds the point table of written packets. The NumPy way
takes about a dozen passes over every point (strided field copies, scaling, the time outer
product, `np.interp`, wrapping, flags) and holds the GIL between them, which starves the other
threads of the pipeline. `cartesian_points` does all of it in one loop over the packets'
cartesian point records (Livox data types 0 and 2) with the GIL released. It computes exactly
what the NumPy path computes (same operations in the same order, so the same bits; asserted in
tests/sync/test_kernels.py): ``t = t0 + (offset_s · 1/rate)`` (DESIGN.md §4), the angle of
`AngleTable.angle_at` (``np.interp`` of the unbiased revolutions, wrapped to [0, 2π)) and the
flags of `PointJob`.
"""

from __future__ import annotations

import numpy as np
from numba import njit, types

from toolkit.sync.flags import FLAG_EMPTY as _EMPTY
from toolkit.sync.flags import FLAG_NO_ANGLE as _NO_ANGLE
from toolkit.sync.flags import FLAG_NOMINAL_RATE as _NOMINAL_RATE
from toolkit.sync.flags import FLAG_UNHOMED as _UNHOMED

_TWO_PI = 2 * np.pi
_BELOW_TWO_PI = float(np.nextafter(2 * np.pi, 0.0))


@njit(cache=True, inline="always")
def _int32_le(rows: np.ndarray, r: int, o: int) -> int:
    v = np.int64(rows[r, o]) | (np.int64(rows[r, o + 1]) << 8) | (np.int64(rows[r, o + 2]) << 16) | \
        (np.int64(rows[r, o + 3]) << 24)
    return v - (np.int64(1) << 32) if v >= (np.int64(1) << 31) else v


@njit(cache=True, inline="always")
def _interval(ts: np.ndarray, t: float, i: int) -> int:
    """Largest i with ts[i] <= t (−1 before the first sample), walking on from the previous i
    (point times mostly increase, so this is a step or two; a binary search when they do not)."""
    n = ts.shape[0]
    if i < 0 or i >= n or ts[i] > t:  # binary search: the first index with ts > t, minus one
        lo, hi = 0, n
        while lo < hi:
            mid = (lo + hi) >> 1
            if ts[mid] <= t:
                lo = mid + 1
            else:
                hi = mid
        return lo - 1
    while i + 1 < n and ts[i + 1] <= t:
        i += 1
    return i


def _signature():
    """Compiled (loaded from the on-disk cache after the first run) when this module is imported,
    not at the first call inside a timed pipeline; packet rows of any stride, read-only or not."""
    f64, f32, u16, b1 = (types.Array(t, 1, "C") for t in (types.float64, types.float32, types.uint16, types.boolean))
    return types.UniTuple(types.int64, 5)(
        types.Array(types.uint8, 2, "A", readonly=True), types.Array(types.int64, 1, "A"), f64, f64, f64, u16,
        types.boolean, f64, f64, f64, b1, types.boolean, b1, f64, f64, f64, f64, f32, f64, u16)


@njit(cache=True, inline="always")
def _fill(rows, row_of, record_size, offset_s, t0, inv_rate, pflags, drop_empty, ts, rev, slopes, bad, all_homed,
          homed, out_t, out_x, out_y, out_z, out_i, out_a, out_f):
    n_pk, n_pt = row_of.shape[0], offset_s.shape[0]
    n_ts = ts.shape[0]
    m = 0
    n_empty = n_bad = n_unhomed = n_nominal = 0
    i = 0
    for j in range(n_pk):
        r = row_of[j]
        base_t, inv, pf = t0[j], inv_rate[j], pflags[j]
        for k in range(n_pt):
            o = k * record_size
            xi, yi, zi = _int32_le(rows, r, o), _int32_le(rows, r, o + 4), _int32_le(rows, r, o + 8)
            flags = pf
            if xi == 0 and yi == 0 and zi == 0:
                n_empty += 1
                if drop_empty:
                    continue
                flags |= _EMPTY
            t = base_t + offset_s[k] * inv
            if n_ts < 2:
                ang, ok, h = np.nan, False, False
            else:
                i = _interval(ts, t, i)
                ok = ts[0] <= t <= ts[n_ts - 1]
                if t > ts[n_ts - 1]:
                    v = rev[n_ts - 1]
                elif i < 0:
                    v = rev[0]
                elif i == n_ts - 1 or ts[i] == t:
                    v = rev[i]
                else:  # as np.interp, including its retry from the right end on NaN
                    v = slopes[i] * (t - ts[i]) + rev[i]
                    if np.isnan(v):
                        v = slopes[i] * (t - ts[i + 1]) + rev[i + 1]
                        if np.isnan(v) and rev[i] == rev[i + 1]:
                            v = rev[i]
                ang = v - np.floor(v)
                ang *= _TWO_PI
                ang = min(max(ang, 0.0), _BELOW_TWO_PI)
                if ok and i >= 0 and bad[i]:
                    ok = False
                if not ok:
                    ang = np.nan
                if all_homed:
                    h = True
                else:
                    c = min(max(i, 0), n_ts - 2)
                    h = homed[c] and homed[c + 1]
            if not ok:
                flags |= _NO_ANGLE
                n_bad += 1
            elif not h:
                flags |= _UNHOMED
                n_unhomed += 1
            if flags & _NOMINAL_RATE:
                n_nominal += 1
            out_t[m] = t
            out_x[m] = xi * 1e-3
            out_y[m] = yi * 1e-3
            out_z[m] = zi * 1e-3
            out_i[m] = np.float32(rows[r, o + 12])
            out_a[m] = ang
            out_f[m] = flags
            m += 1
    return m, n_empty, n_bad, n_unhomed, n_nominal


# one kernel per record size: a constant stride lets the compiler fold the field offsets (2× faster)
@njit([_signature()], nogil=True, cache=True)
def _points13(rows, row_of, offset_s, t0, inv_rate, pflags, drop_empty, ts, rev, slopes, bad, all_homed, homed,
              out_t, out_x, out_y, out_z, out_i, out_a, out_f):
    return _fill(rows, row_of, 13, offset_s, t0, inv_rate, pflags, drop_empty, ts, rev, slopes, bad, all_homed,
                 homed, out_t, out_x, out_y, out_z, out_i, out_a, out_f)


@njit([_signature()], nogil=True, cache=True)
def _points14(rows, row_of, offset_s, t0, inv_rate, pflags, drop_empty, ts, rev, slopes, bad, all_homed, homed,
              out_t, out_x, out_y, out_z, out_i, out_a, out_f):
    return _fill(rows, row_of, 14, offset_s, t0, inv_rate, pflags, drop_empty, ts, rev, slopes, bad, all_homed,
                 homed, out_t, out_x, out_y, out_z, out_i, out_a, out_f)


_BY_RECORD_SIZE = {13: _points13, 14: _points14}


def cartesian_points(rows: np.ndarray, row_of: np.ndarray, record_size: int, offset_s: np.ndarray,
                     t0: np.ndarray, inv_rate: np.ndarray, pflags: np.ndarray, drop_empty: bool,
                     ts: np.ndarray, rev: np.ndarray, slopes: np.ndarray, bad: np.ndarray, all_homed: bool,
                     homed: np.ndarray, *out: np.ndarray) -> tuple[int, int, int, int, int]:
    """Fill the output columns `out` (t, x, y, z, intensity, angle, flags) from packets
    ``rows[row_of[j]]`` (point records of `record_size` bytes, 13 or 14: int32 x, y, z mm, uint8
    reflectivity), packet j at time ``t0[j]``, without the GIL.

    `ts`, `rev`, `slopes` are the encoder table (`AngleTable`; `slopes()` is np.interp's
    per-interval slope, so no division per point); `bad` marks intervals without an angle (True
    at i: none between ts[i] and ts[i+1]). Returns (rows written, empty returns, written without
    angle, written unhomed, written at a nominal rate).
    """
    return _BY_RECORD_SIZE[record_size](rows, row_of, offset_s, t0, inv_rate, pflags, drop_empty, ts, rev,
                                        slopes, bad, all_homed, homed, *out)
