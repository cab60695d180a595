"""The `simulate mapping` dataset (paper §5, Fig. 8): a Husky with the mirror rig (and a VLP-16)
driving a loop through the NPP hall, with everything `mirrorlidar map` needs and the truth.

Files (all times in the mirror controller's clock, seconds, like `mirrorlidar sync` output):
- ``points.parquet``: the synced point table of the rig (t, raw Livox x y z, intensity, angle from
  the encoder counts interpolated to each point's time), returns only;
- ``capture_NNN.pcap`` (option ``pcap``): the raw Livox + encoder UDP capture of the same run,
  one file per `segment_s` segment;
- ``calibration.json``: the rig's truth calibration;
- ``odometry.bag`` (ROS1): /odometry/filtered (EKF), /husky_velocity_controller/odom (wheels),
  /imu/data (AHRS); ``odometry_filtered.csv`` (t,x,y,z,qx,qy,qz,qw) the EKF output again;
- ``vlp16.pcap`` (option ``vlp16``): the VLP-16 on the same robot;
- ``truth_tum.txt``: the base_link truth; ``map.yaml`` (and ``map_vlp16.yaml``): ready configs;
- ``manifest.json``.
"""

from __future__ import annotations

import dataclasses
import logging
import os
from collections.abc import Callable
from pathlib import Path

import numpy as np

from toolkit.geometry.tait_bryan import pose_from_tait_bryan
from toolkit.geometry.trajectory import Trajectory
from toolkit.odometry import ekf_localization
from toolkit.sim.robot import RobotConfig, RobotNoise, ahrs, drive_path, wheel_odometry

log = logging.getLogger(__name__)

#: base_link ← Livox: optical axis up (Livox X → base Z), 0.9 m above the base (Tait-Bryan)
LIVOX_MOUNT_TB = (0.0, 0.0, 0.9, 0.0, -np.pi / 2, 0.0)
#: base_link ← VLP-16: level, 1.2 m above the base, in front of the mirror mast
VLP16_MOUNT_TB = (0.25, 0.0, 1.2, 0.0, 0.0, 0.0)
#: the simulator's VLP-16 frame (manual: x = R cosω sinα, y = R cosω cosα) from the frame of the
#: points as decoded by velodyne-decoder (toolkit.io.velodyne): a quarter turn about z, measured
#: on the simulated data (median map-to-truth distance 4 mm with it, 0.27 m without)
VLP16_SIM_FROM_DECODED_KA = np.pi / 2
#: the short closed loop `simulate mapping` drives by default (28.4 m, about 64 s: the whole
#: tour step finishes in under a minute; `--full` drives the scene's >= 200 m loop, issue 19)
SHORT_LOOP = ((10.0, 10.0), (20.0, 10.0), (20.0, 14.5), (10.0, 14.5), (10.0, 10.0))


@dataclasses.dataclass(frozen=True)
class MappingDatasetConfig:
    """What to simulate. `waypoints` None: the scene's ≥ 200 m loop; `seconds` None: drive it all."""

    scene: str = "npp"
    waypoints: tuple | None = None
    seconds: float | None = None
    rpm: float = 100.0
    segment_s: float = 10.0
    pcap: bool = False
    vlp16: bool = False
    robot: RobotConfig = RobotConfig()
    noise: RobotNoise = RobotNoise()


@dataclasses.dataclass
class MappingDataset:
    """What was written, with the truth and the EKF trajectory for graders."""

    out_dir: Path
    truth: Trajectory
    ekf: Trajectory
    files: list[str]
    seconds: float
    path_length_m: float
    n_points: int


def _pose_fn(truth: Trajectory, mount: np.ndarray) -> Callable[[np.ndarray], np.ndarray]:
    def fn(t: np.ndarray) -> np.ndarray:
        T = truth.interpolate(np.atleast_1d(t))
        return np.einsum("nij,jk->nik", T, mount)
    return fn


