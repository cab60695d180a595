"""The committed sample data set (`mirrorlidar simulate sample`), small and deterministic.

Layout under the output folder:

* ``capture/`` — a 2.2 s raw capture in the parking garage, long enough for two PPS edges
  (capture.pcap with a pre-lock segment, drops, duplicates and overtaking; truth.parquet of
  every 10th Livox packet; encoder_truth.parquet).
* ``calibration/`` — the five-station experiment, decimated (station CSV logs, exact logs,
  gt.pcd as binary_compressed PCD, calib.yaml, features.yaml, truth.json).
* ``dem/`` — the terrain DEM (GeoTIFF), a thin ALS cloud and a rig cloud.
* ``mapping/`` — a short closed loop of the NPP mapping run (rig + VLP-16), written by
  :func:`toolkit.sim.mapping_dataset.write_mapping_dataset` and thinned for size by
  :func:`simulate_mapping_sample` (range-aware point thinning, one VLP-16 revolution in ten,
  the bag's odometry at 5 Hz and IMU at 20 Hz), so the whole sample stays ≤ 30 MB (issue #3).

The same seed gives the same bytes (E57, whose writer stamps random GUIDs, is left out; the LAS
headers' creation date is fixed).
"""

from __future__ import annotations

import dataclasses
import json
import logging
import os
import re
import tempfile
from collections.abc import Callable
from pathlib import Path

import numpy as np

from toolkit.sim.calibration_dataset import CalibrationDatasetConfig, simulate_calibration
from toolkit.sim.capture import simulate_capture
from toolkit.sim.dataset import write_manifest
from toolkit.sim.dem import DemDatasetConfig, simulate_dem
from toolkit.sim.mapping_dataset import MappingDatasetConfig, write_mapping_dataset
from toolkit.sim.rig import RigConfig

log = logging.getLogger(__name__)

SAMPLE_CALIBRATION = CalibrationDatasetConfig(seconds_per_station=1.2, decimate=6, exact_decimate=4,
                                              tls_step_deg=0.3, gt_voxel_m=0.12, write_e57=False,
                                              write_truth_tables=False, write_pcap=False, rpm=100.0)
SAMPLE_DEM = DemDatasetConfig(als_density_per_m2=0.3, rig_seconds=1.2, rpm=60.0)
#: 2.2 s from the controller's clock at 17.25 s: two PPS rising edges (18 s, 19 s) for Fig. 7
SAMPLE_CAPTURE = {"scene_name": "parking", "seconds": 2.2, "rpm": 200.0}
#: the capture's truth table keeps the points of every k-th Livox packet (all of each such
#: packet's points), so the 2.2 s capture's truth stays ~1 MB; the pcap is whole
CAPTURE_TRUTH_EVERY = 10
#: a closed 9 m x 4 m rectangle in the NPP hall (25.4 m, 54.5 s): the mapping benchmark's 28.4 m
#: SHORT_LOOP made 1 m x 0.5 m smaller, the largest that keeps sample_data/ ≤ 30 MB; both the rig
#: and the VLP-16 still close 3 loops on it with APE ~1 cm
SAMPLE_LOOP = ((10.0, 10.0), (19.0, 10.0), (19.0, 14.0), (10.0, 14.0), (10.0, 10.0))


@dataclasses.dataclass(frozen=True)
class SampleMappingConfig:
    """The bundled mapping run: what to simulate and how to thin it to a few MB.

    Rig points are kept with probability ``clip((r / near_range_m)², min_keep, 1)`` (r = Livox
    range): every point beyond `near_range_m`, fewer of the dense near ones, so the NDT voxels
    far away keep their support. Raw points are stored at the Livox's 1 mm resolution, times and
    angles on a 2⁻²⁰ grid (≈ 1 µs, ≈ 1 µrad), so Parquet compresses them. The VLP-16 keeps
    `vlp16_block_packets` consecutive packets (one revolution) of every `vlp16_keep_every`
    blocks; the bag's odometry topics are thinned to `odometry_hz`, its IMU to `imu_hz`.
    """

    dataset: MappingDatasetConfig = MappingDatasetConfig(vlp16=True, waypoints=SAMPLE_LOOP, seconds=None)
    near_range_m: float = 25.0
    min_keep: float = 1.0 / 32.0
    vlp16_keep_every: int = 10
    vlp16_block_packets: int = 76
    odometry_hz: float = 5.0
    imu_hz: float = 20.0


SAMPLE_MAPPING = SampleMappingConfig()
_GRID = 2.0 ** 20  # times (s) and angles (rad) are rounded to multiples of 1 / _GRID


