"""The mapping algorithm of paper §5: submaps → NDT candidates → factor graph → map.

1. Submaps (toolkit.mapping.submaps) aggregated over a travelled distance, unwarped with the
   trajectory source, each a node with the trajectory pose at its start as initial guess.
2. NDT between consecutive submaps; a first solve of the graph. The roll/pitch priors are the
   AHRS (or better the accelerometer, `accelerometer_gravity`) averaged over each node's span:
   the map's absolute tilt is only as good as their mean. Optionally (`refine_passes`) the
   submaps are unwarped again with the solution (`redeskew`) and matched a second time.
3. Loop-closure candidates: nodes within `loop_radius_m` of each other (on the first solution)
   that are at least `loop_min_separation_m` apart along the path; NDT from the current estimate.
4. Final Levenberg–Marquardt solve; the dense trajectory is the input trajectory corrected by
   the node corrections (SLERP-interpolated between nodes); submaps move rigidly with their node.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from collections.abc import Callable, Iterator

import numpy as np
from scipy.spatial.transform import Rotation

from toolkit.geometry.trajectory import BLOCK, Trajectory
from toolkit.mapping.gicp import GicpOptions, match_gicp
from toolkit.mapping.graph import GraphOptions, GraphResult, optimize_graph
from toolkit.mapping.ndt import NdtMatch, NdtOptions, match_ndt
from toolkit.mapping.submaps import StoredSubmap, Submap

log = logging.getLogger(__name__)
#: One INFO line per finished phase of a mapping run (frames, submaps, NDT pairs, graph, map write)
#: with its counts and seconds; the CLI shows them on stderr when that is not a terminal (there
#: it shows progress bars instead).
PROGRESS_LOG = logging.getLogger("mirrorlidar.progress")


def phase_progress(progress: Callable | None = None) -> Callable:
    """A progress callable (``progress(iterable, total=, desc=, unit=)``, e.g. tqdm bars, or None)
    that also logs one `PROGRESS_LOG` line when a phase's loop ends: ``desc: N units in S s``.

    The stages wrap the caller's progress once at their entry, so every loop of a run (KISS-ICP
    or odometry frames, unwarp chunks, NDT/GICP pairs, map write) reports itself the same way."""

    def wrapped(iterable, total: int | None = None, desc: str = "", unit: str = "it"):
        inner = progress(iterable, total=total, desc=desc, unit=unit) if progress else iterable
        return _logged(inner, desc, unit)

    return wrapped


def _logged(iterable, desc: str, unit: str) -> Iterator:
    t0, n = time.perf_counter(), 0
    for item in iterable:
        n += 1
        yield item
    PROGRESS_LOG.info("%s: %d %s%s in %.1f s", desc, n, unit, "" if n == 1 else "s", time.perf_counter() - t0)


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
    refine_passes: int = 0
    ahrs_window: bool = True
    ahrs_correlation_s: float = 2.0
    accel_sigma_floor_deg: float = 0.02
    matcher: str = "ndt"  # or "gicp" (toolkit.mapping.gicp), the finer matcher for single scans
    gicp: GicpOptions = GicpOptions()

    def __post_init__(self) -> None:
        if not (np.isfinite(self.submap_distance_m) and self.submap_distance_m > 0):
            raise ValueError(f"mapping.submap_distance_m: must be a positive number, got {self.submap_distance_m}")
        if self.matcher not in ("ndt", "gicp"):
            raise ValueError(f"mapping.matcher: ndt or gicp, got {self.matcher!r}")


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
    out: list[NdtMatch] = []
    it = progress(pairs, total=len(pairs), desc=f"{options.matcher.upper()} {kind}", unit="pair") if progress else pairs
    for i, j in it:
        init = np.linalg.inv(estimate[i]) @ estimate[j]
        if options.matcher == "gicp":
            g = options.gicp.downsample_m
            out.append(match_gicp(submaps[i].cloud(g), submaps[j].cloud(g), init, options.gicp, i=i, j=j, kind=kind))
            continue
        out.append(match_ndt(submaps[i].cloud(options.ndt.target_downsample_m),
                             submaps[j].cloud(options.ndt.source_downsample_m), init, options.ndt, i=i, j=j, kind=kind))
    return out


def _solve(what: str, initial: np.ndarray, odom: np.ndarray, matches: list[NdtMatch], gravity, options: MappingOptions,
           g_sigma) -> GraphResult:
    """One factor-graph solve, with its progress line."""
    t0 = time.perf_counter()
    res = optimize_graph(initial, odom, matches, gravity, options.graph, g_sigma)
    PROGRESS_LOG.info("graph (%s): %d nodes, %d factors (%d NDT/GICP accepted of %d), %d iterations, "
                      "error %.4g -> %.4g in %.1f s", what, len(initial), sum(res.factors.values()),
                      sum(m.accepted for m in matches), len(matches), res.iterations, res.initial_error,
                      res.final_error, time.perf_counter() - t0)
    return res


def redeskew(submaps: list[Submap], initial_poses: np.ndarray, poses: np.ndarray) -> list[Submap]:
    """The submaps unwarped again with a graph solution, each in the frame of its new pose.

    A submap unwarped with the input trajectory is warped by that trajectory's error inside its
    own time span (EKF drift of ~0.5 cm in height and ~0.03° in tilt over a 1.5 m submap on the
    simulated NPP run), which biases every NDT factor it takes part in by as much. Moving each
    point by the node correction interpolated at its own time (as `map_points` does) and
    expressing it in the optimised node frame removes most of that distortion, so a second NDT
    pass measures the relative poses between (nearly) rigid submaps (§5: unwarping with the
    best available trajectory before matching).
    """
    corr = Trajectory(np.array([s.t0 for s in submaps]),
                      np.einsum("nij,njk->nik", poses, np.linalg.inv(initial_poses)))
    out = []
    for s in submaps:
        T0, X = initial_poses[s.id], poses[s.id]
        world0 = s.points.astype(np.float64) @ T0[:3, :3].T + T0[:3, 3]
        rot, trans = corr.rotation_translation_at(s.times)
        world = rot.apply(world0) + trans
        local = (world - X[:3, 3]) @ X[:3, :3]
        if isinstance(s, StoredSubmap):  # stays on disk, beside the submaps it came from
            folder = s.folder / "redeskew"
            folder.mkdir(exist_ok=True)
            out.append(StoredSubmap.save(folder, s.id, s.t0, X.copy(), local, s.times, s.intensity))
            continue
        out.append(Submap(s.id, s.t0, X.copy(), local.astype(np.float32), s.times, s.intensity))
    return out


def gravity_in_body(attitude: Trajectory, t: np.ndarray) -> np.ndarray:
    """The AHRS 'up' direction (N,3) in the body frame at times t (roll and pitch only matter)."""
    rot, _ = attitude.rotation_translation_at(t)
    return rot.inv().apply(np.tile([0.0, 0.0, 1.0], (len(t), 1)))


#: IMU/attitude samples per block of the per-node gravity averages: their temporaries (SLERP
#: weights, rotations, second differences) are ~400 B per sample, which for a 1 h run at 100 Hz
#: at once took 143 MiB of RSS late in the run; in blocks 21 MiB (issue 16: memory flat in the
#: run's length).
GRAVITY_BLOCK = BLOCK


def _node_blocks(k: np.ndarray, size: int) -> Iterator[slice]:
    """Slices of about `size` samples of the node indices `k` (non-decreasing for time-ordered
    samples), cut where the node changes: each node's sums are then taken in one `bincount`,
    added in the same order as over the whole array (the same bits as one pass)."""
    a, n = 0, len(k)
    while a < n:
        b = a + size
        if b < n:
            cut = a + int(np.searchsorted(k[a:], k[b], side="left"))
            if cut <= a:  # a node longer than a block: up to its end
                cut = a + int(np.searchsorted(k[a:], k[b], side="right"))
            b = cut if a < cut <= n else b  # unordered samples: any cut is right, only slower to match bits
        yield slice(a, min(b, n))
        a = min(b, n)


def _window_average(ts: np.ndarray, up_at: Callable[[np.ndarray], np.ndarray], trajectory: Trajectory,
                    node_t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per node: mean unit 'up' of the samples at times `ts` in its span, rotated into the node's
    body frame with the trajectory; sample count, span (s), angular scatter (rad).

    `up_at(rows)` gives the samples' 'up' vectors (body frame, any length) at the indices `rows`
    of `ts`: they are computed `GRAVITY_BLOCK` samples at a time, so only the node-frame vectors
    (24 B per sample) are held for the scatter, not a whole run of temporaries."""
    ends = np.r_[node_t[1:], float(trajectory.t[-1])]
    n = len(node_t)
    k_all = np.searchsorted(node_t, ts, side="right") - 1
    rows = np.flatnonzero((k_all >= 0) & (ts < ends[np.clip(k_all, 0, n - 1)]) & (ts <= trajectory.t[-1]))
    k = k_all[rows]
    del k_all
    r_n, _ = trajectory.rotation_translation_at(node_t)
    count = np.bincount(k, minlength=n)
    sums = np.zeros((n, 3))
    blocks = []
    for s in _node_blocks(k, GRAVITY_BLOCK):
        g_s = up_at(rows[s])
        g_s = g_s / np.linalg.norm(g_s, axis=1, keepdims=True)
        r_s, _ = trajectory.rotation_translation_at(ts[rows[s]])
        g_n = (r_n[k[s]].inv() * r_s).apply(g_s)
        for c in range(3):
            sums[:, c] += np.bincount(k[s], weights=g_n[:, c], minlength=n)
        blocks.append((s, g_n))
    mean = np.zeros((n, 3))
    have = count > 0
    mean[have] = sums[have] / np.linalg.norm(sums[have], axis=1, keepdims=True)
    dev_sum = np.zeros(n)
    for s, g_n in blocks:
        dev_sum += np.bincount(k[s], weights=np.linalg.norm(g_n - mean[k[s]], axis=1) ** 2, minlength=n)
    scatter = np.sqrt(dev_sum / np.maximum(count, 1) / 2.0)  # per axis
    return mean, count, np.where(have, ends - node_t, 0.0), scatter