def _map_yaml(cfg: MappingDatasetConfig, vlp16: bool) -> str:
    tb = LIVOX_MOUNT_TB
    if vlp16:  # base_link ← decoded VLP-16 points
        from toolkit.geometry.tait_bryan import rot_z, tait_bryan_from_pose

        m = pose_from_tait_bryan(np.array(VLP16_MOUNT_TB))
        m[:3, :3] = m[:3, :3] @ rot_z(VLP16_SIM_FROM_DECODED_KA)
        tb = tuple(float(v) for v in tait_bryan_from_pose(m))
    tb_text = ", ".join(f"{v:.9g}" for v in tb)
    if vlp16:
        lidar = ("lidar:\n  kind: vlp16\n  pcap: vlp16.pcap\n  time_offset_file: vlp16_time.json\n"
                 f"  extrinsic_tait_bryan: [{tb_text}]   # base_link <- VLP-16 (decoded frame)\n"
                 "  min_range_m: 1.0\n  max_range_m: 80.0\n  decimate: 4\n")
    else:
        lidar = ("lidar:\n  kind: mirror\n  points: points.parquet\n  calibration: calibration.json\n"
                 f"  extrinsic_tait_bryan: [{tb_text}]   # base_link <- Livox\n"
                 "  min_range_m: 1.0\n  max_range_m: 80.0\n  decimate: 2\n")
    return ("# mirrorlidar map config written by `mirrorlidar simulate mapping` (paths relative to this file)\n"
            + lidar
            + "trajectory:\n  source: csv            # csv | bag | ekf | kiss_icp\n"
              "  csv: odometry_filtered.csv\n  bag: odometry.bag\n  odometry_topic: /odometry/filtered\n"
              "  wheel_topic: /husky_velocity_controller/odom\n  imu_topic: /imu/data\n"
              "attitude: accelerometer  # roll/pitch priors from the bag's IMU accelerometer (or: imu, trajectory, none)\n"
              "mapping:\n  submap_distance_m: 1.5\n  loop_radius_m: 5.0\n"
              "output:\n  map_voxel_m: 0.05\n  las: false\n")


