"""Stage ``map``: motion unwarping, submaps, NDT and the factor graph (paper §5).

The driver that used to live in ``cli/map.py``: the mapping YAML (``toolkit.mapping.config``),
the trajectory sources (CSV, bag odometry, EKF over wheel odometry + IMU, KISS-ICP), the lidar
stream (mirror point table through `toolkit.stages.projection`, or a VLP-16 pcap), and the
outputs ``trajectory_tum.txt``, ``map.ply`` (+ ``map.las``) and ``graph.json``. The map is
streamed submap by submap into its files (`write_map`), never held whole (issue 16).
"""

from __future__ import annotations

import contextlib
import json
import logging
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import ClassVar, Literal

import numpy as np
from pydantic import Field, model_validator

from toolkit.errors import InputError
from toolkit.stages._base import StageConfig, StageResult, arg_path, fmt_number
from toolkit.stages._runner import execute

log = logging.getLogger(__name__)

#: The file paths of the mapping YAML, by section: resolved against the YAML, the stage's inputs.
PATH_FIELDS = (("lidar", ("points", "calibration", "pcap", "time_offset_file")), ("trajectory", ("csv", "bag")))


def load_config(path: str | Path):
    """Read and validate the mapping YAML; paths are resolved relative to it and must exist."""
    from pydantic import ValidationError

    from toolkit.io.config_yaml import load_yaml, validation_error
    from toolkit.mapping.config import MapConfig

    p = Path(path)
    data = load_yaml(p, "mapping config")
    if not isinstance(data, dict):
        raise InputError(f"{p}: expected a mapping of sections (lidar, trajectory, mapping, output)")
    try:
        cfg = MapConfig.model_validate(data)
    except ValidationError as exc:
        raise validation_error(exc, str(p)) from None
    base = p.resolve().parent

    def resolve(v: str | None) -> str | None:
        return None if v is None else str((base / v).resolve())

    for sec, names in PATH_FIELDS:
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
    return Trajectory.from_tum(a if keep.all() else a[keep])  # no copy of the rows when none repeats


def trajectory_from_bag(cfg):
    """The bag's filtered odometry (`trajectory.odometry_topic`) as a Trajectory, shifted by the config's offset."""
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


def ekf_from_bag(cfg):
    """The toolkit's EKF (toolkit.odometry) re-run on the bag's wheel odometry and IMU."""
    from toolkit.io.rosbag import read_odometry
    from toolkit.odometry import AhrsReadings, WheelOdometry, ekf_localization
    from toolkit.unwarp import Trajectory

    t, poses, twist = read_odometry(cfg.bag, cfg.wheel_topic)
    if len(t) < 2:
        raise InputError(f"{cfg.bag}: topic {cfg.wheel_topic}: fewer than two wheel odometry messages")
    t = t + cfg.time_offset_s
    odom = WheelOdometry(t, Trajectory(t, poses), twist[:, 0], twist[:, 5])
    ti, q, w, a = _imu(cfg)
    imu = AhrsReadings(ti, q, w, a, np.ones(len(ti), bool))
    return ekf_localization(odom, imu)


def _accelerometer(cfg) -> tuple[np.ndarray, np.ndarray] | None:
    """(t, specific force (N,3)) of the bag's IMU when the config's attitude is ``accelerometer``."""
    if cfg.attitude != "accelerometer":
        return None
    t_imu, _, _, f_imu = _imu(cfg.trajectory)
    return t_imu, f_imu


def _attitude(cfg, trajectory):
    from toolkit.unwarp import Trajectory

    if cfg.attitude in ("none", "accelerometer"):
        return None
    if cfg.attitude == "trajectory":
        return trajectory
    from toolkit.geometry.trajectory import BLOCK

    t, q, _, _ = _imu(cfg.trajectory)
    keep = np.flatnonzero(np.r_[True, np.diff(t) > 0])
    poses = np.zeros((len(keep), 4, 4))
    poses[:, 3, 3] = 1.0
    for a in range(0, len(keep), BLOCK):  # the rotation matrices block by block (see BLOCK)
        poses[a:a + BLOCK, :3, :3] = q[keep[a:a + BLOCK]].as_matrix()
    return Trajectory(t[keep], poses)


