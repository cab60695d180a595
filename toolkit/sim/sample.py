"""The committed sample data set (`mirrorlidar simulate sample`), small and deterministic.

Layout under the output folder:

* ``capture/`` — a short raw capture in the parking garage (capture.pcap with a pre-lock
  segment, drops, duplicates and overtaking; truth.parquet; encoder_truth.parquet).
* ``calibration/`` — the five-station experiment, decimated (station CSV logs, exact logs,
  gt.pcd, calib.yaml, features.yaml, truth.json).
* ``dem/`` — the terrain DEM (GeoTIFF), a thin ALS cloud and a rig cloud.
* ``mapping/`` — only when the mapping simulator (``toolkit.sim.mapping_dataset``) provides
  ``simulate_mapping_sample(out_dir, seed)``.

The same seed gives the same bytes (E57, whose writer stamps random GUIDs, is left out; the LAS
headers' creation date is fixed).
"""

from __future__ import annotations

import importlib
import logging
import os
from collections.abc import Callable
from pathlib import Path

from toolkit.sim.calibration_dataset import CalibrationDatasetConfig, simulate_calibration
from toolkit.sim.capture import simulate_capture
from toolkit.sim.dataset import write_manifest
from toolkit.sim.dem import DemDatasetConfig, simulate_dem
from toolkit.sim.rig import RigConfig

log = logging.getLogger(__name__)

SAMPLE_CALIBRATION = CalibrationDatasetConfig(seconds_per_station=1.2, decimate=6, exact_decimate=4,
                                              tls_step_deg=0.3, gt_voxel_m=0.12, write_e57=False,
                                              write_truth_tables=False, write_pcap=False, rpm=100.0)
SAMPLE_DEM = DemDatasetConfig(als_density_per_m2=0.3, rig_seconds=1.2, rpm=60.0)
SAMPLE_CAPTURE = {"scene_name": "parking", "seconds": 0.4, "rpm": 200.0}


README = """# sample_data — small simulated data set (regenerate: `mirrorlidar simulate sample`)

Everything here is written by `toolkit.sim` from seed {seed}; the same seed gives the same bytes.
Each folder has a `manifest.json` (parameters, seed, truth files, SHA-256 of every file, versions).

| folder | what | truth |
|---|---|---|
| `capture/` | {cap_s} s raw capture in the parking garage at {cap_rpm:g} RPM: `capture.pcap` (Livox SDK v1 packets + encoder UDP, host arrival times, a pre-lock segment, drops, duplicates, jitter) | `truth.parquet` (per returned point: true time `t` from the capture start and `t_controller`, raw point, true angle, Livox-frame `lx ly lz`, world `wx wy wz`, `packet`/`slot`, `dropped`), `encoder_truth.parquet` |
| `calibration/` | the paper's 5-station experiment (s2, s3 calibrate; s1, s4, s5 validate), {cal_s} s per station, every {dec}th returned point: `stationN.csv` (reference CSV log), `gt.pcd` (Z+F-like TLS, {vox} m thinning), `calib.yaml` (initial poses ~5 cm / 0.5° off, no initial mirror), `features.yaml` (planar features A–F) | `truth.json` (true calibration + station poses), `exact/stationN.csv` (noise-free raw points and true angles, every {xdec}th returned point) |
| `dem/` | 1 m GeoTIFF DEM (EPSG:2180, gaps under roofs and trees), `als.laz` (classified ALS-like cloud), `rig_cloud.laz` (rig on a mast, truth calibration, > 150 m returns) | `truth.json` |
"""


def simulate_sample(out_dir: str | os.PathLike = "sample_data", seed: int = 0,
                    progress: Callable[[str], None] | None = None) -> dict:
    """Regenerate the sample data set into `out_dir`; returns a per-part summary."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    summary: dict = {}
    if progress:
        progress("capture")
    rig = RigConfig()
    rig.clock.pps_lock_s = 0.1
    summary["capture"] = simulate_capture(out / "capture", seed=seed, rig=rig, **SAMPLE_CAPTURE)
    if progress:
        progress("calibration")
    summary["calibration"] = simulate_calibration(out / "calibration", seed=seed, cfg=SAMPLE_CALIBRATION)
    if progress:
        progress("dem")
    summary["dem"] = simulate_dem(out / "dem", seed=seed, cfg=SAMPLE_DEM)
    parts = ["capture", "calibration", "dem"]
    try:
        mapping = importlib.import_module("toolkit.sim.mapping_dataset")
    except ImportError:
        mapping = None
    fn = getattr(mapping, "simulate_mapping_sample", None) if mapping is not None else None
    if fn is not None:
        if progress:
            progress("mapping")
        summary["mapping"] = fn(out / "mapping", seed=seed)
        parts.append("mapping")
    from toolkit.io.atomic import write_text_atomic

    c = SAMPLE_CALIBRATION
    write_text_atomic(out / "README.md", README.format(
        seed=seed, cap_s=SAMPLE_CAPTURE["seconds"], cap_rpm=SAMPLE_CAPTURE["rpm"], cal_s=c.seconds_per_station,
        dec=c.decimate, vox=c.gt_voxel_m, xdec=c.decimate * c.exact_decimate))
    write_manifest(out, "sample", {"parts": parts, "capture": SAMPLE_CAPTURE,
                                   "regenerate": "mirrorlidar simulate sample --out <dir>"}, seed,
                   truth=[f"{p}/manifest.json" for p in parts], files=["README.md"])
    return summary
