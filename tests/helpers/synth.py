"""Synthetic rig captures with known truth, built with the project's writers (independent of toolkit.sim).

Truth model: controller clock with PPS at every whole second of time_us; Livox oscillator
(1 + drift) with a continuous 10 µs firing grid whose timer is zeroed at each PPS edge (or keeps
counting through a missed PPS); 1 kHz encoder samples with count = floor(position); host
arrival = send + latency + exponential jitter (packets overtake), with drops and duplicates.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from toolkit.constants import COUNTS_PER_REV
from toolkit.io.encoder import encode_encoder_packets
from toolkit.io.livox import encode_livox_packets
from toolkit.io.pcap import write_pcap_arrays

N_CPR = COUNTS_PER_REV


@dataclass
class Truth:
    t: np.ndarray  # (P, 100) true controller time of every point
    angle: np.ndarray  # (P, 100) true mirror angle
    xyz: np.ndarray  # (P, 100, 3) metres (0 = no return)
    delivered: np.ndarray  # (P,) bool packet reached the host at least once
    locked: np.ndarray  # (P,) bool PPS-locked stamp
    enc_time_us: np.ndarray = field(default_factory=lambda: np.zeros(0))
    n_livox_dups: int = 0
    n_enc_dups: int = 0


def mirror_theta(t, rpm, ripple=0.004, k=3.0, theta0=1.234):
    w0 = 2 * np.pi * rpm / 60
    return theta0 + w0 * t + ripple / k * (1 - np.cos(k * w0 * t))


def make_capture(path, seconds=3.0, rpm=200.0, drift_ppm=25.0, start_s=17.25, seed=0, drop=0.003, dup=0.001,
                 jitter_s=0.00025, prelock_s=0.0, missed_pps=(), seq0=2**32 - 1500, empty_frac=0.05,
                 host_offset=1.7e9, host_drift_ppm=-8.0, burst_delay=None, host_steps=()):
    """Write a pcap with Livox + encoder streams; returns Truth.

    `host_steps`: ((controller time s, step s), ...) — the host clock is stepped by `step` for
    every datagram arriving after that time (a leap second, an NTP step); records stay in
    arrival order, so a step back makes the pcap timestamps go backwards.
    """
    rng = np.random.default_rng(seed)
    rate = 1 + drift_ppm * 1e-6
    t0, t1 = start_s, start_s + seconds
    # Livox firing grid in its own clock (continuous through PPS resets)
    tau0 = 9.731 + t0 * rate
    k0 = int(np.ceil(tau0 / 1e-3))
    npk = int(np.floor((t1 - t0) * rate / 1e-3))
    tau_pk = (k0 + np.arange(npk)) * 1e-3  # packet stamps, Livox clock seconds
    t_pk = (tau_pk - 9.731) / rate  # controller time of the first point
    t_pt = t_pk[:, None] + np.arange(100)[None, :] * 1e-5 / rate
    # PPS edges at whole controller seconds, some missed
    edge = np.floor(t_pk)
    for m in sorted(missed_pps, reverse=True):  # timer not reset at this edge: keeps counting from
        edge = np.where(edge == m, m - 1, edge)  # the last edge not missed (latest first: runs chain)
    locked = t_pk >= t0 + prelock_s
    frac_ns = np.rint((t_pk - edge) * rate * 1e9).astype(np.int64)
    stamp = np.where(locked, frac_ns, np.rint(tau_pk * 1e9).astype(np.int64)).astype(np.uint64)
    xyz = rng.uniform(1, 30, (npk, 100, 3)) * rng.choice([-1, 1], (npk, 100, 3))
    xyz = np.rint(xyz * 1000) / 1000
    xyz[rng.random((npk, 100)) < empty_frac] = 0.0
    refl = rng.integers(0, 256, (npk, 100))
    lp = np.empty((npk, 1318), np.uint8)
    for tt in (0, 4):
        s = locked == (tt == 4)
        if s.any():
            lp[s] = encode_livox_packets(stamp[s], xyz[s], refl[s], timestamp_type=tt)
    # encoder
    e_us = np.arange(int(np.ceil(t0 * 1e3)), int(np.ceil(t1 * 1e3))) * 1000
    th = mirror_theta(e_us * 1e-6 - t0, rpm)
    pos = np.floor(th / (2 * np.pi) * N_CPR).astype(np.int64)
    pps = (e_us % 1_000_000) < 50_000
    flags = 1 | (pps * 4)
    ep = encode_encoder_packets(seq0 + np.arange(e_us.size), e_us, np.mod(pos, N_CPR), flags)

    def deliver(send, lat):
        n = send.size
        keep = np.flatnonzero(rng.random(n) >= drop)
        dups = keep[rng.random(keep.size) < dup]
        idx = np.concatenate([keep, dups])
        arr = send[idx] + lat + rng.exponential(jitter_s, idx.size)
        if burst_delay is not None:  # a few packets overtaken by far
            late = rng.random(idx.size) < burst_delay[0]
            arr[late] += burst_delay[1]
        host = host_offset + arr * (1 + host_drift_ppm * 1e-6)
        delivered = np.zeros(n, bool)
        delivered[keep] = True
        return idx, host, delivered, dups.size

    li, lh, ldel, ldup = deliver(t_pt[:, -1] + 20e-6, 0.00035)
    ei, eh, _, edup = deliver(e_us * 1e-6, 0.0002)
    host = np.concatenate([lh, eh])
    pay = np.concatenate([np.pad(lp[li], ((0, 0), (0, 0))), np.zeros((ei.size, 1318), np.uint8)])
    lengths = np.r_[np.full(li.size, 1318), np.full(ei.size, 24)]
    pay[li.size:, :24] = ep[ei]
    payloads = [pay[i, :lengths[i]].tobytes() for i in range(pay.shape[0])]
    sport = np.r_[np.full(li.size, 65000), np.full(ei.size, 10000)]
    dport = np.r_[np.full(li.size, 56001), np.full(ei.size, 10001)]
    order = np.argsort(host, kind="stable")  # arrival order, by the unstepped host clock
    host = host[order]
    unstepped = host.copy()
    for at, step in host_steps:
        host = host + np.where(unstepped >= host_offset + at * (1 + host_drift_ppm * 1e-6), step, 0.0)
    write_pcap_arrays(path, host, sport[order], dport[order], [payloads[i] for i in order], sort=False)
    return Truth(t_pt, np.mod(mirror_theta(t_pt - t0, rpm), 2 * np.pi), xyz, ldel, locked, e_us, ldup, edup)


def _classic_records(path):
    """(ts_sec, ts_usec, frame bytes) of a little-endian µs classic pcap, parsed independently."""
    import struct

    data = open(path, "rb").read()
    assert struct.unpack_from("<I", data, 0)[0] == 0xA1B2C3D4
    pos, out = 24, []
    while pos + 16 <= len(data):
        sec, usec, incl, _ = struct.unpack_from("<IIII", data, pos)
        out.append((sec, usec, data[pos + 16:pos + 16 + incl]))
        pos += 16 + incl
    return out


def pcap_to_pcapng(src, dst, sections=2, encoder_port=10001):
    """Rewrite a classic pcap of make_capture as pcapng: in each section, the Livox stream on an
    Ethernet interface with nanosecond if_tsresol and the encoder stream on a second, raw-IPv4
    interface (µs); the sections alternate byte order and split the records evenly."""
    import struct

    recs = _classic_records(src)

    def block(e, btype, body):
        body += b"\0" * (-len(body) % 4)
        n = len(body) + 12
        return struct.pack(e + "II", btype, n) + body + struct.pack(e + "I", n)

    def idb(e, linktype, tsresol):
        opts = struct.pack(e + "HH", 9, 1) + bytes([tsresol]) + b"\0\0\0" + struct.pack(e + "HH", 0, 0)
        return block(e, 1, struct.pack(e + "HHI", linktype, 0, 65535) + opts)

    out = bytearray()
    bounds = np.linspace(0, len(recs), sections + 1).astype(int)
    for k in range(sections):
        e = "<" if k % 2 == 0 else ">"
        out += block(e, 0x0A0D0D0A, struct.pack(e + "IHHq", 0x1A2B3C4D, 1, 0, -1))
        out += idb(e, 1, 9) + idb(e, 101, 6)
        for sec, usec, frame in recs[bounds[k]:bounds[k + 1]]:
            dport = int.from_bytes(frame[36:38], "big")
            if dport == encoder_port:
                iface, ts, frame = 1, sec * 1_000_000 + usec, frame[14:]
            else:
                iface, ts = 0, (sec * 1_000_000 + usec) * 1000
            body = struct.pack(e + "IIIII", iface, ts >> 32, ts & 0xFFFFFFFF, len(frame), len(frame)) + frame
            out += block(e, 6, body)
    with open(dst, "wb") as fh:
        fh.write(bytes(out))


def rewrite_pcap(src, dst, edit):
    """Copy a classic pcap of make_capture, replacing its records by ``edit(records)``: a list of
    (sec, usec, frame bytearray) in, the same out (frames may be changed, dropped or added).
    Frames are Ethernet/IPv4/UDP: source IP at 26, ports at 34 and 36, payload at 42."""
    import struct

    recs = [(sec, usec, bytearray(f)) for sec, usec, f in _classic_records(src)]
    out = bytearray(open(src, "rb").read()[:24])
    for sec, usec, f in edit(recs):
        out += struct.pack("<IIII", sec, usec, len(f), len(f)) + bytes(f)
    with open(dst, "wb") as fh:
        fh.write(bytes(out))


def udp_port(frame, which="dst"):
    """UDP destination (or source) port of an Ethernet/IPv4/UDP frame."""
    o = 36 if which == "dst" else 34
    return int.from_bytes(frame[o:o + 2], "big")