def _table_columns(path: str) -> list[str]:
    """The point table's column names ([] when unreadable: `iter_table_chunks` reports that)."""
    import pyarrow.parquet as pq

    try:
        return list(pq.read_schema(path).names)
    except (OSError, ValueError):
        return []


def iter_sensor_chunks(cfg, intensity: bool = False) -> Iterator[tuple]:
    """(points in the sensor frame, t, sweep angle) chunks of the lidar stream, filtered; with
    `intensity`, a fourth item: the returns' intensity (None when the point table has none)."""
    lid = cfg.lidar
    if lid.kind == "mirror":
        from toolkit.io.tables import iter_table_chunks
        from toolkit.stages.project import checked_calibration
        from toolkit.stages.projection import project_chunk

        calib = checked_calibration(lid.calibration)
        columns = ["t", "x", "y", "z", "angle"]
        if intensity and "intensity" in _table_columns(lid.points):
            columns.append("intensity")
        row = 0
        for ch in iter_table_chunks(lid.points, columns=columns, chunk_rows=lid.chunk_rows):
            n = len(ch["t"])
            sel = np.flatnonzero((row + np.arange(n)) % lid.decimate == 0)
            row += n
            pc = project_chunk({k: v[sel] for k, v in ch.items()}, calib)
            P = np.column_stack([pc["x"], pc["y"], pc["z"]])
            r = np.linalg.norm(P, axis=1)
            ok = np.isfinite(r) & (r >= lid.min_range_m) & (r <= lid.max_range_m)
            out = (P[ok], pc["t"][ok], pc["angle"][ok])
            yield (*out, pc["intensity"][ok] if "intensity" in pc else None) if intensity else out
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
            out = (P[ok][order], t[ok][order], ang[ok][order])
            yield (*out, vp.intensity[ok][order]) if intensity else out


#: glibc's mallopt parameter and the two thresholds `long_lived_blocks_mapped` switches between:
#: 1 MiB while a run's per-sample inputs are made, 32 MiB (glibc's own dynamic maximum) after
M_MMAP_THRESHOLD, LONG_LIVED_MMAP_BYTES, STREAMING_MMAP_BYTES = -3, 1 << 20, 32 << 20


def _mallopt(value: int) -> bool:
    """glibc's ``mallopt(M_MMAP_THRESHOLD, value)``; False where glibc is not the allocator."""
    import ctypes
    import ctypes.util

    name = ctypes.util.find_library("c")
    if not sys.platform.startswith("linux") or not name:
        return False
    try:
        return bool(ctypes.CDLL(name).mallopt(M_MMAP_THRESHOLD, value))
    except (OSError, AttributeError):
        return False


@contextlib.contextmanager
def long_lived_blocks_mapped(enabled: bool = True) -> Iterator[bool]:
    """Blocks of 1 MiB or more allocated inside get their own mmap, outside glibc's heap.

    Why (issue 16, measured with `simulate mapping` runs of 150 / 600 / 1200 s): the peak RSS
    of `map` grew 640 / 723 / 763 MiB while the live heap (memray) grew 132 -> 150 MiB from 150 to
    600 s. glibc's dynamic mmap threshold rises to the largest block freed (tens of MiB after
    the trajectory is parsed), so the run's long-lived per-sample arrays (trajectory, its
    interpolation tables, IMU: 1-50 MiB each, in proportion to the run) land in the heap,
    the streaming phases' temporaries pile up around them and the heap cannot shrink. With
    every block >= 1 MiB mapped for the whole run the peak was flat (621 / 626 MiB) but
    unwarping took twice as long (page faults on every chunk's arrays); so only the arrays
    that live for the run are made inside this, and the streaming phases run with the
    threshold at 32 MiB, where glibc's own dynamic one ends on these runs: 637 / 670 MiB at
    150 / 1200 s, unwarping as fast as before. Yields whether the threshold was set (glibc
    only; elsewhere a no-op). mallopt cannot hand the threshold back to glibc's dynamic rule,
    so a process that maps keeps the fixed 32 MiB afterwards."""
    if not enabled or not _mallopt(LONG_LIVED_MMAP_BYTES):
        yield False
        return
    try:
        yield True
    finally:
        _mallopt(STREAMING_MMAP_BYTES)


