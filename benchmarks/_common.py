"""Shared helpers for the benchmark scripts: machine description, repeat-and-summarise, load, results files.

Conventions every results file follows (benchmarks/collect.py reads them back):
- a ``Machine:`` line (CPU, cores, RAM, Python and library versions) and a ``Measured:`` stamp;
- a ``Load average`` line (1/5/15 min at the start and at the end of the script, and a fixed
  NumPy speed probe in ms) — the machine has 2 cores and is shared, so wall times under load > 2 are
  inflated; CPU seconds (user + system of this process and its waited-for children) are listed as
  the less load-dependent figure, though on this VM they too grow under load (the probe shows how much);
- timings as median (min–max) of ≥ 5 runs, the peer measured in the same run — alternated run by run
  with ours (``interleave``), so both see the same load;
- a ``### Targets`` table ``| issue | target | measured | status |`` (status met / **not met** /
  measured) and, where we are behind a peer or a target, a ``### Behind a peer, and why`` list.
"""

from __future__ import annotations

import os
import platform
import resource
import statistics
import time
from collections.abc import Callable
from importlib import metadata
from pathlib import Path

RESULTS_DIR = Path(__file__).parent / "results"


def speed_probe() -> float:
    """Milliseconds for a fixed single-threaded NumPy workload (median of 3). On this VM the cores
    are shared with other jobs in a way that inflates CPU seconds too, so the probe, taken at the
    start and the end of every benchmark, says how slow the machine was while it ran."""
    import numpy as np

    x = np.arange(2_000_000, dtype=float)
    times = []
    for _ in range(3):
        t0 = time.perf_counter()
        for _ in range(5):
            np.sqrt(x * x + 1.0).sum()
        times.append(time.perf_counter() - t0)
    return 1e3 * statistics.median(times)


LOAD_AT_START = os.getloadavg()
PROBE_AT_START = speed_probe()


def machine(extra: tuple[str, ...] = ()) -> str:
    """One line naming the CPU, cores, memory and Python/library versions."""
    cpu = platform.processor() or "unknown CPU"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    mem = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2**30
    vers = ", ".join(f"{p} {_version(p)}" for p in ("numpy", "scipy", "open3d", *extra))
    return (f"{cpu}, {os.cpu_count()} cores, {mem:.0f} GiB RAM, Linux {platform.release()}, "
            f"Python {platform.python_version()}, {vers}")


def _version(pkg: str) -> str:
    try:
        return metadata.version(pkg)
    except metadata.PackageNotFoundError:
        return "absent"


def cpu_seconds() -> float:
    """User + system CPU seconds of this process (all threads) and its waited-for children."""
    s, c = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return s.ru_utime + s.ru_stime + c.ru_utime + c.ru_stime


def sys_seconds() -> float:
    """System (kernel) CPU seconds of this process and its waited-for children: page faults on fresh
    memory, file I/O. Large here means the kernel, not the computation, took the time."""
    s, c = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return s.ru_stime + c.ru_stime


def _summary(walls: list[float], cpus: list[float], syss: list[float] | None = None) -> dict[str, float]:
    out = {"median": statistics.median(walls), "min": min(walls), "max": max(walls), "runs": len(walls),
           "cpu": statistics.median(cpus), "cpu_min": min(cpus), "cpu_max": max(cpus), "walls": walls}
    if syss:
        out["sys"] = statistics.median(syss)
    return out


def repeat(fn: Callable[[], object], runs: int = 5, warmup: int = 1) -> dict[str, float]:
    """Run `fn` `warmup` + `runs` times; median, min and max wall time and median CPU time in seconds."""
    for _ in range(warmup):
        fn()
    walls, cpus, syss = [], [], []
    for _ in range(runs):
        c0, s0, t0 = cpu_seconds(), sys_seconds(), time.perf_counter()
        fn()
        walls.append(time.perf_counter() - t0)
        cpus.append(cpu_seconds() - c0)
        syss.append(sys_seconds() - s0)
    return _summary(walls, cpus, syss)