def _body_up(rotations: Trajectory, rows: np.ndarray) -> np.ndarray:
    """The world 'up' (0, 0, 1) in the body frames of the poses `rows` of `rotations`."""
    rot = Rotation.from_matrix(rotations.poses[rows, :3, :3])
    return rot.inv().apply(np.tile([0.0, 0.0, 1.0], (len(rows), 1)))


def windowed_gravity(attitude: Trajectory, trajectory: Trajectory, node_t: np.ndarray, sigma_deg: float,
                     correlation_s: float) -> tuple[np.ndarray, np.ndarray]:
    """AHRS 'up' per node averaged over the node's whole time span, with its 1σ (rad) (§5).

    Every attitude sample between a node's start and the next node's start is rotated into the
    node's body frame with the trajectory's relative rotation (accurate over a few seconds) and
    the unit vectors are averaged. An AHRS tilt error correlated over about `correlation_s`
    seconds averages down by √(window / correlation_s). Nodes without samples fall back to the
    sample at their start.
    """
    mean, count, span, _ = _window_average(attitude.t, lambda rows: _body_up(attitude, rows), trajectory, node_t)
    out = gravity_in_body(attitude, node_t)
    out[count > 0] = mean[count > 0]
    return out, np.radians(sigma_deg) / np.sqrt(np.maximum(1.0, span / correlation_s))


