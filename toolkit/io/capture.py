"""Capture readers behind one contract, so `toolkit.sync` does not care where data came from.

``open_capture(path, encoder_log=None, ...)`` picks a reader from the registry by file type
and returns an object with ``iter_chunks() -> Iterator[CaptureChunk]``; each chunk holds the
Livox packets (``LidarPackets``: host arrival time, timestamp type, raw stamp and decoded
points) and the encoder samples (``toolkit.io.encoder.EncoderSamples`` with host times) that
arrived in one block of the recording, in arrival order.

==============  =================================================================================
reader          source
==============  =================================================================================
``pcap``        ``.pcap`` / ``.pcapng``: Livox and encoder UDP streams demultiplexed by port
``lvx``         ``.lvx`` (v1.0/v1.1) + an encoder log (pcap of encoder packets or a raw ``.enc``
                log); LVX has no host clock, so its frame times are placed at ``lvx_start``
                (default: the first encoder sample), good to ±0.3 s, enough to resolve seconds
``bag``         ROS1 ``.bag`` / ROS2 bag directory with livox CustomMsg (header stamp = host
                time, timebase + offset_time = Livox stamp) + an encoder log as above
==============  =================================================================================

``register_reader(name, suffixes, factory)`` adds a reader.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from toolkit.errors import InputError
from toolkit.io import encoder as enc_io
from toolkit.io import livox as livox_io
from toolkit.io import pcap as pcap_io

log = logging.getLogger(__name__)


def _raw_rows(a: np.ndarray) -> np.ndarray:
    """(P, bytes) uint8 view of (P, N) structured records: a view when each row's records are
    contiguous (also inside a larger packet buffer), else a copy."""
    if a.ndim == 2 and a.strides[-1] == a.dtype.itemsize:
        return a.view(np.uint8)
    return np.ascontiguousarray(a).view(np.uint8).reshape(a.shape[0], -1)


def _metre_columns(xi: np.ndarray, yi: np.ndarray, zi: np.ndarray, refl: np.ndarray, drop_empty: bool
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(x, y, z metres, reflectivity, empty mask) from flat int32 millimetre columns; with
    `drop_empty` the no-return points are left out (selected on the ints, before the float copy)."""
    empty = (xi | yi | zi) == 0
    if drop_empty and empty.any():
        keep = np.flatnonzero(~empty)
        xi, yi, zi, refl = xi[keep], yi[keep], zi[keep], refl[keep]
    return xi * 1e-3, yi * 1e-3, zi * 1e-3, refl, empty


def _part_positions(lengths: list[int], idx: np.ndarray) -> list[tuple[int, np.ndarray, slice | np.ndarray]]:
    """For global packet indices `idx` into parts of `lengths`: (part, local indices, where they
    go in the output: a slice when they are one run, else positions)."""
    offs = np.cumsum([0] + lengths)
    pid = np.searchsorted(offs[1:], idx, side="right")
    out = []
    for k in range(len(lengths)):
        pos = np.flatnonzero(pid == k)
        if pos.size:
            dest = slice(int(pos[0]), int(pos[-1]) + 1) if pos[-1] - pos[0] + 1 == pos.size else pos
            out.append((k, idx[pos] - offs[k], dest))
    return out


