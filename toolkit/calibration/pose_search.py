"""Initial station poses when only a rough one, or none, is known (issue 17; step 0 of eq. 13).

A station's swept cloud, projected with the nominal (or given) mirror, is registered against
the ground truth from many pose hypotheses, each refined by a point-to-plane ICP over a
shrinking radius, and scored by its inlier share (points within the last radius):

* rough pose (position to a metre or two, heading to any angle, tilt from the mount):
  hypotheses are the given pose turned about the vertical every `heading_step_deg`;
* no pose: Open3D FPFH features + RANSAC (`registration_ransac_based_on_feature_matching`)
  from several seeds, each result also turned by the heading grid's quarter turns.

Station heading and mirror azimuth trade off about the vertical only for the central ray: the
beam at encoder angle θ points where the normal's azimuth plus θ plus the station heading say,
but the rest of the rosette is reflected by a mirror turned the wrong way, with its measured
ranges, so a wrong azimuth misplaces points by decimetres at 20 m (measured: at the true pose,
azimuth 15° off keeps ~75 % of the points within 0.3 m, 45° off ~40 %). Neither can be searched
alone when the heading is rough, so the search is joint: every azimuth of a grid × every heading
turn of every station, the azimuth scored by all stations together.

The ICP of all hypotheses of a station runs as one batch (one KD-tree query of every
hypothesis' points per iteration, batched 6×6 solves): no library registers many initial
guesses against one SciPy tree at once, and per-hypothesis Open3D ICP rebuilds its target
tree on every call.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from toolkit.calibration.correspondences import KD_WORKERS, GroundTruth
from toolkit.geometry.se3 import exp_so3
from toolkit.geometry.tait_bryan import pose_from_tait_bryan, tait_bryan_from_pose

log = logging.getLogger(__name__)

COARSE_POINTS = 150  # points per hypothesis in the coarse stage
FINE_POINTS = 800  # ... in the fine stage


@dataclass
class PoseSearch:
    """The search of one station's pose: hypotheses tried, their scores, the choice and margin."""

    station: str
    method: str  # "heading" (about a rough pose) or "global" (FPFH + RANSAC)
    initial: np.ndarray  # (H,6) Tait-Bryan of each hypothesis before ICP
    final: np.ndarray  # (H,6) after ICP
    scores: np.ndarray  # (H,) inlier share within the last search radius
    best: int
    margin: float  # best score − best score of a hypothesis that ended elsewhere
    pose: np.ndarray = field(repr=False)  # (4,4) the chosen pose
    seconds: float = 0.0
    refined_score: float | None = None  # inlier share after the fine ICP of the joint search
    global_search: dict | None = None  # the FPFH + RANSAC search that gave the rough pose, if any

    def as_dict(self) -> dict:
        return {"method": self.method, "hypotheses": int(len(self.scores)), "best": int(self.best),
                "best_score": float(self.scores[self.best]), "margin": float(self.margin),
                "initial_tait_bryan": self.initial.tolist(), "final_tait_bryan": self.final.tolist(),
                "scores": self.scores.tolist(), "seconds": float(self.seconds),
                "refined_score": None if self.refined_score is None else float(self.refined_score),
                "global_search": self.global_search}


