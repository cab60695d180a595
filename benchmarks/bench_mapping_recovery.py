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
    import open3d as o3d

    from toolkit.io.poses import read_initial_poses
    from toolkit.io.scans import ScanFolder
    from toolkit.mapping.recovery import RecoveryOptions, checked_odometry
    from toolkit.mapping.scan_map import map_scans, pairwise_corrections

    if not (IMM / "data_processed").is_dir():
        return None
    folder = ScanFolder(IMM / "data_processed")
    priors = read_initial_poses(IMM / "model_processed_pointXYZIRNL.xml", len(folder),
                                names=[f.name for f in folder.files])
    frames = [(p[::2], t) for p, t in folder]
    clouds = []
    for p, _ in frames:
        pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p)).voxel_down_sample(0.1)
        pc.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=0.5, max_nn=30))
        clouds.append(pc)
    pairs = [(i, i + 1) for i in range(len(frames) - 1)]
    before = pairwise_corrections(clouds, priors, pairs)
    opts = RecoveryOptions(voxel_m=0.5, max_range_m=80.0)
    t0 = time.perf_counter()
    res = map_scans(frames, priors=priors, odometry=opts)
    t_map = time.perf_counter() - t0
    after = pairwise_corrections(clouds, res.trajectory.poses, pairs)
    t0 = time.perf_counter()
    free = checked_odometry(frames, opts)
    t_free = time.perf_counter() - t0
    free_c = pairwise_corrections(clouds, free.trajectory.poses, pairs)
    return {"n": len(frames), "before": before, "after": after, "t_map": t_map, "summary_priors": res.odometry.summary(),
            "free_summary": free.summary(), "free_recovered": free.recovered, "t_free": t_free, "free": free_c,
            "factors": res.graph.graph.factors}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--rays", type=int, default=30_000)
    ap.add_argument("--no-imm", action="store_true")
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)
    ft = fast_turns(args.rays)
    body = f"""Fast-turn loop (simulated NPP hall, {ft['n']} scans 0.5 s apart over {ft['length_m']:.1f} m, no IMU,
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
        b, a, f = (np.median(im[k], axis=0) for k in ("before", "after", "free"))
        body += f"""
Real IMM scans ({im['n']} stop-and-go scans of a multi-beam lidar, every second point): median (max) correction a fine
coarse-to-fine point-to-plane ICP (Open3D, 1.0 → 0.1 m) still applies between consecutive scans:

| poses | median correction | max correction |
|---|---|---|
| rough poses of the XML | {100 * b[0]:.1f} cm / {b[1]:.2f}° | {100 * im['before'][:, 0].max():.0f} cm / {im['before'][:, 1].max():.1f}° |
| mapped with them as priors (checked odometry + GICP + graph) | {100 * a[0]:.1f} cm / {a[1]:.3f}° | {100 * im['after'][:, 0].max():.1f} cm / {im['after'][:, 1].max():.2f}° |
| checked odometry without any poses | {100 * f[0]:.1f} cm / {f[1]:.3f}° | {100 * im['free'][:, 0].max():.1f} cm / {im['free'][:, 1].max():.2f}° |

With priors: {im['summary_priors']}; graph factors {im['factors']}; {im['n'] / im['t_map']:.2f} scans/s
({im['t_map']:.0f} s). Without poses: {im['free_summary']}; recovered frames {im['free_recovered']};
{im['n'] / im['t_free']:.2f} scans/s. Target ≤ 2 cm / 0.1° — {'met' if a[0] <= 0.02 and a[1] <= 0.1 else '**not met**'}.
"""
    path = write_results("mapping_recovery", "Mapping: checked odometry through fast turns, scan folders (`map --scans`)", body)
    print(path.read_text())


if __name__ == "__main__":
    main()