@dataclass
class LidarPackets:
    """Livox packets (or packet-like groups of points) in arrival order.

    Points are kept either as the packets' structured point records (``points`` (P, N),
    ``data_type``; decoded only when written) or as ``xyz`` (P, N, 3) metres + ``reflectivity``
    (P, N). Point k of packet p is ``point_offset_ns[k]`` (Livox clock) after ``stamp_ns[p]``.
    ``packet_interval_ns`` is the spacing of consecutive packets in the Livox clock (None when the
    source does not keep the packet grid, e.g. bags), used to measure the Livox clock rate.
    """

    host_time: np.ndarray
    timestamp_type: np.ndarray
    stamp_ns: np.ndarray  # int64
    point_offset_ns: np.ndarray
    packet_interval_ns: float | None
    points: np.ndarray | None = None
    data_type: int | None = None
    xyz: np.ndarray | None = None
    reflectivity: np.ndarray | None = None
    file_offset: np.ndarray | None = None

    def __len__(self) -> int:
        return int(self.host_time.shape[0])

    @property
    def points_per_packet(self) -> int:
        """Points in each packet (dual returns counted twice)."""
        return int(self.point_offset_ns.shape[0])

    def select(self, mask) -> LidarPackets:
        """Packets where `mask` is true (or at the given indices)."""
        def sub(a):
            if a is None:
                return None
            if a.dtype.names:  # structured records: select raw byte rows (much faster)
                return _raw_rows(a)[mask].view(a.dtype).reshape((-1,) + a.shape[1:])
            return a[mask]

        return LidarPackets(self.host_time[mask], self.timestamp_type[mask], self.stamp_ns[mask],
                            self.point_offset_ns, self.packet_interval_ns, sub(self.points), self.data_type,
                            sub(self.xyz), sub(self.reflectivity), sub(self.file_offset))

    @staticmethod
    def concatenate(parts: list[LidarPackets]) -> LidarPackets:
        """Join packet sets of the same layout."""
        parts = [p for p in parts if p is not None]
        if len(parts) == 1:
            return parts[0]

        def cat(name):
            vals = [getattr(p, name) for p in parts]
            return None if any(v is None for v in vals) else np.concatenate(vals)

        p0 = parts[0]
        return LidarPackets(cat("host_time"), cat("timestamp_type"), cat("stamp_ns"), p0.point_offset_ns,
                            p0.packet_interval_ns, cat("points"), p0.data_type, cat("xyz"), cat("reflectivity"),
                            cat("file_offset"))

    @staticmethod
    def take(parts: list[LidarPackets], idx: np.ndarray) -> LidarPackets:
        """Packets at global indices `idx` (in that order) of the concatenation of `parts`, one copy."""
        if len(parts) == 1:
            p = parts[0]
            if idx.size == len(p) and np.array_equal(idx, np.arange(len(p))):
                return p
            return p.select(idx)
        where = _part_positions([len(p) for p in parts], idx)

        def gather(name):
            vals = [getattr(p, name) for p in parts]
            if any(v is None for v in vals):
                return None
            dt = vals[0].dtype
            raw = [_raw_rows(v) if dt.names else v for v in vals]
            out = np.empty((idx.size,) + raw[0].shape[1:], raw[0].dtype)
            for k, local, dest in where:  # row copies of plain bytes (structured copies are slow)
                out[dest] = raw[k][local]
            return out.view(dt).reshape((idx.size,) + vals[0].shape[1:]) if dt.names else out

        p0 = parts[0]
        return LidarPackets(gather("host_time"), gather("timestamp_type"), gather("stamp_ns"), p0.point_offset_ns,
                            p0.packet_interval_ns, gather("points"), p0.data_type, gather("xyz"),
                            gather("reflectivity"), gather("file_offset"))

    def cartesian_records(self) -> tuple[int, list[tuple[np.ndarray, np.ndarray]]] | None:
        """The cartesian point records (data types 0 and 2: int32 x, y, z mm, uint8 reflectivity
        first) as (record bytes, runs), else None. Each run is (uint8 rows, row of each packet)
        and the runs follow one another in packet order."""
        if self.points is None or self.data_type not in (0, 2):
            return None
        return self.points.dtype.itemsize, [(_raw_rows(self.points), np.arange(len(self)))]

    def flat_columns(self, drop_empty: bool = False
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(x, y, z metres float64, reflectivity u8, empty mask) flattened over packets and points.

        With `drop_empty` the coordinate and reflectivity columns leave out the empty (no-return)
        points; the mask still covers all points.
        """
        if self.points is not None and self.data_type in (0, 2):
            b = self.points  # (P, N), possibly a strided view into the packet rows
            # the 13-byte records leave the int32 fields unaligned: one strided copy each into
            # contiguous arrays, then every further operation runs on aligned memory
            xi, yi, zi, refl = (np.ascontiguousarray(b[k]).reshape(-1) for k in ("x", "y", "z", "reflectivity"))
            return _metre_columns(xi, yi, zi, refl, drop_empty)
        if self.points is not None:
            dec = livox_io.LivoxPackets(*(np.zeros(len(self), np.uint8),) * 3, np.zeros(len(self), np.uint32),
                                        self.timestamp_type, self.data_type, np.zeros((len(self), 8), np.uint8),
                                        self.points)
            xyz, refl = dec.points_xyz().reshape(-1, 3), dec.reflectivity().reshape(-1)
        else:
            xyz, refl = self.xyz.reshape(-1, 3), self.reflectivity.reshape(-1)
        empty = ~np.any(xyz != 0.0, axis=1)
        if drop_empty:
            xyz, refl = xyz[~empty], refl[~empty]
        return xyz[:, 0].copy(), xyz[:, 1].copy(), xyz[:, 2].copy(), refl, empty


class PacketSelection:
    """Packets at global indices `idx` of the concatenation of `parts`, not copied out yet.

    `flat_columns` decodes the coordinates straight from the parts' packet records (one strided
    gather per field) instead of first copying whole packets together (`LidarPackets.take`).
    """

    def __init__(self, parts: list[LidarPackets], idx: np.ndarray) -> None:
        self.parts, self.idx = list(parts), np.asarray(idx, np.int64)
        p0 = self.parts[0]
        self.point_offset_ns, self.packet_interval_ns = p0.point_offset_ns, p0.packet_interval_ns
        self.points_per_packet = p0.points_per_packet

    def __len__(self) -> int:
        return int(self.idx.size)

    def packets(self) -> LidarPackets:
        """The selected packets as one LidarPackets (copied)."""
        return LidarPackets.take(self.parts, self.idx)

    def cartesian_records(self) -> tuple[int, list[tuple[np.ndarray, np.ndarray]]] | None:
        """As `LidarPackets.cartesian_records` of the selected packets: one run per part, its rows
        in place, when each part's packets are one stretch of the selection (the usual case),
        else the rows of all parts copied together (plain byte rows, one copy)."""
        if not all(p.points is not None and p.data_type in (0, 2) for p in self.parts):
            return None
        size = self.parts[0].points.dtype.itemsize
        where = _part_positions([len(p) for p in self.parts], self.idx)
        starts = [dest.start if isinstance(dest, slice) else -1 for _, _, dest in where]
        if starts == sorted(starts) and -1 not in starts:
            return size, [(_raw_rows(self.parts[part].points), local) for part, local, _ in where]
        rows = np.empty((len(self), self.points_per_packet * size), np.uint8)
        for part, local, dest in where:
            rows[dest] = _raw_rows(self.parts[part].points)[local]
        return size, [(rows, np.arange(len(self)))]

    def flat_columns(self, drop_empty: bool = False
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """As `LidarPackets.flat_columns` of the selected packets."""
        if not all(p.points is not None and p.data_type in (0, 2) for p in self.parts):
            return self.packets().flat_columns(drop_empty)
        n, k = self.points_per_packet, len(self)
        where = _part_positions([len(p) for p in self.parts], self.idx)
        cols = []
        for name, typ in (("x", np.int32), ("y", np.int32), ("z", np.int32), ("reflectivity", np.uint8)):
            if len(where) == 1:  # one part: its rows are the whole output
                part, local, _ = where[0]
                col = self.parts[part].points[name][local]  # row gather (np.take is ~5x slower here)
            else:
                col = np.empty((k, n), typ)
                for part, local, dest in where:
                    col[dest] = self.parts[part].points[name][local]
            cols.append(col.reshape(-1))
        return _metre_columns(*cols, drop_empty)


@dataclass
class CaptureChunk:
    """What arrived in one block of the recording."""

    lidar: LidarPackets | None
    encoder: enc_io.EncoderSamples | None
    n_foreign: int = 0  # lidar-port datagrams that are not Livox packets of the capture's data type
    #: file offset of each encoder sample's record (arrival order shared with `lidar.file_offset`),
    #: None when the source has no common arrival order of both streams (LVX, bags)
    encoder_offset: np.ndarray | None = None


def lidar_packets_from_rows(rows: np.ndarray, host_time: np.ndarray, file_offset: np.ndarray | None = None
                            ) -> LidarPackets:
    """Decode (P, L) Livox payload rows of one data type into LidarPackets."""
    dec = livox_io.decode_livox_packets(rows)
    n = livox_io.POINTS_PER_PACKET[dec.data_type]
    interval = n * livox_io.point_interval_ns(dec.data_type)
    return LidarPackets(np.asarray(host_time, np.float64), dec.timestamp_type, dec.stamp_ns(), dec.point_offsets_ns(),
                        interval, points=dec.points, data_type=dec.data_type, file_offset=file_offset)


#: a PPS stamp (ns since the last edge) beyond this is no Livox stamp: a missed PPS lets the fraction
#: pass 1 s by whole seconds, garbage (a random 64-bit word) is nowhere near it
MAX_PPS_FRACTION_NS = 3600 * 1_000_000_000


#: Livox point fields that no real return exceeds, per data type: (offset in the record, dtype,
#: limit). Coordinates and depths stay within 1 km (the longest-range Livox reaches 500 m), zenith
#: within 180°, azimuth below 360° (both ×0.01°).
_POINT_LIMITS = {
    0: [(0, "<i4", 1_000_000), (4, "<i4", 1_000_000), (8, "<i4", 1_000_000)],
    1: [(0, "<u4", 1_000_000), (4, "<u2", 18_000), (6, "<u2", 35_999)],
    3: [(0, "<u4", 1_000_000), (4, "<u2", 18_000), (6, "<u2", 35_999)],
    4: [(o, "<i4", 1_000_000) for o in (0, 4, 8, 14, 18, 22)],
    5: [(0, "<u2", 18_000), (2, "<u2", 35_999), (4, "<u4", 1_000_000), (10, "<u4", 1_000_000)],
}
_POINT_LIMITS[2] = _POINT_LIMITS[0]


def _points_plausible(rows: np.ndarray, data_type: int) -> np.ndarray:
    """Per packet: four of its points (first, quarter, half, three quarters) have fields no real
    return exceeds. Garbage passes with a chance of about 1e-13 (random int32 within ±1 km: 5e-4
    per field); a real packet always does. Four points, not all: a check over every point would
    be a pass over all the data that the compiled decode avoids."""
    size = livox_io.point_dtype(data_type).itemsize
    n = livox_io.POINTS_PER_PACKET[data_type]
    ok = np.ones(rows.shape[0], bool)
    for k in (0, n // 4, n // 2, 3 * n // 4):
        for off, typ, limit in _POINT_LIMITS[data_type]:
            o = livox_io.HEADER_SIZE + k * size + off
            w = np.dtype(typ).itemsize
            v = np.ascontiguousarray(rows[:, o:o + w]).view(typ).reshape(-1).astype(np.int64)
            ok &= np.abs(v) <= limit
    return ok


def _gps_stamp_ok(raw: np.ndarray) -> np.ndarray:
    """Plausible GPS stamps (timestamp_type 3: month 1-12, day 1-31, hour 0-23, µs within the hour)."""
    us = raw[:, 4].astype(np.int64) | raw[:, 5].astype(np.int64) << 8 | raw[:, 6].astype(np.int64) << 16 | \
        raw[:, 7].astype(np.int64) << 24
    return (raw[:, 1] >= 1) & (raw[:, 1] <= 12) & (raw[:, 2] >= 1) & (raw[:, 2] <= 31) & (raw[:, 3] < 24) & \
        (us < 3_600_000_000)


class _LivoxDecoder:
    """Validates and decodes the Livox stream of one device; keeps the data type of its first packets.

    A datagram is a packet of the capture's Livox stream when it has the stream's length, protocol
    version 5, a data type of that length, a plausible stamp (PPS fraction below an hour, GPS
    date fields in range) and plausible points (`_points_plausible`); other datagrams on the port are counted (``foreign``), not decoded.
    Packets of a timestamp type the toolkit does not support are dropped and counted (an error only
    when the whole capture is of that type). Several devices on one port are told apart by their
    source (IPv4 address and UDP port; the device index in LVX): the one chosen by `lidar` (its
    address ``IP`` or ``IP:PORT``, or for LVX its broadcast code / serial number), by default the one
    sending the most packets in the first block; the others are counted per device in `stats`.
    """

    def __init__(self, path, lidar: str | None = None, names: dict[int, str] | None = None,
                 stats: dict | None = None):
        self.path = path
        self.lidar = None if lidar is None else str(lidar)
        self.names = names
        self.stats = {} if stats is None else stats
        self.length: int | None = None
        self.data_type: int | None = None
        self.device: int | None = None
        self.datagrams = 0
        self.valid = 0
        self.first_offset: int | None = None
        self.bad_ts: tuple[int, int] | None = None  # (file offset, timestamp type) of the first unsupported
        self.n_bad_ts = 0

    def _name(self, key: int) -> str:
        if self.names is not None:
            return self.names.get(key, f"device {key}")
        import ipaddress

        return f"{ipaddress.IPv4Address(key >> 16)}:{key & 0xFFFF}"

    def _matches(self, key: int) -> bool:
        name = self._name(key)
        return self.lidar in (name, name.rsplit(":", 1)[0]) or (self.names is not None and self.lidar == str(key))

    def _count(self, key: str, n: int) -> None:
        if n:
            self.stats[key] = self.stats.get(key, 0) + int(n)

    def __call__(self, batch: pcap_io.UdpBatch) -> tuple[LidarPackets | None, int]:
        if len(batch) == 0:
            return None, 0
        self.datagrams += len(batch)
        if self.first_offset is None:
            self.first_offset = int(batch.file_offset[0])
        if self.length is None:
            lengths, counts = np.unique(batch.payload_length, return_counts=True)
            cand = [(c, ln) for ln, c in zip(lengths, counts, strict=True) if livox_io.data_types_for_length(ln)]
            if not cand:
                raise InputError(f"{self.path}: byte offset {int(batch.file_offset[0])}: the Livox port carries no "
                                 f"Livox SDK v1 packets (payload lengths {lengths.tolist()[:5]})")
            self.length = int(max(cand)[1])
        mask, rows = batch.rows(self.length)
        foreign = int((~mask).sum())
        idx = np.flatnonzero(mask)
        if rows.shape[0] == 0:
            return None, foreign
        # what is not a Livox SDK v1 point packet of this stream's length at all
        good = (rows[:, 0] == 5) & np.isin(rows[:, 9], livox_io.data_types_for_length(self.length))
        if self.data_type is not None:
            good &= rows[:, 9] == self.data_type
        elif np.any(good):  # 1362 B is types 2 and 4: keep the first one seen
            self.data_type = int(rows[np.flatnonzero(good)[0], 9])
            good &= rows[:, 9] == self.data_type
        foreign += int((~good).sum())
        # packets of an unsupported timestamp type: dropped and counted
        ts = rows[:, 8]
        bad_ts = good & ~np.isin(ts, livox_io.SUPPORTED_TIMESTAMP_TYPES)
        if np.any(bad_ts):
            self.n_bad_ts += int(bad_ts.sum())
            self._count("livox_unsupported_timestamp_type", int(bad_ts.sum()))
            if self.bad_ts is None:
                i = int(np.flatnonzero(bad_ts)[0])
                where = batch.payload_file_offset if batch.payload_file_offset is not None else batch.file_offset
                self.bad_ts = (int(where[idx[i]]) + 8, int(ts[i]))
            good &= ~bad_ts
        # implausible stamps: malformed packets, rejected (never merged into the stream)
        stamp = rows[:, 10:18]
        bad = np.zeros(good.shape, bool)
        pps = good & (ts == livox_io.TS_PPS)
        if np.any(pps):
            frac = np.ascontiguousarray(stamp[pps]).view("<u8").reshape(-1)
            bad[np.flatnonzero(pps)[frac >= MAX_PPS_FRACTION_NS]] = True
        gps = good & (ts == livox_io.TS_GPS)
        if np.any(gps):
            bad[np.flatnonzero(gps)[~_gps_stamp_ok(stamp[gps])]] = True
        if np.any(bad):
            self._count("livox_invalid_packets", int(bad.sum()))
            good &= ~bad
        if np.any(good):  # implausible points: garbage that happens to look like a header
            bad = good & ~_points_plausible(rows, self.data_type)
            if np.any(bad):
                self._count("livox_invalid_packets", int(bad.sum()))
                good &= ~bad
        # one device: by source address (or LVX device index)
        src_ip = batch.src_ip[idx].astype(np.int64) if batch.src_ip is not None else np.zeros(idx.size, np.int64)
        key = (src_ip << 16) | batch.src_port[idx].astype(np.int64)
        if np.any(good):
            uk, cnt = np.unique(key[good], return_counts=True)
            seen = self.stats.setdefault("livox_devices", {})
            for k, c in zip(uk.tolist(), cnt.tolist(), strict=True):
                seen[self._name(k)] = seen.get(self._name(k), 0) + c
            if self.device is None:
                pick = [k for k in uk.tolist() if self._matches(k)] if self.lidar is not None else \
                    [int(uk[np.argmax(cnt)])]
                if pick:
                    self.device = pick[0]
                    self.stats["livox_device"] = self._name(self.device)
            other = good & (key != (-1 if self.device is None else self.device))
            self._count("livox_other_device_packets", int(other.sum()))
            good &= ~other
        if not np.all(good):
            rows, idx = rows[good], idx[good]
        if rows.shape[0] == 0:
            return None, foreign
        self.valid += rows.shape[0]
        return lidar_packets_from_rows(rows, batch.host_time[idx], batch.file_offset[idx]), foreign

    def check(self) -> None:
        """Raise when the Livox stream carried datagrams but none was a usable Livox packet."""
        if not self.datagrams or self.valid:
            return
        if self.lidar is not None and self.device is None and self.stats.get("livox_devices"):
            raise InputError(f"{self.path}: no Livox device {self.lidar!r} on the Livox port; devices seen: "
                             f"{', '.join(sorted(self.stats['livox_devices']))}")
        if self.bad_ts is not None:
            off, typ = self.bad_ts
            raise InputError(f"{self.path}: byte offset {off}: Livox timestamp_type {typ} is not supported "
                             f"(supported: {', '.join(map(str, livox_io.SUPPORTED_TIMESTAMP_TYPES))}); "
                             f"all {self.n_bad_ts} packets have it")
        raise InputError(f"{self.path}: byte offset {self.first_offset}: none of the {self.datagrams} datagrams "
                         f"on the Livox port is a Livox SDK v1 point packet (unknown data type or length)")


def _port(value, name: str) -> int:
    """A UDP port number (1-65535), else an InputError naming the option."""
    try:
        port = int(value)
    except (TypeError, ValueError):
        raise InputError(f"{name}: {value!r} is not a UDP port number") from None
    if not 1 <= port <= 65535 or port != value:
        raise InputError(f"{name}: {value!r} is not a UDP port number (1-65535)")
    return port


class PcapCapture:
    """pcap/pcapng with the Livox and encoder streams (DESIGN.md §4 ports by default)."""

    kind = "pcap"

    def __init__(self, path: str | os.PathLike, livox_port: int = 56001, encoder_port: int = 10001,
                 by: str = "dst", chunk_bytes: int = 8 << 20, lidar: str | None = None, **_):
        self.path = Path(path)
        self.ports = {"livox": _port(livox_port, "livox_port"), "encoder": _port(encoder_port, "encoder_port")}
        self.lidar = lidar
        self.by = by
        self.chunk_bytes = chunk_bytes
        self.stats: dict = {}  # reader counters (records, truncated_records, ...), filled while reading

    def iter_chunks(self) -> Iterator[CaptureChunk]:
        """Chunks in file (arrival) order."""
        dec = _LivoxDecoder(self.path, self.lidar, stats=self.stats)
        seen = False
        for block in pcap_io.iter_streams(self.path, self.ports, self.by, self.chunk_bytes, self.stats):
            lid, foreign = dec(block["livox"])
            e = block["encoder"]
            enc = None
            enc_offset = np.zeros(0, np.int64)
            if len(e):
                mask, rows = e.rows(enc_io.PACKET_SIZE)
                enc = enc_io.decode_encoder_packets(rows, e.host_time[mask])
                enc_offset = np.delete(e.file_offset[mask], enc.malformed_index)
                enc.n_malformed += int((~mask).sum())
            seen |= lid is not None or enc is not None
            yield CaptureChunk(lid, enc, foreign, enc_offset)
        dec.check()
        if not seen:
            raise InputError(f"{self.path}: no Livox (UDP port {self.ports['livox']}) or encoder (UDP port "
                             f"{self.ports['encoder']}) packets; set the ports")


def _encoder_chunks(path: str | os.PathLike, encoder_port: int = 10001, by: str = "dst"
                    ) -> Iterator[enc_io.EncoderSamples]:
    """Encoder samples from a pcap (with host times) or a raw .enc log (host time = controller time)."""
    p = Path(path)
    if p.suffix.lower() in (".pcap", ".pcapng", ".cap"):
        for block in pcap_io.iter_streams(p, {"encoder": encoder_port}, by):
            e = block["encoder"]
            mask, rows = e.rows(enc_io.PACKET_SIZE)
            if rows.shape[0]:
                yield enc_io.decode_encoder_packets(rows, e.host_time[mask])
        return
    s = enc_io.read_encoder_log(p)
    s.host_time = s.time_us.astype(np.float64) * 1e-6
    yield s


class LvxCapture:
    """LVX file + encoder log; see the module docstring for the time base."""

    kind = "lvx"

    def __init__(self, path: str | os.PathLike, encoder_log: str | os.PathLike | None = None,
                 lvx_start: float | None = None, encoder_port: int = 10001, chunk_frames: int = 100,
                 lidar: str | None = None, **_):
        if encoder_log is None:
            raise InputError(f"{path}: an LVX capture needs the encoder log (--encoder FILE)")
        if lvx_start is not None and not np.isfinite(lvx_start):
            raise InputError(f"lvx_start: {lvx_start!r} is not a finite host time in seconds")
        self.path, self.encoder_log = Path(path), Path(encoder_log)
        self.lvx_start, self.chunk_frames = lvx_start, chunk_frames
        self.encoder_port = _port(encoder_port, "encoder_port")
        self.lidar = lidar
        self.stats: dict = {}

    def iter_chunks(self) -> Iterator[CaptureChunk]:
        """Encoder samples first (bounded: 1 kHz × 24 B), then the LVX frames in order."""
        from toolkit.io.lvx import iter_lvx, read_lvx_header

        names = {d.index: d.lidar_sn or f"device {d.index}" for d in read_lvx_header(self.path).devices}
        enc = enc_io.EncoderSamples.concatenate(list(_encoder_chunks(self.encoder_log, self.encoder_port)))
        start = self.lvx_start
        if start is None:
            start = float(enc.host_time[0]) if len(enc) else 0.0
        dec = _LivoxDecoder(self.path, self.lidar, names, self.stats)
        for batch in iter_lvx(self.path, self.chunk_frames):
            batch.host_time = batch.host_time + start
            lid, foreign = dec(batch)
            t1 = batch.host_time.max()
            take = enc.host_time <= t1 + 1.0
            yield CaptureChunk(lid, enc.select(take), foreign)
            enc = enc.select(~take)
        dec.check()
        if len(enc):
            yield CaptureChunk(None, enc)


class BagCapture:
    """ROS bag with livox CustomMsg + encoder log (pseudo-packets: one per point)."""

    kind = "bag"

    def __init__(self, path: str | os.PathLike, encoder_log: str | os.PathLike | None = None,
                 topic: str | None = None, encoder_port: int = 10001, timestamp_type: int = 4, **_):
        if encoder_log is None:
            raise InputError(f"{path}: a bag capture needs the encoder log (--encoder FILE)")
        self.path, self.encoder_log, self.topic = Path(path), Path(encoder_log), topic
        self.encoder_port, self.timestamp_type = encoder_port, timestamp_type
        self.stats: dict = {}

    def iter_chunks(self) -> Iterator[CaptureChunk]:
        """One chunk per CustomMsg, with the encoder samples up to its stamp + 1 s."""
        from toolkit.io.rosbag import iter_livox_custom

        enc = enc_io.EncoderSamples.concatenate(list(_encoder_chunks(self.encoder_log, self.encoder_port)))
        # several CustomMsg topics (a relay, a second lidar): the busiest is read, the others counted
        for msg in iter_livox_custom(self.path, self.topic, self.stats):
            n = msg.xyz.shape[0]
            t_ns = msg.t_ns.copy()
            wrapped = (t_ns - msg.timebase_ns) >= (1 << 31)  # offset_time of points after a PPS reset
            t_ns[wrapped] -= 1 << 32
            host = np.full(n, msg.stamp_ns * 1e-9)
            lid = LidarPackets(host, np.full(n, self.timestamp_type, np.uint8), t_ns, np.zeros(1), None,
                               xyz=msg.xyz[:, None, :], reflectivity=msg.reflectivity[:, None])
            take = enc.host_time <= msg.stamp_ns * 1e-9 + 1.0
            yield CaptureChunk(lid, enc.select(take))
            enc = enc.select(~take)
        if len(enc):
            yield CaptureChunk(None, enc)


_REGISTRY: dict[str, tuple[tuple[str, ...], Callable[..., object]]] = {}


def register_reader(name: str, suffixes: tuple[str, ...], factory: Callable[..., object]) -> None:
    """Register a capture reader for file suffixes (lower case, with the dot)."""
    _REGISTRY[name] = (suffixes, factory)


register_reader("pcap", (".pcap", ".pcapng", ".cap"), PcapCapture)
register_reader("lvx", (".lvx",), LvxCapture)
register_reader("bag", (".bag",), BagCapture)


def open_capture(path: str | os.PathLike, kind: str | None = None, **options):
    """The reader for `path` (by `kind` or by suffix; a directory with metadata.yaml is a ROS2 bag)."""
    p = Path(path)
    if not p.exists():
        raise InputError(f"{p}: no such capture")
    if kind is None:
        if p.is_dir() and (p / "metadata.yaml").exists():
            kind = "bag"
        else:
            kind = next((k for k, (suf, _) in _REGISTRY.items() if p.suffix.lower() in suf), None)
        if kind is None:
            with open(p, "rb") as fh:
                head = fh.read(16)
            if head[:4] in (b"\xd4\xc3\xb2\xa1", b"\xa1\xb2\xc3\xd4", b"\x4d\x3c\xb2\xa1", b"\xa1\xb2\x3c\x4d",
                            b"\x0a\x0d\x0d\x0a"):
                kind = "pcap"
            elif head.startswith(b"livox_tech"):
                kind = "lvx"
            elif head.startswith(b"#ROSBAG"):
                kind = "bag"
            else:
                raise InputError(f"{p}: byte offset 0: unknown capture type (expected pcap, pcapng, LVX or bag)")
    if kind not in _REGISTRY:
        raise InputError(f"unknown capture kind {kind!r} (choose from {', '.join(_REGISTRY)})")
    return _REGISTRY[kind][1](p, **options)
