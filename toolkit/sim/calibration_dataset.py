"""The paper's calibration experiment in the simulated parking garage (§2, Fig. 3, Table 1).

Five rig stations (s2 and s3 calibrate, s1, s4 and s5 validate), each a static capture with
the Livox pointing up, written as reference CSV logs (raw Livox points at the packet's 1 mm
resolution, the encoder angle the host would attach, reflectivity, time); a TLS ground truth
(PCD + E57); `calib.yaml` in the DESIGN.md §4 config format with initial station poses a few
centimetres and about half a degree off and no initial mirror (the solver starts from the
nominal design); `features.yaml` with the planar features A–F; `truth.json` with the true
calibration and station poses; and noise-free logs (`exact/`) for grading.
"""

from __future__ import annotations

import dataclasses
import logging
import os
from collections.abc import Callable
from pathlib import Path

import numpy as np
import yaml
from scipy.spatial.transform import Rotation

from toolkit.geometry.tait_bryan import pose_from_tait_bryan, rot_z, tait_bryan_from_pose
from toolkit.io.atomic import write_json_atomic, write_text_atomic
from toolkit.io.clouds import write_cloud
from toolkit.io.csvlog import write_log
from toolkit.io.tables import write_table
from toolkit.sim.capture import encoder_angle_at, truth_columns, write_capture_pcap
from toolkit.sim.dataset import write_manifest
from toolkit.sim.rig import RigConfig, RigScan, encoder_reading, mirror_plane_livox, scan_rig, static_pose
from toolkit.sim.scenes import build_scene
from toolkit.sim.tls import PARKING_TLS_STATIONS, TlsConfig, simulate_tls

log = logging.getLogger(__name__)

CALIBRATION_STATIONS = ("s2", "s3")
VALIDATION_STATIONS = ("s1", "s4", "s5")


@dataclasses.dataclass
class CalibrationDatasetConfig:
    """Sizes of the generated experiment (the defaults make a full-size dataset)."""

    seconds_per_station: float = 5.0
    decimate: int = 1  # keep every k-th returned point in the logs
    exact_decimate: int = 1  # keep every k-th logged point in the noise-free logs
    tls_step_deg: float = 0.2
    gt_voxel_m: float = 0.03
    initial_offset_m: float = 0.05
    initial_offset_deg: float = 0.5
    write_pcap: bool = True
    write_e57: bool = True
    write_truth_tables: bool = True  # truth/stationN.parquet (per point truth)
    rpm: float = 100.0
    # issue 17: a real rig's uncertainties (all off by default; the sample stays as it was)
    initial_heading_deg: float = 0.0  # extra heading error about the vertical (random sign)
    initial_poses: bool = True  # False: calib.yaml gives no pose_tait_bryan at all
    encoder_harmonics_deg: tuple = ()  # (a_1, b_1, a_2, b_2, ...) of the rig's encoder, degrees

    def manifest_parameters(self) -> dict:
        """Parameters for the manifest; the issue-17 fields only when set (byte-stable sample)."""
        out = dataclasses.asdict(self)
        for f in ("initial_heading_deg", "initial_poses", "encoder_harmonics_deg"):
            if out[f] == CalibrationDatasetConfig.__dataclass_fields__[f].default:
                del out[f]
        return out


def exact_raw(scan: RigScan, rig: RigConfig) -> np.ndarray:
    """Noise-free raw Livox points: the true Livox-frame points reflected back across the true
    mirror plane at the true angle (the reflection is its own inverse)."""
    n, d = mirror_plane_livox(rig, scan.theta)
    P = scan.livox_truth
    return P - 2.0 * ((n * P).sum(axis=1) + d)[:, None] * n


def perturb_pose(T: np.ndarray, offset_m: float, offset_deg: float, rng: np.random.Generator) -> np.ndarray:
    """T moved by `offset_m` in a random direction and turned by `offset_deg` about a random axis."""
    u = rng.normal(size=3)
    u /= np.linalg.norm(u)
    w = rng.normal(size=3)
    w /= np.linalg.norm(w)
    out = T.copy()
    out[:3, :3] = Rotation.from_rotvec(np.radians(offset_deg) * w).as_matrix() @ T[:3, :3]
    out[:3, 3] = T[:3, 3] + offset_m * u
    return out