def write_mapping_dataset(out_dir: str | os.PathLike, seed: int = 0,
                          cfg: MappingDatasetConfig = MappingDatasetConfig(),
                          progress: Callable[[int, int], None] | None = None) -> MappingDataset:
    """Simulate the mapping run and write the dataset into `out_dir` (see the module docstring)."""
    from toolkit.io.atomic import write_json_atomic, write_text_atomic
    from toolkit.io.rosbag import BagWriter
    from toolkit.io.tables import PointTableWriter
    from toolkit.io.trajectory import Trajectory as TumTrajectory
    from toolkit.io.trajectory import write_tum
    from toolkit.sim.capture import encoder_angle_at
    from toolkit.sim.dataset import write_manifest
    from toolkit.sim.rig import RigConfig, scan_rig
    from toolkit.sim.scenes import build_scene

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    scene = build_scene(cfg.scene, seed=seed)
    waypoints = np.asarray(cfg.waypoints if cfg.waypoints is not None else scene.path, dtype=np.float64)
    closed = np.linalg.norm(waypoints[0] - waypoints[-1]) < 1e-6
    if closed:
        waypoints = waypoints[:-1]
    rig = RigConfig(rpm=cfg.rpm)
    t_ctrl0 = rig.clock.controller_start_s
    drive = drive_path(waypoints, cfg.robot, seed=seed, loop=closed or cfg.waypoints is None)
    duration = float(drive.trajectory.t[-1])
    if cfg.seconds is not None:
        duration = min(duration, float(cfg.seconds))
    odom = wheel_odometry(drive, cfg.noise, seed=seed)
    imu = ahrs(drive, cfg.noise, seed=seed)
    ekf = ekf_localization(odom, imu)
    mount = pose_from_tait_bryan(np.array(LIVOX_MOUNT_TB))
    pose_fn = _pose_fn(drive.trajectory, mount)

    # ---- rig points, segment by segment (bounded memory), as the synced point table
    n_seg = int(np.ceil(duration / cfg.segment_s))
    total_steps = n_seg * (2 if cfg.vlp16 else 1)
    n_points = 0
    files = ["points.parquet", "calibration.json", "odometry.bag", "odometry_filtered.csv", "truth_tum.txt",
             "map.yaml"]
    with PointTableWriter(out / "points.parquet", metadata={"time_base": "controller_s"}) as w:
        for k in range(n_seg):
            a, b = k * cfg.segment_s, min((k + 1) * cfg.segment_s, duration)
            scan = scan_rig(scene, rig, a, b, pose_fn, seed=seed * 1000 + k)
            hit = scan.hit
            angle = encoder_angle_at(scan, scan.t[hit] + t_ctrl0, rig.counts_per_rev)  # controller clock
            w.write({"t": scan.t[hit] + t_ctrl0, "x": scan.raw[hit, 0], "y": scan.raw[hit, 1],
                     "z": scan.raw[hit, 2], "intensity": scan.intensity[hit].astype(np.float32), "angle": angle})
            n_points += int(hit.sum())
            if cfg.pcap:
                from toolkit.sim.capture import write_capture_pcap

                name = f"capture_{k:03d}.pcap"
                write_capture_pcap(out / name, scan, rig, seed=seed * 1000 + k)
                files.append(name)
            if progress:
                progress(k + 1, total_steps)
    write_json_atomic(out / "calibration.json", rig.calibration_json())

    # ---- odometry / IMU bag and CSV, truth
    keep_ekf = ekf.t <= duration
    keep_odom = odom.t <= duration
    keep_imu = imu.t <= duration
    ns = lambda t: np.rint((np.asarray(t) + t_ctrl0) * 1e9).astype(np.int64)  # noqa: E731
    with BagWriter(out / "odometry.bag", ros=1) as bag:
        ekf_twist = np.zeros((int(keep_ekf.sum()), 6))
        bag.write_odometry("/odometry/filtered", ns(ekf.t[keep_ekf]), ekf.poses[keep_ekf], ekf_twist,
                           frame_id="odom", child_frame_id="base_link")
        tw = np.zeros((int(keep_odom.sum()), 6))
        tw[:, 0], tw[:, 5] = odom.speed[keep_odom], odom.yaw_rate[keep_odom]
        bag.write_odometry("/husky_velocity_controller/odom", ns(odom.t[keep_odom]),
                           odom.trajectory.poses[keep_odom], tw, frame_id="odom", child_frame_id="base_link")
        bag.write_imu("/imu/data", ns(imu.t[keep_imu]), imu.orientation[keep_imu].as_quat(),
                      imu.angular_velocity[keep_imu], imu.linear_acceleration[keep_imu], frame_id="imu_link")
    ekf_rows = Trajectory(ekf.t[keep_ekf] + t_ctrl0, ekf.poses[keep_ekf]).to_tum()
    header = "t,x,y,z,qx,qy,qz,qw\n"
    write_text_atomic(out / "odometry_filtered.csv",
                      header + "\n".join(",".join(f"{v:.9f}" if i == 0 else f"{v:.12g}" for i, v in enumerate(r))
                                         for r in ekf_rows) + "\n")
    keep_truth = drive.trajectory.t <= duration
    truth = Trajectory(drive.trajectory.t[keep_truth] + t_ctrl0, drive.trajectory.poses[keep_truth])
    write_tum(out / "truth_tum.txt", TumTrajectory(truth.t, truth.poses))
    write_text_atomic(out / "map.yaml", _map_yaml(cfg, vlp16=False))

    # ---- VLP-16 on the same robot
    if cfg.vlp16:
        _write_vlp16(out, scene, drive.trajectory, duration, cfg, seed, t_ctrl0, n_seg, progress)
        write_text_atomic(out / "map_vlp16.yaml", _map_yaml(cfg, vlp16=True))
        files += ["vlp16.pcap", "vlp16_time.json", "map_vlp16.yaml"]

    dist = drive.distance[np.searchsorted(drive.trajectory.t, duration, side="right") - 1]
    params = {"scene": cfg.scene, "seconds": duration, "path_length_m": float(dist), "rpm": cfg.rpm,
              "waypoints": waypoints.tolist(), "livox_mount_tait_bryan": list(LIVOX_MOUNT_TB),
              "vlp16_mount_tait_bryan": list(VLP16_MOUNT_TB), "time_base": "mirror controller clock (s)",
              "robot": dataclasses.asdict(cfg.robot), "noise": dataclasses.asdict(cfg.noise),
              "n_points": n_points}
    write_manifest(out, "mapping", params, seed, truth=["truth_tum.txt"], files=files)
    log.info("mapping dataset: %.1f s, %.1f m, %d points -> %s", duration, dist, n_points, out)
    ekf_ctrl = Trajectory(ekf.t[keep_ekf] + t_ctrl0, ekf.poses[keep_ekf])
    return MappingDataset(out, truth, ekf_ctrl, files + ["manifest.json"], duration, float(dist), n_points)


