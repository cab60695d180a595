"""Mirror-controller encoder packets (DESIGN.md §4; paper §4: angle + timestamp at 1 kHz over UDP).

Wire format, little-endian, 24 bytes::

    magic b"ENC1" | seq u32 (wraps) | time_us u64 | count u32 (0…N-1) | flags u8 | 3 reserved

`time_us` is the controller clock in µs since boot; the controller raises PPS at every whole
second of it. `count` is the incremental encoder count (0 at the zero pulse): the count of the
cell the mirror is in, i.e. floor of the continuous position in counts.

Public API
----------
- ``ENCODER_DTYPE``: packed structured dtype of one packet.
- ``FLAG_HOMED``, ``FLAG_ZERO_PULSE``, ``FLAG_PPS``: bits of ``flags``.
- ``encode_encoder_packets(seq, time_us, count, flags=FLAG_HOMED) -> np.ndarray (P, 24) uint8``
- ``decode_encoder_packets(payloads) -> EncoderSamples`` where ``payloads`` is a (P, 24) uint8
  array, a bytes object of concatenated packets, or a list of bytes. Packets without the magic
  are dropped and counted in ``EncoderSamples.n_malformed``.
- ``read_encoder_log(path) -> EncoderSamples``: a raw log of concatenated 24-byte packets
  (``.enc``/``.bin``), written by ``write_encoder_log(path, payloads)`` (atomic).
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass, field

import numpy as np

from toolkit.errors import InputError
from toolkit.io.atomic import atomic_path

log = logging.getLogger(__name__)

MAGIC = b"ENC1"
PACKET_SIZE = 24
FLAG_HOMED = 0x01
FLAG_ZERO_PULSE = 0x02
FLAG_PPS = 0x04

ENCODER_DTYPE = np.dtype(
    {
        "names": ["magic", "seq", "time_us", "count", "flags", "reserved"],
        "formats": ["S4", "<u4", "<u8", "<u4", "u1", "V3"],
        "offsets": [0, 4, 8, 16, 20, 21],
        "itemsize": PACKET_SIZE,
    }
)


@dataclass
class EncoderSamples:
    """Decoded encoder packets (arrays of equal length, in input order)."""

    seq: np.ndarray  # uint32
    time_us: np.ndarray  # uint64
    count: np.ndarray  # uint32
    flags: np.ndarray  # uint8
    host_time: np.ndarray | None = None  # float64 s, when known (pcap arrival)
    n_malformed: int = 0
    malformed_index: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))

    def __len__(self) -> int:
        return int(self.seq.shape[0])

    def select(self, mask: np.ndarray) -> EncoderSamples:
        """Rows where `mask` is true (or at the given indices)."""
        return EncoderSamples(
            self.seq[mask], self.time_us[mask], self.count[mask], self.flags[mask],
            None if self.host_time is None else self.host_time[mask], self.n_malformed,
            self.malformed_index,
        )

    @staticmethod
    def concatenate(parts: list[EncoderSamples]) -> EncoderSamples:
        """Join several sample sets (host_time kept only if all have it)."""
        if not parts:
            return empty_samples()
        ht = None
        if all(p.host_time is not None for p in parts):
            ht = np.concatenate([p.host_time for p in parts])
        return EncoderSamples(
            np.concatenate([p.seq for p in parts]), np.concatenate([p.time_us for p in parts]),
            np.concatenate([p.count for p in parts]), np.concatenate([p.flags for p in parts]),
            ht, sum(p.n_malformed for p in parts),
        )


def empty_samples() -> EncoderSamples:
    """A sample set with no rows."""
    return EncoderSamples(np.zeros(0, np.uint32), np.zeros(0, np.uint64), np.zeros(0, np.uint32),
                          np.zeros(0, np.uint8), np.zeros(0, np.float64))


def encode_encoder_packets(seq, time_us, count, flags=FLAG_HOMED) -> np.ndarray:
    """Encode P encoder packets into a (P, 24) uint8 array (DESIGN.md §4).

    `seq` is taken modulo 2**32 (so a running counter wraps as on the controller); scalars
    broadcast.
    """
    time_us = np.asarray(time_us)
    seq, time_us, count, flags = np.broadcast_arrays(np.asarray(seq), time_us, np.asarray(count), np.asarray(flags))
    n = seq.shape[0] if seq.ndim else 1
    rec = np.zeros(n, dtype=ENCODER_DTYPE)
    rec["magic"] = MAGIC
    rec["seq"] = (np.asarray(seq, dtype=np.int64).reshape(-1) % (1 << 32)).astype(np.uint32)
    rec["time_us"] = np.asarray(time_us).reshape(-1).astype(np.uint64)
    rec["count"] = np.asarray(count).reshape(-1).astype(np.uint32)
    rec["flags"] = np.asarray(flags).reshape(-1).astype(np.uint8)
    return rec.view(np.uint8).reshape(n, PACKET_SIZE)


def _as_matrix(payloads) -> np.ndarray:
    if isinstance(payloads, np.ndarray):
        arr = payloads
        if arr.ndim == 1:
            arr = arr.reshape(-1, PACKET_SIZE) if arr.size % PACKET_SIZE == 0 else arr
    elif isinstance(payloads, (bytes, bytearray, memoryview)):
        arr = np.frombuffer(payloads, dtype=np.uint8)
        if arr.size % PACKET_SIZE:
            raise InputError(f"encoder payload: length {arr.size} is not a multiple of {PACKET_SIZE}")
        arr = arr.reshape(-1, PACKET_SIZE)
    else:
        lst = list(payloads)
        good = [p for p in lst if len(p) == PACKET_SIZE]
        arr = np.frombuffer(b"".join(good), dtype=np.uint8).reshape(-1, PACKET_SIZE)
    if arr.ndim != 2 or arr.shape[1] != PACKET_SIZE:
        raise InputError(f"encoder payload: expected rows of {PACKET_SIZE} bytes, got shape {arr.shape}")
    return np.ascontiguousarray(arr, dtype=np.uint8)


def decode_encoder_packets(payloads, host_time: np.ndarray | None = None) -> EncoderSamples:
    """Decode encoder packets (vectorised over a (P, 24) buffer); bad-magic rows are dropped."""
    arr = _as_matrix(payloads)
    rec = arr.view(ENCODER_DTYPE).reshape(-1)
    ok = rec["magic"] == MAGIC
    bad = np.flatnonzero(~ok)
    if bad.size:
        log.warning("%d encoder packets without magic %r dropped (first at packet %d)", bad.size, MAGIC, bad[0])
    rec = rec[ok]
    ht = None if host_time is None else np.asarray(host_time, dtype=np.float64)[ok]
    return EncoderSamples(
        rec["seq"].astype(np.uint32), rec["time_us"].astype(np.uint64), rec["count"].astype(np.uint32),
        rec["flags"].astype(np.uint8), ht, int(bad.size), bad,
    )


def write_encoder_log(path: str | os.PathLike, payloads: np.ndarray) -> None:
    """Write concatenated 24-byte encoder packets to a raw log file (atomic)."""
    arr = _as_matrix(payloads)
    with atomic_path(path) as tmp:
        tmp.write_bytes(arr.tobytes())


def read_encoder_log(path: str | os.PathLike) -> EncoderSamples:
    """Read a raw encoder log (concatenated 24-byte packets); no host times."""
    data = np.fromfile(path, dtype=np.uint8)
    if data.size % PACKET_SIZE:
        raise InputError(f"{path}: byte offset {data.size - data.size % PACKET_SIZE}: truncated encoder packet "
                         f"(file length {data.size} is not a multiple of {PACKET_SIZE})")
    rec = data.reshape(-1, PACKET_SIZE).view(ENCODER_DTYPE).reshape(-1)
    bad = np.flatnonzero(rec["magic"] != MAGIC)
    if bad.size == rec.size and rec.size:
        raise InputError(f"{path}: byte offset 0: not an encoder log (magic {MAGIC!r} missing)")
    samples = decode_encoder_packets(data.reshape(-1, PACKET_SIZE))
    samples.host_time = None
    return samples
