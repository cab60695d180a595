"""Benchmark: pcap → Parquet throughput of `sync_capture` and its memory in capture length (issue 4).

Generates synthetic captures (Livox data type 0 at 100 000 points/s + 1 kHz encoder, 200 RPM,
25 ppm Livox drift, jitter, 0.3 % drops, 0.1 % duplicates) of 60 s and 600 s with the project's
writers, streamed in bounded memory, then runs ``sync_capture`` in fresh subprocesses (≥ 5 runs
each) and reports the median / min–max wall time, points per second and peak RSS. Peer: a
per-packet dpkt loop that only parses the frames and unpacks the Livox header (no decode, no
sync, no output) — what a straightforward Python reader costs.

    python benchmarks/bench_sync.py [--runs 5] [--workdir /tmp/mirrorlidar-bench] [--quick]

Writes benchmarks/results/sync.md.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def make_capture(path: Path, seconds: int, seed: int = 0) -> int:
    """Stream a synthetic capture of `seconds` to `path` one second at a time; returns Livox points."""
    from toolkit.io.encoder import encode_encoder_packets
    from toolkit.io.livox import encode_livox_packets
    from toolkit.io.pcap import PcapWriter

    rng = np.random.default_rng(seed)
    rate = 1 + 25e-6
    start = 17.25
    n_points = 0
    base_xyz = rng.uniform(-30, 30, (1100, 100, 3))
    base_xyz[..., 0] = np.abs(base_xyz[..., 0]) + 1
    with PcapWriter(path) as w:
        for s in range(seconds):
            t0 = start + s
            k = np.arange(int(np.ceil(t0 * rate * 1000)), int(np.ceil((t0 + 1) * rate * 1000)))
            t_pk = k * 1e-3 / rate
            frac = np.rint((t_pk - np.floor(t_pk)) * rate * 1e9).astype(np.uint64)
            xyz = base_xyz[: k.size]
            lp = encode_livox_packets(frac, xyz, 100, data_type=0, timestamp_type=4)
            n_points += lp.shape[0] * 100
            e_us = np.arange(int(t0 * 1000), int((t0 + 1) * 1000)) * 1000
            pos = np.floor((1.234 + 2 * np.pi * 200 / 60 * (e_us * 1e-6 - start)) / (2 * np.pi) * 15200)
            ep = encode_encoder_packets(np.arange(e_us.size) + s * 1000, e_us, np.mod(pos, 15200).astype(np.int64),
                                        1 | 4 * ((e_us % 1_000_000) < 50_000))

            def deliver(send, lat):
                keep = np.flatnonzero(rng.random(send.size) >= 0.003)
                idx = np.concatenate([keep, keep[rng.random(keep.size) < 0.001]])
                return idx, 1.7e9 + send[idx] + lat + rng.exponential(0.00025, idx.size)

            li, lh = deliver(t_pk + 1e-3, 0.00035)
            ei, eh = deliver(e_us * 1e-6, 0.0002)
            host = np.r_[lh, eh]
            order = np.argsort(host, kind="stable")
            is_l = order < li.size
            rows = [lp[i] for i in li] + [ep[i] for i in ei]
            w.write_batch(host[order], np.where(is_l, 65000, 10000), np.where(is_l, 56001, 10001),
                          [rows[i] for i in order])
    return n_points


_CHILD = r"""
import resource, sys, time, json
sys.path.insert(0, {root!r})
import pyarrow.parquet, pandas  # library imports are not part of the measurement
from toolkit.sync import sync_capture
r0 = resource.getrusage(resource.RUSAGE_SELF)
t = time.perf_counter()
res = sync_capture({cap!r}, {out!r})
dt = time.perf_counter() - t
r1 = resource.getrusage(resource.RUSAGE_SELF)
cpu = (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)
print(json.dumps({{"seconds": dt, "cpu_s": cpu, "points": res.health["livox"]["points_written"],
                  "peak_rss_mb": r1.ru_maxrss / 1024, "load": __import__("os").getloadavg()[0]}}))
"""

_PEER = r"""
import sys, time, json, struct, resource
import dpkt
t = time.perf_counter()
n = 0
with open({cap!r}, "rb") as fh:
    for ts, frame in dpkt.pcap.Reader(fh):
        udp = dpkt.ethernet.Ethernet(frame).data.data
        if udp.dport == 56001:
            struct.unpack_from("<BBBBIBBQ", udp.data, 0)
            n += 100
