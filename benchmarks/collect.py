"""Assemble benchmarks/RESULTS.md from the per-stage files in benchmarks/results/."""

from __future__ import annotations

from pathlib import Path

HERE = Path(__file__).parent
ORDER = ["sim", "sync", "sync_memory", "project", "calibration", "c2c", "registration", "mapping", "report"]

HEADER = """# Benchmark results

Each section is written by `benchmarks/bench_<stage>.py` (run them all with `make bench`),
on the machine it names, in the same run as the peer it compares with. Figures are medians of
repeated runs with their min–max unless a section says otherwise. Targets set by the issues
are marked met or not met as measured.
"""


def main() -> None:
    files = sorted((HERE / "results").glob("*.md"), key=lambda p: (ORDER.index(p.stem) if p.stem in ORDER else 99, p.stem))
    parts = [HEADER] + [p.read_text(encoding="utf-8").strip() + "\n" for p in files]
    (HERE / "RESULTS.md").write_text("\n".join(parts), encoding="utf-8")
    print(f"RESULTS.md from {len(files)} result files")


if __name__ == "__main__":
    main()