def interleave(fns: dict[str, Callable[[], object]], runs: int = 5, warmup: int = 1,
               verbose: bool = True) -> dict[str, dict[str, float]]:
    """Time several functions alternated run by run (round robin), so ours and the peers share the
    same load on a shared machine; `warmup` untimed rounds first. Returns name → `repeat`-like stats."""
    for _ in range(warmup):
        for fn in fns.values():
            fn()
    walls: dict[str, list[float]] = {k: [] for k in fns}
    cpus: dict[str, list[float]] = {k: [] for k in fns}
    syss: dict[str, list[float]] = {k: [] for k in fns}
    for i in range(runs):
        for name, fn in fns.items():
            c0, s0, t0 = cpu_seconds(), sys_seconds(), time.perf_counter()
            fn()
            walls[name].append(time.perf_counter() - t0)
            cpus[name].append(cpu_seconds() - c0)
            syss[name].append(sys_seconds() - s0)
            if verbose:
                print(f"  run {i + 1}/{runs} {name}: {walls[name][-1]:.3f} s", flush=True)
    return {k: _summary(walls[k], cpus[k], syss[k]) for k in fns}


def fmt_time(r: dict[str, float], unit: str = "s") -> str:
    """'median (min–max)' in s or ms."""
    k = 1e3 if unit == "ms" else 1.0
    p = 0 if unit == "ms" else (3 if r["median"] < 1 else 2)
    return f"{k * r['median']:.{p}f} {unit} ({k * r['min']:.{p}f}–{k * r['max']:.{p}f})"


def load_line() -> str:
    """The load averages at the start and now, with a warning when they exceed the core count."""
    now = os.getloadavg()
    cores = os.cpu_count() or 1
    text = (f"Load average (1/5/15 min) at start {LOAD_AT_START[0]:.2f}/{LOAD_AT_START[1]:.2f}/"
            f"{LOAD_AT_START[2]:.2f}, at end {now[0]:.2f}/{now[1]:.2f}/{now[2]:.2f}, on {cores} cores")
    text += f"; speed probe {PROBE_AT_START:.0f} ms at start, {speed_probe():.0f} ms at end"
    if max(LOAD_AT_START[0], now[0], now[1]) > cores:
        text += (f". **Load above {cores}: other jobs competed for the cores, so wall times are inflated;** "
                 "CPU seconds depend less on it (on this VM they grow too; compare the probe), and peers alternated "
                 "with ours saw the same load")
    return text + "."


def status(met: bool | None) -> str:
    return "measured" if met is None else ("met" if met else "**not met**")


def targets_table(rows: list[tuple[int, str, str, bool | None]]) -> str:
    """The ``### Targets`` section: (issue, target, measured, met or None for 'measured')."""
    lines = ["### Targets", "", "| issue | target | measured | status |", "|---|---|---|---|"]
    load, cores = max(os.getloadavg()[0], LOAD_AT_START[0]), os.cpu_count() or 1
    under = f" at load {load:.1f} on {cores} cores (wall times inflated)" if load > cores else ""
    # A missed ratio ("×") is compared run by run under the same load; only absolute times get the load note.
    lines += [f"| #{i} | {t} | {m} | {status(ok)}{under if ok is False and '×' not in m else ''} |"
              for i, t, m, ok in rows]
    return "\n".join(lines)


def behind_section(items: list[str]) -> str:
    """The ``### Behind a peer, and why`` section (empty string when there is nothing to say)."""
    if not items:
        return ""
    return "### Behind a peer, and why\n\n" + "\n".join(f"- {x}" for x in items)


def write_results(stage: str, title: str, body: str, extra_versions: tuple[str, ...] = ()) -> Path:
    """Write benchmarks/results/<stage>.md with the machine line, a timestamp and the load averages."""
    RESULTS_DIR.mkdir(exist_ok=True)
    path = RESULTS_DIR / f"{stage}.md"
    stamp = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    path.write_text(f"## {title}\n\nMachine: {machine(extra_versions)}  \nMeasured: {stamp}  \n{load_line()}\n\n"
                    f"{body.strip()}\n", encoding="utf-8")
    return path
