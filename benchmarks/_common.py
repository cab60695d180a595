"""Shared helpers for the benchmark scripts: machine description, repeat-and-summarise, results files."""

from __future__ import annotations

import os
import platform
import statistics
import time
from collections.abc import Callable
from importlib import metadata
from pathlib import Path

RESULTS_DIR = Path(__file__).parent / "results"


def machine() -> str:
    """One line naming the CPU, cores, memory and Python/NumPy versions."""
    cpu = platform.processor() or "unknown CPU"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    mem = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2**30
    vers = ", ".join(f"{p} {_version(p)}" for p in ("numpy", "scipy", "open3d"))
    return f"{cpu}, {os.cpu_count()} cores, {mem:.0f} GiB RAM, Python {platform.python_version()}, {vers}"


def _version(pkg: str) -> str:
    try:
        return metadata.version(pkg)
    except metadata.PackageNotFoundError:
        return "absent"


def repeat(fn: Callable[[], object], runs: int = 5, warmup: int = 1) -> dict[str, float]:
    """Run `fn` `warmup` + `runs` times; median, min and max wall time in seconds."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(runs):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return {"median": statistics.median(times), "min": min(times), "max": max(times), "runs": runs}


def write_results(stage: str, title: str, body: str) -> Path:
    """Write benchmarks/results/<stage>.md with the machine line and a timestamp."""
    RESULTS_DIR.mkdir(exist_ok=True)
    path = RESULTS_DIR / f"{stage}.md"
    stamp = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    path.write_text(f"## {title}\n\nMachine: {machine()}  \nMeasured: {stamp}\n\n{body.strip()}\n", encoding="utf-8")
    return path
