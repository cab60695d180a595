"""Initial mirror calibration (step 0 of eq. 13).

Either the config's values, or the nominal design (DESIGN.md §3: normal 37.5° from the axis,
plane 0.15 m ahead) with the unknown azimuth of the normal about the axis found by a coarse-
to-fine grid search, and the tilt refined by a small grid about the nominal one (an assembled
mirror is seldom exactly at 52.5°, and the tilt trades off against the station heights). Each candidate projects a small random subset of every station's points
with the initial station poses and is scored by the mean nearest-neighbour distance to the
ground truth, capped so that points with no partner count as a constant penalty.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from toolkit.calibration.correspondences import GroundTruth, nn_distance
from toolkit.calibration.parameters import MirrorParams
from toolkit.geometry.mirror import NOMINAL_DISTANCE_M, NOMINAL_TILT_DEG, nominal_mirror_plane
from toolkit.geometry.se3 import transform_points

log = logging.getLogger(__name__)


@dataclass
class MirrorSearch:
    """Outcome of the initial search: the best azimuth and tilt and every candidate tried."""

    azimuth_rad: float
    tilt_deg: float
    score_m: float
    tried: np.ndarray  # (K,3) azimuth rad, tilt deg, score m


def score(gt: GroundTruth, samples: list[tuple[np.ndarray, np.ndarray, np.ndarray]],
          params: MirrorParams, model: str, cap_m: float) -> float:
    """Mean capped NN distance of all stations' sample points (raw, θ, pose) projected."""
    dists = []
    for raw, theta, pose in samples:
        W = transform_points(pose, params.project(raw, theta, model))
        W = W[np.all(np.isfinite(W), axis=1)]
        dists.append(nn_distance(gt, W, cap_m) if len(W) else np.full(len(raw), cap_m))
    return float(np.mean(np.concatenate(dists)))


def design_from_plane(plane: np.ndarray) -> tuple[float, float, float]:
    """(azimuth rad, tilt deg, axis crossing m) of a mirror-frame plane: inverse of
    `nominal_mirror_plane` (the plane's sign is chosen so that its normal faces the Livox)."""
    p = np.asarray(plane, dtype=float)
    p = p / np.linalg.norm(p[:3])
    if p[0] > 0:
        p = -p
    az = float(np.arctan2(p[2], p[1]))
    tilt = 90.0 - float(np.degrees(np.arccos(np.clip(-p[0], -1.0, 1.0))))
    return az, tilt, float(-p[3] / p[0])


def _grid_min(evaluate, centre: float, step: float, half: int) -> float:
    grid = centre + np.arange(-half, half + 1) * step
    return float(grid[int(np.argmin([evaluate(g) for g in grid]))])


def search_mirror(gt: GroundTruth, samples: list[tuple[np.ndarray, np.ndarray, np.ndarray]],
                  axis: np.ndarray, model: str = "physical", step_deg: float = 10.0,
                  tilt_deg: float = NOMINAL_TILT_DEG, distance_m: float = NOMINAL_DISTANCE_M,
                  tilt_range_deg: float = 4.0, cap_m: float = 1.0,
                  azimuth_rad: float | None = None) -> tuple[MirrorParams, MirrorSearch]:
    """Nominal mirror with the normal's azimuth (full circle) and tilt (± `tilt_range_deg`)
    minimising the NN score: coarse azimuth grid, finer azimuth, tilt grid, finest azimuth.
    With `azimuth_rad` (a given initial mirror) the azimuth is only refined about it."""
    tried: list[tuple[float, float, float]] = []
    state = {"tilt": float(tilt_deg)}

    def plane(az: float, tilt: float) -> MirrorParams:
        return MirrorParams(nominal_mirror_plane(az, tilt, distance_m), axis)

    def at_azimuth(az: float) -> float:
        s = score(gt, samples, plane(az, state["tilt"]), model, cap_m)
        tried.append((az, state["tilt"], s))
        return s

    def at_tilt(tilt: float) -> float:
        s = score(gt, samples, plane(state["az"], tilt), model, cap_m)
        tried.append((state["az"], tilt, s))
        return s

    step = np.deg2rad(step_deg)
    if azimuth_rad is None:
        grid = np.arange(0.0, 2 * np.pi, step)
        az = float(grid[int(np.argmin([at_azimuth(a) for a in grid]))])
        az = _grid_min(at_azimuth, az, step / 5.0, 5)
    else:
        az = float(azimuth_rad)
    state["az"] = az
    if tilt_range_deg > 0:
        t_step = max(tilt_range_deg / 8.0, 0.1)
        state["tilt"] = _grid_min(at_tilt, state["tilt"], t_step, 8)
        state["tilt"] = _grid_min(at_tilt, state["tilt"], t_step / 5.0, 4)
    az = _grid_min(at_azimuth, az, step / 25.0, 5)
    az = float(np.mod(az, 2 * np.pi))
    best = min(t[2] for t in tried)
    log.info("initial mirror: normal azimuth %.2f°, tilt %.2f° (mean NN distance %.3f m, %d candidates)",
             np.rad2deg(az), state["tilt"], best, len(tried))
    return plane(az, state["tilt"]), MirrorSearch(az, state["tilt"], best, np.array(tried))