# ------------------------------------------------------------------------------------- stage
class MapStageConfig(StageConfig):
    """``mirrorlidar map CONFIG.yaml -o OUTDIR``: the mapping YAML (its own pydantic model,
    ``toolkit.mapping.config.MapConfig``) and the output folder."""

    COMMAND: ClassVar[tuple[str, ...]] = ("map",)
    INPUTS: ClassVar[tuple[str, ...]] = ("map_config",)
    OUTPUT_KIND: ClassVar[Literal["file", "folder"]] = "folder"

    map_config: Path = Field(description="Mapping YAML (lidar, trajectory, attitude, mapping, output sections).")

    def input_files(self) -> dict[str, Path]:
        out = super().input_files()
        try:
            cfg = load_config(self.map_config)
        except InputError:
            return out
        for sec, names in PATH_FIELDS:
            for n in names:
                v = getattr(getattr(cfg, sec), n)
                if v is not None:
                    out[f"{sec}.{n}"] = Path(v)
        return out

    def cli_args(self) -> list[str]:
        return [arg_path(self.map_config)]


#: The map's files in a run folder: PLY always, LAS with the YAML's ``output.las``, LAZ for scan input.
MAP_PLY, MAP_LAS, MAP_LAZ = "map.ply", "map.las", "map.laz"


class MapResult(StageResult):
    """The optimised trajectory, the factor graph summary (graph.json) and where the map is.

    The map itself is not held: the stage streams it submap by submap into ``map.ply`` (and
    ``map.las``/``map.laz``) in the output folder (issue 16: ~36 B per map point held whole
    would be ~7 GiB for a 1 h run). `read_map` reads it back; a run without an output folder
    counts the map's points (statistics) and writes it nowhere.
    """

    CONFIG = MapStageConfig

    def __init__(self, config: StageConfig, statistics: dict, trajectory, graph: dict,
                 map_names: tuple[str, ...] = (MAP_PLY,), folder: Path | None = None) -> None:
        super().__init__(config, statistics)
        self.trajectory, self.graph, self.map_names, self.folder = trajectory, graph, tuple(map_names), folder

    @property
    def map_point_count(self) -> int:
        """Points in the map (the statistics', else the PLY header's)."""
        n = self.statistics.get("map_points")
        if isinstance(n, int):
            return n
        from toolkit.io.clouds.append import ply_vertex_count

        return ply_vertex_count(self.map_path(MAP_PLY))

    def is_empty(self) -> bool:
        return self.map_point_count == 0

    def empty_reason(self) -> str:
        return f"{self.config.map_config}: the map holds no point"

    def map_path(self, name: str = MAP_PLY) -> Path:
        """The path of one of the map's files (the loaded folder's, else the config's output)."""
        folder = self.folder if self.folder is not None else self.config.output
        if name not in self.map_names or folder is None:
            raise InputError(f"{name}: not written by this map run (files: {', '.join(self.map_names)}; "
                             f"output folder: {folder})")
        return Path(folder) / name

    def read_map(self):
        """The map as a `toolkit.io.clouds.Cloud` read from its PLY (the whole map in memory)."""
        from toolkit.io.clouds import read_cloud

        return read_cloud(self.map_path(MAP_PLY))

    def _files(self) -> list[str]:
        return ["trajectory_tum.txt", *self.map_names, "graph.json"]

    def save(self, path, map_written: bool = False) -> list[Path]:
        """Write the trajectory and graph.json into `path`, and the map files copied from where this
        result's map is (`map_path`) unless `map_written` (the stage streamed them into `path`)."""
        import shutil

        from toolkit.io.atomic import atomic_path, write_json_atomic
        from toolkit.io.trajectory import write_tum

        out = Path(path)
        out.mkdir(parents=True, exist_ok=True)
        write_tum(out / "trajectory_tum.txt", self.trajectory)
        for name in () if map_written else self.map_names:
            src = self.map_path(name)
            if not (out / name).exists() or not (out / name).samefile(src):
                with atomic_path(out / name) as tmp:
                    shutil.copyfile(src, tmp)
        write_json_atomic(out / "graph.json", self.graph)
        return [out / n for n in self._files()]

    @classmethod
    def _load(cls, path: Path, config: StageConfig) -> MapResult:
        from toolkit.io.trajectory import read_tum

        graph = json.loads((path / "graph.json").read_text(encoding="utf-8"))
        names = tuple(n for n in (MAP_PLY, MAP_LAS, MAP_LAZ) if (path / n).is_file())
        return cls(config, {}, read_tum(path / "trajectory_tum.txt"), graph, names, folder=path)


