"""Compiled classic-pcap record framing (used by ``toolkit.io.pcap``).

The record-header walk is the only per-packet loop of the pcap reader. In Python it holds the GIL
for ~0.7 µs per record, which starves the other threads of the sync pipeline; this kernel runs it
(and the header-word reads) compiled and without the GIL.
"""

from __future__ import annotations

import numpy as np
from numba import njit, types

_I64S = types.Array(types.int64, 1, "C")
#: compiled (or loaded from the on-disk cache) at import, not at the first call inside a pipeline
_SIGNATURES = [types.Tuple((_I64S, _I64S, _I64S, _I64S, types.int64, types.int64))(
    types.Array(types.uint8, 1, "C", readonly=True), types.boolean, types.int64)]


@njit(inline="always")
def _u32(buf, p, big_endian):
    """Unsigned 32-bit word at byte `p` of `buf` (in the file's byte order), as int64."""
    b0, b1, b2, b3 = np.int64(buf[p]), np.int64(buf[p + 1]), np.int64(buf[p + 2]), np.int64(buf[p + 3])
    if big_endian:
        return (b0 << 24) | (b1 << 16) | (b2 << 8) | b3
    return (b3 << 24) | (b2 << 16) | (b1 << 8) | b0


@njit(_SIGNATURES, nogil=True, cache=True)
def frame_records(buf: np.ndarray, big_endian: bool, max_record: int
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, int, int]:
    """Frame the complete pcap records at the start of `buf` (uint8; the first byte is a record header).

    Returns ``(start, ts_sec, ts_frac, incl_len, stop, error)``: int64 arrays (one entry per
    complete record: its offset in `buf` and its header words), ``stop`` = offset of the first
    incomplete record (``buf.size`` when all are complete), and ``error`` = offset of the first
    record whose incl_len exceeds `max_record` (framing stops there; the arrays are then empty),
    else -1.
    """
    size = buf.shape[0]
    n = 0
    pos = 0
    error = -1
    while pos + 16 <= size:  # pass 1: count, so that the arrays are allocated at their exact size
        incl = _u32(buf, pos + 8, big_endian)
        if incl > max_record:
            error = pos
            break
        nxt = pos + 16 + incl
        if nxt > size:
            break
        n += 1
        pos = nxt
    if error >= 0:
        n = 0
    start = np.empty(n, np.int64)
    ts_sec = np.empty(n, np.int64)
    ts_frac = np.empty(n, np.int64)
    incl_len = np.empty(n, np.int64)
    p = 0
    for i in range(n):  # pass 2: the same records, now storing their headers
        start[i] = p
        ts_sec[i] = _u32(buf, p, big_endian)
        ts_frac[i] = _u32(buf, p + 4, big_endian)
        incl_len[i] = _u32(buf, p + 8, big_endian)
        p += 16 + incl_len[i]
    return start, ts_sec, ts_frac, incl_len, pos, error
