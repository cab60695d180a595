"""Terrestrial laser scanner ground truth, like the paper's Z+F IMAGER 5010 (§2, Table 1).

Each station scans a spherical grid (360° horizontally, −60°…+90° vertically) from a tripod.
Range noise is 1 mm + 10 ppm of the range (the manufacturer's figure), growing for dark
surfaces; both beam angles carry 0.007° noise; the maximum range is 187 m. The stations are
merged into one world-frame cloud through slightly wrong registrations (the paper's TLS map
was aligned by hand, which is part of its σ_tls), then thinned to one point per voxel.
"""

from __future__ import annotations

import dataclasses
import logging

import numpy as np

from toolkit.sim.scenes import Scene

log = logging.getLogger(__name__)

#: TLS stations in the parking garage (scanner centre, m)
PARKING_TLS_STATIONS = ((8.0, 8.0, 1.6), (22.0, 9.5, 1.6), (38.0, 9.0, 1.6), (58.0, 10.0, 1.6),
                        (30.0, 25.0, 1.6), (12.0, 26.0, 1.6))


@dataclasses.dataclass
class TlsConfig:
    """Z+F IMAGER 5010-like scanner."""

    step_deg: float = 0.15
    elevation_min_deg: float = -60.0
    range_sigma_m: float = 0.001
    range_ppm: float = 10.0
    angle_sigma_deg: float = 0.007
    max_range_m: float = 187.0
    registration_sigma_m: float = 0.0015
    registration_sigma_deg: float = 0.004


@dataclasses.dataclass
class TlsCloud:
    """Merged TLS cloud with per-point station index and reflectivity, plus the registrations."""

    xyz: np.ndarray
    intensity: np.ndarray
    station: np.ndarray
    registration_errors: list  # per station: 4×4 world-from-believed-world error applied


def _small_pose(rng: np.random.Generator, sigma_t: float, sigma_r: float) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(rng.normal(0.0, sigma_r, 3)).as_matrix()
    T[:3, 3] = rng.normal(0.0, sigma_t, 3)
    return T


def scan_station(scene: Scene, centre, cfg: TlsConfig, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """One station's points (world frame, true registration) and reflectivity (0–1)."""
    step = np.radians(cfg.step_deg)
    az = np.arange(0.0, 2 * np.pi, step)
    el = np.arange(np.radians(cfg.elevation_min_deg), np.pi / 2, step)
    A, E = np.meshgrid(az, el)
    A, E = A.ravel(), E.ravel()
    keep = rng.random(A.size) < np.cos(E)  # the scanner's columns converge at the zenith
    A, E = A[keep], E[keep]
    d = np.column_stack([np.cos(E) * np.cos(A), np.cos(E) * np.sin(A), np.sin(E)])
    o = np.broadcast_to(np.asarray(centre, dtype=np.float64), d.shape)
    dist, refl, _, _ = scene.cast(np.ascontiguousarray(o), d)
    hit = np.isfinite(dist) & (dist <= cfg.max_range_m)
    dist, refl = dist[hit], refl[hit]
    # measured angles and range (noise)
    sa = np.radians(cfg.angle_sigma_deg)
    A2 = A[hit] + rng.normal(0.0, sa, hit.sum()) / np.maximum(np.cos(E[hit]), 0.05)
    E2 = E[hit] + rng.normal(0.0, sa, hit.sum())
    sigma = (cfg.range_sigma_m + cfg.range_ppm * 1e-6 * dist) * np.clip(np.sqrt(0.3 / np.maximum(refl, 1e-3)), 0.7, 2.5)
    r = dist + rng.normal(0.0, 1.0, dist.size) * sigma
    xyz = np.column_stack([np.cos(E2) * np.cos(A2), np.cos(E2) * np.sin(A2), np.sin(E2)]) * r[:, None] + o[: hit.sum()]
    return xyz, refl


def simulate_tls(scene: Scene, stations, cfg: TlsConfig | None = None, voxel_m: float = 0.02,
                 seed: int = 0) -> TlsCloud:
    """Scan from every station, merge through slightly wrong registrations, one point per voxel."""
    cfg = cfg or TlsConfig()
    rng = np.random.default_rng(seed + 31337)
    parts, refls, idx, errors = [], [], [], []
    for k, c in enumerate(stations):
        xyz, refl = scan_station(scene, c, cfg, rng)
        E = np.eye(4) if k == 0 else _small_pose(rng, cfg.registration_sigma_m, np.radians(cfg.registration_sigma_deg))
        c = np.asarray(c, dtype=np.float64)
        xyz = (xyz - c) @ E[:3, :3].T + E[:3, 3] + c  # error about the scanner centre
        parts.append(xyz)
        refls.append(refl)
        idx.append(np.full(len(xyz), k, np.int16))
        errors.append(E)
    xyz = np.concatenate(parts)
    refl = np.concatenate(refls)
    station = np.concatenate(idx)
    if voxel_m > 0:
        # one measured point per voxel (not an average: the cloud keeps the scanner's noise, as a
        # subsampled TLS map does); which one is drawn from a seeded random order
        order = rng.permutation(len(xyz))
        keys = np.floor(xyz[order] / voxel_m).astype(np.int64)
        keys -= keys.min(axis=0)
        span = keys.max(axis=0) + 1
        flat = (keys[:, 0] * span[1] + keys[:, 1]) * span[2] + keys[:, 2]
        _, first = np.unique(flat, return_index=True)
        keep = np.sort(order[first])
        xyz, refl, station = xyz[keep], refl[keep], station[keep]
    log.info("TLS: %d stations, %d points after %.3f m voxels", len(stations), len(xyz), voxel_m)
    return TlsCloud(xyz=xyz, intensity=refl, station=station, registration_errors=errors)
