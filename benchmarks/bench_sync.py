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
    from toolkit.constants import COUNTS_PER_REV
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
            pos = np.floor((1.234 + 2 * np.pi * 200 / 60 * (e_us * 1e-6 - start)) / (2 * np.pi) * COUNTS_PER_REV)
            ep = encode_encoder_packets(np.arange(e_us.size) + s * 1000, e_us, np.mod(pos, COUNTS_PER_REV).astype(np.int64),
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
from cli.common import reuse_freed_memory
from toolkit.sync import sync_capture
reuse_freed_memory()  # as `mirrorlidar sync` does
import os, pathlib
out = pathlib.Path({out!r})
if not {replace!r}:
    out.unlink(missing_ok=True)  # a new output (replacing one costs ext4's forced writeback, own row)
elif not out.exists():
    out.write_bytes(b"an earlier result")
r0 = resource.getrusage(resource.RUSAGE_SELF)
t = time.perf_counter()
res = sync_capture({cap!r}, {out!r}, compression={codec!r})
dt = time.perf_counter() - t
r1 = resource.getrusage(resource.RUSAGE_SELF)
cpu = (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)
print(json.dumps({{"seconds": dt, "cpu_s": cpu, "points": res.health["livox"]["points_written"],
                  "peak_rss_mb": r1.ru_maxrss / 1024, "out_mb": __import__("os").path.getsize({out!r}) / 1e6}}))
"""

_STARTUP = r"""
import sys, time, json
sys.path.insert(0, {root!r})
t = time.perf_counter()
import pyarrow.parquet, pandas
t1 = time.perf_counter()
import toolkit.sync  # numba starts and loads the compiled kernels from its cache here
t2 = time.perf_counter()
print(json.dumps({{"libraries_s": t1 - t, "toolkit_sync_s": t2 - t1}}))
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


def _stats(res: list[dict]) -> dict:
    """Median / min / max of the children's own timings (process start and imports excluded)."""
    secs = [r["seconds"] for r in res]
    cpus = [r.get("cpu_s", r["seconds"]) for r in res]
    return {"median": statistics.median(secs), "min": min(secs), "max": max(secs), "cpu": statistics.median(cpus)}


def run_child(code: str) -> dict:
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return json.loads(r.stdout.strip().splitlines()[-1])


def main() -> None:
    from benchmarks._common import behind_section, fmt_time, interleave, targets_table, write_results

    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--workdir", default="/tmp/mirrorlidar-bench")
    ap.add_argument("--quick", action="store_true", help="10 s and 60 s captures, 3 runs")
    args = ap.parse_args()
    work = Path(args.workdir)
    work.mkdir(parents=True, exist_ok=True)
    lengths = (10, 60) if args.quick else (60, 600)
    runs = 3 if args.quick else args.runs
    rows, peer_row = [], None
    for sec in lengths:
        cap = work / f"capture_{sec}s.pcap"
        if not cap.exists():
            t = time.perf_counter()
            make_capture(cap, sec)
            print(f"generated {cap} ({cap.stat().st_size / 1e6:.0f} MB) in {time.perf_counter() - t:.1f} s")
        out: dict[str, list[dict]] = {"fast": [], "lz4": [], "fast, replacing": [], "peer": []}

        def ours(codec: str, replace: bool = False, cap=cap, sec=sec, out=out):
            key = codec + (", replacing" if replace else "")
            name = f"points_{sec}s_{codec}{'_replace' if replace else ''}.parquet"
            return lambda: out[key].append(run_child(_CHILD.format(
                root=str(ROOT), cap=str(cap), out=str(work / name), codec=codec, replace=replace)))

        fns = {"fast": ours("fast"), "lz4": ours("lz4")}
        if sec == lengths[0]:  # the peer and the replace case on the shorter capture, alternated with ours
            fns["fast, replacing"] = ours("fast", replace=True)
            fns["peer"] = lambda cap=cap, out=out: out["peer"].append(run_child(_PEER.format(cap=str(cap))))
        interleave(fns, runs=runs, warmup=1)  # alternation only: the children time themselves
        for codec in ("fast", "fast, replacing", "lz4"):
            if not out[codec]:
                continue
            res = out[codec][1:]  # the warm-up run is not counted
            pts = res[0]["points"]
            st = _stats(res)
            rows.append({"capture_s": sec, "codec": codec, "size_mb": cap.stat().st_size / 1e6, "points": pts,
                         "time": st, "cpu": st["cpu"], "rate": pts / st["median"] / 1e6,
                         "rate_min": pts / st["max"] / 1e6, "rate_max": pts / st["min"] / 1e6,
                         "rss": max(r["peak_rss_mb"] for r in res), "out_mb": res[0]["out_mb"]})
            print(rows[-1])
        if out["peer"]:
            pr = out["peer"][1:]
            st = _stats(pr)
            peer_row = {"capture_s": sec, "time": st, "rate": pr[0]["points"] / st["median"] / 1e6}

    # one-off cost of a process: imports, numba's start-up and loading the cached kernels, and the
    # whole `mirrorlidar sync` command timed from outside (interpreter start included)
    startup = [run_child(_STARTUP.format(root=str(ROOT))) for _ in range(3)]
    cap0 = work / f"capture_{lengths[0]}s.pcap"
    cli_out = work / f"points_{lengths[0]}s_cli.parquet"
    cli_s = []
    for _ in range(3):
        cli_out.unlink(missing_ok=True)
        t = time.perf_counter()
        subprocess.run([sys.executable, "-m", "cli.main", "sync", str(cap0), "-o", str(cli_out)], cwd=ROOT, check=True,
                       capture_output=True)
        cli_s.append(time.perf_counter() - t)
    lib_s = statistics.median(r["libraries_s"] for r in startup)
    sync_import_s = statistics.median(r["toolkit_sync_s"] for r in startup)

    fast = [r for r in rows if r["codec"] == "fast"]
    lines = [
        "Synthetic capture: Livox data type 0 (100 000 points/s) + 1 kHz encoder, 200 RPM, 25 ppm Livox drift, "
        "0.25 ms arrival jitter, 0.3 % drops, 0.1 % duplicates. End to end in a fresh process: read, demultiplex, "
        "decode, PPS repair, angles, health, input SHA-256, Parquet written atomically to a new file (timed inside "
        "the process: interpreter start and imports excluded; the one-off start-up is given below). "
        f"{runs} runs per row after one warm-up, alternated run by run with the other rows of the same capture; "
        "CPU s are user + system of all threads. The row `fast, replacing` writes over an existing output.", "",
        "| capture | codec | pcap MB | points | wall s | M points/s | CPU s | M points/CPU-s | output MB | peak RSS MB |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(f"| {r['capture_s']} s | {r['codec']} | {r['size_mb']:.0f} | {r['points']:,} | {fmt_time(r['time'])} "
                     f"| {r['rate']:.1f} ({r['rate_min']:.1f}–{r['rate_max']:.1f}) | {r['cpu']:.2f} | "
                     f"{r['points'] / r['cpu'] / 1e6:.1f} | {r['out_mb']:.0f} | {r['rss']:.0f} |")
    best = fast[0]
    lines += ["", f"Peer, same capture ({peer_row['capture_s']} s), alternated with ours: a per-packet dpkt loop that only "
              f"parses the frames and unpacks the Livox header (no decode, sync or output): {fmt_time(peer_row['time'])}, "
              f"{peer_row['rate']:.2f} M points/s; ours (fast) / peer = **{best['rate'] / peer_row['rate']:.1f}×**.",
              "",
              f"Start-up, once per process (median of 3 fresh processes): importing pyarrow and pandas {lib_s:.2f} s, "
              f"then `import toolkit.sync` {sync_import_s:.2f} s (numba starts and loads the compiled record-framing and "
              f"per-point kernels from its cache; the first run after installing compiles them, a few seconds). The "
              f"whole command `mirrorlidar sync` on the {lengths[0]} s capture, timed from outside with the interpreter "
              f"start: {statistics.median(cli_s):.2f} s ({min(cli_s):.2f}–{max(cli_s):.2f}).", "",
              "For comparison, on the 60 s capture: 4.4 M points/s before the threaded pipeline (commit 8101371), "
              "5.9 M points/s with it but NumPy per-point work and a Python record-framing loop (commit 2688e28).", "",
              "The default codec `fast` stores coordinates and angles plain (dictionary + lz4 would shrink the 1 mm-grid "
              "coordinates ~3.5× but doubles the encode time), time byte-stream-split + lz4, intensity and flags plain "
              "+ lz4; `--compression lz4` (dictionary + lz4 everywhere) and `zstd` remain for smaller files.", ""]
    ok_rate = all(r["rate"] >= 10 for r in fast)
    rss = [r["rss"] for r in fast]
    lines.append(targets_table([
        (4, "≥ 10 M points/s pcap → Parquet end to end", ", ".join(f"{r['rate']:.1f} M/s ({r['capture_s']} s)" for r in fast),
         ok_rate),
        (4, "memory flat in capture length", f"peak RSS {rss[0]:.0f} MB at {fast[0]['capture_s']} s, {rss[-1]:.0f} MB at "
         f"{fast[-1]['capture_s']} s (1 h: see sync_memory.md)", rss[-1] <= 1.5 * rss[0]),
    ]))
    behind = []
    long = fast[-1]
    cpu_per_m = long["cpu"] / long["points"] * 1e6
    if not ok_rate:
        behind.append(
            f"Throughput is below the 10 M points/s target: on the {long['capture_s']} s capture the run needs "
            f"{cpu_per_m:.3f} CPU-s per M points and keeps {long['cpu'] / long['time']['median']:.2f} of the 2 cores busy.")
    rep = [r for r in rows if r["codec"] == "fast, replacing"]
    if rep and rep[0]["rate"] < best["rate"]:
        behind.append(
            f"Writing over an existing output is slower ({rep[0]['rate']:.1f} against {best['rate']:.1f} M points/s on the "
            f"{best['capture_s']} s capture): ext4 forces the new file to disk when it is renamed over the old one "
            f"(its auto_da_alloc safeguard for replace-by-rename), about 0.1 s per 200 MB. That is the price of the "
            f"atomic replace, which keeps the old result intact until the new one is complete.")
    lines += ["", behind_section(behind)]
    path = write_results("sync", "Sync: pcap → Parquet (`mirrorlidar sync`)", "\n".join(lines), ("pyarrow", "dpkt"))
    print(path.read_text())


if __name__ == "__main__":
    main()