def batch_icp(gt: GroundTruth, points: np.ndarray, poses: np.ndarray, radii: list[float],
              iterations: int = 8, max_variation: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
    """Point-to-plane ICP of the Livox-frame `points` (M,3), or one set per hypothesis (H,M,3),
    from every pose of `poses` (H,4,4).

    Cauchy-weighted residuals against the ground-truth tangent planes, left se(3) steps
    (translation first), radii coarse to fine. Returns the refined poses (H,4,4) and the share
    of points within the last radius of their partner for each hypothesis (H,).
    """
    T = np.array(poses, dtype=float).reshape(-1, 4, 4)
    Q = np.asarray(points, dtype=float)
    H, M = len(T), Q.shape[-2]
    sub = "hmj" if Q.ndim == 3 else "mj"
    for radius in radii:
        for _ in range(iterations):
            W = np.einsum(f"hij,{sub}->hmi", T[:, :3, :3], Q) + T[:, None, :3, 3]
            d, j = gt.tree.query(W.reshape(-1, 3), k=1, distance_upper_bound=radius,
                                 workers=KD_WORKERS if H * M > 20000 else 1)
            ok = np.isfinite(d)
            nrm = np.zeros((H * M, 3))
            w = np.zeros(H * M)
            if ok.any():
                n_ok, var = gt.normals(j[ok])
                nrm[ok] = n_ok
                w[ok] = np.where(var <= max_variation, 1.0, 0.0)
            nrm, w, Wf = nrm.reshape(H, M, 3), w.reshape(H, M), W.reshape(H, M, 3)
            tgt = np.zeros((H * M, 3))
            tgt[ok] = gt.points[j[ok]]
            r = np.einsum("hmi,hmi->hm", Wf - tgt.reshape(H, M, 3), nrm)
            scale = 0.3 * radius
            w = w / (1.0 + (r / scale) ** 2)
            J = np.concatenate([nrm, np.cross(Wf, nrm)], axis=2)  # d r / d(v, w)
            A = np.einsum("hmi,hm,hmj->hij", J, w, J) + 1e-6 * np.eye(6)
            b = np.einsum("hmi,hm,hm->hi", J, w, r)
            xi = -np.linalg.solve(A, b[..., None])[..., 0]
            R = exp_so3(xi[:, 3:])
            T[:, :3, :3] = R @ T[:, :3, :3]
            T[:, :3, 3] = np.einsum("hij,hj->hi", R, T[:, :3, 3]) + xi[:, :3]
            if float(np.max(np.abs(xi))) < 1e-4:
                break
    W = np.einsum(f"hij,{sub}->hmi", T[:, :3, :3], Q) + T[:, None, :3, 3]
    d, _ = gt.tree.query(W.reshape(-1, 3), k=1, distance_upper_bound=radii[-1], workers=KD_WORKERS)
    share = np.isfinite(d).reshape(H, M).mean(axis=1)
    return T, share


def heading_hypotheses(pose: np.ndarray, step_deg: float, range_deg: float) -> np.ndarray:
    """The pose turned about the world vertical through its origin, every `step_deg` within
    ± `range_deg` (the full circle for 180°): (H,4,4), the given pose first."""
    step = np.radians(step_deg)
    half = np.radians(range_deg)
    if half >= np.pi - 1e-9:
        turns = np.arange(0.0, 2 * np.pi - 1e-9, step)
    else:
        k = int(np.floor(half / step))
        turns = np.arange(-k, k + 1) * step
        turns = turns[np.argsort(np.abs(turns), kind="stable")]
    out = np.repeat(np.asarray(pose, dtype=float)[None], len(turns), axis=0)
    c, s = np.cos(turns), np.sin(turns)
    Rz = np.zeros((len(turns), 3, 3))
    Rz[:, 0, 0], Rz[:, 0, 1], Rz[:, 1, 0], Rz[:, 1, 1], Rz[:, 2, 2] = c, -s, s, c, 1.0
    out[:, :3, :3] = Rz @ out[:, :3, :3]
    return out


def _fpfh(xyz: np.ndarray, voxel_m: float):
    import open3d as o3d

    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.ascontiguousarray(xyz, dtype=float)))
    pc = pc.voxel_down_sample(voxel_m)
    pc.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=2.5 * voxel_m, max_nn=30))
    feat = o3d.pipelines.registration.compute_fpfh_feature(
        pc, o3d.geometry.KDTreeSearchParamHybrid(radius=5.0 * voxel_m, max_nn=100))
    return pc, feat


@dataclass
class FeatureTarget:
    """The ground truth thinned to `voxel_m` with its FPFH features (computed once)."""

    voxel_m: float
    cloud: object
    features: object

    @classmethod
    def build(cls, points: np.ndarray, voxel_m: float) -> FeatureTarget:
        return cls(voxel_m, *_fpfh(points, voxel_m))

    def register(self, livox_points: np.ndarray, seed: int = 0, iterations: int = 20000) -> np.ndarray:
        """Open3D FPFH + RANSAC of a Livox-frame cloud against the ground truth: a (4,4) pose."""
        import open3d as o3d

        reg = o3d.pipelines.registration
        src, f_src = _fpfh(livox_points, self.voxel_m)
        o3d.utility.random.seed(int(seed))
        dist = 1.5 * self.voxel_m
        res = reg.registration_ransac_based_on_feature_matching(
            src, self.cloud, f_src, self.features, False, dist, reg.TransformationEstimationPointToPoint(False), 3,
            [reg.CorrespondenceCheckerBasedOnEdgeLength(0.9), reg.CorrespondenceCheckerBasedOnDistance(dist)],
            reg.RANSACConvergenceCriteria(iterations, 0.999))
        return np.asarray(res.transformation).copy()


def merge_searches(a: PoseSearch, b: PoseSearch) -> PoseSearch:
    """One search holding the hypotheses of both (same station and method)."""
    T = np.array([pose_from_tait_bryan(v) for v in np.concatenate([a.final, b.final])])
    T0 = np.array([pose_from_tait_bryan(v) for v in np.concatenate([a.initial, b.initial])])
    return choose(a.station, a.method, T0, T, np.concatenate([a.scores, b.scores]), a.seconds + b.seconds)


