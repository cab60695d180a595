"""Checked odometry and scan-folder mapping benchmark (issue 16).

1. The simulated fast-turn loop (`toolkit.sim.mapping_dataset.fast_turn_sequence`: scans 0.5 s
   apart, no IMU, heading changes up to 45°): APE (evo, SE(3) alignment) and wall time of the
   checked odometry against plain KISS-ICP with the same voxel size.
2. The real IMM scans (`../shared/realdata/imm`, skipped when absent): the median correction a
   fine point-to-plane ICP still applies between consecutive scans, with the rough poses and
   after mapping with them as priors; without poses, where the checked odometry needed recovery;
   scans per second.

    python benchmarks/bench_mapping_recovery.py [--rays 30000] [--no-imm]
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks._common import write_results  # noqa: E402
from toolkit.evaluation.trajectory import ape_rmse_interpolated as ape  # noqa: E402

IMM = Path(__file__).resolve().parents[2] / "shared" / "realdata" / "imm"


def fast_turns(rays: int) -> dict:
    from toolkit.mapping.kiss import kiss_icp_odometry
    from toolkit.mapping.recovery import RecoveryOptions, checked_odometry
    from toolkit.sim.mapping_dataset import fast_turn_sequence

    seq = fast_turn_sequence(seed=0, n_rays=rays)
    t0 = time.perf_counter()
    res = checked_odometry(zip(seq.scans, seq.times, strict=True), RecoveryOptions(), initial_pose=seq.truth.poses[0])
    t_checked = time.perf_counter() - t0
    t0 = time.perf_counter()
    kiss = kiss_icp_odometry(((s, np.full(len(s), t)) for s, t in zip(seq.scans, seq.times, strict=True)),
                             voxel_size=RecoveryOptions().voxel_m, deskew=False, initial_pose=seq.truth.poses[0])
    t_kiss = time.perf_counter() - t0
    length = float(np.sum(np.linalg.norm(np.diff(seq.truth.poses[:, :3, 3], axis=0), axis=1)))
    return {"n": len(seq.scans), "length_m": length, "ape_checked": ape(res.trajectory, seq.truth),
            "ape_kiss": ape(kiss, seq.truth), "t_checked": t_checked, "t_kiss": t_kiss,
            "summary": res.summary(), "recovered": res.recovered}


def imm() -> dict | None:
    from tests.mapping.test_imm import (
        IMM_ODOMETRY,
        IMM_POSE_FREE,
        imm_clouds,
        load_imm,
        overlap_with_before,
        world,
    )
    from toolkit.mapping.gicp import GicpOptions
    from toolkit.mapping.scan_map import (
        map_scans,
        pairwise_corrections,
        planar_thickness,
        relative_poses,
        scan_mapping_options,
        triplet_residuals,
    )

    if not (IMM / "data_processed").is_dir():
        return None
    frames, priors = load_imm(IMM)
    clouds = imm_clouds(frames)
    pairs = [(i, i + 1) for i in range(len(frames) - 1)]
    before = pairwise_corrections(clouds, priors, pairs)
    t0, c0 = time.perf_counter(), time.process_time()
    res = map_scans(frames, priors=priors, odometry=IMM_ODOMETRY)
    t_map, c_map = time.perf_counter() - t0, time.process_time() - c0
    load_map = os.getloadavg()[0]
    after = pairwise_corrections(clouds, res.trajectory.poses, pairs)
    odo_only = pairwise_corrections(clouds, res.odometry.trajectory.poses, pairs)
    floor = triplet_residuals(clouds, res.trajectory.poses)
    # the same map with point-to-plane factors: the measure's own estimator (not independent of it)
    p2p = map_scans(frames, priors=priors, options=scan_mapping_options(gicp=GicpOptions(estimator="point_to_plane")),
                    odometry=IMM_ODOMETRY)
    t0, c0 = time.perf_counter(), time.process_time()
    free_map = map_scans(frames, odometry=IMM_POSE_FREE)
    free = free_map.odometry
    t_free, c_free = time.perf_counter() - t0, time.process_time() - c0
    load_free = os.getloadavg()[0]
    # within its pieces only: a failed scan's pose is a prediction, and so is a piece's place
    pieces = free.pieces
    free_pairs = free.piece_pairs()
    free_c = pairwise_corrections(clouds, free_map.trajectory.poses, free_pairs)
    steps = np.linalg.norm((np.linalg.inv(relative_poses(res.trajectory.poses, free_pairs))
                            @ relative_poses(free_map.trajectory.poses, free_pairs))[:, :3, 3], axis=1)
    w_free, w_ref = world(frames, free_map.trajectory.poses), world(frames, res.trajectory.poses)
    return {"n": len(frames), "before": before, "after": after, "odo_only": odo_only, "t_map": t_map, "c_map": c_map,
            "summary_priors": res.odometry.summary(), "prior_recovered": res.odometry.recovered,
            "free_summary": free.summary(), "free_recovered": free.recovered, "t_free": t_free, "c_free": c_free,
            "pieces": [p[0] for p in pieces], "overlap": overlap_with_before(frames, res.trajectory.poses),
            "free_steps": steps, "free_pair_list": free_pairs,
            "free": free_c, "factors": res.graph.graph.factors, "load_map": load_map, "load_free": load_free,
            "thin_before": planar_thickness(world(frames, priors)),
            "thin_after": planar_thickness(world(frames, res.trajectory.poses)),
            "thin_free": [planar_thickness([w_free[k] for k in p]).ratio for p in pieces],
            "thin_free_ref": [planar_thickness([w_ref[k] for k in p]).ratio for p in pieces],
            "free_pairs": len(free_pairs),
            "free_failed": free.failed, "floor": floor,
            "p2p": pairwise_corrections(clouds, p2p.trajectory.poses, pairs),
            "thin_p2p": planar_thickness(world(frames, p2p.trajectory.poses))}


def _low(overlap: np.ndarray) -> str:
    """The scans whose overlap with the ones before them is under 35 %, and the others' least."""
    low = np.flatnonzero(overlap[1:] < 0.35) + 1
    rest = np.delete(overlap[1:], low - 1)
    return (", ".join(f"{100 * overlap[k]:.0f} % for scan {k}" for k in low) or "never under 35 %") + (
        f", and at least {100 * rest.min():.0f} % for every other scan" if len(rest) else "")