README = """# sample_data — small simulated data set (regenerate: `mirrorlidar simulate sample`)

Everything here is written by `toolkit.sim` from seed {seed}; the same seed gives the same bytes.
Each folder has a `manifest.json` (parameters, seed, truth files, SHA-256 of every file, versions).

| folder | what | truth |
|---|---|---|
| `capture/` | {cap_s} s raw capture in the parking garage at {cap_rpm:g} RPM, two PPS edges: `capture.pcap` (Livox SDK v1 packets + encoder UDP, host arrival times, a pre-lock segment, drops, duplicates, jitter) | `truth.parquet` (per returned point of every {truth_every}th Livox packet: true time `t` from the capture start and `t_controller`, raw point, true angle, Livox-frame `lx ly lz`, world `wx wy wz`, `packet`/`slot`, `dropped`), `encoder_truth.parquet` |
| `calibration/` | the paper's 5-station experiment (s2, s3 calibrate; s1, s4, s5 validate), {cal_s} s per station, every {dec}th returned point: `stationN.csv` (reference CSV log), `gt.pcd` (Z+F-like TLS, {vox} m thinning, binary_compressed), `calib.yaml` (initial poses ~5 cm / 0.5° off, no initial mirror), `features.yaml` (planar features A–F) | `truth.json` (true calibration + station poses), `exact/stationN.csv` (noise-free raw points and true angles, every {xdec}th returned point) |
| `dem/` | 1 m GeoTIFF DEM (EPSG:2180, gaps under roofs and trees), `als.laz` (classified ALS-like cloud), `rig_cloud.laz` (rig on a mast, truth calibration, > 150 m returns, classified from the scene: 2 ground, 5 vegetation, 6 building, 1 other) | `truth.json` |
{mapping_row}"""

MAPPING_ROW = ("| `mapping/` | {seconds:.1f} s, {length:.1f} m closed rectangular loop in the NPP hall (Husky, rig at "
               "{rpm:g} RPM + VLP-16), ready for `mirrorlidar map mapping/map.yaml` and `map_vlp16.yaml`: "
               "`points.parquet` (synced rig points, thinned: every point beyond {near:g} m, nearer ones with "
               "probability (r/{near:g})², at least 1/{inv_min:g}), `calibration.json`, `odometry.bag` (EKF and wheel "
               "odometry at {odom_hz:g} Hz, IMU at {imu_hz:g} Hz), `odometry_filtered.csv` (EKF, 100 Hz), `vlp16.pcap` (one revolution in "
               "{vlp_every}) + `vlp16_time.json` | `truth_tum.txt` (base_link truth) |\n")


def simulate_sample(out_dir: str | os.PathLike = "sample_data", seed: int = 0,
                    progress: Callable[[str], None] | None = None,
                    mapping: SampleMappingConfig | None = SAMPLE_MAPPING) -> dict:
    """Regenerate the sample data set into `out_dir`; returns a per-part summary.

    `mapping` None leaves the mapping part out (tests pass a shorter run)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    summary: dict = {}
    if progress:
        progress("capture")
    rig = RigConfig()
    rig.clock.pps_lock_s = 0.1
    summary["capture"] = simulate_capture(out / "capture", seed=seed, rig=rig, **SAMPLE_CAPTURE)
    _thin_capture_truth(out / "capture", CAPTURE_TRUTH_EVERY)
    if progress:
        progress("calibration")
    summary["calibration"] = simulate_calibration(out / "calibration", seed=seed, cfg=SAMPLE_CALIBRATION)
    _compress_pcd(out / "calibration", "gt.pcd")
    if progress:
        progress("dem")
    summary["dem"] = simulate_dem(out / "dem", seed=seed, cfg=SAMPLE_DEM)
    parts = ["capture", "calibration", "dem"]
    mapping_row = ""
    if mapping is not None:
        if progress:
            progress("mapping")
        summary["mapping"] = m = simulate_mapping_sample(out / "mapping", seed=seed, cfg=mapping)
        parts.append("mapping")
        mapping_row = MAPPING_ROW.format(
            seconds=m["seconds"], length=m["path_length_m"], rpm=mapping.dataset.rpm, near=mapping.near_range_m,
            inv_min=1.0 / mapping.min_keep, odom_hz=mapping.odometry_hz, imu_hz=mapping.imu_hz,
            vlp_every=mapping.vlp16_keep_every)
    from toolkit.io.atomic import write_text_atomic

    c = SAMPLE_CALIBRATION
    write_text_atomic(out / "README.md", README.format(
        seed=seed, cap_s=SAMPLE_CAPTURE["seconds"], truth_every=CAPTURE_TRUTH_EVERY, cap_rpm=SAMPLE_CAPTURE["rpm"], cal_s=c.seconds_per_station,
        dec=c.decimate, vox=c.gt_voxel_m, xdec=c.decimate * c.exact_decimate, mapping_row=mapping_row))
    write_manifest(out, "sample", {"parts": parts, "capture": SAMPLE_CAPTURE,
                                   "regenerate": "mirrorlidar simulate sample --out <dir>"}, seed,
                   truth=[f"{p}/manifest.json" for p in parts], files=["README.md"])
    return summary


def _update_manifest(folder: Path, name: str, note: dict) -> None:
    """Re-hash `name` in `folder`/manifest.json after the sample rewrote it, and record how."""
    from toolkit.io.atomic import write_json_atomic
    from toolkit.sim.dataset import sha256

    path = folder / "manifest.json"
    m = json.loads(path.read_text(encoding="utf-8"))
    m["files"][name] = {"bytes": (folder / name).stat().st_size, "sha256": sha256(folder / name)}
    m["parameters"].setdefault("sample_rewrites", {})[name] = note
    write_json_atomic(path, m)


def _thin_capture_truth(folder: Path, every: int) -> None:
    """Keep the truth rows of every `every`-th Livox packet (whole packets), compressed hard."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    from toolkit.io.atomic import atomic_path

    path = folder / "truth.parquet"
    table = pq.read_table(path)
    n = table.num_rows
    keep = table.filter(pa.array(table.column("packet").to_numpy() % every == 0))
    floats = [f.name for f in keep.schema if pa.types.is_floating(f.type)]
    with atomic_path(path) as tmp:
        pq.write_table(keep, tmp, compression="zstd", compression_level=19, use_byte_stream_split=floats,
                       use_dictionary=False)
    _update_manifest(folder, "truth.parquet", {"rule": f"rows of the Livox packets with packet % {every} == 0",
                                               "rows_simulated": n, "rows_kept": keep.num_rows})