def write_map(out: Path | None, names: tuple[str, ...], submaps: list, result, voxel_m: float,
              node_field: str = "submap_id", node_scan: np.ndarray | None = None, progress=None) -> int:
    """Stream the map (`toolkit.mapping.pipeline.iter_map_chunks`) into `out`/`names` (nothing
    written when `out` is None: the points are only counted); returns the number of points.

    Scalar fields: `node_field` (the submap/node id), ``scan`` (`node_scan`[node], when given),
    ``t`` and ``intensity`` (when every submap has one)."""
    from toolkit.io.clouds.append import appending_clouds
    from toolkit.mapping.pipeline import PROGRESS_LOG, iter_map_chunks

    t0 = time.perf_counter()
    schema: dict[str, np.dtype] = {node_field: np.dtype(np.int32)}
    if node_scan is not None:
        schema["scan"] = np.dtype(np.int32)
    schema["t"] = np.dtype(np.float64)
    dtypes = [s.intensity_dtype() for s in submaps]  # stored submaps: read from the files' headers
    with_intensity = bool(submaps) and all(d is not None for d in dtypes)
    if with_intensity:
        schema["intensity"] = np.result_type(*dtypes)
    paths = [] if out is None else [Path(out) / n for n in names]
    chunks = iter_map_chunks(submaps, result, voxel_m)
    if progress:  # bars on a terminal (the line below reports the phase)
        chunks = progress(chunks, total=len(submaps), desc="map write", unit="submap")
    with appending_clouds(paths, schema) as sink:
        for c in chunks:
            fields = {node_field: np.full(len(c.t), c.node, dtype=np.int32), "t": c.t}
            if node_scan is not None:
                fields["scan"] = np.full(len(c.t), node_scan[c.node], dtype=np.int32)
            if with_intensity:
                fields["intensity"] = c.intensity
            sink.append(c.xyz, fields)
    PROGRESS_LOG.info("map write: %d points of %d submaps into %s in %.1f s", sink.count, sink.chunks,
                      ", ".join(names) if paths else "nothing (no output folder)", time.perf_counter() - t0)
    return sink.count


def build(cfg, progress=None, out: Path | None = None) -> tuple[dict, object, dict, tuple[str, ...]]:
    """The whole mapping computation from a validated MapConfig, the map streamed into `out`
    (counted only when None): (summary, trajectory (TUM type), graph.json dict, map file names).

    The submaps' points live in a temporary folder inside `out` (the system's temporary folder
    when None), removed on return, so the memory of unwarping, matching and writing does not
    grow with the run's length (issue 16)."""
    import tempfile

    with tempfile.TemporaryDirectory(prefix=".submaps-", dir=out) as store:
        return _build(cfg, progress, Path(store), out)


