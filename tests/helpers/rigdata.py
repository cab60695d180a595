"""Small, valid raw rig data for the reliability suite, built with the project's writers.

A 2.4 s capture (controller time 5.2–7.6 s, PPS at 6 s and 7 s): Livox SDK v1 packets
(data type 0, PPS timestamps, 1 kHz) and 1 kHz encoder packets of a mirror at 180 RPM, both
in one pcap on the default ports; plus a matching LVX file and raw encoder log.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from toolkit.constants import COUNTS_PER_REV
from toolkit.io.encoder import FLAG_HOMED, FLAG_PPS, FLAG_ZERO_PULSE, encode_encoder_packets
from toolkit.io.livox import encode_livox_packets
from toolkit.io.lvx import write_lvx
from toolkit.io.pcap import write_pcap_arrays

T0, T1 = 5.2, 7.6
HOST_OFFSET = 1.7e9
RPM = 180.0
CPR = COUNTS_PER_REV


def livox_packets(seed: int = 0, t1: float = T1) -> tuple[np.ndarray, np.ndarray]:
    """(packets (P, 1318) uint8, controller time of each packet's first point)."""
    rng = np.random.default_rng(seed)
    t_pk = T0 + 1e-3 * np.arange(int((t1 - T0) / 1e-3))
    stamp_ns = np.rint((t_pk - np.floor(t_pk)) * 1e9).astype(np.int64)
    d = rng.normal(size=(len(t_pk), 100, 3)) * [0.05, 0.15, 0.15] + [1.0, 0, 0]
    pts = d / np.linalg.norm(d, axis=-1, keepdims=True) * rng.uniform(2, 30, size=(len(t_pk), 100, 1))
    return encode_livox_packets(stamp_ns, pts, rng.integers(0, 256, size=(len(t_pk), 100)), 0, 4), t_pk


def encoder_packets(t1: float = T1) -> tuple[np.ndarray, np.ndarray]:
    """(packets (E, 24) uint8, controller time of each sample)."""
    t = T0 - 0.05 + 1e-3 * np.arange(int((t1 - T0 + 0.1) / 1e-3))
    turns = RPM / 60.0 * t
    count = np.floor(np.mod(turns, 1.0) * CPR).astype(np.int64)
    wrapped = np.concatenate([[False], np.floor(turns[1:]) > np.floor(turns[:-1])])
    flags = FLAG_HOMED | np.where(np.mod(t, 1.0) < 0.05, FLAG_PPS, 0) | np.where(wrapped, FLAG_ZERO_PULSE, 0)
    time_us = np.rint(t * 1e6).astype(np.int64)
    return encode_encoder_packets(np.arange(len(t)) + 7, time_us, count, flags), t


def write_capture(path: Path, livox: np.ndarray | list | None = None, seed: int = 0, t1: float = T1) -> Path:
    """The good capture (or one with replaced Livox payloads, same count and times); ends at `t1`."""
    lv, t_lv = livox_packets(seed, t1)
    enc, t_enc = encoder_packets(t1)
    payloads = list(lv) if livox is None else list(livox)
    payloads = [bytes(p) for p in payloads] + [bytes(e) for e in enc]
    host = np.concatenate([t_lv[: len(payloads) - len(enc)] + 3e-4, t_enc + 2e-4]) + HOST_OFFSET
    src = np.concatenate([np.full(len(payloads) - len(enc), 65000), np.full(len(enc), 10000)])
    dst = np.concatenate([np.full(len(payloads) - len(enc), 56001), np.full(len(enc), 10001)])
    write_pcap_arrays(path, host, src, dst, payloads)
    return path


def write_lvx_and_encoder(folder: Path) -> tuple[Path, Path]:
    """An LVX of the same Livox packets and an encoder-only pcap."""
    lv, t_lv = livox_packets()
    enc, t_enc = encoder_packets()
    lvx = folder / "cap.lvx"
    write_lvx(lvx, lv, t_lv - t_lv[0])
    ep = folder / "enc.pcap"
    write_pcap_arrays(ep, t_enc + HOST_OFFSET, 10000, 10001, enc)
    return lvx, ep