def accelerometer_gravity(t_imu: np.ndarray, specific_force: np.ndarray, trajectory: Trajectory,
                          node_t: np.ndarray, sigma_floor_deg: float = 0.02, diff_s: float = 0.25
                          ) -> tuple[np.ndarray, np.ndarray]:
    """'Up' per node from the IMU's accelerometer (specific force f, body frame) with its 1σ (rad).

    f = Rᵀ(a + g·ẑ): the platform's own acceleration a (world) is taken from the trajectory by a
    central second difference over ±`diff_s` and removed, f − Rᵀa is averaged over the node's
    span as in `windowed_gravity`. Its σ is the samples' angular scatter / √n, at least
    `sigma_floor_deg` (accelerometer bias and the motion model are not free of error). The AHRS
    attitude output of the simulated run carries a tilt error correlated over ~1 s (0.5°) whose
    mean over the whole loop is still 0.04° (3 cm at 40 m); the accelerometer's white noise
    averages to < 0.001° over the same samples (measured against truth). The samples are
    processed `GRAVITY_BLOCK` at a time (`_window_average`).
    """
    ts = np.asarray(t_imu, dtype=np.float64)
    ok = (ts >= trajectory.t[0] + diff_s) & (ts <= trajectory.t[-1] - diff_s)
    ts, f = ts[ok], np.asarray(specific_force, dtype=np.float64)[ok]
    if len(ts) == 0:
        raise ValueError("accelerometer: no samples inside the trajectory span")

    def up_at(rows: np.ndarray) -> np.ndarray:
        """f − Rᵀa of the samples `rows`: the body 'up' (times g) the accelerometer measured."""
        tr = ts[rows]
        pos = trajectory.translation_at
        acc_world = (pos(tr + diff_s) - 2.0 * pos(tr) + pos(tr - diff_s)) / diff_s**2
        rot, _ = trajectory.rotation_translation_at(tr)
        return f[rows] - rot.inv().apply(acc_world)

    mean, count, _, scatter = _window_average(ts, up_at, trajectory, node_t)
    have = count > 0
    if not np.all(have):  # nodes without samples: the trajectory's own tilt, loosely
        mean[~have] = gravity_in_body(trajectory, node_t[~have])
    sigma = np.where(have, np.maximum(scatter / np.sqrt(np.maximum(count, 1)), np.radians(sigma_floor_deg)),
                     np.radians(5.0))
    return mean, sigma