def distinct_best(final: np.ndarray, scores: np.ndarray, k: int, same_m: float = 0.5,
                  same_deg: float = 10.0) -> list[int]:
    """Indices of up to `k` best-scoring hypotheses that ended at different poses."""
    picked: list[int] = []
    for i in np.argsort(-scores):
        if len(picked) == k:
            break
        dt = [np.linalg.norm(final[i, :3, 3] - final[j, :3, 3]) for j in picked]
        da = [np.degrees(np.arccos(np.clip((np.trace(final[i, :3, :3].T @ final[j, :3, :3]) - 1) / 2, -1, 1)))
              for j in picked]
        if all(not (t < same_m and a < same_deg) for t, a in zip(dt, da, strict=True)):
            picked.append(int(i))
    return picked


def choose(station: str, method: str, initial: np.ndarray, final: np.ndarray, scores: np.ndarray,
           seconds: float = 0.0, same_m: float = 0.3, same_deg: float = 5.0) -> PoseSearch:
    """The best-scoring hypothesis and its margin over the best one that converged elsewhere."""
    best = int(np.argmax(scores))
    dt = np.linalg.norm(final[:, :3, 3] - final[best, :3, 3], axis=1)
    dR = np.einsum("hji,jk->hik", final[:, :3, :3], final[best, :3, :3])
    da = np.degrees(np.arccos(np.clip((np.trace(dR, axis1=1, axis2=2) - 1.0) / 2.0, -1.0, 1.0)))
    other = ~((dt < same_m) & (da < same_deg))
    margin = float(scores[best] - scores[other].max()) if other.any() else float(scores[best])
    tb = np.array([tait_bryan_from_pose(T) for T in initial])
    tf = np.array([tait_bryan_from_pose(T) for T in final])
    return PoseSearch(station, method, tb, tf, np.asarray(scores, dtype=float), best, margin,
                      final[best].copy(), seconds)


@dataclass
class StationSample:
    """A few raw rows of one station (range-filtered, shuffled) and its rough pose (or None)."""

    name: str
    raw: np.ndarray
    theta: np.ndarray
    pose: np.ndarray | None
    alternatives: list[np.ndarray] = field(default_factory=list)  # other rough poses to try (global search)


@dataclass
class InitialSearch:
    """The joint heading × azimuth search over all stations (issue 17): what was tried, scores,
    the chosen azimuth and poses, and the margin between the best and the runner-up."""

    azimuth_rad: float | None  # None: the mirror was held fixed (validation, given mirror)
    poses: dict[str, np.ndarray]
    stations: dict[str, PoseSearch]
    azimuths_deg: np.ndarray  # coarse grid tried
    azimuth_scores: np.ndarray  # mean over stations of the best inlier share at each azimuth
    score: float
    margin: float  # best joint score − runner-up (an azimuth at least two grid steps away)
    hypotheses: int
    seconds: float = 0.0
    floor: dict | None = None  # the floor-thinness azimuth search, when it ran (upright_search)

    def as_dict(self) -> dict:
        return {"azimuth_deg": None if self.azimuth_rad is None else float(np.degrees(self.azimuth_rad)),
                "floor": self.floor,
                "score": float(self.score), "margin": float(self.margin), "hypotheses": int(self.hypotheses),
                "azimuths_deg": self.azimuths_deg.tolist(), "azimuth_scores": self.azimuth_scores.tolist(),
                "seconds": float(self.seconds),
                "stations": {k: v.as_dict() for k, v in self.stations.items()}}


def _wrap_deg(a: np.ndarray) -> np.ndarray:
    return (np.asarray(a) + 180.0) % 360.0 - 180.0


def rough_pose_global(gt: GroundTruth, target: FeatureTarget, sample: StationSample, cloud_at: Callable,
                      azimuths_rad: list[float | None], radii: list[float], seed: int = 0,
                      trials: int = 1) -> tuple[PoseSearch, float | None]:
    """No pose: FPFH + RANSAC (`trials` seeds) of the station's cloud projected at each candidate
    azimuth, each result refined by ICP (on that azimuth's cloud) and scored by its inlier share.
    Returns the search and the azimuth of the best hypothesis (a rough pose for the joint search)."""
    t0 = time.perf_counter()
    hyps, clouds, az_of = [], [], []
    for k, a in enumerate(azimuths_rad):
        full = cloud_at(a, sample.raw, sample.theta)
        fine = cloud_at(a, sample.raw[:FINE_POINTS], sample.theta[:FINE_POINTS])
        for j in range(trials):
            hyps.append(target.register(full, seed + 1000 * j + k))
            clouds.append(fine)
            az_of.append(a)
    H = np.stack(hyps)
    T, sh = batch_icp(gt, np.stack(clouds), H, radii, iterations=5)
    search = choose(sample.name, "global", H, T, sh, time.perf_counter() - t0)
    return search, az_of[search.best]


