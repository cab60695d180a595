"""A small RUN_DIR with artefacts in the stages' formats (DESIGN.md §4), built in the test."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from toolkit.constants import COUNTS_PER_REV
from toolkit.io.clouds import write_cloud


def _room(rng, n, z_top=3.0):
    """Points on the floor, walls and ceiling of a 20 x 10 m room."""
    face = rng.integers(0, 4, n)
    x = rng.uniform(0, 20, n)
    y = rng.uniform(0, 10, n)
    z = np.where(face == 0, 0.0, np.where(face == 1, z_top, rng.uniform(0, z_top, n)))
    y = np.where(face == 2, 0.0, np.where(face == 3, 10.0, y))
    return np.column_stack([x, y, z])


def make_run(root: Path, seed: int = 1, n_map: int = 12000, simulated: bool = False) -> Path:
    """A run folder; `simulated` adds the dataset manifest a simulated data set carries
    (``data/manifest.json``, as `toolkit.sim.dataset.write_manifest` writes it) and points
    run.json's ``configuration.data`` at it."""
    rng = np.random.default_rng(seed)
    run = root / "run"
    # sync: health JSON + timing series
    (run / "sync").mkdir(parents=True)
    (run / "sync" / "points.health.json").write_text(json.dumps(
        {"livox": {"packets": 1000, "drops": 3, "duplicates": 1, "reordered": 7},
         "encoder": {"packets": 10000, "gaps": 0}, "rpm": {"mean": 199.7, "std": 0.8}}))
    k = np.arange(200)
    frac = (k * 0.01) % 1.0
    pd.DataFrame({"sample": k, "controller_s": 3 + k * 0.01, "pps": (frac < 0.05).astype(int),
                  "livox_fraction_s": frac, "helper_register_s": np.where(k < 50, 0, 3 + (k * 0.01) // 1)}
                 ).to_csv(run / "sync" / "timing.csv", index=False)
    # calibration: both models
    (run / "calibration").mkdir()
    cov = np.diag(rng.uniform(1e-8, 1e-6, 8))
    cov[0, 4] = cov[4, 0] = 0.5 * np.sqrt(cov[0, 0] * cov[4, 4])
    for model, rms in (("physical", 0.0021), ("paper", 0.0085)):
        hist = [{"iteration": i, "stage": "calibration", "radius_m": 0.5, "cost": 1.0 / (i + 1),
                 "rms_m": 0.05 / (i + 1) + rms, "n_correspondences": 1000 + 10 * i, "step": 0.1 / (i + 1),
                 "damping": 1e-3, "accepted": True} for i in range(12)]
        (run / "calibration" / f"calib_{model}.json").write_text(json.dumps({
            "model": model, "mirror_plane": [0.0, 0.6088, 0.7934, -0.119],
            "axis": {"py": 0.001, "pz": -0.002, "fi": 0.003, "ka": 0.001}, "counts_per_rev": COUNTS_PER_REV,
            "stations": {"s2": {"pose_tait_bryan": [1, 2, 0.5, 0, 1.5707, 0.1], "role": "calibration",
                                "rms_m": rms, "n_correspondences": 5000},
                         "s1": {"pose_tait_bryan": [4, 2, 0.5, 0, 1.5707, 0.2], "role": "validation",
                                "rms_m": rms * 1.2, "n_correspondences": 4000}},
            "rms_m": rms, "n_correspondences": 9000, "iterations": 12, "covariance": cov.tolist(),
            "converged": True, "history": hist,
            **({"encoder_harmonics": [1e-3, 5e-4],
                "harmonics_effect": {"rms_with_m": rms, "rms_without_m": 0.0034, "n_with": 9000, "n_without": 8990,
                                     "moved_rms_m": 0.0061, "moved_max_m": 0.0459}} if model == "physical" else {})}))
    pd.DataFrame({"station": np.repeat(["s2", "s3"], 500), "residual_m": rng.normal(0, 0.002, 1000)}
                 ).to_parquet(run / "calibration" / "residuals_physical.parquet")
    # planes: Table 1 with a Fig. 4-like figure
    planes = run / "evaluation" / "planes"
    planes.mkdir(parents=True)
    rows = [{"feature": f, "mu_ref_m": 0.0, "sigma_ref_m": 0.002 + 0.001 * i, "mu_sys_m": 0.01 * i,
             "sigma_sys_m": 0.02, "n_ref": 1000, "n_sys": 300, "distance_m": d}
            for i, (f, d) in enumerate(zip("ABCDEF", (55, 6, 4, 4, 16, 35), strict=True))]
    rows.append({"feature": "cumulative", "mu_ref_m": 0.0, "sigma_ref_m": 0.003, "mu_sys_m": 0.01,
                 "sigma_sys_m": 0.02, "n_ref": 6000, "n_sys": 1800, "distance_m": float("nan")})
    pd.DataFrame(rows).to_csv(planes / "table.csv", index=False)
    from reports.figures import histogram

    histogram(rng.normal(0, 1, 500), planes / "feature_A.png", "d", "Feature A")
    # mapping: Livox and VLP-16 maps, graph, trajectory; truth trajectory in the data folder
    ts = np.linspace(0, 60, 121)
    traj = np.column_stack([ts, 5 + 4 * np.cos(ts / 10), 5 + 4 * np.sin(ts / 10), np.zeros_like(ts),
                            np.zeros_like(ts), np.zeros_like(ts), np.sin(ts / 20), np.cos(ts / 20)])
    (run / "data").mkdir()
    np.savetxt(run / "data" / "truth_tum.txt", traj)
    livox = _room(rng, n_map)
    vlp = _room(rng, n_map * 2 // 3)
    for name, xyz in (("mapping/livox", livox), ("mapping/vlp16", vlp)):
        d = run / name
        d.mkdir(parents=True)
        write_cloud(d / "map.ply", xyz)
        t2 = traj.copy()
        t2[:, 1:3] += rng.normal(0, 0.02, (len(t2), 2))
        np.savetxt(d / "trajectory_tum.txt", t2)
        nodes = []
        for i in range(12):
            T = np.eye(4)
            T[:3, 3] = t2[i * 10, 1:4]
            nodes.append({"id": i, "t": float(t2[i * 10, 0]), "initial": T.tolist(), "optimized": T.tolist()})
        ndt = {"candidates": 13,
               "accepted": [{"i": i, "j": i + 1, "kind": "consecutive", "accepted": True, "reason": "ok",
                             "fitness": 0.9, "inlier_rmse": 0.02} for i in range(11)]
               + [{"i": 0, "j": 11, "kind": "loop", "accepted": True, "reason": "ok", "fitness": 0.8,
                   "inlier_rmse": 0.03}],
               "rejected": [{"i": 2, "j": 9, "kind": "loop", "accepted": False, "reason": "fitness 0.12 < 0.5",
                             "fitness": 0.12, "inlier_rmse": 0.2}]}
        factors = {"odometry": 11, "ahrs_prior": 12, "ndt": 12}
        (d / "graph.json").write_text(json.dumps({"nodes": nodes, "factors": factors, "ndt": ndt,
                                                    "optimizer": {"initial_error": 12.5, "final_error": 0.4}}))
    # c2c: Livox map against the VLP-16 map
    c2c = run / "evaluation" / "c2c_livox_vlp16"
    c2c.mkdir(parents=True)
    dist = np.abs(rng.normal(0, 0.04, len(livox)))
    pd.DataFrame({"distance": dist}).to_parquet(c2c / "distances.parquet")
    (c2c / "c2c.json").write_text(json.dumps({
        "count": len(dist), "mean": float(dist.mean()), "std": float(dist.std()),
        "median": float(np.median(dist)), "rms": float(np.sqrt((dist ** 2).mean())), "max": float(dist.max()),
        "percentiles": {"p50": float(np.median(dist))}, "compared": "../../mapping/livox/map.ply",
        "reference": "../../mapping/vlp16/map.ply"}))
    # dem
    dem = run / "evaluation" / "dem"
    dem.mkdir(parents=True)
    dz = np.r_[rng.normal(0.02, 0.1, 5000), np.full(50, np.nan)]
    pd.DataFrame({"dz": dz}).to_parquet(dem / "differences.parquet")
    fin = dz[np.isfinite(dz)]
    (dem / "dem.json").write_text(json.dumps({"count": int(fin.size), "excluded": 50, "mean": float(fin.mean()),
                                               "std": float(fin.std()), "median": float(np.median(fin)),
                                               "rms": float(np.sqrt((fin ** 2).mean()))}))
    # trajectory + coverage summaries
    from toolkit.evaluation.trajectory import evaluate_trajectory
    from toolkit.io.trajectory import read_tum

    ref = read_tum(run / "data" / "truth_tum.txt")
    for name in ("livox", "vlp16"):
        evaluate_trajectory(ref, read_tum(run / "mapping" / name / "trajectory_tum.txt")).save(
            run / "evaluation" / f"trajectory_{name}")
    (run / "evaluation" / "coverage").mkdir(parents=True)
    (run / "evaluation" / "coverage" / "coverage.json").write_text(json.dumps({"mirror": {"1.0": 0.42}}))
    conf: dict = {"seed": seed}
    if simulated:
        from toolkit.sim.dataset import write_manifest

        write_manifest(run / "data", "sample", {"parts": ["mapping"]}, seed, truth=["truth_tum.txt"])
        conf["data"] = "data"
    (run / "run.json").write_text(json.dumps({
        "command": "test", "configuration": conf,
        "inputs": ["data/truth_tum.txt"],
        "stages": [{"name": "simulate", "status": "ok", "seconds": 1.0, "sections": []}]}))
    return run


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory) -> Path:
    return make_run(tmp_path_factory.mktemp("reports"))


@pytest.fixture(scope="session")
def run_factory():
    """:func:`make_run` itself, for modules that build a variant of the run."""
    return make_run
