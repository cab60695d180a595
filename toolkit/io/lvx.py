"""Livox Viewer LVX files, v1.0 and v1.1 (the Livox SDK v1 recording format; paper §4).

Layout (little-endian)::

    public header  24 B: "livox_tech" + zero padding to 16 B, version u8[4] (1.1.0.0 or 1.0.0.0),
                         magic u32 0xAC0EA767
    private header v1.1: frame_duration u32 (ms), device_count u8 | v1.0: device_count u8
    device info    v1.1: 59 B = lidar SN [16], hub SN [16], index u8, type u8, extrinsic_enable u8,
                         roll pitch yaw x y z f32 | v1.0: 58 B (no extrinsic_enable)
    frames         header v1.1: current_offset u64, next_offset u64, frame_index u64 (24 B)
                         v1.0: ... + packet_count u64 (32 B)
                   then packets: device_index u8 + a Livox SDK v1 packet (toolkit.io.livox),
                   whose length follows from its data_type (6 = IMU, 42 B).

LVX holds no host arrival times: a packet's frame (frame_index × frame_duration) is the coarse
host time, good to the frame duration (50 ms), which is plenty to resolve PPS whole seconds.

Public API
----------
- ``LvxWriter(path, frame_duration_ms=50, devices=[LvxDevice()], version="1.1")`` context
  manager; ``.write_packets(payloads (P, L) uint8 or list, host_time_s (P,), device_index=0)``
  groups packets into frames by host time. ``write_lvx(path, payloads, host_time_s, ...)``.
- ``read_lvx_header(path) -> LvxHeader`` (version, frame duration, devices, data offset).
- ``iter_lvx(path, chunk_frames=200) -> Iterator[UdpBatch]``: Livox payloads (without the
  device byte) as ``toolkit.io.pcap.UdpBatch`` rows: ``host_time`` = frame start (frame_index × frame duration, from the first frame),
  ``src_port`` = device index, ``file_offset`` = byte offset of the Livox packet in the file. IMU
  packets are skipped (counted in the log).
"""

from __future__ import annotations

import logging
import os
import struct
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from toolkit.errors import InputError
from toolkit.io.atomic import atomic_path
from toolkit.io.livox import PACKET_LENGTH
from toolkit.io.pcap import UdpBatch

log = logging.getLogger(__name__)

SIGNATURE = b"livox_tech"
MAGIC = 0xAC0EA767
IMU_DATA_TYPE = 6
_LENGTHS = dict(PACKET_LENGTH)
_LENGTHS[IMU_DATA_TYPE] = 18 + 24
_LENGTH_LUT = np.zeros(256, np.int64)
for _k, _v in _LENGTHS.items():
    _LENGTH_LUT[_k] = _v
DEVICE_TYPES = {"hub": 0, "mid-40": 1, "tele-15": 2, "horizon": 3, "mid-70": 6, "avia": 7}


@dataclass
class LvxDevice:
    """One device-info block."""

    lidar_sn: str = "0TFDFCE00500001"
    hub_sn: str = ""
    index: int = 0
    device_type: int = 1  # Mid-40
    extrinsic_enable: int = 0
    extrinsic: tuple[float, float, float, float, float, float] = (0.0,) * 6  # roll pitch yaw deg, x y z m


@dataclass
class LvxHeader:
    """What precedes the frames."""

    version: tuple[int, int, int, int]
    frame_duration_ms: int
    devices: list[LvxDevice] = field(default_factory=list)
    data_offset: int = 0

    @property
    def v0(self) -> bool:
        """True for LVX v1.0 (the "V0" layout of livox_ros_driver)."""
        return self.version[1] == 0


def _sn(s: str) -> bytes:
    return s.encode("ascii")[:16].ljust(16, b"\0")