def build_map(submaps: list[Submap], attitude: Trajectory | None = None,
              options: MappingOptions = MappingOptions(), progress: Callable | None = None,
              trajectory: Trajectory | None = None,
              accelerometer: tuple[np.ndarray, np.ndarray] | None = None,
              odometry_poses: np.ndarray | None = None) -> MappingResult:
    """Run NDT candidates and the factor graph over `submaps` (§5, Fig. 13).

    `attitude`: the AHRS source of the roll/pitch priors; with the unwarping `trajectory` given,
    each node's prior is the AHRS averaged over the node's span (`windowed_gravity`), otherwise
    the sample at the node's start. `accelerometer` (t, specific force (N,3) in the body frame),
    with `trajectory`, replaces `attitude` as the tilt source (`accelerometer_gravity`).
    `odometry_poses` (N,4,4): the poses whose relative motions are the odometry factors (e.g.
    rough prior poses per scan); by default the submaps' own poses (the initial guess).
    """
    if len(submaps) < 2:
        raise ValueError(f"mapping needs at least 2 submaps, got {len(submaps)}")
    t0 = time.perf_counter()
    node_t = np.array([s.t0 for s in submaps])
    initial = np.stack([s.pose for s in submaps])
    gravity, g_sigma = None, None
    if accelerometer is not None and trajectory is not None and options.ahrs_priors:
        gravity, g_sigma = accelerometer_gravity(accelerometer[0], accelerometer[1], trajectory, node_t,
                                                 options.accel_sigma_floor_deg)
    elif attitude is not None and options.ahrs_priors:
        if trajectory is not None and options.ahrs_window:
            gravity, g_sigma = windowed_gravity(attitude, trajectory, node_t, options.graph.ahrs_sigma_deg,
                                                options.ahrs_correlation_s)
        else:
            gravity = gravity_in_body(attitude, node_t)
    pairs = consecutive_pairs(len(submaps), options.ndt_consecutive_skip)
    matches = _match_pairs(submaps, initial, pairs, "consecutive", options, progress)
    t1 = time.perf_counter()
    odom = initial if odometry_poses is None else np.asarray(odometry_poses, dtype=np.float64)
    first = _solve("first", initial, odom, matches, gravity, options, g_sigma)
    matched = submaps
    for _ in range(options.refine_passes):
        matched = redeskew(submaps, initial, first.poses)
        matches = _match_pairs(matched, first.poses, pairs, "consecutive", options, progress)
        first = _solve("refined", first.poses, odom, matches, gravity, options, g_sigma)
    t2 = time.perf_counter()
    loops = _match_pairs(matched, first.poses, loop_candidates(first.poses, options), "loop", options, progress)
    t3 = time.perf_counter()
    matches = matches + loops
    final = _solve("final", first.poses, odom, matches, gravity, options, g_sigma)
    t4 = time.perf_counter()
    n_acc = sum(m.accepted for m in matches)
    log.info("mapping: %d nodes, %d NDT candidates (%d accepted, %d loop accepted)", len(submaps), len(matches),
             n_acc, sum(m.accepted for m in loops))
    seconds = {"ndt_consecutive": t1 - t0, "graph_first_and_refine": t2 - t1, "ndt_loop": t3 - t2, "graph_final": t4 - t3}
    return MappingResult(node_t, initial, final.poses, matches, final, seconds)


