"""`mirrorlidar map CONFIG.yaml -o OUTDIR`: motion unwarping, submaps, NDT and the factor graph (§5).

Writes OUTDIR/trajectory_tum.txt (the optimised base_link trajectory), OUTDIR/map.ply (points
with scalar fields submap_id and t; also map.las with `output.las`) and OUTDIR/graph.json.
"""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Iterator
from pathlib import Path

import click
import numpy as np

from toolkit.errors import InputError

log = logging.getLogger(__name__)


def load_config(path: str | Path):
    """Read and validate the YAML config; paths are resolved relative to it."""
    import yaml
    from pydantic import ValidationError

    from toolkit.mapping.config import MapConfig

    p = Path(path)
    try:
        data = yaml.safe_load(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputError(f"{p}: config file not found") from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"line {mark.line + 1}" if mark is not None else "YAML"
        raise InputError(f"{p}: {where}: not valid YAML") from None
    if not isinstance(data, dict):
        raise InputError(f"{p}: expected a mapping of sections (lidar, trajectory, mapping, output)")
    try:
        cfg = MapConfig.model_validate(data)
    except ValidationError as exc:
        err = exc.errors()[0]
        field = ".".join(str(x) for x in err["loc"]) or "config"
        raise InputError(f"{p}: {field}: {err['msg']}") from None
    base = p.resolve().parent

    def resolve(v: str | None) -> str | None:
        return None if v is None else str((base / v).resolve())

    for sec, names in (("lidar", ("points", "calibration", "pcap", "time_offset_file")), ("trajectory", ("csv", "bag"))):
        obj = getattr(cfg, sec)
        for n in names:
            v = resolve(getattr(obj, n))
            if v is not None and not Path(v).exists():
                raise InputError(f"{p}: {sec}.{n}: file not found: {v}")
            setattr(obj, n, v)
    return cfg


# ----------------------------------------------------------------------------------- inputs
def _read_csv_trajectory(path: str, offset: float):
    from toolkit.unwarp import Trajectory

    try:
        a = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    except ValueError as exc:
        raise InputError(f"{path}: not a t,x,y,z,qx,qy,qz,qw CSV ({exc})") from None
    if a.shape[1] != 8:
        raise InputError(f"{path}: expected 8 columns t,x,y,z,qx,qy,qz,qw, found {a.shape[1]}")
    a[:, 0] += offset
    keep = np.r_[True, np.diff(a[:, 0]) > 0]
    return Trajectory.from_tum(a[keep])


def _trajectory_from_bag(cfg):
    from toolkit.io.rosbag import read_odometry
    from toolkit.unwarp import Trajectory

    t, poses, _ = read_odometry(cfg.bag, cfg.odometry_topic)
    if len(t) < 2:
        raise InputError(f"{cfg.bag}: topic {cfg.odometry_topic}: fewer than two odometry messages")
    t = t + cfg.time_offset_s
    keep = np.r_[True, np.diff(t) > 0]
    return Trajectory(t[keep], poses[keep])


def _imu(cfg):
    from scipy.spatial.transform import Rotation

    from toolkit.io.rosbag import read_imu

    t, q, w, a = read_imu(cfg.bag, cfg.imu_topic)
    if len(t) < 2:
        raise InputError(f"{cfg.bag}: topic {cfg.imu_topic}: fewer than two IMU messages")
    return t + cfg.time_offset_s, Rotation.from_quat(q), w, a


def _ekf_from_bag(cfg):
    from toolkit.io.rosbag import read_odometry
    from toolkit.sim.robot import AhrsReadings, WheelOdometry, ekf_localization
    from toolkit.unwarp import Trajectory

    t, poses, twist = read_odometry(cfg.bag, cfg.wheel_topic)
    if len(t) < 2:
        raise InputError(f"{cfg.bag}: topic {cfg.wheel_topic}: fewer than two wheel odometry messages")
    t = t + cfg.time_offset_s
    odom = WheelOdometry(t, Trajectory(t, poses), twist[:, 0], twist[:, 5])
    ti, q, w, a = _imu(cfg)
    imu = AhrsReadings(ti, q, w, a, np.ones(len(ti), bool))
    return ekf_localization(odom, imu)


def _attitude(cfg, trajectory):
    from toolkit.unwarp import Trajectory

    if cfg.attitude in ("none", "accelerometer"):
        return None
    if cfg.attitude == "trajectory":
        return trajectory
    t, q, _, _ = _imu(cfg.trajectory)
    poses = np.tile(np.eye(4), (len(t), 1, 1))
    poses[:, :3, :3] = q.as_matrix()
    keep = np.r_[True, np.diff(t) > 0]
    return Trajectory(t[keep], poses[keep])


def iter_sensor_chunks(cfg) -> Iterator[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """(points in the sensor frame, t, sweep angle) chunks of the lidar stream, filtered."""
    lid = cfg.lidar
    if lid.kind == "mirror":
        from toolkit.geometry.mirror import project
        from toolkit.io.calibration_file import load_calibration
        from toolkit.io.tables import iter_table_chunks

        calib = load_calibration(lid.calibration)
        plane = np.asarray(calib.mirror_plane, dtype=np.float64)
        axis_T = calib.axis_pose()
        row = 0
        for ch in iter_table_chunks(lid.points, columns=["t", "x", "y", "z", "angle"], chunk_rows=lid.chunk_rows):
            n = len(ch["t"])
            sel = np.flatnonzero((row + np.arange(n)) % lid.decimate == 0)
            row += n
            raw = np.column_stack([ch["x"][sel], ch["y"][sel], ch["z"][sel]])
            ang = ch["angle"][sel]
            P = project(raw, ang, plane, axis_T, model=calib.model)
            r = np.linalg.norm(P, axis=1)
            ok = np.isfinite(r) & (r >= lid.min_range_m) & (r <= lid.max_range_m)
            yield P[ok], ch["t"][sel][ok], ang[ok]
    else:
        from toolkit.io.velodyne import iter_velodyne_pcap

        offset = lid.time_offset_s
        if lid.time_offset_file:
            offset = float(json.loads(Path(lid.time_offset_file).read_text())["utc_minus_controller_s"])
        row = 0
        for vp in iter_velodyne_pcap(lid.pcap):
            P = np.column_stack([vp.x, vp.y, vp.z])
            t = vp.t - offset
            n = len(t)
            sel = (row + np.arange(n)) % lid.decimate == 0
            row += n
            r = np.linalg.norm(P, axis=1)
            ok = sel & np.isfinite(r) & (r >= lid.min_range_m) & (r <= lid.max_range_m)
            ang = np.mod(np.arctan2(P[:, 0], P[:, 1]), 2 * np.pi)
            order = np.argsort(t[ok], kind="stable")
            yield P[ok][order], t[ok][order], ang[ok][order]


def run_map(cfg, out_dir: str | Path, progress=None) -> dict:
    """The whole mapping run from a validated config; returns a summary."""
    from toolkit.geometry.tait_bryan import pose_from_tait_bryan
    from toolkit.io.atomic import write_json_atomic
    from toolkit.io.clouds import write_cloud
    from toolkit.io.trajectory import Trajectory as TumTrajectory
    from toolkit.io.trajectory import write_tum
    from toolkit.mapping.kiss import iter_sweeps, kiss_icp_odometry
    from toolkit.mapping.pipeline import build_map, corrected_trajectory, map_points
    from toolkit.mapping.submaps import SubmapBuilder

    t_start = time.perf_counter()
    out = Path(out_dir)
    ext = pose_from_tait_bryan(np.asarray(cfg.lidar.extrinsic_tait_bryan, dtype=np.float64))
    tr = cfg.trajectory
    secs = {}
    if tr.source == "csv":
        traj = _read_csv_trajectory(tr.csv, tr.time_offset_s)
    elif tr.source == "bag":
        traj = _trajectory_from_bag(tr)
    elif tr.source == "ekf":
        traj = _ekf_from_bag(tr)
    else:
        t0 = time.perf_counter()
        sweeps = iter_sweeps(iter_sensor_chunks(cfg))
        gyro = None
        if tr.kiss_gyro and tr.bag is not None:
            t_imu, _, w_imu, _ = _imu(tr)
            gyro = (t_imu, w_imu)
        traj = kiss_icp_odometry(sweeps, ext, voxel_size=tr.kiss_voxel_m, max_range=tr.kiss_max_range_m,
                                 min_range=cfg.lidar.min_range_m, progress=progress,
                                 sweeps_per_frame=tr.kiss_sweeps_per_frame, gyro=gyro)
        if tr.bag is not None:  # the map frame: the platform odometry's frame at the first frame
            traj = traj.transformed(left=_trajectory_from_bag(tr).interpolate(traj.t[:1])[0])
        secs["kiss_icp"] = time.perf_counter() - t0
    attitude = _attitude(cfg, traj)
    accel = None
    if cfg.attitude == "accelerometer":
        t_imu, _, _, f_imu = _imu(cfg.trajectory)
        accel = (t_imu, f_imu)
    opts = cfg.mapping.options(ahrs=attitude is not None or accel is not None, map_voxel_m=cfg.output.map_voxel_m)
    t0 = time.perf_counter()
    builder = SubmapBuilder(traj, opts.submap_distance_m, ext, voxel_m=opts.submap_voxel_m)
    n_in = 0
    chunks = iter_sensor_chunks(cfg)
    for P, t, _ in (progress(chunks, desc="unwarp", unit="chunk") if progress else chunks):
        builder.add(P, t)
        n_in += len(t)
    subs = builder.finish()
    secs["unwarp_submaps"] = time.perf_counter() - t0
    if len(subs) < 2:
        raise InputError(f"{cfg.lidar.points or cfg.lidar.pcap}: the lidar stream and the trajectory overlap in "
                         f"fewer than two submaps ({n_in} points)")
    result = build_map(subs, attitude, opts, progress=progress, trajectory=traj, accelerometer=accel)
    secs.update(result.seconds)
    t0 = time.perf_counter()
    final = corrected_trajectory(traj, result)
    write_tum(out / "trajectory_tum.txt", TumTrajectory(final.t, final.poses))
    xyz, ids, tt = map_points(subs, result, cfg.output.map_voxel_m)
    write_cloud(out / "map.ply", xyz, {"submap_id": ids.astype(np.int32), "t": tt})
    if cfg.output.las:
        write_cloud(out / "map.las", xyz, {"submap_id": ids.astype(np.int32), "t": tt})
    secs["write"] = time.perf_counter() - t0
    secs["total"] = time.perf_counter() - t_start
    graph = result.graph_json()
    graph["seconds"] = secs
    graph["input"] = {"lidar_kind": cfg.lidar.kind, "trajectory_source": tr.source, "attitude": cfg.attitude,
                      "points_used": n_in, "map_points": int(len(xyz)),
                      "duration_s": float(traj.t[-1] - traj.t[0])}
    write_json_atomic(out / "graph.json", graph)
    acc = sum(1 for m in result.matches if m.accepted)
    return {"nodes": len(subs), "ndt_candidates": len(result.matches), "ndt_accepted": acc,
            "loop_closures": graph["factors"]["ndt_loop"], "map_points": int(len(xyz)), "points_used": n_in,
            "seconds": secs["total"], "duration_s": graph["input"]["duration_s"]}


@click.command(name="map")
@click.argument("config", type=click.Path(dir_okay=False))
@click.option("-o", "--out", "out", required=True, type=click.Path(file_okay=False),
              help="Output folder: trajectory_tum.txt, map.ply, graph.json.")
def command(config: str, out: str) -> None:
    """Unwarp, aggregate submaps, match them with NDT and optimise the factor graph (paper §5).

    \b
    The config (YAML, paths relative to it) names the lidar stream (mirror point table +
    calibration, or a VLP-16 pcap), the trajectory source (csv / bag / ekf / kiss_icp), the AHRS
    attitude priors and the mapping options; `mirrorlidar simulate mapping` writes a ready one.
    """
    from cli.common import echo_table, progress

    cfg = load_config(config)
    summary = run_map(cfg, out, progress=progress)
    echo_table([(k, v) for k, v in summary.items()], title=f"map -> {out}")
