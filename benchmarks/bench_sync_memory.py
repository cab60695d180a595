"""Benchmark: a 1-hour capture (~360 M points) streamed through `sync_capture` (issue 10).

Target: peak RSS ≤ 2 GiB, i.e. memory bounded by the chunk size, not by the capture length.
Generates the capture with `bench_sync.make_capture` (streamed one second at a time), runs
`sync_capture` once in a fresh process and records wall time, CPU time and peak RSS.

    python benchmarks/bench_sync_memory.py [--seconds 3600] [--workdir /tmp/mirrorlidar-bench] [--keep]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from benchmarks._common import write_results  # noqa: E402
from benchmarks.bench_sync import _CHILD, ROOT, make_capture, run_child  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=int, default=3600)
    ap.add_argument("--workdir", default="/tmp/mirrorlidar-bench")
    ap.add_argument("--keep", action="store_true", help="keep the capture and the output")
    args = ap.parse_args()
    work = Path(args.workdir)
    work.mkdir(parents=True, exist_ok=True)
    cap = work / f"capture_{args.seconds}s.pcap"
    out = work / f"points_{args.seconds}s.parquet"
    t = time.perf_counter()
    if not cap.exists():
        make_capture(cap, args.seconds)
    gen_s = time.perf_counter() - t
    r = run_child(_CHILD.format(root=str(ROOT), cap=str(cap), out=str(out), codec="fast", replace=False))
    size_gb = cap.stat().st_size / 1e9
    out_gb = out.stat().st_size / 1e9
    met = "met" if r["peak_rss_mb"] <= 2048 else "**not met**"
    body = (
        "| capture | pcap | points written | output | wall time | CPU time | peak RSS | target ≤ 2 GiB |\n"
        "|---|---|---|---|---|---|---|---|\n"
        f"| {args.seconds} s | {size_gb:.2f} GB | {r['points']:,} | {out_gb:.2f} GB | {r['seconds']:.0f} s "
        f"| {r['cpu_s']:.0f} s | {r['peak_rss_mb']:.0f} MB | {met} |\n\n"
        f"One run (a capture this long is generated once, in {gen_s:.0f} s); load average {os.getloadavg()[0]:.1f} "
        "at the end of the run. Same synthetic capture model and default codec (`fast`) as `bench_sync.py`."
    )
    path = write_results("sync_memory", "Sync memory on a 1-hour capture (`sync_capture`)", body)
    print(path.read_text())
    if not args.keep:
        cap.unlink(missing_ok=True)
        out.unlink(missing_ok=True)


if __name__ == "__main__":
    main()
