"""Where the IMM angle comes from (issue 16): graph variants on one odometry run, and the gap
between the mapping's estimator (GICP) and the measure's (point-to-plane ICP). On every second
point of each scan the default graph read 0.108° (2026-12-17); on the whole scans it meets 0.1°.

The issue's measure is the median correction a fine point-to-plane ICP still applies between
consecutive scans; the planar thickness (`scan_map.planar_thickness`) is a measure free of any
estimator. Each variant below maps the real IMM scans with their rough poses as priors from the
same checked odometry run (`map_scans(..., odometry_result=)`), so only the graph differs.
Skipped when `../shared/realdata/imm` is absent.

    python benchmarks/bench_imm_graph.py
"""

from __future__ import annotations

import dataclasses
import logging
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks._common import write_results  # noqa: E402

IMM = Path(__file__).resolve().parents[2] / "shared" / "realdata" / "imm"


def variants() -> list[tuple[str, dict]]:
    """(name, `scan_mapping_options` overrides) of the graphs compared, the default first."""
    from toolkit.mapping.gicp import GicpOptions
    from toolkit.mapping.graph import GraphOptions
    from toolkit.mapping.scan_map import SCAN_GRAPH_DEFAULTS

    g = GicpOptions()
    return [
        ("default: GICP on 0.2 m clouds down to 0.25 m, scan i tied to i+1 and i+2", {}),
        ("GICP on 0.1 m clouds, down to 0.1 m", {"gicp": dataclasses.replace(
            g, downsample_m=0.1, max_distance_m=(1.5, 0.6, 0.25, 0.1))}),
        ("GICP down to 0.15 m", {"gicp": dataclasses.replace(g, max_distance_m=(1.5, 0.6, 0.25, 0.15))}),
        ("Huber k 3.0 (default 1.345)", {"graph": GraphOptions(huber_k=3.0, **SCAN_GRAPH_DEFAULTS)}),
        ("scan i tied to i+1 … i+3", {"ndt_consecutive_skip": 3}),
        ("scan i tied to i+1 only", {"ndt_consecutive_skip": 1}),
        ("point-to-plane factors (the measure's own estimator)", {"gicp": dataclasses.replace(
            g, estimator="point_to_plane")}),
    ]


def measure() -> dict | None:
    from tests.mapping.test_imm import IMM_ODOMETRY, imm_clouds, load_imm, world
    from toolkit.mapping.gicp import match_gicp
    from toolkit.mapping.recovery import checked_odometry
    from toolkit.mapping.scan_map import (
        _sizes,
        map_scans,
        pairwise_corrections,
        pairwise_icp,
        planar_thickness,
        scan_mapping_options,
    )

    if not (IMM / "data_processed").is_dir():
        return None
    frames, priors = load_imm(IMM)
    clouds = imm_clouds(frames)
    pairs = [(i, i + 1) for i in range(len(frames) - 1)]
    t0 = time.perf_counter()
    odo = checked_odometry(frames, IMM_ODOMETRY, priors=priors)
    t_odo = time.perf_counter() - t0
    rows, default = [], None
    for name, overrides in variants():
        t0 = time.perf_counter()
        res = map_scans(frames, priors=priors, options=scan_mapping_options(**overrides), odometry=IMM_ODOMETRY,
                        odometry_result=odo)
        t_graph = time.perf_counter() - t0
        c = pairwise_corrections(clouds, res.trajectory.poses, pairs)
        rows.append((name, c, planar_thickness(world(frames, res.trajectory.poses)), t_graph,
                     res.graph.graph.factors["ndt_consecutive"]))
        default = res if default is None else default
    # the two estimators on the same pairs, from the same (default) poses, on the clouds the graph matched
    opts = scan_mapping_options()
    poses = default.trajectory.poses
    gicp = np.stack([match_gicp(default.submaps[i].cloud(opts.gicp.downsample_m),
                                default.submaps[j].cloud(opts.gicp.downsample_m),
                                np.linalg.inv(poses[i]) @ poses[j], opts.gicp).transformation for i, j in pairs])
    gap = _sizes(np.linalg.inv(gicp) @ pairwise_icp(clouds, poses, pairs))
    return {"rows": rows, "gap": gap, "t_odo": t_odo, "summary": odo.summary(), "n": len(frames)}


def _fmt(c: np.ndarray) -> tuple[str, str]:
    """(median, p90) of (metres, degrees) corrections as text."""
    return (f"{100 * np.median(c[:, 0]):.2f} cm / {np.median(c[:, 1]):.4f}°",
            f"{100 * np.percentile(c[:, 0], 90):.1f} cm / {np.percentile(c[:, 1], 90):.2f}°")


def main() -> None:
    logging.basicConfig(level=logging.WARNING)
    m = measure()
    if m is None:
        body = f"Not run: {IMM} is absent.\n"
    else:
        table = "\n".join(f"| {name} | {_fmt(c)[0]} | {_fmt(c)[1]} | {thin.ratio:.3f}× | {k} | {t:.0f} s |"
                          for name, c, thin, t, k in m["rows"])
        gm, gp = _fmt(m["gap"])
        best = m["rows"][0]
        body = f"""The {m['n']} real IMM scans (whole scans) mapped with their rough poses as priors; one
checked odometry run ({m['t_odo']:.0f} s; {m['summary']}) shared by every variant, so only the graph differs.
Median and p90 over the {len(m['gap'])} consecutive pairs of the correction a fine coarse-to-fine
point-to-plane ICP (Open3D, 1.0 → 0.1 m, 0.1 m clouds) still applies (the issue's measure); planar thickness
as in `mapping_recovery.md` (× one scan's own noise; estimator-free).

| graph | median correction | p90 | planar thickness | GICP/ICP factors between scans | graph wall time |
|---|---|---|---|---|---|
{table}

The estimators themselves: from the default map's poses, a GICP match of each consecutive pair (the
graph's own clouds and options) and the measure's point-to-plane ICP of the same pair differ by {gm}
(median; p90 {gp}): a map whose factors are GICP matches scores about that on a point-to-plane measure.
Differences between the variants of a few hundredths of a degree are within the measure's own floor (its loops
of three scans, `mapping_recovery.md`), so they do not rank the graphs; the default stays.

### Targets

| issue | target | measured | status |
|---|---|---|---|
| 16 | IMM with rough poses as priors: median pairwise correction ≤ 0.1° (default graph) | {_fmt(best[1])[0]} at {best[2].ratio:.2f}× thickness | {'met' if np.median(best[1][:, 1]) <= 0.1 else '**not met**'} |
| 16 | GICP against point-to-plane ICP on the same pairs (why) | {gm} | measured |
"""
    path = write_results("imm_graph", "IMM: graph variants and the two estimators (issue 16, the 0.1° target)", body)
    print(path.read_text())


if __name__ == "__main__":
    main()