def _trajectory(cfg, ext: np.ndarray, progress, secs: dict):
    """The run's trajectory from the config's source (csv, bag, ekf or KISS-ICP over the lidar)."""
    from toolkit.mapping.kiss import iter_sweeps, kiss_icp_odometry

    tr = cfg.trajectory
    if tr.source == "csv":
        return _read_csv_trajectory(tr.csv, tr.time_offset_s)
    if tr.source == "bag":
        return trajectory_from_bag(tr)
    if tr.source == "ekf":
        return ekf_from_bag(tr)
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
        traj = traj.transformed(left=trajectory_from_bag(tr).interpolate(traj.t[:1])[0])
    secs["kiss_icp"] = time.perf_counter() - t0
    return traj


def _unwarp(builder, cfg, progress) -> int:
    """Stream the lidar into the submap builder; the number of points read. (Its own function so
    that the last chunk, up to ~40 MiB, is not held by the caller through the rest of the run.)"""
    n_in = 0
    for P, t, _, inten in progress(iter_sensor_chunks(cfg, intensity=True), desc="unwarp", unit="chunk"):
        builder.add(P, t, inten)
        n_in += len(t)
    return n_in


def _build(cfg, progress, store: Path, out: Path | None) -> tuple[dict, object, dict, tuple[str, ...]]:
    from toolkit.geometry.tait_bryan import pose_from_tait_bryan
    from toolkit.io.trajectory import Trajectory as TumTrajectory
    from toolkit.mapping.pipeline import PROGRESS_LOG, build_map, corrected_trajectory, phase_progress
    from toolkit.mapping.submaps import SubmapBuilder

    bars, progress = progress, phase_progress(progress)  # write_map reports its own phase line
    t_start = time.perf_counter()
    ext = pose_from_tait_bryan(np.asarray(cfg.lidar.extrinsic_tait_bryan, dtype=np.float64))
    tr = cfg.trajectory
    secs = {}
    with long_lived_blocks_mapped(tr.source != "kiss_icp"):  # KISS-ICP streams the lidar: not in there
        traj = _trajectory(cfg, ext, progress, secs)
        attitude, accel = _attitude(cfg, traj), _accelerometer(cfg)
        opts = cfg.mapping.options(ahrs=attitude is not None or accel is not None,
                                   map_voxel_m=cfg.output.map_voxel_m)
        t0 = time.perf_counter()
        # the builder makes the trajectory's interpolation tables, which live for the run too
        builder = SubmapBuilder(traj, opts.submap_distance_m, ext, voxel_m=opts.submap_voxel_m, store=store)
    n_in = _unwarp(builder, cfg, progress)
    t1 = time.perf_counter()
    subs = builder.finish()
    del builder  # it holds the trajectory, released below
    secs["unwarp_submaps"] = time.perf_counter() - t0
    PROGRESS_LOG.info("submaps: %d submaps of %d points (of %d read) in %.1f s", len(subs), sum(len(s) for s in subs),
                      n_in, time.perf_counter() - t1)
    if len(subs) < 2:
        raise InputError(f"{cfg.lidar.points or cfg.lidar.pcap}: the lidar stream and the trajectory overlap in "
                         f"fewer than two submaps ({n_in} points)")
    result = build_map(subs, attitude, opts, progress=progress, trajectory=traj, accelerometer=accel)
    secs.update(result.seconds)
    t0 = time.perf_counter()
    duration = float(traj.t[-1] - traj.t[0])
    with long_lived_blocks_mapped():  # held until the run's end, like the inputs
        final = corrected_trajectory(traj, result)
    # the input trajectory, attitude and IMU samples (~230 B per 100 Hz sample, 80 MiB for 1 h)
    # are not needed from here: only the corrected trajectory is held while the map is written
    del traj, attitude, accel
    names = (MAP_PLY, MAP_LAS) if cfg.output.las else (MAP_PLY,)
    n_map = write_map(out, names, subs, result, cfg.output.map_voxel_m, progress=bars)
    secs["map_points"] = time.perf_counter() - t0
    secs["total"] = time.perf_counter() - t_start
    graph = result.graph_json()
    graph["seconds"] = secs
    graph["input"] = {"lidar_kind": cfg.lidar.kind, "trajectory_source": tr.source, "attitude": cfg.attitude,
                      "points_used": n_in, "map_points": n_map,
                      "duration_s": duration}
    acc = sum(1 for m in result.matches if m.accepted)
    summary = {"nodes": len(subs), "ndt_candidates": len(result.matches), "ndt_accepted": acc,
               "loop_closures": graph["factors"]["ndt_loop"], "map_points": n_map, "points_used": n_in,
               "seconds": secs["total"], "duration_s": graph["input"]["duration_s"]}
    return summary, TumTrajectory(final.t, final.poses), graph, names


