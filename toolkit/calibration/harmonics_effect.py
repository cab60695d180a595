"""How much the estimated encoder harmonics change a calibration (issue 17: "show in the report
how much the harmonics change the residual").

At the solution, the calibration stations' decimated points are projected twice, with the
estimated harmonics and with them set to zero (same mirror, axis and station poses), and
compared with the ground truth point to plane at the last correspondence radius. The "without"
figure holds everything else fixed, so it is an upper bound of what a K = 0 solve would reach
(that solve would absorb part of the error into the mirror and the poses); the displacement is
what the harmonics do to the points themselves.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from toolkit.calibration.correspondences import GroundTruth, match
from toolkit.calibration.parameters import MirrorParams
from toolkit.geometry.se3 import transform_points


def _residual_rms(gt: GroundTruth, W: np.ndarray, radius_m: float, max_variation: float | None) -> tuple[float, int]:
    """RMS of the point-to-plane residuals (point-to-point when `max_variation` is None)."""
    m = match(gt, W, radius_m, max_variation)
    if not len(m):
        return math.nan, 0
    r = m.distance if m.normal is None else np.einsum("ij,ij->i", W[m.query] - gt.points[m.target], m.normal)
    return float(np.sqrt(np.mean(r * r))), len(m)


def harmonics_effect(gt: GroundTruth, observations: Sequence, params: MirrorParams, poses: Sequence[np.ndarray],
                     model: str, radius_m: float, max_variation: float | None) -> dict | None:
    """{rms_with_m, rms_without_m, n_with, n_without, moved_rms_m, moved_max_m} over all
    calibration stations (`observations[i]` seen from `poses[i]`); None without harmonics."""
    if params.n_harmonics == 0:
        return None
    bare = MirrorParams(params.plane, params.axis, np.zeros_like(params.harmonics))
    with_h, without_h = [], []
    for obs, pose in zip(observations, poses, strict=True):
        a = transform_points(pose, params.project(obs.raw, obs.theta, model))
        b = transform_points(pose, bare.project(obs.raw, obs.theta, model))
        ok = np.all(np.isfinite(a), axis=1) & np.all(np.isfinite(b), axis=1)
        with_h.append(a[ok])
        without_h.append(b[ok])
    A, B = np.concatenate(with_h), np.concatenate(without_h)
    rms_a, n_a = _residual_rms(gt, A, radius_m, max_variation)
    rms_b, n_b = _residual_rms(gt, B, radius_m, max_variation)
    moved = np.linalg.norm(A - B, axis=1)
    out = {"rms_with_m": rms_a, "rms_without_m": rms_b, "n_with": n_a, "n_without": n_b,
           "moved_rms_m": float(np.sqrt(np.mean(moved**2))) if len(moved) else math.nan,
           "moved_max_m": float(moved.max()) if len(moved) else math.nan}
    return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in out.items()}  # JSON: no NaN