def node_corrections(result: MappingResult) -> Trajectory:
    """Corrections C_k = X_k · T_k⁻¹ (optimised · initial⁻¹) at the node times, as a trajectory."""
    corr = np.einsum("nij,njk->nik", result.poses, np.linalg.inv(result.initial_poses))
    return Trajectory(result.node_t, corr)


#: samples per block of `corrected_trajectory`: its temporaries (SLERP weights, rotations, 4×4
#: corrections) are ~150 bytes per sample, so a 1 h run at 100 Hz done at once peaked at 96.5 MiB
#: (tracemalloc) where the output alone is 43.9 MiB; in blocks, 47.4 MiB
CORRECTION_BLOCK = BLOCK


def corrected_trajectory(trajectory: Trajectory, result: MappingResult) -> Trajectory:
    """The input trajectory moved by the node corrections, SLERP-interpolated in time."""
    corr = node_corrections(result)
    out = np.empty_like(trajectory.poses)
    for a in range(0, len(trajectory.t), CORRECTION_BLOCK):
        b = a + CORRECTION_BLOCK
        np.matmul(corr.interpolate(trajectory.t[a:b]), trajectory.poses[a:b], out=out[a:b])
    return Trajectory(trajectory.t, out)


@dataclasses.dataclass(frozen=True)
class MapChunk:
    """The kept points of one submap in the world frame: what a map writer appends."""

    node: int
    xyz: np.ndarray  # (N,3) float64
    t: np.ndarray  # (N,) float64
    intensity: np.ndarray | None  # (N,) or None when the submap has none


def iter_map_chunks(submaps: list[Submap], result: MappingResult, voxel_m: float = 0.0) -> Iterator[MapChunk]:
    """The map submap by submap (each read once from its store): world points, time, intensity.

    A point unwarped with the initial trajectory is moved by the node correction interpolated
    at its own time (the same correction as `corrected_trajectory`), which amounts to unwarping
    it again with the optimised trajectory. `voxel_m` > 0 keeps one point per voxel per submap.
    Only one submap's points are in memory at a time, so a writer appending the chunks keeps the
    map's memory flat in the run's length (issue 16).
    """
    from toolkit.mapping.submaps import _first_per_voxel

    corr = node_corrections(result)
    for s in submaps:
        pts, tt = s.points, s.times
        inten = None if s.intensity is None else np.asarray(s.intensity)
        if voxel_m > 0:
            keep = _first_per_voxel(pts, voxel_m)
            pts, tt = pts[keep], tt[keep]
            inten = None if inten is None else inten[keep]
        T = result.initial_poses[s.id]
        world0 = pts.astype(np.float64) @ T[:3, :3].T + T[:3, 3]
        rot, trans = corr.rotation_translation_at(tt)
        yield MapChunk(s.id, rot.apply(world0) + trans, np.asarray(tt, dtype=np.float64), inten)


def map_points(submaps: list[Submap], result: MappingResult, voxel_m: float = 0.0
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The whole map in memory: world points (float64), submap id (int32) and time of every kept
    point, `iter_map_chunks` concatenated (for tests and small maps; the map stage streams)."""
    parts = list(iter_map_chunks(submaps, result, voxel_m))
    if not parts:
        return np.empty((0, 3)), np.empty(0, dtype=np.int32), np.empty(0)
    return (np.concatenate([c.xyz for c in parts]),
            np.concatenate([np.full(len(c.t), c.node, dtype=np.int32) for c in parts]),
            np.concatenate([c.t for c in parts]))