class LvxWriter:
    """Streaming LVX writer (atomic); packets are grouped into frames by host time."""

    def __init__(self, path: str | os.PathLike, frame_duration_ms: int = 50, devices: list[LvxDevice] | None = None,
                 version: str = "1.1"):
        if version not in ("1.1", "1.0"):
            raise ValueError("version must be '1.1' or '1.0'")
        self.path = Path(path)
        self.frame_duration_ms = int(frame_duration_ms)
        self.devices = devices or [LvxDevice()]
        self.v0 = version == "1.0"
        self._ctx = None
        self._fh = None
        self._offset = 0
        self._frame_index = 0
        self._cur_frame: int | None = None
        self._cur: list[bytes] = []
        self._cur_count = 0
        self._first_frame: int | None = None

    def __enter__(self) -> LvxWriter:
        self._ctx = atomic_path(self.path)
        self._fh = open(self._ctx.__enter__(), "wb")
        head = SIGNATURE.ljust(16, b"\0") + bytes([1, 0 if self.v0 else 1, 0, 0]) + struct.pack("<I", MAGIC)
        if self.v0:
            head += struct.pack("<B", len(self.devices))
        else:
            head += struct.pack("<IB", self.frame_duration_ms, len(self.devices))
        for d in self.devices:
            head += _sn(d.lidar_sn) + _sn(d.hub_sn) + struct.pack("<BB", d.index, d.device_type)
            if not self.v0:
                head += struct.pack("<B", d.extrinsic_enable)
            head += struct.pack("<6f", *d.extrinsic)
        self._fh.write(head)
        self._offset = len(head)
        return self

    def _flush_frame(self) -> None:
        if self._cur_frame is None:
            return
        while self._frame_index < self._cur_frame - self._first_frame:  # empty frames keep the time base
            self._write_frame(b"", 0)
        self._write_frame(b"".join(self._cur), self._cur_count)
        self._cur, self._cur_count, self._cur_frame = [], 0, None

    def _write_frame(self, body: bytes, count: int) -> None:
        hsize = 32 if self.v0 else 24
        nxt = self._offset + hsize + len(body)
        hdr = struct.pack("<QQQ", self._offset, nxt, self._frame_index)
        if self.v0:
            hdr += struct.pack("<Q", count)
        self._fh.write(hdr + body)
        self._offset = nxt
        self._frame_index += 1

    def write_packets(self, payloads, host_time_s, device_index: int = 0) -> None:
        """Append Livox payloads (in arrival order) with their host times."""
        t = np.asarray(host_time_s, dtype=np.float64).reshape(-1)
        frame = np.floor(t * 1000.0 / self.frame_duration_ms).astype(np.int64)
        if isinstance(payloads, np.ndarray) and payloads.ndim == 2:
            mat = np.ascontiguousarray(payloads, np.uint8)
            rows = np.concatenate([np.full((mat.shape[0], 1), device_index, np.uint8), mat], axis=1)
            blobs = None
        else:
            blobs = [bytes([device_index]) + bytes(p) for p in payloads]
        bounds = np.flatnonzero(np.diff(frame)) + 1
        for a, b in zip(np.r_[0, bounds], np.r_[bounds, t.shape[0]], strict=True):
            if a == b:
                continue
            if self._cur_frame is not None and frame[a] != self._cur_frame:
                self._flush_frame()
            if self._first_frame is None:
                self._first_frame = int(frame[a])
            if frame[a] < self._first_frame + self._frame_index:
                raise ValueError("LVX packets must be written in order of host time")
            self._cur_frame = int(frame[a])
            self._cur.append(rows[a:b].tobytes() if blobs is None else b"".join(blobs[a:b]))
            self._cur_count += int(b - a)

    def __exit__(self, exc_type, exc, tb) -> bool:
        try:
            if exc_type is None:
                self._flush_frame()
        finally:
            self._fh.close()
        return bool(self._ctx.__exit__(exc_type, exc, tb))


def write_lvx(path: str | os.PathLike, payloads, host_time_s, frame_duration_ms: int = 50,
              devices: list[LvxDevice] | None = None, version: str = "1.1") -> None:
    """Write Livox payloads (arrival order) into an LVX file."""
    with LvxWriter(path, frame_duration_ms, devices, version) as w:
        w.write_packets(payloads, host_time_s)