def _write_vlp16(out: Path, scene, truth: Trajectory, duration: float, cfg: MappingDatasetConfig, seed: int,
                 t_ctrl0: float, n_seg: int, progress) -> None:
    """VLP-16 packets of the whole run into one pcap, plus the device-clock offset."""
    from toolkit.io.atomic import write_json_atomic
    from toolkit.io.pcap import PcapWriter
    from toolkit.sim.vlp16 import DATA_PORT, Vlp16Config, scan_vlp16, vlp16_packets

    vcfg = Vlp16Config()
    mount = pose_from_tait_bryan(np.array(VLP16_MOUNT_TB))
    pose_fn = _pose_fn(truth, mount)
    rng = np.random.default_rng(seed + 2368)
    with PcapWriter(out / "vlp16.pcap") as pw:
        for k in range(n_seg):
            a, b = k * cfg.segment_s, min((k + 1) * cfg.segment_s, duration)
            scan = scan_vlp16(scene, a, b, pose_fn, seed=seed * 1000 + k, cfg=vcfg)
            send = vcfg.utc_offset_s + (scan.t[:, -1, -1] + 20e-6)
            host = send + vcfg.latency_s + rng.exponential(vcfg.jitter_s, len(send))
            pw.write_batch(host, DATA_PORT, DATA_PORT, vlp16_packets(scan))
            if progress:
                progress(n_seg + k + 1, 2 * n_seg)
    # controller time = VLP-16 decoded time - offset (the device clock is UTC; truth known here)
    write_json_atomic(out / "vlp16_time.json", {"utc_minus_controller_s": vcfg.utc_offset_s - t_ctrl0,
                                                "utc_offset_s_at_controller_0": vcfg.utc_offset_s,
                                                "controller_start_s": t_ctrl0})


# ---------------------------------------------------------------------------------------------
# a fast-turn scan sequence (issue 16): whole scans 0.5 s apart, no IMU, turns up to 45° per scan

@dataclasses.dataclass
class ScanSequence:
    """Sensor-frame scans (each (N,3), taken at one instant) with their times and the truth."""

    scans: list[np.ndarray]
    times: np.ndarray
    truth: Trajectory