dt = time.perf_counter() - t
print(json.dumps({{"seconds": dt, "points": n, "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}}))
"""


def run_child(code: str) -> dict:
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return json.loads(r.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--workdir", default="/tmp/mirrorlidar-bench")
    ap.add_argument("--quick", action="store_true", help="10 s and 60 s captures, 3 runs")
    args = ap.parse_args()
    work = Path(args.workdir)
    work.mkdir(parents=True, exist_ok=True)
    lengths = (10, 60) if args.quick else (60, 600)
    runs = 3 if args.quick else args.runs
    rows = []
    for sec in lengths:
        cap = work / f"capture_{sec}s.pcap"
        if not cap.exists():
            t = time.perf_counter()
            make_capture(cap, sec)
            print(f"generated {cap} ({cap.stat().st_size / 1e6:.0f} MB) in {time.perf_counter() - t:.1f} s")
        res = [run_child(_CHILD.format(root=str(ROOT), cap=str(cap), out=str(work / f"points_{sec}s.parquet")))
               for _ in range(runs)]
        secs = [r["seconds"] for r in res]
        cpus = [r["cpu_s"] for r in res]
        pts = res[0]["points"]
        rows.append({"capture_s": sec, "size_mb": cap.stat().st_size / 1e6, "points": pts,
                     "cpu_median_s": statistics.median(cpus), "mpts_per_cpu_s": pts / statistics.median(cpus) / 1e6,
                     "load": statistics.median([r["load"] for r in res]),
                     "median_s": statistics.median(secs), "min_s": min(secs), "max_s": max(secs),
                     "mpts_per_s": pts / statistics.median(secs) / 1e6,
                     "mpts_min": pts / max(secs) / 1e6, "mpts_max": pts / min(secs) / 1e6,
                     "peak_rss_mb": max(r["peak_rss_mb"] for r in res)})
        print(rows[-1])
    cap = work / f"capture_{lengths[0]}s.pcap"
    peer = [run_child(_PEER.format(cap=str(cap))) for _ in range(max(3, runs // 2))]
    peer_s = statistics.median([p["seconds"] for p in peer])
    peer_rate = peer[0]["points"] / peer_s / 1e6
    import dpkt
    import pyarrow

    lines = [
        "# Sync benchmark: pcap → Parquet (`sync_capture`)", "",
        f"- machine: {platform.machine()}, {os.cpu_count()} cores, {platform.platform()}",
        f"- python {platform.python_version()}, numpy {np.__version__}, pyarrow {pyarrow.__version__}, "
        f"dpkt {dpkt.__version__}",
        "- capture: synthetic Livox data type 0 (100 000 points/s) + 1 kHz encoder, 200 RPM, 25 ppm drift, "
        "jitter 0.25 ms, 0.3 % drops, 0.1 % duplicates; end to end: read, demux, decode, PPS repair, "
        "angles, health, input SHA-256, Parquet (lz4, the default) written atomically",
        f"- {runs} runs per capture in fresh processes; median (min–max). The machine is shared with other "
        "jobs (load average in the last column, 2 cores): CPU seconds (user + system, both threads) are "
        "the load-independent figure; wall time on an idle machine is at most that.", "",
        "| capture | pcap MB | points | wall s | M points/s (wall) | CPU s | M points/CPU-s | peak RSS MB "
        "| load avg |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(f"| {r['capture_s']} s | {r['size_mb']:.0f} | {r['points']:,} | {r['median_s']:.2f} "
                     f"({r['min_s']:.2f}–{r['max_s']:.2f}) | {r['mpts_per_s']:.1f} ({r['mpts_min']:.1f}–"
                     f"{r['mpts_max']:.1f}) | {r['cpu_median_s']:.2f} | {r['mpts_per_cpu_s']:.1f} | "
                     f"{r['peak_rss_mb']:.0f} | {r['load']:.1f} |")
    lines += ["", f"Peer: per-packet dpkt loop (frame parse + Livox header unpack only, no decode/sync/output) "
              f"on the {lengths[0]} s capture: {peer_rate:.2f} M points/s; ratio ours/peer = "
              f"{rows[0]['mpts_per_s'] / peer_rate:.1f}×.",
              f"Memory: peak RSS {rows[0]['peak_rss_mb']:.0f} MB at {lengths[0]} s vs {rows[-1]['peak_rss_mb']:.0f} MB "
              f"at {lengths[-1]} s of capture (target: flat).", ""]
    out = ROOT / "benchmarks" / "results" / "sync.md"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text("\n".join(lines), encoding="utf-8")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