def _saved(res: MapResult, out: Path | None) -> MapResult:
    """`res` with its other files written beside the streamed map (nothing without an output)."""
    if out is not None:
        res.saved = res.save(out, map_written=True)
    return res


def run_map(config: MapStageConfig, progress=None) -> MapResult:
    """Map from the YAML named by `config`; written into ``config.output`` when given."""
    cfg = load_config(config.map_config)

    def compute(out: Path | None) -> MapResult:
        summary, traj, graph, names = build(cfg, progress=progress, out=out)
        return _saved(MapResult(config, summary, traj, graph, names), out)

    return execute(config, compute)


def map_from_config(cfg, out_dir: str | Path, progress=None, map_config: str | Path | None = None) -> dict:
    """A validated MapConfig mapped into `out_dir` (the former ``cli.map.run_map``); returns the summary.

    With `map_config` (the YAML it came from) the folder gets its stage.json as from `run_map`.
    """
    config = MapStageConfig(map_config=Path(map_config) if map_config else Path("map.yaml"), output=Path(out_dir))

    def compute(out: Path | None) -> MapResult:
        summary, traj, graph, names = build(cfg, progress=progress, out=out)
        return _saved(MapResult(config, summary, traj, graph, names), out)

    return execute(config, compute).statistics


# ------------------------------------------------------------------------- scan-folder input
class ScanMapStageConfig(StageConfig):
    """``mirrorlidar map --scans DIR [--initial-poses FILE] [--scan-period S] -o OUTDIR``: a folder
    of scans (``toolkit.io.scans``) mapped by checked odometry + GICP + the factor graph
    (``toolkit.mapping.scan_map``); rough poses per scan (TUM, KITTI, IMM XML) as priors."""

    COMMAND: ClassVar[tuple[str, ...]] = ("map",)
    INPUTS: ClassVar[tuple[str, ...]] = ("scans", "bag", "initial_poses")
    OUTPUT_KIND: ClassVar[Literal["file", "folder"]] = "folder"

    scans: Path | None = Field(None, description="Folder of scans (PCD, PLY, LAS/LAZ, E57 or KITTI .bin), natural name order.")
    bag: Path | None = Field(None, description="ROS1/ROS2 bag with PointCloud2 or Livox CustomMsg scans (instead of scans).")
    topic: str | None = Field(None, description="The bag's point topic (default: the only one).")
    initial_poses: Path | None = Field(None, description="Rough pose per scan: TUM, KITTI or IMM 4x4 XML.")
    scan_period_s: float = Field(0.1, gt=0, le=3600, allow_inf_nan=False,
                                 description="Time between scans when the folder has no times.txt.")
    odometry_voxel_m: float = Field(0.5, gt=0, le=10, allow_inf_nan=False, description="Odometry voxel size.")
    min_range_m: float = Field(1.0, ge=0, allow_inf_nan=False)
    max_range_m: float = Field(80.0, gt=0, allow_inf_nan=False)
    map_voxel_m: float = Field(0.05, ge=0, allow_inf_nan=False, description="One map point per voxel per scan.")
    odometry_min_fitness: float = Field(0.6, gt=0, le=1, allow_inf_nan=False,
                                        description="Inlier share a frame's registration needs to be accepted "
                                                    "(lower for stop-and-go scans with partial overlap).")
    grid_radius_m: float = Field(0.0, ge=0, le=1000, allow_inf_nan=False,
                                 description="Radius of the heading x translation search around a lost frame's "
                                             "prediction, m (0: off; set it to the largest step between scans).")
    search_every_scan: bool = Field(False, description="With grid_radius_m > 0 and no initial poses: search every "
                                    "scan, not only a lost one (stop-and-go scans along a street, where a tracking "
                                    "that fits can still have slid); a search per scan.")

    @model_validator(mode="after")
    def _one_source(self) -> ScanMapStageConfig:
        if (self.scans is None) == (self.bag is None):
            raise ValueError("give exactly one of --scans DIR or --bag FILE")
        if self.search_every_scan and (self.grid_radius_m == 0 or self.initial_poses is not None):
            raise ValueError("--search-every-scan needs --grid-radius-m > 0 and no --initial-poses "
                             "(rough poses are the check of each scan then)")
        return self

    def cli_args(self) -> list[str]:
        args = ["--scans", arg_path(self.scans)] if self.scans is not None else ["--bag", arg_path(self.bag)]
        if self.topic is not None:
            args += ["--topic", self.topic]
        if self.initial_poses is not None:
            args += ["--initial-poses", arg_path(self.initial_poses)]
        return args + ["--scan-period-s", fmt_number(self.scan_period_s),
                       "--odometry-voxel-m", fmt_number(self.odometry_voxel_m),
                       "--min-range-m", fmt_number(self.min_range_m), "--max-range-m", fmt_number(self.max_range_m),
                       "--map-voxel-m", fmt_number(self.map_voxel_m),
                       "--odometry-min-fitness", fmt_number(self.odometry_min_fitness),
                       "--grid-radius-m", fmt_number(self.grid_radius_m)] + (
                           ["--search-every-scan"] if self.search_every_scan else [])