def read_lvx_header(path: str | os.PathLike) -> LvxHeader:
    """Parse the public/private headers and device infos."""
    with open(path, "rb") as fh:
        head = fh.read(24 + 5 + 59 * 32)
    if len(head) < 25 or not head.startswith(SIGNATURE):
        raise InputError(f"{path}: byte offset 0: not an LVX file (signature {SIGNATURE!r} missing)")
    version = tuple(head[16:20])
    if version[0] != 1 or version[1] not in (0, 1):
        raise InputError(f"{path}: byte offset 16: unsupported LVX version {'.'.join(map(str, version))}")
    (magic,) = struct.unpack_from("<I", head, 20)
    if magic != MAGIC:
        log.warning("%s: LVX magic 0x%08x differs from 0x%08x", path, magic, MAGIC)
    v0 = version[1] == 0
    if v0:
        duration, count, pos, size = 50, head[24], 25, 58
    else:
        duration, count = struct.unpack_from("<IB", head, 24)
        pos, size = 29, 59
    devices = []
    for i in range(count):
        o = pos + i * size
        if o + size > len(head):
            raise InputError(f"{path}: byte offset {o}: truncated LVX device info")
        d = head[o:o + size]
        sn, hub = d[:16].rstrip(b"\0").decode("ascii", "replace"), d[16:32].rstrip(b"\0").decode("ascii", "replace")
        ext_en = 0 if v0 else d[34]
        ext = struct.unpack_from("<6f", d, 34 if v0 else 35)
        devices.append(LvxDevice(sn, hub, d[32], d[33], ext_en, tuple(float(x) for x in ext)))
    if not 1 <= duration <= 10_000:  # Livox Viewer writes 50 ms; 0 would put every frame at one time
        raise InputError(f"{path}: byte offset 24: LVX frame_duration {duration} ms is not a frame duration "
                         f"(1-10000 ms)")
    return LvxHeader(version, int(duration), devices, pos + count * size)


def iter_lvx(path: str | os.PathLike, chunk_frames: int = 200) -> Iterator[UdpBatch]:
    """Stream the Livox packets of an LVX file as payload batches (see module docstring)."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such LVX file")
    hdr = read_lvx_header(path)
    fsize = path.stat().st_size
    hsize = 32 if hdr.v0 else 24
    n_imu = 0
    expected_index: int | None = None
    first_index: int | None = None  # frame times count from the first frame
    with open(path, "rb") as fh:
        pos = hdr.data_offset
        while pos < fsize:
            starts: list[int] = []
            frames: list[int] = []
            foffs: list[int] = []
            blobs: list[bytes] = []
            base = 0
            for _ in range(chunk_frames):
                if pos + hsize > fsize:
                    if pos < fsize:
                        log.warning("%s: byte offset %d: truncated frame header ignored", path, pos)
                    pos = fsize
                    break
                fh.seek(pos)
                fhdr = fh.read(hsize)
                cur, nxt, index = struct.unpack_from("<QQQ", fhdr)
                if expected_index is not None and index != expected_index and cur == pos:
                    # the frame index is the packets' time base (index × frame duration): a jump
                    # would move every later packet by whole seconds
                    raise InputError(f"{path}: byte offset {pos + 16}: LVX frame index {index} where "
                                     f"{expected_index} follows the previous frame")
                expected_index = index + 1
                if first_index is None:
                    first_index = index
                if cur != pos or nxt < pos + hsize or nxt > fsize:  # forward only: no loops
                    if nxt > fsize and cur == pos:
                        log.warning("%s: byte offset %d: last frame truncated, read up to the file end", path, pos)
                        nxt = fsize
                    else:
                        raise InputError(f"{path}: byte offset {pos}: corrupt LVX frame header "
                                         f"(current {cur}, next {nxt})")
                body = fh.read(nxt - pos - hsize)
                k = 0
                while k + 11 <= len(body):  # packet framing: the only per-packet loop
                    dt = body[k + 10]
                    length = _LENGTHS.get(dt)
                    if length is None:
                        raise InputError(f"{path}: byte offset {pos + hsize + k + 10}: unknown Livox data_type {dt}")
                    if k + 1 + length > len(body):
                        log.warning("%s: byte offset %d: truncated packet ignored", path, pos + hsize + k)
                        break
                    if dt == IMU_DATA_TYPE:
                        n_imu += 1
                    else:
                        starts.append(base + k)
                        frames.append(int(index - first_index))
                        foffs.append(pos + hsize + k + 1)
                    k += 1 + length
                blobs.append(body)
                base += len(body)
                pos = nxt
            if not blobs:
                break
            buf = np.frombuffer(b"".join(blobs), np.uint8)
            st = np.asarray(starts, np.int64)
            if st.size == 0:
                continue
            dev = buf[st].astype(np.uint16)
            lengths = _LENGTH_LUT[buf[st + 10]]
            yield UdpBatch(np.asarray(frames, np.float64) * hdr.frame_duration_ms / 1000.0, dev,
                           np.zeros(st.size, np.uint16), st + 1, lengths, np.asarray(foffs, np.int64), buf)
    if n_imu:
        log.info("%s: %d IMU packets skipped", path, n_imu)
