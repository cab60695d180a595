"""The iterative loop of eq. 13 (and of eq. 3 when the calibration is held fixed).

Each outer iteration re-matches the decimated points against the ground truth at the current
radius, linearises, solves the sparse normal equations (GN, or LM with a trial step that must
lower the robust cost on the same correspondences) and updates on the manifold. A radius stage
ends when the step or the relative RMS change falls below the tolerances; then the next, smaller
radius starts. The total number of iterations is capped by `solver.iterations`.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from toolkit.calibration.config import SolverConfig
from toolkit.calibration.correspondences import GroundTruth, NearestCache, match
from toolkit.calibration.linearise import Pairs, StationBlocks, linearise, robust_cost
from toolkit.calibration.parameters import MirrorParams, retract_pose
from toolkit.calibration.result import IterationRecord
from toolkit.calibration.solver import NormalEquations, assemble, solve_step
from toolkit.geometry.se3 import transform_points

log = logging.getLogger(__name__)

MIN_CORRESPONDENCES = 30


class ConvergenceError(RuntimeError):
    """The iteration lost its correspondences: initial poses or mirror too far off."""


@dataclass
class Observations:
    """Decimated raw rows of one station: raw Livox points and encoder angles."""

    raw: np.ndarray
    theta: np.ndarray

    def subset(self, max_rows: int, rng: np.random.Generator) -> Observations:
        """At most `max_rows` of these rows, drawn at random."""
        if len(self.raw) <= max_rows:
            return self
        rows = np.sort(rng.choice(len(self.raw), size=max_rows, replace=False))
        return Observations(self.raw[rows], self.theta[rows])


@dataclass
class OptimiseOutcome:
    """Final state, per-station blocks at the last linearisation and the history."""

    params: MirrorParams
    poses: list[np.ndarray]
    normal_equations: NormalEquations
    blocks: list[StationBlocks]
    history: list[IterationRecord]
    iterations: int
    converged: bool


def make_pairs(gt: GroundTruth, obs: Observations, params: MirrorParams, pose: np.ndarray,
               model: str, radius: float, solver: SolverConfig, cache: NearestCache | None = None) -> Pairs:
    """Project, transform and match one station (steps 2 of eq. 13)."""
    W = transform_points(pose, params.project(obs.raw, obs.theta, model))
    ok = np.all(np.isfinite(W), axis=1)
    plane = solver.residual == "point_to_plane"
    if cache is not None:  # keep the query set fixed; non-finite points are simply never matched
        W = np.where(ok[:, None], W, 1e12)
        finite = np.arange(len(W))
    else:
        finite = np.flatnonzero(ok)
    m = match(gt, W[finite], radius, solver.max_variation if plane else None, cache)
    rows = finite[m.query]
    return Pairs(raw=obs.raw[rows], theta=obs.theta[rows], target=gt.points[m.target], normal=m.normal)


def _apply(params: MirrorParams, poses: list[np.ndarray], ne: NormalEquations,
           delta: np.ndarray) -> tuple[MirrorParams, list[np.ndarray]]:
    d_calib, d_poses = ne.split(delta)
    new_params = params.retract(d_calib) if d_calib is not None else params
    return new_params, [retract_pose(T, xi) for T, xi in zip(poses, d_poses, strict=True)]


def optimise(gt: GroundTruth, observations: list[Observations], params: MirrorParams,
             poses: list[np.ndarray], model: str, solver: SolverConfig, calib_free: bool | np.ndarray = True,
             stage: str = "calibration",
             callback: Callable[[IterationRecord], None] | None = None) -> OptimiseOutcome:
    """Minimise eq. 13 (calib_free) or eq. 3 (poses only) over the radius schedule."""
    poses = [np.asarray(T, dtype=float).copy() for T in poses]
    radii = list(solver.radius_m)
    history: list[IterationRecord] = []
    lam = solver.initial_damping if solver.method == "lm" else 0.0
    it = 0
    converged = False
    ne: NormalEquations | None = None
    blocks: list[StationBlocks] = []
    rng = np.random.default_rng(solver.seed)
    coarse = [o.subset(solver.coarse_points_per_station, rng) for o in observations]
    for k, radius in enumerate(radii):
        last = k == len(radii) - 1
        # coarse radii move the state a long way and need few points; the last one all of them
        stage_obs = observations if last else coarse
        caches = [NearestCache(solver.rematch_tolerance_m)
                  if solver.residual == "point_to_plane" and solver.rematch_tolerance_m > 0 else None
                  for _ in stage_obs]
        remaining = solver.iterations - it
        budget = remaining if last else max(1, math.ceil(remaining / (len(radii) - k)))
        scale = solver.robust_scale * radius
        prev_rms = None
        converged = False
        for _ in range(budget):
            t_it = time.perf_counter()
            pairs = [make_pairs(gt, o, params, T, model, radius, solver, c)
                     for o, T, c in zip(stage_obs, poses, caches, strict=True)]
            blocks = [linearise(p, params, T, model, solver.robust, scale)
                      for p, T in zip(pairs, poses, strict=True)]
            ne = assemble(blocks, calib_free)
            if ne.n < MIN_CORRESPONDENCES:
                raise ConvergenceError(f"{stage}: only {ne.n} correspondences within {radius} m; "
                                   "the initial poses or mirror are too far off")
            rms = math.sqrt(ne.sq / max(ne.n_res, 1))
            accepted = True
            for _trial in range(12):
                delta = solve_step(ne, lam)
                cand_params, cand_poses = _apply(params, poses, ne, delta)
                if solver.method == "gn":
                    break
                new_cost = sum(robust_cost(p, cand_params, T, model, solver.robust, scale)
                               for p, T in zip(pairs, cand_poses, strict=True))
                if new_cost <= ne.cost:
                    lam = max(lam / 3.0, 1e-9)
                    break
                lam = min(lam * 4.0, 1e8)
            else:
                accepted = False
            step = float(np.max(np.abs(delta))) if accepted else 0.0
            if accepted:
                params, poses = cand_params, cand_poses
            it += 1
            rec = IterationRecord(iteration=it, stage=stage, radius_m=float(radius), cost=float(ne.cost),
                                  rms_m=rms, n_correspondences=int(ne.n), step=step, damping=float(lam),
                                  accepted=accepted, seconds=time.perf_counter() - t_it)
            history.append(rec)
            log.debug("%s it %d r=%.2f rms=%.4f n=%d step=%.2e", stage, it, radius, rms, ne.n, step)
            if callback is not None:
                callback(rec)
            rel = abs(prev_rms - rms) / max(rms, 1e-12) if prev_rms is not None else math.inf
            prev_rms = rms
            if not accepted or step < solver.step_tolerance or rel < solver.cost_tolerance:
                converged = True
                break
        if it >= solver.iterations:
            break
    # Final linearisation at the solution for the statistics and the covariance.
    radius = radii[-1]
    scale = solver.robust_scale * radius
    pairs = [make_pairs(gt, o, params, T, model, radius, solver) for o, T in zip(observations, poses, strict=True)]
    blocks = [linearise(p, params, T, model, solver.robust, scale) for p, T in zip(pairs, poses, strict=True)]
    ne = assemble(blocks, calib_free)
    return OptimiseOutcome(params, poses, ne, blocks, history, it, converged)
