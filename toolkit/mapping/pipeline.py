"""The mapping algorithm of paper §5: submaps → NDT candidates → factor graph → map.

1. Submaps (toolkit.mapping.submaps) aggregated over a travelled distance, unwarped with the
   trajectory source, each a node with the trajectory pose at its start as initial guess.
2. NDT between consecutive submaps; a first solve of the graph.
3. Loop-closure candidates: nodes within `loop_radius_m` of each other (on the first solution)
   that are at least `loop_min_separation_m` apart along the path; NDT from the current estimate.
4. Final Levenberg–Marquardt solve; the dense trajectory is the input trajectory corrected by
   the node corrections (SLERP-interpolated between nodes); submaps move rigidly with their node.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from collections.abc import Callable

import numpy as np

from toolkit.mapping.graph import GraphOptions, GraphResult, optimize_graph
from toolkit.mapping.ndt import NdtMatch, NdtOptions, match_ndt
from toolkit.mapping.submaps import Submap
from toolkit.unwarp.trajectory import Trajectory

log = logging.getLogger(__name__)


@dataclasses.dataclass(frozen=True)
class MappingOptions:
    """Options of the mapping stage (the `map` config's `mapping:` block)."""

    submap_distance_m: float = 1.5
    submap_voxel_m: float = 0.05
    ndt: NdtOptions = NdtOptions()
    graph: GraphOptions = GraphOptions()
    ndt_consecutive_skip: int = 2
    loop_radius_m: float = 5.0
    loop_min_separation_m: float = 15.0
    loop_max_per_node: int = 1
    loop_stride: int = 2
    ahrs_priors: bool = True
    map_voxel_m: float = 0.05


@dataclasses.dataclass
class MappingResult:
    """Nodes, candidates, graph and timings of one mapping run."""

    node_t: np.ndarray
    initial_poses: np.ndarray
    poses: np.ndarray
    matches: list[NdtMatch]
    graph: GraphResult
    seconds: dict

    def graph_json(self) -> dict:
        """graph.json content (DESIGN.md §4): nodes, factors by type, NDT candidates with scores."""
        accepted = [m.summary() for m in self.matches if m.accepted]
        rejected = [m.summary() for m in self.matches if not m.accepted]
        return {
            "nodes": [{"id": k, "t": float(self.node_t[k]),
                       "initial": np.round(self.initial_poses[k], 9).tolist(),
                       "optimized": np.round(self.poses[k], 9).tolist()} for k in range(len(self.node_t))],
            "factors": dict(self.graph.factors),
            "ndt": {"candidates": len(self.matches), "accepted": accepted, "rejected": rejected},
            "optimizer": {"method": "Levenberg-Marquardt (GTSAM)", "initial_error": self.graph.initial_error,
                          "final_error": self.graph.final_error, "iterations": self.graph.iterations},
            "seconds": self.seconds,
        }


def consecutive_pairs(n: int, skip: int = 1) -> list[tuple[int, int]]:
    """(i, i+1), …, (i, i+skip) for every node: the laser-odometry candidates."""
    return [(i, i + s) for s in range(1, skip + 1) for i in range(n - s)]


def loop_candidates(poses: np.ndarray, options: MappingOptions) -> list[tuple[int, int]]:
    """Pairs (i, j), i < j, closer than `loop_radius_m` but `loop_min_separation_m` apart along the
    path; per node j at most `loop_max_per_node` nearest i, every `loop_stride`-th node j."""
    from scipy.spatial import cKDTree

    p = poses[:, :3, 3]
    path = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
    tree = cKDTree(p)
    pairs = []
    last_j = -10**9
    for j in range(len(p)):
        near = [i for i in tree.query_ball_point(p[j], options.loop_radius_m)
                if i < j and path[j] - path[i] >= options.loop_min_separation_m]
        if not near or j - last_j < options.loop_stride:
            continue
        near.sort(key=lambda i: np.linalg.norm(p[i] - p[j]))
        pairs.extend((i, j) for i in near[:options.loop_max_per_node])
        last_j = j
    return pairs


def _match_pairs(submaps: list[Submap], estimate: np.ndarray, pairs, kind: str,
                 options: MappingOptions, progress: Callable | None) -> list[NdtMatch]:
    out = []
    it = progress(pairs, total=len(pairs), desc=f"NDT {kind}", unit="pair") if progress else pairs
    for i, j in it:
        init = np.linalg.inv(estimate[i]) @ estimate[j]
        out.append(match_ndt(submaps[i].cloud(options.ndt.target_downsample_m),
                             submaps[j].cloud(options.ndt.source_downsample_m), init, options.ndt, i=i, j=j, kind=kind))
    return out


def gravity_in_body(attitude: Trajectory, t: np.ndarray) -> np.ndarray:
    """The AHRS 'up' direction (N,3) in the body frame at times t (roll and pitch only matter)."""
    rot, _ = attitude.rotation_translation_at(t)
    return rot.inv().apply(np.tile([0.0, 0.0, 1.0], (len(t), 1)))


def build_map(submaps: list[Submap], attitude: Trajectory | None = None,
              options: MappingOptions = MappingOptions(), progress: Callable | None = None) -> MappingResult:
    """Run NDT candidates and the factor graph over `submaps` (§5, Fig. 13)."""
    if len(submaps) < 2:
        raise ValueError(f"mapping needs at least 2 submaps, got {len(submaps)}")
    t0 = time.perf_counter()
    node_t = np.array([s.t0 for s in submaps])
    initial = np.stack([s.pose for s in submaps])
    gravity = gravity_in_body(attitude, node_t) if (attitude is not None and options.ahrs_priors) else None
    matches = _match_pairs(submaps, initial, consecutive_pairs(len(submaps), options.ndt_consecutive_skip),
                           "consecutive", options, progress)
    t1 = time.perf_counter()
    first = optimize_graph(initial, initial, matches, gravity, options.graph)
    t2 = time.perf_counter()
    loops = _match_pairs(submaps, first.poses, loop_candidates(first.poses, options), "loop", options, progress)
    t3 = time.perf_counter()
    matches = matches + loops
    final = optimize_graph(first.poses, initial, matches, gravity, options.graph)
    t4 = time.perf_counter()
    n_acc = sum(m.accepted for m in matches)
    log.info("mapping: %d nodes, %d NDT candidates (%d accepted, %d loop accepted)", len(submaps), len(matches),
             n_acc, sum(m.accepted for m in loops))
    seconds = {"ndt_consecutive": t1 - t0, "graph_first": t2 - t1, "ndt_loop": t3 - t2, "graph_final": t4 - t3}
    return MappingResult(node_t, initial, final.poses, matches, final, seconds)


def node_corrections(result: MappingResult) -> Trajectory:
    """Corrections C_k = X_k · T_k⁻¹ (optimised · initial⁻¹) at the node times, as a trajectory."""
    corr = np.einsum("nij,njk->nik", result.poses, np.linalg.inv(result.initial_poses))
    return Trajectory(result.node_t, corr)


def corrected_trajectory(trajectory: Trajectory, result: MappingResult) -> Trajectory:
    """The input trajectory moved by the node corrections, SLERP-interpolated in time."""
    c = node_corrections(result).interpolate(trajectory.t)
    return Trajectory(trajectory.t, np.einsum("nij,njk->nik", c, trajectory.poses))


def map_points(submaps: list[Submap], result: MappingResult, voxel_m: float = 0.0
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """World points (float64), submap id (int32) and time of every kept point.

    A point unwarped with the initial trajectory is moved by the node correction interpolated
    at its own time (the same correction as `corrected_trajectory`), which amounts to unwarping
    it again with the optimised trajectory. `voxel_m` > 0 keeps one point per voxel per submap.
    """
    from toolkit.mapping.submaps import _first_per_voxel

    corr = node_corrections(result)
    xyz, ids, ts = [], [], []
    for s in submaps:
        pts, tt = s.points, s.times
        if voxel_m > 0:
            keep = _first_per_voxel(pts, voxel_m)
            pts, tt = pts[keep], tt[keep]
        T = result.initial_poses[s.id]
        world0 = pts.astype(np.float64) @ T[:3, :3].T + T[:3, 3]
        rot, trans = corr.rotation_translation_at(tt)
        xyz.append(rot.apply(world0) + trans)
        ids.append(np.full(len(pts), s.id, dtype=np.int32))
        ts.append(tt)
    return np.concatenate(xyz), np.concatenate(ids), np.concatenate(ts)