class ScanMapResult(MapResult):
    """`MapResult` of a scan folder: map.ply and map.laz, plus the odometry's per-frame health.json."""

    CONFIG = ScanMapStageConfig

    def __init__(self, config, statistics, trajectory, graph, health: dict,
                 map_names: tuple[str, ...] = (MAP_PLY, MAP_LAZ), folder: Path | None = None) -> None:
        super().__init__(config, statistics, trajectory, graph, map_names, folder)
        self.health = health

    def empty_reason(self) -> str:
        return f"{self.config.scans or self.config.bag}: the map holds no point"

    def _files(self) -> list[str]:
        return [*super()._files(), "health.json"]

    def save(self, path, map_written: bool = False) -> list[Path]:
        from toolkit.io.atomic import write_json_atomic

        out = Path(path)
        files = super().save(out, map_written)
        write_json_atomic(out / "health.json", self.health)
        return files + [out / "health.json"]

    @classmethod
    def _load(cls, path: Path, config: StageConfig) -> ScanMapResult:
        base = MapResult._load(path, config)
        health = json.loads((path / "health.json").read_text(encoding="utf-8"))
        return cls(config, base.statistics, base.trajectory, base.graph, health, base.map_names, folder=path)


def build_scans(config: ScanMapStageConfig, progress=None, out: Path | None = None) -> ScanMapResult:
    """Map a scan folder: checked odometry, GICP + loop closures, factor graph; the map streamed
    into `out` (map.ply, map.laz; counted only when None), the other files written by `save`."""
    from toolkit.io.poses import read_initial_poses
    from toolkit.io.scans import ScanFolder
    from toolkit.io.trajectory import Trajectory as TumTrajectory
    from toolkit.mapping.pipeline import phase_progress
    from toolkit.mapping.recovery import RecoveryOptions
    from toolkit.mapping.scan_map import map_scans, scan_mapping_options

    t0 = time.perf_counter()
    bars, progress = progress, phase_progress(progress)  # write_map reports its own phase line
    if config.max_range_m <= config.min_range_m:
        raise InputError(f"--max-range {config.max_range_m} must be larger than --min-range {config.min_range_m}")
    if config.scans is not None:
        folder = ScanFolder(config.scans, config.scan_period_s)
        names = [f.name for f in folder.files]
    else:
        from toolkit.io.bag_clouds import BagScans

        folder = BagScans(config.bag, config.topic, config.scan_period_s)
        names = None
    source = config.scans or config.bag
    priors = None
    if config.initial_poses is not None:
        priors = read_initial_poses(config.initial_poses, len(folder), times=folder.times,
                                    names=names)
    if len(folder) < 2:
        raise InputError(f"{source}: {len(folder)} scan; mapping needs at least 2")
    odo_opts = RecoveryOptions(voxel_m=config.odometry_voxel_m, min_range_m=config.min_range_m,
                               max_range_m=config.max_range_m, min_fitness=config.odometry_min_fitness,
                               grid_radius_m=config.grid_radius_m, search_every_frame=config.search_every_scan)
    try:
        res = map_scans(_Frames(folder), priors, scan_mapping_options(map_voxel_m=config.map_voxel_m),
                        odo_opts, progress=progress)
    except ValueError as exc:
        raise InputError(f"{source}: {exc}") from None
    n_map = write_map(out, (MAP_PLY, MAP_LAZ), res.submaps, res.graph, config.map_voxel_m, node_field="node_id",
                      node_scan=res.nodes, progress=bars)
    graph = res.graph.graph_json()
    graph["input"] = {"scans": str(source), "n_scans": len(folder), "times": folder.times_source,
                      "initial_poses": None if config.initial_poses is None else str(config.initial_poses),
                      "node_scan": res.nodes.tolist()}
    health = res.odometry.health_json()
    acc = sum(1 for m in res.graph.matches if m.accepted)
    stats = {"scans": len(folder), "nodes": len(res.nodes), "recovered": len(res.odometry.recovered),
             "failed": len(res.odometry.failed), "pieces": len(res.odometry.pieces),
             "gicp_candidates": len(res.graph.matches), "gicp_accepted": acc,
             "loop_closures": graph["factors"]["ndt_loop"], "map_points": n_map,
             "seconds": round(time.perf_counter() - t0, 3), "odometry": res.odometry.summary()}
    graph["summary"] = stats
    traj = TumTrajectory(res.trajectory.t, res.trajectory.poses)
    result = ScanMapResult(config, stats, traj, graph, health)
    result.warnings += getattr(folder, "reader_warnings", list)()  # a scan folder's, counted (toolkit.io.scans)
    if res.odometry.failed or len(res.odometry.pieces) > 1:  # lost frames, or pieces placed unverified
        result.warnings.append(res.odometry.summary())
        if config.grid_radius_m == 0:
            result.warnings.append(GRID_HINT)
    return _saved(result, out)


#: the warning beside failed frames when the correlative search was off (its default)
GRID_HINT = ("scans metres apart (stop-and-go, or a slow scan rate) are lost by tracking alone: --grid-radius-m "
             "about the largest step between scans searches for them, and --odometry-min-fitness 0.3 lets partial "
             "overlap pass (README, 'Mapping a folder of scans')")


class _Frames:
    """A scan folder or bag as `map_scans` frames: ``frames[k] -> (points, t, intensity)``, read
    when asked (the odometry and the node building each read every scan once, in order)."""

    def __init__(self, scans) -> None:
        self.scans = scans

    def __len__(self) -> int:
        return len(self.scans)

    def __getitem__(self, k: int):
        return self.scans.read(k)


def run_scan_map(config: ScanMapStageConfig, progress=None) -> ScanMapResult:
    """Map a scan folder; written into ``config.output`` when given."""
    return execute(config, lambda out: build_scans(config, progress=progress, out=out))