def joint_search(gt: GroundTruth, samples: list[StationSample], cloud_at: Callable,
                 azimuths_deg: np.ndarray | None, heading_step_deg: float, heading_range_deg: float,
                 radii: list[float], refine_steps_deg: tuple[float, ...] = (10.0, 5.0, 2.0)) -> InitialSearch:
    """Heading × azimuth hypotheses for all stations together (each station has a rough pose).

    `cloud_at(azimuth_rad | None, raw, theta)` projects raw rows into the Livox frame with the
    mirror at that azimuth (None: the fixed mirror). Coarse: every azimuth × every heading turn,
    ICP on a few points over `radii[:-1]`; the joint score of an azimuth is the mean over
    stations of their best inlier share. Fine: the three best azimuths, their two best headings
    per station, ICP on more points to `radii[-1]`, then the azimuth refined by ± each of
    `refine_steps_deg` (10°, 5°, 2°).
    """
    t0 = time.perf_counter()
    fixed = azimuths_deg is None
    grid = np.array([np.nan]) if fixed else np.asarray(azimuths_deg, dtype=float)
    coarse_r, fine_r = radii[:-1] or radii, radii[-2:]
    n_hyp = 0
    coarse: dict[tuple[int, int], tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
    table = np.zeros((len(grid), len(samples)))
    for s, st in enumerate(samples):
        H = np.concatenate([heading_hypotheses(P, heading_step_deg, heading_range_deg)
                            for P in [st.pose, *st.alternatives]])
        Q = np.stack([cloud_at(None if fixed else np.radians(a), st.raw[:COARSE_POINTS], st.theta[:COARSE_POINTS])
                      for a in grid])  # (A,M,3): one cloud per azimuth
        T, sh = batch_icp(gt, np.repeat(Q, len(H), axis=0), np.tile(H, (len(grid), 1, 1)), coarse_r, iterations=5)
        T, sh = T.reshape(len(grid), len(H), 4, 4), sh.reshape(len(grid), len(H))
        for i in range(len(grid)):
            coarse[(i, s)] = (H, T[i], sh[i])
        table[:, s] = sh.max(axis=1)
        n_hyp += sh.size
    joint = table.mean(axis=1)
    log.debug("initial search: coarse stage %.2f s", time.perf_counter() - t0)

    def fine(az: float | None, starts: list[np.ndarray]) -> tuple[float, list[np.ndarray], list[float]]:
        poses, shares = [], []
        for st, T0 in zip(samples, starts, strict=True):
            Q = cloud_at(az, st.raw[:FINE_POINTS], st.theta[:FINE_POINTS])
            T, sh = batch_icp(gt, Q, T0, fine_r, iterations=5)
            k = int(np.argmax(sh))
            poses.append(T[k]), shares.append(float(sh[k]))
        return float(np.mean(shares)), poses, shares

    order = np.argsort(-joint)[: min(3, len(grid))]
    best = None
    for i in order:
        az = None if fixed else np.radians(grid[i])
        starts = [coarse[(i, s)][1][np.argsort(-coarse[(i, s)][2])[:2]] for s in range(len(samples))]
        sc, poses, shares = fine(az, starts)
        if best is None or sc > best[0]:
            best = (sc, az, poses, shares, i)
    sc, az, poses, shares, bi = best
    if not fixed:  # refine the azimuth about the best coarse one, poses carried along
        for step in refine_steps_deg:
            for cand in (az - np.radians(step), az + np.radians(step)):
                c_sc, c_poses, c_shares = fine(cand, [T[None] for T in poses])
                if c_sc > sc:
                    sc, az, poses, shares = c_sc, cand, c_poses, c_shares
    stations = {}
    for s, st in enumerate(samples):
        H, T, sh = coarse[(bi, s)]
        stations[st.name] = choose(st.name, "heading", H, T, sh)
        stations[st.name].pose = poses[s]
        stations[st.name].refined_score = shares[s]
    if fixed:  # no azimuth unknown: the margin is the stations' heading margin
        margin = min(v.margin for v in stations.values())
    else:
        far = np.abs(_wrap_deg(grid - grid[bi])) > 1.5 * (grid[1] - grid[0]) if len(grid) > 1 else np.zeros(1, bool)
        margin = float(joint[bi] - joint[far].max()) if far.any() else float(joint[bi])
    out = InitialSearch(None if fixed else float(np.mod(az, 2 * np.pi)), {st.name: P for st, P in zip(samples, poses, strict=True)},
                        stations, np.asarray(grid if not fixed else []), np.asarray(joint if not fixed else []),
                        float(sc), margin, n_hyp, time.perf_counter() - t0)
    log.info("initial search: %d hypotheses, score %.3f, margin %.3f, azimuth %s, %.2f s", n_hyp, sc, margin,
             "fixed" if fixed else f"{np.degrees(out.azimuth_rad):.1f}°", out.seconds)
    return out
