"""DEM comparison data set: the terrain scene as a 1 m GeoTIFF, an ALS-like cloud and a rig cloud.

The reference DEM is the bare earth of the `terrain` scene sampled at cell centres (GeoTIFF
pixel-is-area) in EPSG:2180 (PUWG 1992, the CRS of the paper's Polish source), with nodata
where an airborne survey sees no ground: under roofs and tree crowns. The ALS-like cloud is
ray-cast from 600 m with ±20° scan angles, classified from the mesh (2 ground, 5 vegetation,
6 building). The rig cloud is a static capture of the mirror rig on a mast, projected with
the truth calibration, in the same CRS; it reaches beyond 150 m on walls.
"""

from __future__ import annotations

import dataclasses
import logging
import os
from pathlib import Path

import numpy as np

from toolkit.sim.scenes import BUILDING, GROUND, TERRAIN_SIZE, VEGETATION, build_scene, terrain_height

log = logging.getLogger(__name__)

CRS = "EPSG:2180"
#: world (scene) origin in EPSG:2180 easting / northing
ORIGIN_EN = (500_000.0, 400_000.0)


@dataclasses.dataclass
class DemDatasetConfig:
    """Sizes of the DEM data set."""

    cell_m: float = 1.0
    als_density_per_m2: float = 2.0
    als_altitude_m: float = 600.0
    als_sigma_z_m: float = 0.05
    rig_seconds: float = 3.0
    rpm: float = 60.0


