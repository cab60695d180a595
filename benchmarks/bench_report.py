"""Report building speed: HTML + PDF from a run's artefacts, 3-D renders, and `reproduce`.

Peers: the PyVista (VTK, EGL off-screen) render of a map against a matplotlib scatter of the
same points (the usual way to draw a cloud into a report), and WeasyPrint's PDF against the
HTML alone. `reproduce` on sample_data/ is timed once (it is the ≤ 15 min `make reproduce`).
"""

from __future__ import annotations

import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests" / "reports"))
from conftest import make_run  # noqa: E402  (the tests' artefact builder, stage formats)

from benchmarks._common import repeat, write_results  # noqa: E402
from reports.build import build_report, render_pdf  # noqa: E402
from reports.render3d import Layer, _prepare, _render_matplotlib, render_cloud  # noqa: E402

N_MAP = 200_000


def main() -> None:
    import os

    load0 = os.getloadavg()[0]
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
        r_pv = repeat(lambda: render_cloud([Layer(xyz, xyz[:, 2])], tmp / "pv.png", view="iso",
                                           max_points=N_MAP), runs=5)
        rows.append((f"PyVista off-screen render, {N_MAP:,} points", r_pv))
        layers = _prepare([Layer(xyz, xyz[:, 2])], N_MAP)
        r_mpl = repeat(lambda: _render_matplotlib(layers, tmp / "mpl.png", "top", "", "z", "viridis", None),
                       runs=5)
        rows.append((f"peer: matplotlib scatter, {N_MAP:,} points", r_mpl))
        lines = ["| operation | wall time median (min–max) |", "|---|---|"]
        for name, x in rows:
            lines.append(f"| {name} | {x['median']:.2f} s ({x['min']:.2f}–{x['max']:.2f}), {x['runs']} runs |")
        lines.append(f"\nPyVista / matplotlib render time ratio: {r_pv['median'] / r_mpl['median']:.2f}.")
        from cli.reproduce import stages
        from reports.reproduce import reproduce

        t0 = time.perf_counter()
        run_log, rep = reproduce(tmp / "reproduce", pdf=True, stages=stages())
        wall = time.perf_counter() - t0
        lines.append(f"\n`mirrorlidar reproduce` (data: {run_log['configuration']['data']}): {wall:.1f} s wall "
                     f"(target ≤ 15 min), one run; sections: {', '.join(s.id for s in rep.sections) or 'none'}.\n")
        lines.append("| stage | status | seconds |")
        lines.append("|---|---|---|")
        for e in run_log["stages"]:
            lines.append(f"| {e['name']} | {e['status']} | {e['seconds']:.1f} |")
        lines.append(f"\nLoad average (1 min) at start / end: {load0:.1f} / {os.getloadavg()[0]:.1f} "
                     f"on {os.cpu_count()} cores (other jobs share this machine).")
        path = write_results("report", "Reports and `reproduce`", "\n".join(lines))
        print(path.read_text())
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
