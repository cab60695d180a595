"""Report building speed: HTML + PDF from a run's artefacts, 3-D renders, and `reproduce`.

Peers: the PyVista (VTK, EGL off-screen) render of a map against a matplotlib scatter of the
same points (the usual way to draw a cloud into a report), and WeasyPrint's PDF against the
HTML alone. `reproduce` on sample_data/ (the ≤ 15 min `make reproduce`) is timed 5 times.
"""

from __future__ import annotations

import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests" / "reports"))
from conftest import make_run  # noqa: E402  (the tests' artefact builder, stage formats)

from benchmarks._common import behind_section, fmt_time, interleave, repeat, targets_table, write_results  # noqa: E402,E501
from reports.build import build_report, render_pdf  # noqa: E402
from reports.render3d import Layer, _prepare, _render_matplotlib, render_cloud  # noqa: E402

N_MAP = 200_000
REPRODUCE_RUNS = 5


def main() -> None:
    tmp = Path(tempfile.mkdtemp(prefix="bench_report_"))
    try:
        run = make_run(tmp, n_map=N_MAP)
        rows = []
        r = repeat(lambda: build_report(run, pdf=False), runs=5)
        rows.append(("report, HTML only (8 sections, 2 maps of 200 k / 133 k points)", r))
        r_pdf = repeat(lambda: render_pdf(run / "report.html", tmp / "r.pdf"), runs=5)
        rows.append(("WeasyPrint PDF of that HTML", r_pdf))
        r = repeat(lambda: build_report(run, pdf=True), runs=5)
        rows.append(("report, HTML + PDF", r))
        rng = np.random.default_rng(0)
        xyz = rng.uniform(0, 50, (N_MAP, 3))
        layers = _prepare([Layer(xyz, xyz[:, 2])], N_MAP)
        pv_name, mpl_name = f"PyVista off-screen render, {N_MAP:,} points", f"peer: matplotlib scatter, {N_MAP:,} points"
        renders = interleave({
            pv_name: lambda: render_cloud([Layer(xyz, xyz[:, 2])], tmp / "pv.png", view="iso", max_points=N_MAP),
            mpl_name: lambda: _render_matplotlib(layers, tmp / "mpl.png", "top", "", "z", "viridis", None),
        }, runs=5)
        rows += list(renders.items())
        r_pv, r_mpl = renders[pv_name], renders[mpl_name]
        lines = ["| operation | wall time median (min–max), runs | CPU s (median) |", "|---|---|---|"]
        for name, x in rows:
            lines.append(f"| {name} | {fmt_time(x)}, {x['runs']} | {x['cpu']:.2f} |")
        lines.append(f"\nPyVista / matplotlib render time ratio: {r_pv['median'] / r_mpl['median']:.2f} "
                     "(the two alternated run by run; < 1 means PyVista is faster).")
        from cli.reproduce import stages
        from reports.reproduce import reproduce

        walls = []
        for i in range(REPRODUCE_RUNS):  # each into a fresh folder, as `make reproduce` runs it
            t0 = time.perf_counter()
            run_log, rep = reproduce(tmp / f"reproduce_{i}", pdf=True, stages=stages())
            walls.append(time.perf_counter() - t0)
            print(f"  reproduce run {i + 1}/{REPRODUCE_RUNS}: {walls[-1]:.1f} s", flush=True)
        wall = statistics.median(walls)
        lines.append(f"\n`mirrorlidar reproduce` (data: {run_log['configuration']['data']}): {wall:.1f} s wall, median "
                     f"of {len(walls)} runs ({min(walls):.1f}–{max(walls):.1f} s; target ≤ 15 min; a target check, "
                     f"not a comparison); sections: {', '.join(s.id for s in rep.sections) or 'none'}. Stage times "
                     "of the last run:\n")
        lines.append("| stage | status | seconds |")
        lines.append("|---|---|---|")
        for e in run_log["stages"]:
            lines.append(f"| {e['name']} | {e['status']} | {e['seconds']:.1f} |")
        behind = []
        if r_pv["median"] > r_mpl["median"]:
            behind.append(f"report: the PyVista render takes {r_pv['median'] / r_mpl['median']:.2f}× the matplotlib "
                          "scatter of the same points (VTK's off-screen start-up is paid per figure).")
        lines += ["", targets_table([(8, "`mirrorlidar reproduce` on sample_data/ ≤ 15 min",
                                      f"{wall:.0f} s (median of {len(walls)})", wall <= 900.0)])]
        if behind:
            lines += ["", behind_section(behind)]
        path = write_results("report", "Reports and `reproduce`", "\n".join(lines))
        print(path.read_text())
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
