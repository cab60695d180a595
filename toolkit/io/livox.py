"""Livox SDK v1 point packets (Mid-40/Mid-70/Horizon/Tele family; DESIGN.md §4, paper §4).

Little-endian 18-byte header — version u8, slot u8, id u8, rsvd u8, err_code u32,
timestamp_type u8, data_type u8, timestamp 8 bytes — then the points:

==========  ==========================================================  ========  ======  ======
data_type   point                                                       bytes     points  packet
==========  ==========================================================  ========  ======  ======
0           int32 x, y, z mm, u8 reflectivity                           13        100     1318
1           u32 depth mm, u16 zenith ×0.01°, u16 azimuth ×0.01°, u8 refl 9         100     918
2           int32 x, y, z mm, u8 reflectivity, u8 tag                   14        96      1362
3           u32 depth mm, u16 zenith, u16 azimuth, u8 refl, u8 tag      10        96      978
4           dual: 2 × (int32 x, y, z mm, u8 refl, u8 tag)               28        48      1362
5           dual: u16 zenith, u16 azimuth, 2 × (u32 depth, u8 refl, u8 tag)  16    48      786
==========  ==========================================================  ========  ======  ======

Timestamp types: 0 ns since power-up (no sync), 1 PTP ns, 3 GPS (UTC year-2000 u8, month u8,
day u8, hour u8, µs within the hour u32), 4 PPS ns since the last PPS rising edge.
Point i of a packet is ``point_interval_ns(data_type)`` after the packet stamp (10 µs on the
Mid-40; 1/240 kHz on the Horizon family). Spherical: x = r sinθ cosφ, y = r sinθ sinφ, z = r cosθ
(θ zenith from +Z, φ azimuth), as in livox_ros_driver.

Public API
----------
- ``encode_livox_packets(stamps_ns, points, reflectivity, data_type=0, timestamp_type=4, *,
  coords="cartesian", tags=None, slot=1, lidar_id=1, err_code=0, version=5) -> (P, L) uint8``.
  ``points`` (P, N, 3): metres (x, y, z) with coords="cartesian" (converted to spherical for
  data types 1/3/5), or (depth m, zenith rad, azimuth rad) with coords="spherical". For dual
  types 4/5, ``points`` is (P, 48, 2, 3) and ``reflectivity`` (P, 48, 2). For timestamp_type 3
  ``stamps_ns`` is UTC ns since the Unix epoch.
- ``decode_livox_packets(payloads) -> LivoxPackets``: header arrays + structured point array,
  vectorised over a (P, L) uint8 matrix (one data type), a bytes buffer or a list of bytes.
- ``LivoxPackets.points_xyz() -> (P, N, 3)`` metres (dual returns flattened to 2N per packet),
  ``.reflectivity()``, ``.point_offsets_ns()``, ``.stamp_ns()`` (int64; type 3 → UTC ns).
- ``PACKET_LENGTH[data_type]``, ``POINTS_PER_PACKET[data_type]``, ``point_dtype(data_type)``.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from toolkit.errors import InputError

log = logging.getLogger(__name__)

HEADER_SIZE = 18
TS_NO_SYNC = 0
TS_PTP = 1
TS_GPS = 3
TS_PPS = 4
SUPPORTED_TIMESTAMP_TYPES = (0, 1, 3, 4)

HEADER_DTYPE = np.dtype(
    {
        "names": ["version", "slot", "id", "rsvd", "err_code", "timestamp_type", "data_type", "timestamp"],
        "formats": ["u1", "u1", "u1", "u1", "<u4", "u1", "u1", "V8"],
        "offsets": [0, 1, 2, 3, 4, 8, 9, 10],
        "itemsize": HEADER_SIZE,
    }
)

_POINT_DTYPES = {
    0: np.dtype({"names": ["x", "y", "z", "reflectivity"], "formats": ["<i4", "<i4", "<i4", "u1"],
                 "offsets": [0, 4, 8, 12], "itemsize": 13}),
    1: np.dtype({"names": ["depth", "zenith", "azimuth", "reflectivity"], "formats": ["<u4", "<u2", "<u2", "u1"],
                 "offsets": [0, 4, 6, 8], "itemsize": 9}),
    2: np.dtype({"names": ["x", "y", "z", "reflectivity", "tag"], "formats": ["<i4", "<i4", "<i4", "u1", "u1"],
                 "offsets": [0, 4, 8, 12, 13], "itemsize": 14}),
    3: np.dtype({"names": ["depth", "zenith", "azimuth", "reflectivity", "tag"],
                 "formats": ["<u4", "<u2", "<u2", "u1", "u1"], "offsets": [0, 4, 6, 8, 9], "itemsize": 10}),
    4: np.dtype({"names": ["x1", "y1", "z1", "reflectivity1", "tag1", "x2", "y2", "z2", "reflectivity2", "tag2"],
                 "formats": ["<i4", "<i4", "<i4", "u1", "u1"] * 2,
                 "offsets": [0, 4, 8, 12, 13, 14, 18, 22, 26, 27], "itemsize": 28}),
    5: np.dtype({"names": ["zenith", "azimuth", "depth1", "reflectivity1", "tag1", "depth2", "reflectivity2", "tag2"],
                 "formats": ["<u2", "<u2", "<u4", "u1", "u1", "<u4", "u1", "u1"],
                 "offsets": [0, 2, 4, 8, 9, 10, 14, 15], "itemsize": 16}),
}
POINTS_PER_PACKET = {0: 100, 1: 100, 2: 96, 3: 96, 4: 48, 5: 48}
PACKET_LENGTH = {k: HEADER_SIZE + POINTS_PER_PACKET[k] * _POINT_DTYPES[k].itemsize for k in _POINT_DTYPES}
_LENGTH_TO_TYPES = {}
for _k, _v in PACKET_LENGTH.items():
    _LENGTH_TO_TYPES.setdefault(_v, []).append(_k)
_INTERVAL_NS = {0: 10_000.0, 1: 10_000.0, 2: 1e9 / 240_000, 3: 1e9 / 240_000, 4: 1e9 / 240_000, 5: 1e9 / 240_000}
_CENTIDEG = np.pi / 18000.0


def point_dtype(data_type: int) -> np.dtype:
    """Structured dtype of one point record of `data_type` (0–5)."""
    try:
        return _POINT_DTYPES[int(data_type)]
    except KeyError:
        raise InputError(f"Livox data_type {data_type} is not supported (0-5)") from None


def point_interval_ns(data_type: int) -> float:
    """Time between consecutive points (firings) of a packet, ns."""
    return _INTERVAL_NS[int(data_type)]


def _encode_stamp(stamps_ns: np.ndarray, timestamp_type: int) -> np.ndarray:
    """Timestamps (P,) → (P, 8) uint8 in the packet's layout."""
    p = stamps_ns.shape[0]
    if timestamp_type == TS_GPS:
        ns = stamps_ns.astype(np.int64)
        dt = ns.astype("datetime64[ns]")
        hour_start = dt.astype("datetime64[h]")
        us = ((dt - hour_start).astype("timedelta64[ns]").astype(np.int64) // 1000).astype(np.uint32)
        day = hour_start.astype("datetime64[D]")
        hour = (hour_start - day).astype(np.int64)
        month_start = day.astype("datetime64[M]")
        dom = (day - month_start).astype(np.int64) + 1
        year = month_start.astype("datetime64[Y]")
        month = (month_start - year).astype(np.int64) + 1
        yr = year.astype(np.int64) + 1970 - 2000
        rec = np.zeros(p, dtype=[("y", "u1"), ("m", "u1"), ("d", "u1"), ("h", "u1"), ("us", "<u4")])
        rec["y"], rec["m"], rec["d"], rec["h"], rec["us"] = yr, month, dom, hour, us
        return rec.view(np.uint8).reshape(p, 8)
    return np.ascontiguousarray(stamps_ns.astype("<u8")).view(np.uint8).reshape(p, 8)


def _decode_stamp(raw: np.ndarray, ts_type: np.ndarray) -> np.ndarray:
    """(P, 8) uint8 raw stamps + types → int64 ns (type 3 → UTC ns since the Unix epoch)."""
    raw = np.ascontiguousarray(raw)
    out = raw.view("<u8").reshape(-1).astype(np.int64)
    gps = ts_type == TS_GPS
    if np.any(gps):
        g = raw[gps]
        year = g[:, 0].astype(np.int64) + 2000
        month, day, hour = g[:, 1].astype(np.int64), g[:, 2].astype(np.int64), g[:, 3].astype(np.int64)
        us = np.ascontiguousarray(g[:, 4:8]).view("<u4").reshape(-1).astype(np.int64)
        months = (year - 1970) * 12 + (month - 1)
        days = months.astype("datetime64[M]").astype("datetime64[D]").astype(np.int64) + day - 1
        out[gps] = ((days * 24 + hour) * 3600) * 1_000_000_000 + us * 1000
    return out


def encode_livox_packets(stamps_ns, points, reflectivity, data_type: int = 0, timestamp_type: int = TS_PPS, *,
                         coords: str = "cartesian", tags=None, slot: int = 1, lidar_id: int = 1,
                         err_code=0, version: int = 5) -> np.ndarray:
    """Encode P Livox SDK v1 packets into a (P, PACKET_LENGTH[data_type]) uint8 array.

    Coordinates are rounded to the wire resolution (1 mm, 0.01°). See the module docstring for
    the shapes of `points`/`reflectivity` per data type.
    """
    data_type = int(data_type)
    dt = point_dtype(data_type)
    n = POINTS_PER_PACKET[data_type]
    stamps = np.asarray(stamps_ns).reshape(-1)
    p = stamps.shape[0]
    pts = np.asarray(points, dtype=np.float64)
    dual = data_type in (4, 5)
    want = (p, n, 2, 3) if dual else (p, n, 3)
    if pts.shape != want:
        raise ValueError(f"points: expected shape {want}, got {pts.shape}")
    refl = np.broadcast_to(np.asarray(reflectivity), want[:-1]).astype(np.uint8)
    tag = np.zeros(want[:-1], np.uint8) if tags is None else np.broadcast_to(np.asarray(tags), want[:-1]).astype(np.uint8)

    spherical_type = data_type in (1, 3, 5)
    if spherical_type:
        if coords == "cartesian":
            r = np.linalg.norm(pts, axis=-1)
            zen = np.arccos(np.clip(np.divide(pts[..., 2], r, out=np.zeros_like(r), where=r > 0), -1, 1))
            azi = np.mod(np.arctan2(pts[..., 1], pts[..., 0]), 2 * np.pi)
        elif coords == "spherical":
            r, zen, azi = pts[..., 0], pts[..., 1], np.mod(pts[..., 2], 2 * np.pi)
        else:
            raise ValueError(f"coords must be 'cartesian' or 'spherical', not {coords!r}")
        depth = np.rint(r * 1000.0).astype(np.uint32)
        zen_c = np.rint(zen / _CENTIDEG).astype(np.int64)
        azi_c = np.rint(azi / _CENTIDEG).astype(np.int64) % 36000
        zen_c, azi_c = zen_c.astype(np.uint16), azi_c.astype(np.uint16)
    else:
        if coords == "spherical":
            r, zen, azi = pts[..., 0], pts[..., 1], pts[..., 2]
            pts = np.stack([r * np.sin(zen) * np.cos(azi), r * np.sin(zen) * np.sin(azi), r * np.cos(zen)], axis=-1)
        elif coords != "cartesian":
            raise ValueError(f"coords must be 'cartesian' or 'spherical', not {coords!r}")
        mm = np.rint(pts * 1000.0).astype(np.int32)

    body = np.zeros((p, n), dtype=dt)
    if data_type in (0, 2):
        body["x"], body["y"], body["z"] = mm[..., 0], mm[..., 1], mm[..., 2]
        body["reflectivity"] = refl
        if data_type == 2:
            body["tag"] = tag
    elif data_type in (1, 3):
        body["depth"], body["zenith"], body["azimuth"], body["reflectivity"] = depth, zen_c, azi_c, refl
        if data_type == 3:
            body["tag"] = tag
    elif data_type == 4:
        for k in (0, 1):
            s = str(k + 1)
            body["x" + s], body["y" + s], body["z" + s] = mm[:, :, k, 0], mm[:, :, k, 1], mm[:, :, k, 2]
            body["reflectivity" + s], body["tag" + s] = refl[:, :, k], tag[:, :, k]
    else:  # 5: both returns share the direction of the first
        body["zenith"], body["azimuth"] = zen_c[:, :, 0], azi_c[:, :, 0]
        for k in (0, 1):
            s = str(k + 1)
            body["depth" + s], body["reflectivity" + s], body["tag" + s] = depth[:, :, k], refl[:, :, k], tag[:, :, k]

    hdr = np.zeros(p, dtype=HEADER_DTYPE)
    hdr["version"], hdr["slot"], hdr["id"] = version, slot, lidar_id
    hdr["err_code"] = np.asarray(err_code, dtype=np.uint32)
    hdr["timestamp_type"], hdr["data_type"] = timestamp_type, data_type
    out = np.empty((p, PACKET_LENGTH[data_type]), dtype=np.uint8)
    out[:, :HEADER_SIZE] = hdr.view(np.uint8).reshape(p, HEADER_SIZE)
    out[:, 10:18] = _encode_stamp(stamps, int(timestamp_type))
    out[:, HEADER_SIZE:] = body.view(np.uint8).reshape(p, -1)
    return out


@dataclass
class LivoxPackets:
    """Decoded Livox packets of one data type: header arrays (P,) and points (P, N) structured."""

    version: np.ndarray
    slot: np.ndarray
    lidar_id: np.ndarray
    err_code: np.ndarray
    timestamp_type: np.ndarray
    data_type: int
    raw_stamp: np.ndarray  # (P, 8) uint8
    points: np.ndarray  # (P, N) structured, point_dtype(data_type)

    def __len__(self) -> int:
        return int(self.points.shape[0])

    @property
    def points_per_packet(self) -> int:
        """Points per packet after flattening dual returns."""
        return POINTS_PER_PACKET[self.data_type] * (2 if self.data_type in (4, 5) else 1)

    def stamp_ns(self) -> np.ndarray:
        """Packet timestamps as int64 ns (type 3 converted to UTC ns since the Unix epoch)."""
        return _decode_stamp(self.raw_stamp, self.timestamp_type)

    def point_offsets_ns(self) -> np.ndarray:
        """(N,) time of each flattened point after its packet stamp, ns."""
        k = np.arange(POINTS_PER_PACKET[self.data_type], dtype=np.float64) * point_interval_ns(self.data_type)
        return np.repeat(k, 2) if self.data_type in (4, 5) else k

    def points_xyz(self) -> np.ndarray:
        """(P, N, 3) float64 metres in the Livox frame (dual returns interleaved per firing)."""
        b = self.points
        t = self.data_type
        if t in (0, 2):
            return np.stack([b["x"], b["y"], b["z"]], axis=-1).astype(np.float64) * 1e-3
        if t == 4:
            a = np.stack([np.stack([b[c + s] for c in ("x", "y", "z")], axis=-1) for s in ("1", "2")], axis=2)
            return a.reshape(b.shape[0], -1, 3).astype(np.float64) * 1e-3
        zen = b["zenith"].astype(np.float64) * _CENTIDEG
        azi = b["azimuth"].astype(np.float64) * _CENTIDEG
        unit = np.stack([np.sin(zen) * np.cos(azi), np.sin(zen) * np.sin(azi), np.cos(zen)], axis=-1)
        if t in (1, 3):
            return unit * (b["depth"].astype(np.float64) * 1e-3)[..., None]
        r = np.stack([b["depth1"], b["depth2"]], axis=2).astype(np.float64) * 1e-3
        return (unit[:, :, None, :] * r[..., None]).reshape(b.shape[0], -1, 3)

    def reflectivity(self) -> np.ndarray:
        """(P, N) uint8 reflectivity (dual returns interleaved)."""
        b = self.points
        if self.data_type in (4, 5):
            return np.stack([b["reflectivity1"], b["reflectivity2"]], axis=2).reshape(b.shape[0], -1)
        return b["reflectivity"]

    def tags(self) -> np.ndarray:
        """(P, N) uint8 point tags (zeros for data types 0 and 1)."""
        b = self.points
        if self.data_type in (4, 5):
            return np.stack([b["tag1"], b["tag2"]], axis=2).reshape(b.shape[0], -1)
        if self.data_type in (2, 3):
            return b["tag"]
        return np.zeros(b.shape, np.uint8)

    def select(self, mask) -> LivoxPackets:
        """Packets where `mask` is true (or at the given indices)."""
        return LivoxPackets(self.version[mask], self.slot[mask], self.lidar_id[mask], self.err_code[mask],
                            self.timestamp_type[mask], self.data_type, self.raw_stamp[mask], self.points[mask])


def _payload_matrix(payloads) -> np.ndarray:
    if isinstance(payloads, np.ndarray) and payloads.ndim == 2:
        return np.ascontiguousarray(payloads, dtype=np.uint8)
    if isinstance(payloads, (bytes, bytearray, memoryview)):
        buf = np.frombuffer(payloads, dtype=np.uint8)
        if buf.size < HEADER_SIZE:
            raise InputError(f"Livox payload: {buf.size} bytes, shorter than the {HEADER_SIZE}-byte header")
        length = PACKET_LENGTH.get(int(buf[9]))
        if length is None or buf.size % length:
            raise InputError(f"Livox payload: byte offset 9: data_type {int(buf[9])} does not fit {buf.size} bytes")
        return buf.reshape(-1, length)
    lst = list(payloads)
    lengths = {len(p) for p in lst}
    if len(lengths) > 1:
        raise InputError(f"Livox payloads of mixed lengths {sorted(lengths)}: decode each data type separately")
    length = lengths.pop() if lengths else HEADER_SIZE
    return np.frombuffer(b"".join(lst), dtype=np.uint8).reshape(-1, length)


def decode_livox_packets(payloads) -> LivoxPackets:
    """Decode Livox packets of one data type (vectorised; see module docstring)."""
    mat = _payload_matrix(payloads)
    p, length = mat.shape
    if p == 0:
        return LivoxPackets(*(np.zeros(0, np.uint8),) * 3, np.zeros(0, np.uint32), np.zeros(0, np.uint8), 0,
                            np.zeros((0, 8), np.uint8), np.zeros((0, 100), point_dtype(0)))
    hdr = mat[:, :HEADER_SIZE].copy().view(HEADER_DTYPE).reshape(p)
    types = np.unique(hdr["data_type"])
    if types.size != 1:
        raise InputError(f"Livox payloads mix data types {types.tolist()}: decode each separately")
    data_type = int(types[0])
    dt = point_dtype(data_type)
    if length != PACKET_LENGTH[data_type]:
        raise InputError(f"Livox packet: byte offset 9: data_type {data_type} needs {PACKET_LENGTH[data_type]} "
                         f"bytes, packet has {length}")
    bad_ts = ~np.isin(hdr["timestamp_type"], SUPPORTED_TIMESTAMP_TYPES)
    if np.any(bad_ts):
        raise InputError(f"Livox packet {int(np.flatnonzero(bad_ts)[0])}: byte offset 8: unsupported "
                         f"timestamp_type {int(hdr['timestamp_type'][bad_ts][0])}")
    # the point records stay in the packet rows (a strided view, no copy)
    body = np.ndarray((p, POINTS_PER_PACKET[data_type]), dt, buffer=mat, offset=HEADER_SIZE,
                      strides=(mat.strides[0], dt.itemsize))
    return LivoxPackets(hdr["version"].copy(), hdr["slot"].copy(), hdr["id"].copy(), hdr["err_code"].copy(),
                        hdr["timestamp_type"].copy(), data_type, mat[:, 10:18].copy(), body)


def data_types_for_length(length: int) -> list[int]:
    """Data types whose packets have `length` bytes (1362 is shared by types 2 and 4)."""
    return list(_LENGTH_TO_TYPES.get(int(length), []))