def _compress_pcd(folder: Path, name: str) -> None:
    """Rewrite a PCD as binary_compressed (LZF): the same float32 values, ~25 % fewer bytes."""
    from toolkit.io.clouds import read_cloud, write_cloud

    c = read_cloud(folder / name)
    write_cloud(folder / name, c.xyz, c.fields, pcd_data="binary_compressed")
    _update_manifest(folder, name, {"rule": "rewritten as PCD binary_compressed (same float32 values)"})


# ------------------------------------------------------------------------------------------------
# The mapping part


def simulate_mapping_sample(out_dir: str | os.PathLike, seed: int = 0,
                            cfg: SampleMappingConfig = SAMPLE_MAPPING) -> dict:
    """Simulate the mapping run (`write_mapping_dataset`) and write it, thinned, into `out_dir`.

    The full-size run is written to a temporary folder beside `out_dir` first; the thinned copy
    keeps every file name and config of the dataset (the lidar ``decimate`` of map.yaml and
    map_vlp16.yaml becomes 1, the thinning being done) and gets its own manifest.json. Returns a
    summary: seconds, path_length_m, points before and after, VLP-16 packets before and after.
    """
    from toolkit.io.atomic import write_text_atomic
    from toolkit.sim.dataset import write_manifest

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix=".mapping-full-", dir=out.parent) as tmp:
        full = Path(tmp)
        ds = write_mapping_dataset(full, seed=seed, cfg=cfg.dataset)
        manifest = json.loads((full / "manifest.json").read_text(encoding="utf-8"))
        files = [f for f in manifest["files"] if f not in manifest["truth"]]
        for name in files + list(manifest["truth"]):
            if name in ("points.parquet", "vlp16.pcap", "odometry.bag"):
                continue
            text_or_bytes = (full / name).read_bytes()
            if name.endswith(".yaml"):  # the thinning replaces the config's decimation
                text = re.sub(r"(?m)^(\s+decimate:\s*)\d+", r"\g<1>1", text_or_bytes.decode("utf-8"))
                write_text_atomic(out / name, text)
            else:
                (out / name).write_bytes(text_or_bytes)
        n_in, n_out = _thin_points(full / "points.parquet", out / "points.parquet", cfg, seed)
        pk_in = pk_out = 0
        if (full / "vlp16.pcap").is_file():
            pk_in, pk_out = _thin_vlp16(full / "vlp16.pcap", out / "vlp16.pcap", cfg)
        _thin_bag(full / "odometry.bag", out / "odometry.bag", cfg.odometry_hz, cfg.imu_hz)
    params = dict(manifest["parameters"])
    params["n_points"] = n_out
    params["sample_thinning"] = {
        "points": {"rule": "keep with probability clip((|raw| / near_range_m)^2, min_keep, 1)",
                   "near_range_m": cfg.near_range_m, "min_keep": cfg.min_keep, "points_simulated": n_in,
                   "points_kept": n_out, "xyz_resolution_m": 0.001, "t_angle_grid": "2^-20"},
        "vlp16": {"block_packets": cfg.vlp16_block_packets, "keep_every": cfg.vlp16_keep_every,
                  "packets_simulated": pk_in, "packets_kept": pk_out},
        "odometry_topics_hz": cfg.odometry_hz, "imu_hz": cfg.imu_hz, "map_yaml_decimate": 1,
        "regenerate": "mirrorlidar simulate sample",
    }
    write_manifest(out, "mapping", params, seed, truth=list(manifest["truth"]), files=files)
    log.info("mapping sample: %.1f s, %.1f m, %d of %d points, %d of %d VLP-16 packets -> %s", ds.seconds,
             ds.path_length_m, n_out, n_in, pk_out, pk_in, out)
    return {"seconds": ds.seconds, "path_length_m": ds.path_length_m, "points_simulated": n_in,
            "points_kept": n_out, "vlp16_packets_simulated": pk_in, "vlp16_packets_kept": pk_out}