def fast_turn_poses(period_s: float = 0.5, step_m: float = 0.6, max_turn_deg: float = 45.0,
                    height_m: float = 0.8) -> Trajectory:
    """Sensor poses of a loop around a block of the NPP hall (10…40 m × 10…16 m), one per scan.

    Each scan moves `step_m` along the heading, then turns: the 90° corners are taken in
    `max_turn_deg` steps (two 45° steps by default, one corner in three 30° steps), and the long
    sides carry a zig-zag of ±`max_turn_deg` (left, then right twice, then left again) so the
    heading changes between consecutive scans reach `max_turn_deg` on straights as well.
    """
    steps: list[tuple[float, float]] = []  # (forward m, then yaw change deg)
    sides = [30.0, 6.0, 30.0, 6.0]
    for k, length in enumerate(sides):
        n = int(round(length / step_m))
        moves = [(step_m, 0.0)] * n
        if length > 10:  # zig-zag in the middle of a long side (lateral offset returns to zero)
            mid = n // 2
            a = max_turn_deg
            zig = [(0.0, a), (step_m / 2, -a), (0.0, -a), (step_m / 2, a)]
            moves = moves[:mid] + zig + moves[mid + 1:]
        steps += moves
        corner = [30.0] * 3 if k == 1 else [max_turn_deg] * int(np.ceil(90.0 / max_turn_deg))
        corner = [90.0 / len(corner)] * len(corner)
        steps += [(0.0, c) for c in corner]
    x, y, yaw = 10.0, 10.0, 0.0
    poses = [pose_from_tait_bryan(np.array([x, y, height_m, 0.0, 0.0, yaw]))]
    for fwd, dyaw in steps[:-1]:
        x, y = x + fwd * np.cos(yaw), y + fwd * np.sin(yaw)
        yaw += np.radians(dyaw)
        poses.append(pose_from_tait_bryan(np.array([x, y, height_m, 0.0, 0.0, yaw])))
    t = np.arange(len(poses)) * period_s
    return Trajectory(t, np.stack(poses))


def multibeam_scan(scene, pose: np.ndarray, n_rays: int, rng: np.random.Generator,
                   elevation_deg: tuple[float, float] = (-25.0, 15.0), noise_m: float = 0.02,
                   max_range_m: float = 60.0) -> np.ndarray:
    """One instantaneous 360° scan (sensor frame, hits only) of a multi-beam lidar at `pose`."""
    az = rng.uniform(0.0, 2 * np.pi, n_rays)
    el = np.radians(rng.uniform(elevation_deg[0], elevation_deg[1], n_rays))
    d = np.column_stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    dist, *_ = scene.cast(np.tile(pose[:3, 3], (n_rays, 1)), d @ pose[:3, :3].T)
    ok = np.isfinite(dist) & (dist > 0.5) & (dist < max_range_m)
    dist = dist[ok] + rng.normal(0.0, noise_m, int(ok.sum()))
    return d[ok] * dist[:, None]


def fast_turn_sequence(seed: int = 0, n_rays: int = 30_000, period_s: float = 0.5,
                       max_turn_deg: float = 45.0, scene=None) -> ScanSequence:
    """The fast-turn sequence: scans `period_s` apart along `fast_turn_poses`, no IMU (issue 16)."""
    from toolkit.sim.scenes import build_scene

    scene = build_scene("npp") if scene is None else scene
    truth = fast_turn_poses(period_s=period_s, max_turn_deg=max_turn_deg)
    rng = np.random.default_rng(seed)
    scans = [multibeam_scan(scene, T, n_rays, rng) for T in truth.poses]
    return ScanSequence(scans, truth.t.copy(), truth)


def write_scan_folder(out_dir: str | os.PathLike, seq: ScanSequence, ext: str = ".pcd") -> Path:
    """Write `seq` as a scan folder (scan0.pcd, scan1.pcd, …, times.txt, truth_tum.txt)."""
    from toolkit.io.atomic import write_text_atomic
    from toolkit.io.clouds import write_cloud
    from toolkit.io.trajectory import Trajectory as TumTrajectory
    from toolkit.io.trajectory import write_tum

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    for k, scan in enumerate(seq.scans):
        write_cloud(out / f"scan{k}{ext}", scan)
    write_text_atomic(out / "times.txt", "".join(f"{t:.6f}\n" for t in seq.times))
    write_tum(out / "truth_tum.txt", TumTrajectory(seq.truth.t, seq.truth.poses))
    return out