def _wrap(a: np.ndarray) -> np.ndarray:
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def tait_bryan_near(T: np.ndarray, reference) -> np.ndarray:
    """Tait-Bryan angles of T, choosing of the two equivalent solutions the one nearer `reference`
    (near fi = −90° the other solution flips om and ka by π)."""
    tb = tait_bryan_from_pose(T)
    alt = tb.copy()
    alt[3], alt[5] = _wrap(tb[3] + np.pi), _wrap(tb[5] + np.pi)
    alt[4] = (-np.pi if tb[4] < 0 else np.pi) - tb[4]
    ref = np.asarray(reference, dtype=np.float64)
    def dist(x):
        return float(np.abs(_wrap(x[3:] - ref[3:])).sum())
    return tb if dist(tb) <= dist(alt) else alt


def simulate_calibration(out_dir: str | os.PathLike, seed: int = 0, cfg: CalibrationDatasetConfig | None = None,
                         rig: RigConfig | None = None,
                         progress: Callable[[str], None] | None = None) -> dict:
    """Write the five-station calibration experiment to `out_dir`; returns a summary."""
    cfg = cfg or CalibrationDatasetConfig()
    rig = rig or RigConfig()
    rig.rpm = cfg.rpm
    if len(cfg.encoder_harmonics_deg):
        rig.encoder_harmonics = tuple(float(np.radians(v)) for v in cfg.encoder_harmonics_deg)
    heading_rng = np.random.default_rng(seed + 777)  # separate stream: the default draws stay as they were
    out = Path(out_dir)
    (out / "exact").mkdir(parents=True, exist_ok=True)
    if cfg.write_truth_tables:
        (out / "truth").mkdir(parents=True, exist_ok=True)
    scene = build_scene("parking", seed=seed)
    rng = np.random.default_rng(seed + 555)
    files, truth_files, summary = [], ["truth.json"], {}
    names = sorted(scene.stations)
    initial = {}
    for k, name in enumerate(names):
        if progress:
            progress(f"station {name}")
        T = pose_from_tait_bryan(scene.stations[name])
        srig = dataclasses.replace(rig, theta0=float(rng.uniform(0, 2 * np.pi)))
        scan = scan_rig(scene, srig, 0.0, cfg.seconds_per_station, static_pose(T), seed=seed * 100 + k)
        sel = np.flatnonzero(scan.hit)[:: max(1, cfg.decimate)]
        t_ctrl = scan.t[sel] + srig.clock.controller_start_s
        raw_mm = np.rint(scan.raw[sel] * 1000.0) / 1000.0
        log_name = f"station{name[1:]}.csv"
        write_log(out / log_name, {"x": raw_mm[:, 0], "y": raw_mm[:, 1], "z": raw_mm[:, 2],
                                   "angle": encoder_angle_at(scan, t_ctrl, srig.counts_per_rev),
                                   "intensity": scan.intensity[sel].astype(np.float64), "t": t_ctrl})
        xs = sel[:: max(1, cfg.exact_decimate)]
        ex = exact_raw(scan, srig)[xs]
        exact_angle = np.mod(encoder_reading(srig, scan.theta[xs]), 2 * np.pi) if len(srig.encoder_harmonics) \
            else scan.theta[xs]  # the exact reading: with the truth's harmonics it gives the true angle
        write_log(out / "exact" / log_name, {"x": ex[:, 0], "y": ex[:, 1], "z": ex[:, 2], "angle": exact_angle,
                                             "intensity": scan.intensity[xs].astype(np.float64),
                                             "t": scan.t[xs] + srig.clock.controller_start_s})
        files.append(log_name)
        truth_files.append(f"exact/{log_name}")
        if cfg.write_truth_tables:
            tc = truth_columns(scan, returns_only=False)
            write_table(out / "truth" / f"station{name[1:]}.parquet", {c: v[sel] for c, v in tc.items()})
            truth_files.append(f"truth/station{name[1:]}.parquet")
        if cfg.write_pcap:
            write_capture_pcap(out / f"station{name[1:]}.pcap", scan, srig, seed=seed * 100 + k)
            files.append(f"station{name[1:]}.pcap")
        T0 = perturb_pose(T, cfg.initial_offset_m, cfg.initial_offset_deg, rng)
        if cfg.initial_heading_deg:
            T0[:3, :3] = rot_z(np.radians(cfg.initial_heading_deg) * heading_rng.choice([-1.0, 1.0])) @ T0[:3, :3]
        initial[name] = tait_bryan_near(T0, scene.stations[name])
        summary[name] = {"points": int(len(sel)), "returns": int(scan.hit.sum()), "firings": len(scan)}

    if progress:
        progress("TLS ground truth")
    tls = simulate_tls(scene, PARKING_TLS_STATIONS, TlsConfig(step_deg=cfg.tls_step_deg), voxel_m=cfg.gt_voxel_m,
                       seed=seed)
    intensity = np.clip(tls.intensity * 255.0, 0, 255).astype(np.float32)
    write_cloud(out / "gt.pcd", tls.xyz, {"intensity": intensity})
    files.append("gt.pcd")
    if cfg.write_e57:
        write_cloud(out / "gt.e57", tls.xyz, {"intensity": intensity})
        files.append("gt.e57")

    def entry(name: str) -> dict:
        if not cfg.initial_poses:
            return {"name": name, "log": f"station{name[1:]}.csv"}
        return {"name": name, "log": f"station{name[1:]}.csv", "pose_tait_bryan": [round(float(v), 6) for v in initial[name]]}

    config = {
        "ground_truth": "gt.pcd",
        "model": "physical",
        "stations": [entry(n) for n in CALIBRATION_STATIONS],
        "validation": [entry(n) for n in VALIDATION_STATIONS],
        "solver": {"iterations": 50, "radius_m": [0.5, 0.3, 0.1], "min_range_m": 3.0, "voxel_m": 0.1,
                   "residual": "point_to_plane", "robust": "cauchy"},
    }
    if not cfg.initial_poses:
        about = "# no initial station poses: calibrate searches them globally\n"
    elif (cfg.initial_offset_m, cfg.initial_offset_deg, cfg.initial_heading_deg) == (0.05, 0.5, 0.0):
        about = ("# initial poses are the true ones moved ~5 cm and turned ~0.5 deg; near fi = -90 deg\n"
                 "# that small turn can swing the Tait-Bryan om and ka a lot (gimbal lock)\n")
    else:
        about = (f"# initial poses are the true ones moved {cfg.initial_offset_m:g} m, turned {cfg.initial_offset_deg:g} deg"
                 f" and {cfg.initial_heading_deg:g} deg of heading\n")
    write_text_atomic(out / "calib.yaml", "# simulated calibration experiment (mirrorlidar simulate calibration)\n"
                      + about + yaml.safe_dump(config, sort_keys=False, default_flow_style=None))
    features = {"features": [{"name": f["name"], "box": [float(v) for v in f["box"]]} for f in scene.features]}
    write_text_atomic(out / "features.yaml", "# planar features like Table 1 (world frame of gt.pcd)\n"
                      + "\n".join(f"# {f['name']}: {f['kind']}, about {f['distance_m']:g} m" for f in scene.features)
                      + "\n" + yaml.safe_dump(features, sort_keys=False, default_flow_style=None))
    files += ["calib.yaml", "features.yaml"]
    truth = rig.calibration_json()
    truth["stations"] = {n: {"pose_tait_bryan": [float(v) for v in scene.stations[n]]} for n in names}
    truth["calibration_stations"] = list(CALIBRATION_STATIONS)
    truth["validation_stations"] = list(VALIDATION_STATIONS)
    truth["tls"] = {"stations": [list(c) for c in PARKING_TLS_STATIONS],
                    "registration_errors": [E.tolist() for E in tls.registration_errors],
                    "points": int(len(tls.xyz)), "voxel_m": cfg.gt_voxel_m}
    truth["features"] = [dict(f) for f in scene.features]
    write_json_atomic(out / "truth.json", truth)
    write_manifest(out, "calibration", {"config": cfg.manifest_parameters(), "rig": rig.as_dict(),
                                        "stations": summary}, seed, truth=truth_files, files=files)
    return {"stations": summary, "gt_points": int(len(tls.xyz))}