def dem_grid(seed: int, cell: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Cell-centre coordinates (x (nx,), y (ny,), descending north first) and bare-earth heights."""
    n = int(round(TERRAIN_SIZE / cell))
    x = (np.arange(n) + 0.5) * cell
    y = TERRAIN_SIZE - (np.arange(n) + 0.5) * cell  # row 0 is the northern edge
    xx, yy = np.meshgrid(x, y)
    return x, y, terrain_height(xx, yy, seed)


def airborne_gaps(scene, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Mask (ny, nx) of cells without ground returns: under buildings (+1 m) and tree crowns."""
    xx, yy = np.meshgrid(x, y)
    gap = np.zeros(xx.shape, bool)
    info = scene.features[0]
    for x0, y0, x1, y1 in info["buildings"]:
        gap |= (xx >= x0 - 1) & (xx <= x1 + 1) & (yy >= y0 - 1) & (yy <= y1 + 1)
    for cx, cy, r in info["trees"]:
        gap |= (xx - cx) ** 2 + (yy - cy) ** 2 <= r ** 2
    return gap


def simulate_als(scene, cfg: DemDatasetConfig, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """ALS-like points (world frame) and ASPRS classes."""
    n = int(cfg.als_density_per_m2 * TERRAIN_SIZE ** 2)
    target = np.column_stack([rng.uniform(0, TERRAIN_SIZE, n), rng.uniform(0, TERRAIN_SIZE, n)])
    scan = np.radians(rng.uniform(-20.0, 20.0, n))
    ground = terrain_height(target[:, 0], target[:, 1])
    h = cfg.als_altitude_m
    origin = np.column_stack([target[:, 0] - h * np.tan(scan), target[:, 1], ground + h])
    d = np.column_stack([h * np.tan(scan), np.zeros(n), -np.full(n, h)])
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    dist, _, _, label = scene.cast(origin, d)
    ok = np.isfinite(dist)
    P = origin[ok] + d[ok] * dist[ok, None]
    P += rng.normal(0.0, 1.0, P.shape) * np.array([0.1, 0.1, cfg.als_sigma_z_m])
    return P, asprs_classes(label[ok], label[ok] == GROUND)


def asprs_classes(label: np.ndarray, ground: np.ndarray) -> np.ndarray:
    """ASPRS classes (uint8) of points from the scene labels of their surfaces: 2 ground where
    `ground`, 6 building, 5 vegetation, 1 unclassified."""
    return np.select([ground, label == BUILDING, label == VEGETATION], [2, 6, 5], 1).astype(np.uint8)


#: a point on a ground-labelled surface but farther than this from the bare earth is not ground
#: (the foot of a wall, a point under an overhang)
GROUND_TOLERANCE_M = 0.3


def classify_from_mesh(scene, points: np.ndarray, seed: int = 0) -> np.ndarray:
    """ASPRS classes of simulated points from the scene's labels (2 ground, 6 building, 5
    vegetation, 1 unclassified): the surface under each point, found by a ray cast straight down
    from 5 cm above it; ground only within :data:`GROUND_TOLERANCE_M` of the bare earth."""
    origin = points + np.array([0.0, 0.0, 0.05])
    down = np.tile([0.0, 0.0, -1.0], (len(points), 1))
    _, _, _, label = scene.cast(origin, down)
    near = np.abs(points[:, 2] - terrain_height(points[:, 0], points[:, 1], seed)) < GROUND_TOLERANCE_M
    return asprs_classes(label, (label == GROUND) & near)


#: LAS header creation date written into the simulated files, so the same seed gives the same bytes
LAS_CREATION_DATE = (2023, 152)  # (year, day of year): 1 June 2023, the paper's year


def fix_las_creation_date(path: str | os.PathLike) -> None:
    """Set the LAS/LAZ header's creation day and year (bytes 90–93, uncompressed in LAZ too)."""
    import struct

    with open(path, "r+b") as fh:
        if fh.read(4) != b"LASF":
            raise ValueError(f"{path}: not a LAS/LAZ file")
        fh.seek(90)
        fh.write(struct.pack("<HH", LAS_CREATION_DATE[1], LAS_CREATION_DATE[0]))


def to_crs(P: np.ndarray) -> np.ndarray:
    """World (scene) coordinates → EPSG:2180 (easting, northing, height)."""
    return P + np.array([ORIGIN_EN[0], ORIGIN_EN[1], 0.0])


def simulate_dem(out_dir: str | os.PathLike, seed: int = 0, cfg: DemDatasetConfig | None = None) -> dict:
    """Write DIR/dem.tif, DIR/als.laz, DIR/rig_cloud.laz, DIR/truth.json and DIR/manifest.json."""
    import affine

    from toolkit.geometry import mirror
    from toolkit.io.atomic import write_json_atomic
    from toolkit.io.clouds import write_cloud
    from toolkit.io.dem import DEM, write_dem
    from toolkit.sim.capture import default_pose
    from toolkit.sim.dataset import write_manifest
    from toolkit.sim.rig import RigConfig, scan_rig, static_pose

    cfg = cfg or DemDatasetConfig()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed + 2180)
    scene = build_scene("terrain", seed=seed)
    x, y, z = dem_grid(seed, cfg.cell_m)
    gap = airborne_gaps(scene, x, y)
    z = np.where(gap, np.nan, z)
    transform = affine.Affine(cfg.cell_m, 0.0, ORIGIN_EN[0], 0.0, -cfg.cell_m, ORIGIN_EN[1] + TERRAIN_SIZE)
    import pyproj

    write_dem(out / "dem.tif", DEM(z=z, transform=transform, crs=pyproj.CRS.from_user_input(CRS)))
    als, cls = simulate_als(scene, cfg, rng)
    write_cloud(out / "als.laz", to_crs(als), {"classification": cls}, crs=CRS, las_scale=1e-3)
    fix_las_creation_date(out / "als.laz")

    rig = RigConfig(rpm=cfg.rpm)
    T = default_pose(scene)
    scan = scan_rig(scene, rig, 0.0, cfg.rig_seconds, static_pose(T), seed=seed)
    h = scan.hit
    P = mirror.project(scan.raw[h], scan.theta[h], np.asarray(rig.mirror_plane), rig.axis_pose())
    W = P @ T[:3, :3].T + T[:3, 3]
    rng_m = scan.range_true[h]
    write_cloud(out / "rig_cloud.laz", to_crs(W), {"intensity": scan.intensity[h].astype(np.uint16),
                                                  "t": scan.t[h] + rig.clock.controller_start_s,
                                                  "classification": classify_from_mesh(scene, W, seed)},
                crs=CRS, las_scale=1e-3)
    fix_las_creation_date(out / "rig_cloud.laz")
    truth = {"crs": CRS, "origin_en": list(ORIGIN_EN), "cell_m": cfg.cell_m,
             "rig_pose_world_from_livox": T, "calibration": rig.calibration_json(),
             "nodata_cells": int(gap.sum()), "cells": int(gap.size),
             "rig_points": int(h.sum()), "rig_max_range_m": float(np.max(rng_m)),
             "rig_points_beyond_150m": int(np.sum(rng_m > 150.0)),
             "dem_is": "bare-earth height of the terrain scene at cell centres (exact), NaN under roofs/trees",
             "las_creation_date": f"fixed to day {LAS_CREATION_DATE[1]} of {LAS_CREATION_DATE[0]} so the same seed gives the same bytes"}
    write_json_atomic(out / "truth.json", truth)
    write_manifest(out, "dem", {"config": dataclasses.asdict(cfg), "rig": rig.as_dict()}, seed,
                   truth=["truth.json", "dem.tif"], files=["als.laz", "rig_cloud.laz"])
    return {k: truth[k] for k in ("nodata_cells", "cells", "rig_points", "rig_max_range_m", "rig_points_beyond_150m")} | \
        {"als_points": int(len(als))}
