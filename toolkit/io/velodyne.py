"""Velodyne VLP-16 (and family) data packets: writer, model detection, decoding via velodyne-decoder.

1206-byte data packet: 12 blocks of 100 bytes — flag 0xFFEE, azimuth u16 ×0.01°, 32 × (distance
u16 ×2 mm, reflectivity u8) — then the timestamp u32 (µs since the top of the hour), the return
mode byte (0x37 strongest, 0x38 last, 0x39 dual) and the product byte (0x21 HDL-32E,
0x22 VLP-16, 0x23 Puck LITE, 0x24 Puck Hi-Res, 0x28 VLP-32C, 0xA1 VLS-128). On a VLP-16 each block
holds two firing sequences of the 16 lasers (channels 16–31 repeat lasers 0–15).

The product byte cannot be trusted (a real VLP-16 capture reads 0x21): ``detect_model`` infers
the model from the data — the duration of one block (block azimuth step divided by the rotation
rate measured from packet timestamps: 46.08 µs HDL-32E, 55.296 µs VLP-32C, 110.592 µs VLP-16
family) and the channel pattern (VLP-16: ranges of channel k and k+16 agree). Decoding never
guesses silently: a product byte that contradicts the data is logged as a warning and replaced
by the detected one, and data that fit no model raise ``InputError`` unless ``model`` is given.

Public API
----------
- ``encode_vlp16_packets(azimuth_deg (P,12), distance_m (P,12,32), reflectivity (P,12,32),
  timestamp_us (P,), return_mode=0x37, product=0x22) -> (P, 1206) uint8``.
- ``detect_model(packets (P,1206) uint8) -> ModelDetection`` (model name, product byte found,
  block duration µs, channel-pair agreement, reason).
- ``decode_packets(packets, host_time, model=None) -> VelodynePoints`` (x y z intensity t ring,
  t in device seconds: top-of-hour from host time + packet µs + firing offset, per
  velodyne-decoder).
- ``iter_velodyne_pcap(path, port=2368, model=None, chunk_packets=754)`` ->
  ``Iterator[VelodynePoints]``.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from toolkit.errors import InputError

log = logging.getLogger(__name__)

PACKET_SIZE = 1206
BLOCK_FLAG = 0xEEFF  # bytes FF EE read little-endian
PRODUCT_IDS = {"HDL-32E": 0x21, "VLP-16": 0x22, "PuckLite": 0x23, "PuckHiRes": 0x24, "VLP-32C": 0x28,
               "VLS-128": 0xA1}
_VD_MODEL = {"HDL-32E": "HDL32E", "VLP-16": "VLP16", "PuckLite": "PuckLite", "PuckHiRes": "PuckHiRes",
             "VLP-32C": "VLP32C", "VLS-128": "VLS128"}
_BLOCK_US = {"HDL-32E": 46.08, "VLP-32C": 55.296, "VLP-16": 110.592}
_VLP16_FAMILY = ("VLP-16", "PuckLite", "PuckHiRes")
RETURN_STRONGEST, RETURN_LAST, RETURN_DUAL = 0x37, 0x38, 0x39


def _canonical(model: str) -> str:
    key = model.replace("_", "-").replace(" ", "").upper()
    for name in PRODUCT_IDS:
        if name.replace("-", "").upper() == key.replace("-", ""):
            return name
    raise InputError(f"unknown Velodyne model {model!r} (choose from {', '.join(PRODUCT_IDS)})")


def encode_vlp16_packets(azimuth_deg, distance_m, reflectivity, timestamp_us, return_mode: int = RETURN_STRONGEST,
                         product: int = 0x22) -> np.ndarray:
    """Encode P VLP-16 data packets (1206 B each); distances round to 2 mm, azimuths to 0.01°."""
    az = np.asarray(azimuth_deg, dtype=np.float64)
    p = az.shape[0]
    if az.shape != (p, 12):
        raise ValueError(f"azimuth_deg: expected (P, 12), got {az.shape}")
    dist = np.asarray(distance_m, dtype=np.float64)
    if dist.shape != (p, 12, 32):
        raise ValueError(f"distance_m: expected (P, 12, 32), got {dist.shape}")
    refl = np.broadcast_to(np.asarray(reflectivity), (p, 12, 32)).astype(np.uint8)
    blocks = np.zeros((p, 12, 100), np.uint8)
    blocks[:, :, 0], blocks[:, :, 1] = 0xFF, 0xEE
    a = (np.rint(az * 100).astype(np.int64) % 36000).astype("<u2")
    blocks[:, :, 2:4] = a[..., None].view(np.uint8)
    d = np.clip(np.rint(dist / 0.002), 0, 65535).astype("<u2")
    ch = np.empty((p, 12, 32, 3), np.uint8)
    ch[..., :2] = d[..., None].view(np.uint8)
    ch[..., 2] = refl
    blocks[:, :, 4:] = ch.reshape(p, 12, 96)
    out = np.empty((p, PACKET_SIZE), np.uint8)
    out[:, :1200] = blocks.reshape(p, 1200)
    ts = (np.asarray(timestamp_us, dtype=np.int64).reshape(-1) % 3_600_000_000).astype("<u4")
    out[:, 1200:1204] = ts[:, None].view(np.uint8)
    out[:, 1204], out[:, 1205] = return_mode, product
    return out


@dataclass
class ModelDetection:
    """What the packets say about the sensor model."""

    model: str | None  # detected model name, None if undecidable
    product_byte: int  # most common product byte in the packets
    block_duration_us: float
    channel_pair_agreement: float  # fraction of (k, k+16) channel pairs with equal range (±5 cm)
    reason: str


def _fields(packets: np.ndarray):
    p = packets.shape[0]
    blocks = packets[:, :1200].reshape(p, 12, 100)
    flag = np.ascontiguousarray(blocks[:, :, 0:2]).view("<u2")[..., 0]
    az = np.ascontiguousarray(blocks[:, :, 2:4]).view("<u2")[..., 0].astype(np.int64)
    ch = blocks[:, :, 4:].reshape(p, 12, 32, 3)
    dist = np.ascontiguousarray(ch[..., :2]).view("<u2")[..., 0].astype(np.float64) * 0.002
    ts = np.ascontiguousarray(packets[:, 1200:1204]).view("<u4")[:, 0].astype(np.int64)
    return flag, az, dist, ts


def detect_model(packets: np.ndarray) -> ModelDetection:
    """Infer the Velodyne model from block timing and channel pattern (not from the product byte)."""
    packets = np.ascontiguousarray(packets, dtype=np.uint8)
    if packets.ndim != 2 or packets.shape[1] != PACKET_SIZE or packets.shape[0] < 2:
        raise InputError("Velodyne: need at least two 1206-byte data packets to detect the model")
    flag, az, dist, ts = _fields(packets)
    products, counts = np.unique(packets[:, 1205], return_counts=True)
    product = int(products[np.argmax(counts)])
    dual = int(np.bincount(packets[:, 1204]).argmax()) == RETURN_DUAL
    if np.any(flag != BLOCK_FLAG):
        raise InputError("Velodyne: byte offset 0: data packet without the 0xFFEE block flag")
    blk = az[:, ::2] if dual else az
    step = np.median(np.mod(np.diff(blk, axis=1), 36000)) / 100.0  # deg per block (pair in dual mode)
    dts = np.diff(ts) % 3_600_000_000
    daz = np.mod(np.diff(az[:, 0]), 36000) / 100.0
    good = (dts > 0) & (dts < 10_000)
    if not np.any(good) or step <= 0:
        return ModelDetection(None, product, float("nan"), float("nan"), "no usable packet timing")
    rate = np.median(daz[good] / dts[good])  # deg per µs
    dur = float(step / rate) if rate > 0 else float("nan")
    a, b = dist[:, :, :16], dist[:, :, 16:]
    both = (a > 0.3) & (b > 0.3)
    agree = float(np.mean(np.abs(a - b)[both] < 0.05)) if np.any(both) else float("nan")
    guess = None
    for name, us in _BLOCK_US.items():
        if abs(dur - us) < 0.08 * us:
            guess = name
    reason = f"block duration {dur:.1f} us, channel k/k+16 agreement {agree:.2f}"
    if guess == "VLP-16":
        if not agree > 0.3:
            return ModelDetection(None, product, dur, agree, reason + ": timing of a VLP-16 but not its channel pattern")
        family = {v: k for k, v in PRODUCT_IDS.items()}.get(product)
        if family in _VLP16_FAMILY:
            guess = family
    return ModelDetection(guess, product, dur, agree, reason)


@dataclass
class VelodynePoints:
    """Decoded points (velodyne-decoder conventions: sensor frame, metres)."""

    x: np.ndarray
    y: np.ndarray
    z: np.ndarray
    intensity: np.ndarray
    t: np.ndarray  # float64 s, device time
    ring: np.ndarray  # uint8, 0 = lowest elevation

    def __len__(self) -> int:
        return int(self.x.shape[0])


def _resolve_model(packets: np.ndarray, model: str | None) -> str:
    det = detect_model(packets)
    found = {v: k for k, v in PRODUCT_IDS.items()}.get(det.product_byte, f"0x{det.product_byte:02x}")
    if model is not None:
        name = _canonical(model)
        if det.model is not None and det.model != name:
            log.warning("Velodyne: decoding as %s as requested although the data look like %s (%s)", name,
                        det.model, det.reason)
        return name
    if det.model is None:
        raise InputError(f"Velodyne: cannot tell the sensor model from the data ({det.reason}; product byte "
                         f"says {found}): give the model explicitly")
    if det.model != found:
        log.warning("Velodyne: product byte 0x%02x (%s) contradicts the data (%s); decoding as %s",
                    det.product_byte, found, det.reason, det.model)
    return det.model


def decode_packets(packets: np.ndarray, host_time: np.ndarray, model: str | None = None) -> VelodynePoints:
    """Decode 1206-byte data packets with velodyne-decoder, the model detected or given."""
    import velodyne_decoder as vd

    packets = np.ascontiguousarray(packets, dtype=np.uint8)
    name = _resolve_model(packets, model)
    fixed = packets.copy()
    fixed[:, 1205] = PRODUCT_IDS[name]  # velodyne-decoder checks the product byte against the model
    decoder = vd.ScanDecoder(vd.Config(model=getattr(vd.Model, _VD_MODEL[name])))
    pv = vd.PacketVector()
    for i in range(fixed.shape[0]):  # one call per packet: velodyne-decoder's own packet container
        pv.append(vd.VelodynePacket(float(host_time[i]), fixed[i].tobytes()))
    stamp, pts = decoder.decode(pv, as_pcl_structs=True)
    t = float(stamp.device) + pts["time"].astype(np.float64)
    return VelodynePoints(pts["x"].astype(np.float64), pts["y"].astype(np.float64), pts["z"].astype(np.float64),
                          pts["intensity"].astype(np.float32), t, pts["ring"].astype(np.uint8))


def iter_velodyne_pcap(path: str | os.PathLike, port: int = 2368, model: str | None = None,
                       chunk_packets: int = 754) -> Iterator[VelodynePoints]:
    """Stream a VLP-16 pcap as point chunks (the model detected once, from the first chunk)."""
    from toolkit.io.pcap import iter_streams

    pending: list[np.ndarray] = []
    times: list[np.ndarray] = []
    n = total = 0
    for block in iter_streams(path, {"data": port}):
        mask, rows = block["data"].rows(PACKET_SIZE)
        total += rows.shape[0]
        pending.append(rows)
        times.append(block["data"].host_time[mask])
        n += rows.shape[0]
        while n >= chunk_packets:
            allrows, allt = np.concatenate(pending), np.concatenate(times)
            if model is None:
                model = _resolve_model(allrows, None)
            yield decode_packets(allrows[:chunk_packets], allt[:chunk_packets], model)
            pending, times = [allrows[chunk_packets:]], [allt[chunk_packets:]]
            n -= chunk_packets
    if n:
        allrows, allt = np.concatenate(pending), np.concatenate(times)
        yield decode_packets(allrows, allt, model)
    elif total == 0:
        raise InputError(f"{path}: no Velodyne data packets on UDP port {port}")
