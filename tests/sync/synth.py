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
    for m in missed_pps:  # timer not reset at this edge: keeps counting from the previous one
        edge = np.where(edge == m, m - 1, edge)
    edge2 = edge.copy()
    for m in sorted(missed_pps):
        edge2 = np.where((edge2 == m) , m - 1, edge2)
    locked = t_pk >= t0 + prelock_s
    frac_ns = np.rint((t_pk - edge2) * rate * 1e9).astype(np.int64)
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
    for at, step in host_steps:
        host = host + np.where(host >= host_offset + at * (1 + host_drift_ppm * 1e-6), step, 0.0)
    write_pcap_arrays(path, host, sport[order], dport[order], [payloads[i] for i in order], sort=False)
    return Truth(t_pt, np.mod(mirror_theta(t_pt - t0, rpm), 2 * np.pi), xyz, ldel, locked, e_us, ldup, edup)