def _off(steps: np.ndarray, pairs: list) -> str:
    """The pairs whose steps two maps disagree on by more than 0.2 m."""
    far = [f"{i}–{j} ({steps[k]:.1f} m)" for k, (i, j) in enumerate(pairs) if steps[k] > 0.2]
    return ", ".join(far) if far else "none"


def _row(name: str, c: np.ndarray, thin) -> str:
    m, p90 = np.median(c, axis=0), np.percentile(c, 90, axis=0)
    return (f"| {name} | {100 * m[0]:.1f} cm / {m[1]:.3f}° | {100 * p90[0]:.1f} cm / {p90[1]:.2f}° | "
            f"{100 * c[:, 0].max():.1f} cm / {c[:, 1].max():.2f}° | "
            + ("–" if thin is None else f"{1000 * thin.merged_m:.1f} mm ({thin.ratio:.2f}× one scan)") + " |")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--rays", type=int, default=30_000)
    ap.add_argument("--no-imm", action="store_true")
    ap.add_argument("--no-fast-turns", action="store_true", help="only the IMM scans")
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)
    body = ""
    if args.no_fast_turns:
        body += "Fast-turn loop: not run in this measurement (`--no-fast-turns`; `tests/mapping/test_recovery.py` asserts it).\n"
    else:
        ft = fast_turns(args.rays)
        body += f"""Fast-turn loop (simulated NPP hall, {ft['n']} scans 0.5 s apart over {ft['length_m']:.1f} m, no IMU,
heading changes up to 45° between consecutive scans, {args.rays} rays per scan of a 360° × 40° multi-beam
lidar, 2 cm range noise); one run each (seconds under the load above):

| odometry | APE RMSE (evo, SE(3)-aligned) | wall time |
|---|---|---|
| checked odometry (`toolkit.mapping.recovery`) | {100 * ft['ape_checked']:.1f} cm | {ft['t_checked']:.0f} s |
| KISS-ICP alone, same voxel (0.5 m), constant velocity | {100 * ft['ape_kiss']:.0f} cm | {ft['t_kiss']:.0f} s |

Checked odometry: {ft['summary']}; recovered frames {ft['recovered']}.
Target (issue 16): APE ≤ 10 cm where KISS-ICP alone loses track — {'met' if ft['ape_checked'] <= 0.1 and ft['ape_kiss'] > 1 else '**not met**'}.
"""
    im = None if args.no_imm else imm()
    if im is not None:
        a = np.median(im["after"], axis=0)
        tb, ta = im["thin_before"], im["thin_after"]
        body += f"""
### Real IMM scans ({im['n']} stop-and-go scans of a multi-beam lidar, steps 1–20.5 m, whole scans)

Correction a fine coarse-to-fine point-to-plane ICP (Open3D, 1.0 → 0.1 m; independent of the mapping's
KISS-ICP odometry and GICP factors) still applies between consecutive scans ({len(im['before'])} pairs), and the map's planar
thickness (RMS point-to-plane distance of all scans' points in a cell where ≥ 2 scans each see a plane, median
over {ta.cells} cells of 2 m; one scan's own noise there: {1000 * ta.single_m:.1f} mm):

| poses | median | p90 | max | planar thickness |
|---|---|---|---|---|
{_row("rough poses of the XML", im["before"], tb)}
{_row("checked odometry with them as priors (before the graph)", im["odo_only"], None)}
{_row("mapped with them as priors (odometry + GICP + graph)", im["after"], ta)}
{_row(f"mapped without any poses ({im['free_pairs']} pairs within its {len(im['pieces'])} pieces)", im["free"], None)}
{_row("mapped as above, point-to-plane factors instead of GICP (the measure's own estimator)", im["p2p"], im["thin_p2p"])}

The measure's own floor: around the {len(im['floor'])} triplets (i, i+1, i+2) of the mapped poses, the same ICP's
i←i+1←i+2 misses its own i←i+2 by {100 * np.median(im['floor'][:, 0]):.1f} cm / {np.median(im['floor'][:, 1]):.3f}° (median; p90
{100 * np.percentile(im['floor'][:, 0], 90):.1f} cm / {np.percentile(im['floor'][:, 1], 90):.2f}°). The measure's loops do not close better than that, so
differences of a few hundredths of a degree in the median correction are within its own error; with
point-to-plane factors (the measure's estimator) the map agrees more with the measure while its planar surfaces
(an estimator-free measure) get thicker.

Options: `tests/mapping/test_imm.py`'s `IMM_ODOMETRY` (voxel 0.5 m, range ≤ 80 m, min fitness 0.3, correlative
heading × translation search within 10 m, no FPFH); without poses `IMM_POSE_FREE` (the same, searching within 30 m:
the longest step is 20.5 m). With priors: {im['summary_priors']}; frames that needed the coarse-to-fine
or a search: {im['prior_recovered']}; graph factors {im['factors']}; **{im['n'] / im['t_map']:.2f} scans/s**
({im['t_map']:.0f} s wall, {im['c_map']:.0f} s CPU, 1-min load {im['load_map']:.1f} when it ended).
Without poses (`IMM_POSE_FREE`: also `search_every_frame`, the CLI's `--search-every-scan`): {im['free_summary']};
**{im['n'] / im['t_free']:.2f} scans/s** mapped ({im['t_free']:.0f} s wall, {im['c_free']:.0f} s CPU, 1-min load
{im['load_free']:.1f} when it ended). Why the pieces: at the prior map's poses, the share of a scan's points within
0.5 m of any scan before it is {_low(im['overlap'])}. Within the pieces, the
pose-free map's steps agree with the prior map's within 0.2 m but for {_off(im['free_steps'], im['free_pair_list'])}
(at these pairs one of the two maps slid along the street; the fine ICP from the other map's step moves it there).
Planar thickness per piece: {', '.join(f'{a:.2f}×' for a in im['thin_free'])} (the prior map over the same scans:
{', '.join(f'{a:.2f}×' for a in im['thin_free_ref'])}).

### Targets

| issue | target | measured | status |
|---|---|---|---|
| 16 | IMM with rough poses as priors: median pairwise correction ≤ 2 cm / 0.1° (from 0.39 m / 2.2°) | {100 * a[0]:.1f} cm / {a[1]:.3f}° (from {100 * np.median(im['before'][:, 0]):.0f} cm / {np.median(im['before'][:, 1]):.1f}°) | {'met' if a[0] <= 0.02 and a[1] <= 0.1 else '**not met**'} |
| 16 | IMM planar surfaces as thin as one scan's noise | {ta.ratio:.2f}× (rough poses {tb.ratio:.2f}×) | {'met' if ta.ratio <= 1.3 else '**not met**'} |
| 16 | IMM without poses: through all 66 scans | {im['n'] - len(im['free_failed'])} of {im['n']} registered, in {len(im['pieces'])} pieces starting at scans {', '.join(map(str, im['pieces']))} ({len(im['free_failed'])} failed: {im['free_failed']}) | {'met' if not im['free_failed'] and len(im['pieces']) == 1 else '**not met**'} |
"""
    path = write_results("mapping_recovery", "Mapping: checked odometry through fast turns, scan folders (`map --scans`)", body)
    print(path.read_text())


if __name__ == "__main__":
    main()
