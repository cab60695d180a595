"""Initial mirror calibration (step 0 of eq. 13).

Either the config's values, or the nominal design (DESIGN.md §3: normal 37.5° from the axis,
plane 0.15 m ahead) with the unknown azimuth of the normal about the axis found by a coarse-
to-fine grid search. Each candidate projects a small random subset of every station's points
with the initial station poses and is scored by the mean nearest-neighbour distance to the
ground truth, capped so that points with no partner count as a constant penalty.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from toolkit.calibration.correspondences import GroundTruth, nn_distance
from toolkit.calibration.parameters import MirrorParams
from toolkit.geometry.mirror import nominal_mirror_plane, project
from toolkit.geometry.se3 import transform_points

log = logging.getLogger(__name__)


@dataclass
class AzimuthSearch:
    """Outcome of the azimuth search: the best angle and every (angle, score) tried."""

    azimuth_rad: float
    score_m: float
    tried: np.ndarray  # (K,2) azimuth rad, score m


def score(gt: GroundTruth, samples: list[tuple[np.ndarray, np.ndarray, np.ndarray]],
          params: MirrorParams, model: str, cap_m: float) -> float:
    """Mean capped NN distance of all stations' sample points (raw, θ, pose) projected."""
    dists = []
    for raw, theta, pose in samples:
        W = transform_points(pose, project(raw, theta, params.plane, params.axis_T, model))
        W = W[np.all(np.isfinite(W), axis=1)]
        dists.append(nn_distance(gt, W, cap_m) if len(W) else np.full(len(raw), cap_m))
    return float(np.mean(np.concatenate(dists)))


def search_azimuth(gt: GroundTruth, samples: list[tuple[np.ndarray, np.ndarray, np.ndarray]],
                   axis: np.ndarray, model: str = "physical", step_deg: float = 10.0,
                   levels: int = 3, cap_m: float = 1.0) -> tuple[MirrorParams, AzimuthSearch]:
    """Nominal mirror with the normal's azimuth minimising the NN score (coarse-to-fine grid)."""
    tried: list[tuple[float, float]] = []

    def evaluate(az: float) -> float:
        s = score(gt, samples, MirrorParams(nominal_mirror_plane(az), axis), model, cap_m)
        tried.append((az, s))
        return s

    step = np.deg2rad(step_deg)
    grid = np.arange(0.0, 2 * np.pi, step)
    scores = np.array([evaluate(a) for a in grid])
    best = float(grid[int(np.argmin(scores))])
    for _ in range(levels - 1):
        fine = step / 5.0
        grid = best + np.arange(-5, 6) * fine
        scores = np.array([evaluate(a) for a in grid])
        best = float(grid[int(np.argmin(scores))])
        step = fine
    best = float(np.mod(best, 2 * np.pi))
    best_score = min(s for _, s in tried)
    log.info("mirror normal azimuth %.2f° (mean NN distance %.3f m, %d candidates)",
             np.rad2deg(best), best_score, len(tried))
    return (MirrorParams(nominal_mirror_plane(best), axis),
            AzimuthSearch(best, best_score, np.array(tried)))
