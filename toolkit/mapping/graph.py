"""The factor graph of paper §5 / Fig. 13, solved with GTSAM's Levenberg–Marquardt.

Variables x_k: world←body poses of the submaps (Pose3). Factors:
- a prior on x_0 (the gauge: the first node's position and heading; roll/pitch loose when the
  AHRS priors are in the graph);
- odometry factors f_1…: BetweenFactorPose3 with the relative pose reported by the platform
  (filtered odometry or KISS-ICP), noise growing with the travelled distance;
- AHRS prior factors f_31…: AttitudeFactorPose3 (gravity direction in the body: roll and pitch,
  yaw free);
- observation factors f_11… and loop closures f_20: BetweenFactorPose3 from accepted NDT matches,
  Gaussian with the fit's information, wrapped in a Huber robust model.
"""

from __future__ import annotations

import dataclasses
import logging

import numpy as np

from toolkit.mapping.ndt import NdtMatch

log = logging.getLogger(__name__)


@dataclasses.dataclass(frozen=True)
class GraphOptions:
    """Noise models and solver settings."""

    odom_sigma_m_per_m: float = 0.03
    odom_sigma_m_min: float = 0.01
    odom_sigma_deg_per_m: float = 0.5
    odom_sigma_deg_min: float = 0.1
    ahrs_sigma_deg: float = 0.5
    prior_sigma_m: float = 1e-3
    prior_sigma_yaw_deg: float = 0.01
    prior_sigma_tilt_deg: float = 5.0
    huber_k: float = 1.345
    max_iterations: int = 100


@dataclasses.dataclass
class GraphResult:
    """Optimised node poses and what the graph held."""

    poses: np.ndarray
    factors: dict
    initial_error: float
    final_error: float
    iterations: int


def _pose3(T: np.ndarray):
    import gtsam

    return gtsam.Pose3(gtsam.Rot3(np.asarray(T[:3, :3], dtype=np.float64)), np.asarray(T[:3, 3], dtype=np.float64))


def optimize_graph(initial_poses: np.ndarray, odometry_poses: np.ndarray, matches: list[NdtMatch],
                   gravity_body: np.ndarray | None = None, options: GraphOptions = GraphOptions(),
                   gravity_sigma_rad: np.ndarray | None = None) -> GraphResult:
    """Build and solve the graph.

    `initial_poses` (N,4,4): initial values; `odometry_poses` (N,4,4): the platform's poses at the
    nodes, whose consecutive relative poses are the odometry factors; `gravity_body` (N,3): the
    AHRS "up" direction in each node's body frame (None: no AHRS priors), with per-node 1σ
    `gravity_sigma_rad` (N,) (None: `options.ahrs_sigma_deg` for all); accepted `matches`
    become NDT factors.
    """
    import gtsam

    n = len(initial_poses)
    graph = gtsam.NonlinearFactorGraph()
    values = gtsam.Values()
    for k in range(n):
        values.insert(k, _pose3(initial_poses[k]))
    # gauge: position and heading of the first node; its roll and pitch are left to the AHRS
    tilt = np.radians(options.prior_sigma_tilt_deg if gravity_body is not None else options.prior_sigma_yaw_deg)
    prior = gtsam.noiseModel.Diagonal.Sigmas(np.r_[tilt, tilt, np.radians(options.prior_sigma_yaw_deg),
                                                   np.full(3, options.prior_sigma_m)])
    graph.add(gtsam.PriorFactorPose3(0, _pose3(initial_poses[0]), prior))
    counts = {"prior": 1, "odometry": 0, "ahrs": 0, "ndt_consecutive": 0, "ndt_loop": 0}
    for k in range(n - 1):
        rel = np.linalg.inv(odometry_poses[k]) @ odometry_poses[k + 1]
        dist = float(np.linalg.norm(rel[:3, 3]))
        s_t = max(options.odom_sigma_m_min, options.odom_sigma_m_per_m * dist)
        s_r = np.radians(max(options.odom_sigma_deg_min, options.odom_sigma_deg_per_m * dist))
        noise = gtsam.noiseModel.Diagonal.Sigmas(np.r_[np.full(3, s_r), np.full(3, s_t)])
        graph.add(gtsam.BetweenFactorPose3(k, k + 1, _pose3(rel), noise))
        counts["odometry"] += 1
    if gravity_body is not None:
        sig = (np.full(n, np.radians(options.ahrs_sigma_deg)) if gravity_sigma_rad is None
               else np.asarray(gravity_sigma_rad, dtype=np.float64))
        up = gtsam.Unit3(np.array([0.0, 0.0, 1.0]))
        for k in range(n):
            g = np.asarray(gravity_body[k], dtype=np.float64)
            ahrs_noise = gtsam.noiseModel.Isotropic.Sigma(2, float(sig[k]))
            graph.add(gtsam.AttitudeFactorPose3(k, up, ahrs_noise, gtsam.Unit3(g / np.linalg.norm(g))))
            counts["ahrs"] += 1
    huber = gtsam.noiseModel.mEstimator.Huber.Create(options.huber_k)
    for m in matches:
        if not m.accepted:
            continue
        info = 0.5 * (m.information + m.information.T)
        gauss = gtsam.noiseModel.Gaussian.Information(info)
        graph.add(gtsam.BetweenFactorPose3(m.i, m.j, _pose3(m.transformation),
                                           gtsam.noiseModel.Robust.Create(huber, gauss)))
        counts["ndt_loop" if m.kind == "loop" else "ndt_consecutive"] += 1
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(options.max_iterations)
    optimizer = gtsam.LevenbergMarquardtOptimizer(graph, values, params)
    e0 = float(graph.error(values))
    result = optimizer.optimize()
    e1 = float(graph.error(result))
    poses = np.stack([result.atPose3(k).matrix() for k in range(n)])
    log.info("graph: %d nodes, factors %s, error %.4g -> %.4g in %d iterations", n, counts, e0, e1,
             optimizer.iterations())
    return GraphResult(poses, counts, e0, e1, int(optimizer.iterations()))
