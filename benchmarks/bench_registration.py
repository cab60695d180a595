"""Scan registration on two real outdoor scans: Open3D NDT / ICP / GICP against small_gicp.

Data: /work/shared/realdata/registration (koide3/fast_gicp's test pair, 69 k points each) with
its ground-truth relative pose ``relative.txt`` (T_target_source: maps the source scan
251371071 into the target scan 251370668). Every method starts from the identity, works on
the same 0.25 m voxel-downsampled clouds (preprocessing — downsampling, normals/covariances,
trees — is inside the timing), and is graded by its translation and rotation error against the
ground truth. "ours" is the mapping stage's NDT factor matcher, ``toolkit.mapping.ndt.match_ndt``
(Open3D NDT, coarse to fine). small_gicp is optional (``pip install small_gicp``).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from benchmarks._common import behind_section, interleave, write_results  # noqa: E402
from toolkit.io.clouds import read_cloud  # noqa: E402

DATA = ROOT.parent / "shared" / "realdata" / "registration"
VOXEL = 0.25
MAX_CORR = 1.0
THREADS = 2
RUNS = 5


def errors(T: np.ndarray, truth: np.ndarray) -> tuple[float, float]:
    """Translation (m) and rotation (deg) of truth⁻¹·T."""
    E = np.linalg.inv(truth) @ T
    return float(np.linalg.norm(E[:3, 3])), float(np.degrees(np.linalg.norm(Rotation.from_matrix(E[:3, :3]).as_rotvec())))


def main() -> None:
    import open3d as o3d

    reg = o3d.pipelines.registration
    truth = np.loadtxt(DATA / "relative.txt")
    tgt_xyz = read_cloud(DATA / "251370668.pcd").xyz
    src_xyz = read_cloud(DATA / "251371071.pcd").xyz
    init = np.eye(4)

    def o3d_prep(normals: bool):
        out = []
        for P in (tgt_xyz, src_xyz):
            pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(P)).voxel_down_sample(VOXEL)
            if normals:
                pc.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=4 * VOXEL, max_nn=20))
            out.append(pc)
        return out

    crit = reg.ICPConvergenceCriteria(relative_fitness=1e-6, relative_rmse=1e-6, max_iteration=60)
    methods = {}

    def icp_p2p():
        t, s = o3d_prep(False)
        return np.asarray(reg.registration_icp(s, t, MAX_CORR, init, reg.TransformationEstimationPointToPoint(),
                                               crit).transformation)

    def icp_p2l():
        t, s = o3d_prep(True)
        return np.asarray(reg.registration_icp(s, t, MAX_CORR, init, reg.TransformationEstimationPointToPlane(),
                                               crit).transformation)

    def o3d_gicp():
        t, s = o3d_prep(False)
        return np.asarray(reg.registration_generalized_icp(
            s, t, MAX_CORR, init, reg.TransformationEstimationForGeneralizedICP(), crit).transformation)

    def o3d_ndt():
        t, s = o3d_prep(False)
        opt = reg.NormalDistributionsTransformOption(voxel_size=1.0, min_points_per_voxel=6, max_iteration=60)
        return np.asarray(reg.registration_ndt(s, t, opt, init).transformation)

    methods["Open3D ICP point-to-point"] = icp_p2p
    methods["Open3D ICP point-to-plane"] = icp_p2l
    methods["Open3D generalized ICP"] = o3d_gicp
    methods["Open3D NDT (1 m cells)"] = o3d_ndt
    try:
        from toolkit.mapping.ndt import NdtOptions, match_ndt

        def ours():
            t = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(tgt_xyz))
            s = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(src_xyz))
            opt = NdtOptions(target_downsample_m=VOXEL, source_downsample_m=VOXEL)
            t, s = t.voxel_down_sample(opt.target_downsample_m), s.voxel_down_sample(opt.source_downsample_m)
            return match_ndt(t, s, init, opt).transformation

        methods["ours: toolkit.mapping.ndt.match_ndt (Open3D NDT 2 m → 1 m)"] = ours
    except ImportError:
        pass
    try:
        import small_gicp

        for kind in ("ICP", "PLANE_ICP", "GICP", "VGICP"):
            def sg(kind=kind):
                r = small_gicp.align(tgt_xyz, src_xyz, init, registration_type=kind, downsampling_resolution=VOXEL,
                                     voxel_resolution=1.0, max_correspondence_distance=MAX_CORR,
                                     num_threads=THREADS, max_iterations=60)
                return np.asarray(r.T_target_source)

            methods[f"small_gicp {kind} ({THREADS} threads)"] = sg
        from importlib import metadata

        sg_version = metadata.version("small_gicp")
    except ImportError:
        sg_version = "absent"
    errs = {}
    for name, fn in methods.items():
        errs[name] = errors(fn(), truth)
    stats = interleave(methods, runs=RUNS, warmup=1)
    lines = ["| method | translation error [m] | rotation error [°] | wall time median (min–max), runs | CPU s (median) "
             "| time / ours |", "|---|---|---|---|---|---|"]
    ours_name = next((k for k in methods if k.startswith("ours")), None)
    for name, r in stats.items():
        et, er = errs[name]
        ratio = f"{r['median'] / stats[ours_name]['median']:.2f}×" if ours_name else "—"
        lines.append(f"| {name} | {et:.4f} | {er:.3f} | {1e3 * r['median']:.0f} ms "
                     f"({1e3 * r['min']:.0f}–{1e3 * r['max']:.0f}), {r['runs']} | {r['cpu']:.2f} | {ratio} |")
    behind = []
    if ours_name:
        et0, er0 = errs[ours_name]
        t0 = stats[ours_name]["median"]
        better = [k for k in methods if k != ours_name and errs[k][0] < et0]
        faster_better = [k for k in better if stats[k]["median"] <= t0]
        if better:
            best = min(better, key=lambda k: errs[k][0])
            behind.append(
                f"registration: our NDT matcher ({et0 * 100:.1f} cm, {er0:.2f}° against the reference pose) is less "
                f"accurate than {len(better)} of {len(methods) - 1} peers on this pair; the best, {best}, is "
                f"{errs[best][0] * 100:.1f} cm / {errs[best][1]:.2f}° at {stats[best]['median'] / t0:.1f}× our time. "
                + ("None of them is also faster. " if not faster_better else
                   f"Faster and more accurate: {', '.join(faster_better)}. ")
                + "The matcher is Open3D's NDT run at 2 m and then 1 m cells with at most 40 iterations per "
                "level (the mapping defaults), where the Open3D NDT row runs one 1 m level with up to 60; which of "
                "the two costs the accuracy is not established here. In mapping, the graph and its loop closures "
                "absorb centimetre-level pair errors, and the reference pose is itself an estimate (fast_gicp's "
                "test truth), so differences of 1–2 cm are near its own accuracy.")
    body = (f"Two real outdoor scans ({len(tgt_xyz):,} and {len(src_xyz):,} points, fast_gicp's test pair) "
            f"against their ground-truth relative pose (|t| = {np.linalg.norm(truth[:3, 3]):.3f} m, "
            f"{np.degrees(np.linalg.norm(Rotation.from_matrix(truth[:3, :3]).as_rotvec())):.2f}°). Identity start, "
            f"{VOXEL} m voxels, correspondences ≤ {MAX_CORR} m, preprocessing inside the timing. small_gicp "
            f"{sg_version}. The reference pose comes with the data set (fast_gicp's test truth, itself "
            f"estimated), so errors of 1–3 cm are the level at which the methods agree with it. Each method's "
            f"error is from one run (they are deterministic); the timings alternate all methods run by run, "
            f"{RUNS} timed rounds after a warm-up round. No issue sets a target for this comparison.\n\n"
            + "\n".join(lines) + "\n\n" + behind_section(behind) + "\n")
    path = write_results("registration", "Registration of two real scans (NDT, ICP, GICP)", body,
                         extra_versions=("small_gicp",))
    print(path.read_text())


if __name__ == "__main__":
    main()