def _thin_points(src: Path, dst: Path, cfg: SampleMappingConfig, seed: int) -> tuple[int, int]:
    """Range-aware random thinning of a synced point table, quantised to compress; (rows in, rows out)."""
    from toolkit.io.tables import PointTableWriter, iter_table_chunks, read_table_metadata

    rng = np.random.default_rng([seed, 0x5A4D])
    n_in = n_out = 0
    # every layout option pinned here, so the bytes do not follow PointTableWriter's defaults
    options = {"compression_level": 9, "use_byte_stream_split": ["t", "angle"],
               "use_dictionary": ["x", "y", "z", "intensity"], "data_page_size": 4 << 20, "write_batch_size": 65536}
    with PointTableWriter(dst, metadata=read_table_metadata(src), compression="zstd",
                          writer_options=options) as w:
        for ch in iter_table_chunks(src):
            n = len(ch["t"])
            n_in += n
            r = np.sqrt(ch["x"] ** 2 + ch["y"] ** 2 + ch["z"] ** 2)
            keep = rng.random(n) < np.clip((r / cfg.near_range_m) ** 2, cfg.min_keep, 1.0)
            cols = {k: v[keep] for k, v in ch.items()}
            for k in ("x", "y", "z"):
                cols[k] = np.round(cols[k], 3)
            for k in ("t", "angle"):
                cols[k] = np.round(cols[k] * _GRID) / _GRID
            w.write(cols)
            n_out += int(keep.sum())
    return n_in, n_out


def _thin_vlp16(src: Path, dst: Path, cfg: SampleMappingConfig) -> tuple[int, int]:
    """Keep blocks of consecutive VLP-16 packets (whole revolutions); (packets in, packets out)."""
    from toolkit.io.pcap import PcapWriter, iter_udp_batches

    period = cfg.vlp16_block_packets * cfg.vlp16_keep_every
    n_in = 0
    with PcapWriter(dst) as pw:
        for b in iter_udp_batches(src):
            idx = np.flatnonzero((n_in + np.arange(len(b))) % period < cfg.vlp16_block_packets)
            n_in += len(b)
            kept = b.select(idx)
            pw.write_batch(kept.host_time, kept.src_port, kept.dst_port,
                           [kept.payload(i) for i in range(len(kept))])
        n_out = pw.records
    return n_in, n_out


def _thin_bag(src: Path, dst: Path, odometry_hz: float, imu_hz: float) -> None:
    """Copy the odometry bag with its odometry topics thinned to `odometry_hz`, the IMU to `imu_hz`."""
    from toolkit.io.rosbag import BagWriter, list_topics, read_imu, read_odometry

    frames = {"/odometry/filtered": ("odom", "base_link"), "/husky_velocity_controller/odom": ("odom", "base_link")}
    with BagWriter(dst, ros=1) as bag:
        for topic, msgtype in list_topics(src).items():
            if msgtype.endswith("/Odometry"):
                t, poses, twist = read_odometry(src, topic)
                step = _step(t, odometry_hz)
                frame, child = frames.get(topic, ("odom", "base_link"))
                bag.write_odometry(topic, _ns(t[::step]), poses[::step], twist[::step], frame_id=frame,
                                   child_frame_id=child)
            elif msgtype.endswith("/Imu"):
                t, q, w, a = read_imu(src, topic)
                k = _step(t, imu_hz)
                bag.write_imu(topic, _ns(t[::k]), q[::k], w[::k], a[::k], frame_id="imu_link")


def _step(t: np.ndarray, hz: float) -> int:
    """Every how many messages of stamps `t` to keep for about `hz`."""
    return max(1, int(round(1.0 / (hz * float(np.median(np.diff(t))))))) if len(t) > 1 else 1


def _ns(t: np.ndarray) -> np.ndarray:
    return np.rint(np.asarray(t, dtype=np.float64) * 1e9).astype(np.int64)
