"""Scan odometry that judges every registration and recovers from failures (issue 16).

KISS-ICP predicts each frame with a constant velocity and never checks the result: a sensor that
turns 45° between two scans 0.5 s apart is predicted with no rotation, ICP converges to a wrong
minimum and the run silently loses track. Here every frame goes through five steps, each a call
into KISS-ICP's own C++ pieces (voxelisation, voxel-hash local map, adaptive threshold, robust
point-to-point ICP) or Open3D:

1. predict: the last good pose moved by the motion model (constant velocity, or the relative
   motion of the given prior poses);
2. register: KISS-ICP's ICP from the prediction with its adaptive threshold;
3. judge (`judge`): fitness = share of the frame's points within `inlier_m` of the local map,
   and the size of the correction against the motion model; a frame passes when fitness ≥
   `min_fitness` and the correction is within `max_correction_m` / `max_correction_deg`
   (counting only the points that overlap the map was tried for scans 20 m apart, and let
   misaligned frames of the fast-turn loop pass: 4.6 m APE instead of 1 cm). With a rough prior
   the bounds are the prior's (`prior_bounds`: `prior_max_correction_*` growing with the step),
   and fitness ≥ `prior_min_fitness` suffices: agreement with the prior is the second test;
3b. with a prior, on failure: a coarse-to-fine ICP from it (`coarse_to_fine_m`, large distances
   first, again from each smaller first distance while the result slides out of the prior's
   bounds, as along a street whose walls do not fix the position along it);
4. recover (on failure): re-register from the last good pose without the prediction, over
   heading hypotheses (`heading_hypotheses_deg` about the sensor's z axis, each from the last
   position and from the predicted one) with a coarse-to-fine ICP, or, with `grid_radius_m` > 0,
   from the best poses of a correlative heading × translation search around the prediction
   (`toolkit.mapping.correlative`: for stop-and-go steps of several metres that no prediction
   foresees); if none passes, Open3D's global registration (FPFH features + RANSAC) against the
   local map, refined by the same ICP. Results are ranked by fitness times the share of the
   frame's rays that do not see through the map (a slide along a street keeps the fitness, not
   the free space). A recovery is accepted only when it is consistent: it passes the judgement
   (with a prior: within its bounds), and no other hypothesis that converged somewhere else (more
   than `distinct_m` / `distinct_deg` away) scores within `ambiguity_margin` of it;
5. update: the local map takes the frame only when its pose was accepted. A frame that could
   not be recovered keeps the predicted pose, is marked ``failed`` in its health record, is not
   added to the map, and the failure is counted in the summary and logged as a warning.

Without priors, with the grid on, the frames after a lost one are tracked as a segment of their
own and placed back on the map by the same search (`rejoin`). A segment that fits nowhere on the
map after `REJOIN_ATTEMPTS` tries goes on as a new *piece*: its frames are registered to each
other, and the piece sits where its first frame was predicted. That place is a guess the data
could not check (IMM scan 14 overlaps the scans before it by 11 %), so every frame records its
piece, and the summary and a warning say that the pieces' places relative to each other are
unverified.

The hand-written part is only the judgement and the hypothesis search: no library offers a
checked, self-recovering frame-to-map odometry.
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Callable, Iterable

import numpy as np

from toolkit.geometry.trajectory import Trajectory
from toolkit.mapping.correlative import correlative_search, see_through_share, yawed
from toolkit.mapping.ndt import _angle_deg

log = logging.getLogger(__name__)

#: a segment is tried against the map at this many lengths from `rejoin_frames` on; as it drives
#: away from the map its overlap with it only shrinks, and each try is a search out to tens of metres;
#: after the last it goes on as a new piece
REJOIN_ATTEMPTS = 3

#: the health record's `method` values
METHODS = ("first", "tracking", "prior", "coarse", "hypotheses", "grid", "global", "rejoined", "piece", "failed")


@dataclasses.dataclass(frozen=True)
class RecoveryOptions:
    """Options of the checked odometry (the `map` config's `odometry:` block)."""

    voxel_m: float = 0.5
    min_range_m: float = 1.0
    max_range_m: float = 60.0
    max_points_per_voxel: int = 20
    min_points: int = 50  # a frame with fewer (in range, finite, voxelised at 1.5 voxel) is failed: nothing to register
    initial_threshold_m: float = 2.0
    max_iterations: int = 500  # of the fine ICP (KISS-ICP's default; a slide runs them all)
    min_motion_m: float = 0.1
    inlier_m: float = 0.5
    min_fitness: float = 0.6
    max_correction_m: float = 1.0
    max_correction_deg: float = 10.0
    heading_hypotheses_deg: tuple[float, ...] = (0, 15, -15, 30, -30, 45, -45, 60, -60, 90, -90, 135, -135, 180)
    position_hypotheses_m: tuple[float, ...] = (2.0,)  # rings of 8 offsets around the predicted position
    coarse_m: float = 2.0
    coarse_points: int = 800
    coarse_iterations: int = 30
    refine_best: int = 3
    ambiguity_margin: float = 0.05
    distinct_m: float = 1.0
    distinct_deg: float = 5.0
    global_registration: bool = True
    fpfh_radius_m: float = 2.5
    ransac_iterations: int = 200_000
    # rough prior poses (--initial-poses): their error grows with the step between two scans
    prior_max_correction_m: float = 2.5
    prior_max_correction_deg: float = 12.0
    prior_sigma_m_per_m: float = 0.1
    prior_sigma_deg_per_m: float = 0.2
    prior_min_fitness: float = 0.3
    coarse_to_fine_m: tuple[float, ...] = (2.0, 1.0, 0.5)
    # heading x translation grid (0: off): a correlative search around the prediction before ICP
    grid_radius_m: float = 0.0
    grid_step_m: float = 1.0  # horizontal cell of the correlative search (`correlative_search`)
    grid_slab_m: float = 2.0  # its height slabs
    grid_heading_step_deg: float = 2.0
    grid_candidates: int = 10
    # with the grid on and no priors: every frame is searched, the tracked pose competing, not
    # only a lost one (stop-and-go scans metres apart: a tracking that fits can have slid along a
    # street; IMM scan 3 fitted at 0.755 2.9 m off); costs a search per frame
    search_every_frame: bool = False
    free_space_weight: float = 1.0  # weight of the rays that see through the map, in the search and its check
    # free space decides between poses that fit about as well: a result whose fitness is under this
    # share of the best result's is out (IMM scan 44: a pose 37 m off and turned 180° at fitness
    # 0.44 outscored the right one at 0.88, whose rays passed through trees and earlier scans)
    fitness_share_of_best: float = 0.8
    # without priors, with the grid: frames after a lost one are tracked as a segment of their
    # own, placed on the map by the same search once it has this many frames (0: off; tried at
    # `REJOIN_ATTEMPTS` lengths, then it goes on as a new piece)
    rejoin_frames: int = 2
    rejoin_min_fitness: float = 0.5  # a wrong join corrupts the rest of the run: more evidence than a frame

    def __post_init__(self) -> None:
        for name in ("voxel_m", "max_range_m", "inlier_m", "coarse_m", "initial_threshold_m"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"odometry.{name}: must be a positive finite number, got {v}")
        if not 0.0 < self.min_fitness <= 1.0:
            raise ValueError(f"odometry.min_fitness: must be in (0, 1], got {self.min_fitness}")
        if self.max_range_m <= self.min_range_m:
            raise ValueError("odometry.max_range_m must be larger than odometry.min_range_m")
        if not 0.0 < self.prior_min_fitness <= 1.0:
            raise ValueError(f"odometry.prior_min_fitness: must be in (0, 1], got {self.prior_min_fitness}")
        if self.min_points < 1:
            raise ValueError(f"odometry.min_points: must be at least 1, got {self.min_points}")
        if self.max_iterations < 1:
            raise ValueError(f"odometry.max_iterations: must be at least 1, got {self.max_iterations}")
        if self.grid_radius_m < 0 or not (self.grid_step_m > 0 and self.grid_heading_step_deg > 0
                                          and self.grid_slab_m > 0):
            raise ValueError("odometry.grid_radius_m must be >= 0, grid_step_m, grid_slab_m and "
                             "grid_heading_step_deg > 0")
        if self.rejoin_frames < 0 or not 0.0 < self.rejoin_min_fitness <= 1.0:
            raise ValueError("odometry.rejoin_frames must be >= 0 and odometry.rejoin_min_fitness in (0, 1]")
        if self.search_every_frame and self.grid_radius_m == 0:
            raise ValueError("odometry.search_every_frame needs odometry.grid_radius_m > 0 (the search it runs)")
        if not 0.0 <= self.fitness_share_of_best <= 1.0:
            raise ValueError(f"odometry.fitness_share_of_best: must be in [0, 1], got {self.fitness_share_of_best}")
        if not self.free_space_weight >= 0:
            raise ValueError(f"odometry.free_space_weight: must be >= 0, got {self.free_space_weight}")


@dataclasses.dataclass(frozen=True)
class FrameHealth:
    """How one frame was registered."""

    index: int
    t: float
    method: str
    fitness: float
    correction_m: float
    correction_deg: float
    tracking_fitness: float
    recovered: bool
    accepted: bool
    piece: int = 0  # which piece of the run (see the module docstring); 0 unless a segment fitted nowhere

    def as_dict(self) -> dict:
        """JSON-friendly record (health.json)."""
        d = dataclasses.asdict(self)
        for k in ("fitness", "correction_m", "correction_deg", "tracking_fitness"):
            d[k] = round(float(d[k]), 6)
        return d


@dataclasses.dataclass
class OdometryResult:
    """Poses (world←sensor, the first frame's pose is the given initial pose) and frame health."""

    trajectory: Trajectory
    health: list[FrameHealth]

    @property
    def failed(self) -> list[int]:
        """Indices of frames that could not be registered."""
        return [h.index for h in self.health if not h.accepted]

    @property
    def recovered(self) -> list[int]:
        """Indices of frames registered by the recovery search."""
        return [h.index for h in self.health if h.recovered and h.accepted]

    def summary(self) -> str:
        """One line: frames, how many were recovered, how many failed."""
        n = len(self.health)
        by = {m: sum(h.method == m for h in self.health) for m in METHODS}
        text = (f"odometry: {n} frames, {n - len(self.failed)} registered "
                f"({by['tracking'] + by['prior']} tracked, {by['coarse']} coarse-to-fine from the prior, "
                f"{by['hypotheses']} recovered by heading hypotheses, {by['grid']} by the heading x translation grid, "
                f"{by['global']} by global registration, {by['rejoined']} rejoined after a lost frame), "
                f"{len(self.failed)} failed")
        if self.failed:
            text += f" (frames {_ranges(self.failed)})"
        pieces = self.pieces
        if len(pieces) > 1:
            text += (f"; in {len(pieces)} pieces (starting at frames {', '.join(str(p[0]) for p in pieces)}) that fit "
                     f"nowhere on each other: each later one is placed where its first frame was predicted, unverified")
        return text

    @property
    def pieces(self) -> list[list[int]]:
        """The registered frames of each piece, in order (one piece unless a segment fitted nowhere)."""
        ids = sorted({h.piece for h in self.health if h.accepted})
        return [[h.index for h in self.health if h.accepted and h.piece == p] for p in ids]

    def piece_pairs(self) -> list[tuple[int, int]]:
        """Consecutive frames (k, k+1) both registered in one piece: the steps the run measured
        (a failed frame's pose and a piece's place are predictions)."""
        h = self.health
        return [(k, k + 1) for k in range(len(h) - 1)
                if h[k].accepted and h[k + 1].accepted and h[k].piece == h[k + 1].piece]

    def health_json(self) -> dict:
        """health.json content: the summary and one record per frame."""
        return {"summary": self.summary(), "frames": len(self.health), "failed": self.failed,
                "recovered": self.recovered, "pieces": [p[0] for p in self.pieces],
                "per_frame": [h.as_dict() for h in self.health]}


def _ranges(ix: list[int]) -> str:
    out, start, prev = [], None, None
    for i in ix:
        if start is None:
            start = prev = i
        elif i == prev + 1:
            prev = i
        else:
            out.append(f"{start}" if start == prev else f"{start}-{prev}")
            start = prev = i
    if start is not None:
        out.append(f"{start}" if start == prev else f"{start}-{prev}")
    return ", ".join(out)


class CheckedOdometry:
    """Frame-to-map odometry over KISS-ICP's local map, with per-frame judgement and recovery."""

    def __init__(self, options: RecoveryOptions = RecoveryOptions(), initial_pose: np.ndarray | None = None):
        from kiss_icp.mapping import VoxelHashMap
        from kiss_icp.pybind import kiss_icp_pybind
        from kiss_icp.registration import Registration

        self.options = o = options
        self.local_map = VoxelHashMap(voxel_size=o.voxel_m, max_distance=o.max_range_m,
                                      max_points_per_voxel=o.max_points_per_voxel)
        self.registration = Registration(max_num_iterations=o.max_iterations, convergence_criterion=1e-4, max_num_threads=0)
        self.coarse_registration = Registration(max_num_iterations=o.coarse_iterations, convergence_criterion=1e-3,
                                                max_num_threads=0)
        self.threshold = kiss_icp_pybind._AdaptiveThreshold(initial_threshold=o.initial_threshold_m,
                                                            min_motion_th=o.min_motion_m, max_range=o.max_range_m)
        self.last_pose = np.eye(4) if initial_pose is None else np.asarray(initial_pose, dtype=np.float64)
        self.last_delta = np.eye(4)
        self._tree = None
        self._index = 0
        self._pending = np.eye(4)  # motion of failed frames since the last good pose
        self._hinted = False  # `_search_hint` said once

    # ---------------------------------------------------------------- steps
    def preprocess(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Range-crop and voxelise a frame: (map points at voxel/2, ICP source at 1.5·voxel)."""
        from kiss_icp.voxelization import voxel_down_sample

        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        r = np.linalg.norm(p, axis=1)
        p = p[np.isfinite(r) & (r >= self.options.min_range_m) & (r <= self.options.max_range_m)]
        frame = voxel_down_sample(p, self.options.voxel_m * 0.5)
        return frame, voxel_down_sample(frame, self.options.voxel_m * 1.5)

    def align(self, source: np.ndarray, guess: np.ndarray, max_distance: float, kernel: float,
              coarse: bool = False) -> np.ndarray:
        """KISS-ICP's robust ICP of `source` (sensor frame) against the local map from `guess`."""
        reg = self.coarse_registration if coarse else self.registration
        return reg.align_points_to_map(points=source, voxel_map=self.local_map, initial_guess=guess,
                                                     max_correspondance_distance=max_distance, kernel=kernel)

    def fitness(self, source: np.ndarray, pose: np.ndarray) -> float:
        """Share of `source` points (moved by `pose`) within `inlier_m` of the local map."""
        if len(source) == 0:
            return 0.0
        world = source @ pose[:3, :3].T + pose[:3, 3]
        d, _ = self.tree().query(world, distance_upper_bound=self.options.inlier_m, workers=-1)
        return float(np.mean(np.isfinite(d)))

    def tree(self):
        """k-d tree of the local map's points (rebuilt after each map update)."""
        if self._tree is None:
            from scipy.spatial import cKDTree

            self._tree = cKDTree(self.local_map.point_cloud())
        return self._tree

    def checked_score(self, frame: np.ndarray, fitness: float, pose: np.ndarray) -> float:
        """A recovery's score: fitness times the share of the frame's rays that do not see through
        the map (`see_through_share`; a slide along a street keeps the fitness, not the free space)."""
        w = self.options.free_space_weight
        if w == 0:
            return fitness
        see = see_through_share(self.tree(), frame, pose, 0.6 * self.options.inlier_m)
        return fitness * max(0.0, 1.0 - w * see)

    def judge(self, fitness: float, prediction: np.ndarray, pose: np.ndarray,
              bounds: tuple[float, float, float] | None = None) -> tuple[bool, float, float]:
        """(passes, correction m, correction deg) of a registration against its prediction;
        `bounds` (min fitness, max correction m, deg) default to the options' tracking bounds."""
        corr = np.linalg.inv(prediction) @ pose
        cm, cd = float(np.linalg.norm(corr[:3, 3])), _angle_deg(corr)
        o = self.options
        f_min, m_max, d_max = (o.min_fitness, o.max_correction_m, o.max_correction_deg) if bounds is None else bounds
        ok = bool(np.all(np.isfinite(pose)) and fitness >= f_min and cm <= m_max and cd <= d_max)
        return ok, cm, cd

    def prior_bounds(self, motion: np.ndarray) -> tuple[float, float, float]:
        """Judgement bounds of a frame predicted by a rough prior: its error (`prior_max_correction_*`)
        grows with the step (`prior_sigma_*_per_m`), and agreement with it is the second test, so
        a partial overlap (scans far apart) needs only `prior_min_fitness`."""
        o = self.options
        step = float(np.linalg.norm(motion[:3, 3]))
        return (o.prior_min_fitness, o.prior_max_correction_m + o.prior_sigma_m_per_m * step,
                o.prior_max_correction_deg + o.prior_sigma_deg_per_m * step)

    def coarse_to_fine(self, source: np.ndarray, guess: np.ndarray, schedule: tuple[float, ...]) -> np.ndarray:
        """ICP from `guess` over the correspondence distances of `schedule` (on a subsample, a few
        iterations each), then on the whole frame at the last distance."""
        sub = source[:: max(1, len(source) // (4 * self.options.coarse_points))]
        T = guess
        for d in schedule:
            T = self.align(sub, T, d, d / 3.0, coarse=True)
        return self.align(source, T, schedule[-1], schedule[-1] / 3.0)

    def _fine_m(self) -> float:
        """The fine ICP's correspondence distance: three times the adaptive threshold (KISS-ICP's
        own choice), at least three inlier distances."""
        return 3.0 * max(self.threshold._compute_threshold(), self.options.inlier_m)

    def _coarse_subsample(self, source: np.ndarray) -> np.ndarray:
        """About `coarse_points` points of `source`, for the many coarse ICP starts."""
        return source[:: max(1, len(source) // self.options.coarse_points)]

    def search(self, source: np.ndarray, frame: np.ndarray, rays: np.ndarray, center: np.ndarray,
               radius_m: float, max_heading_deg: float = 180.0,
               agrees: Callable[[np.ndarray], bool] = lambda T: True) -> list[tuple[float, float, np.ndarray]]:
        """(score, fitness, pose) results, best first, of the correlative search around `center`
        (`correlative_search` on `frame`), each start refined coarse-to-fine on a subsample of
        `source`, the best `refine_best` on the whole of it; `rays`: the points whose rays from the
        sensor's origin are checked for seeing through the map (`checked_score`); `agrees`: a
        filter on the poses (a prior's bounds)."""
        o = self.options
        fine, sub = self._fine_m(), self._coarse_subsample(source)
        starts = correlative_search(
            self.local_map.point_cloud(), frame, center, radius_m, max_heading_deg, cell_m=o.grid_step_m,
            slab_m=o.grid_slab_m, heading_step_deg=o.grid_heading_step_deg, candidates=o.grid_candidates,
            distinct_m=max(o.distinct_m, 3 * o.grid_step_m),
            distinct_deg=max(o.distinct_deg, 3 * o.grid_heading_step_deg), free_weight=o.free_space_weight)
        coarse = []
        for _, T in starts:
            for d in o.coarse_to_fine_m:
                T = self.align(sub, T, d, d / 3.0, coarse=True)
            f = self.fitness(sub, T)
            coarse.append((self.checked_score(rays, f, T), f, T))
        coarse = _best_first(coarse, agrees)
        results = []
        for _, _, T in coarse[:o.refine_best]:
            T = self.align(source, T, fine, fine / 3.0)
            f = self.fitness(source, T)
            results.append((self.checked_score(rays, f, T), f, T))
        # the runners-up stay in as coarse results: a second basin that scores as well is ambiguity
        return _best_first(results, agrees) + coarse[o.refine_best:]

    def recover(self, source: np.ndarray, frame: np.ndarray, prediction: np.ndarray,
                bounds: tuple[float, float, float] | None = None,
                tracked: tuple[float, np.ndarray] | None = None) -> tuple[str, np.ndarray, float] | None:
        """Re-register without trusting the prediction (heading hypotheses, or the correlative
        heading × translation search when `grid_radius_m` > 0, then global); None if no consistent
        result. With `bounds` (a rough prior's, `prior_bounds`) a result must also agree with the prior.

        Candidates, with the tracking result that was judged failed (`tracked`: fitness, pose; a
        stop-and-go step can fit well and still be beyond the tracking bounds), are ranked by
        `checked_score` (fitness less the rays that see through the map) and must reach the
        fitness bound; the best is taken only when no distinct one scores within
        `ambiguity_margin` of it (`_consistent`). The method reported is the search's, also when
        it confirms the tracked pose: the search is what made the frame acceptable."""
        o = self.options
        f_min = o.min_fitness if bounds is None else bounds[0]

        def agrees(T: np.ndarray) -> bool:
            return bounds is None or self.judge(1.0, prediction, T, bounds)[0]

        def scored(f: float, T: np.ndarray) -> tuple[float, float, np.ndarray]:
            return self.checked_score(frame, f, T), f, T

        fine, sub = self._fine_m(), self._coarse_subsample(source)
        if o.grid_radius_m > 0:
            center, radius, heading = prediction, o.grid_radius_m, 180.0
            if bounds is not None:
                radius, heading = min(o.grid_radius_m, bounds[1]), min(180.0, bounds[2])
            results = self.search(source, frame, frame, center, radius, heading, agrees)
            method = "grid"
        else:
            starts = [self.last_pose]
            ring = [np.zeros(3)] + [r * np.array([np.cos(a), np.sin(a), 0.0]) for r in o.position_hypotheses_m
                                    for a in np.arange(8) * np.pi / 4]
            for off in ring:  # offsets in the last good pose's horizontal plane, around the predicted position
                moved = self.last_pose.copy()
                moved[:3, 3] = prediction[:3, 3] + self.last_pose[:3, :3] @ off
                if np.linalg.norm(moved[:3, 3] - self.last_pose[:3, 3]) > 0.5 * o.inlier_m:
                    starts.append(moved)
            # coarse: every hypothesis on a subsample with a few iterations; fine: the best few only
            coarse = []
            for base in starts:
                for h in o.heading_hypotheses_deg:
                    T = self.align(sub, yawed(base, h), o.coarse_m, o.coarse_m / 3.0, coarse=True)
                    coarse.append((self.fitness(sub, T), T))
            coarse = [r for r in sorted(coarse, key=lambda r: -r[0]) if agrees(r[1])]
            results = []
            for _, T in coarse[:o.refine_best]:
                T = self.align(source, T, o.coarse_m, o.coarse_m / 3.0)
                T = self.align(source, T, fine, fine / 3.0)
                results.append(scored(self.fitness(source, T), T))
            results = _best_first(results, agrees)
            method = "hypotheses"
        if tracked is not None and agrees(tracked[1]):
            results = results + [scored(*tracked)]
        best = self._consistent(results, f_min)
        if best is not None:
            return method, best[1], best[0]
        if o.global_registration:
            T = self._global(frame)
            if T is not None:
                T = self.align(source, T, o.coarse_m, o.coarse_m / 3.0)
                T = self.align(source, T, fine, fine / 3.0)
                f = self.fitness(source, T)
                if f >= f_min and agrees(T):
                    best = self._consistent(_best_first(results + [scored(f, T)], agrees), f_min)
                    if best is not None:
                        return "global", best[1], best[0]
        return None

    def _consistent(self, results: list[tuple[float, float, np.ndarray]], min_fitness: float
                    ) -> tuple[float, np.ndarray] | None:
        """(fitness, pose) of the best-scored of (score, fitness, pose) `results`, if its fitness
        reaches `min_fitness` and `fitness_share_of_best` of the best fitness, and no other such
        result more than `distinct_m` / `distinct_deg` away scores within `ambiguity_margin` of it."""
        o = self.options
        floor = max([min_fitness] + [o.fitness_share_of_best * r[1] for r in results])
        results = sorted((r for r in results if r[1] >= floor), key=lambda r: -r[0])
        if not results:
            return None
        s0, f0, T0 = results[0]
        for s, _, T in results[1:]:
            d = np.linalg.inv(T0) @ T
            if np.linalg.norm(d[:3, 3]) > o.distinct_m or _angle_deg(d) > o.distinct_deg:
                if s > s0 - o.ambiguity_margin:
                    log.info("recovery ambiguous: score %.3f vs %.3f elsewhere", s0, s)
                    return None
                break
        return f0, T0

    def _global(self, frame: np.ndarray) -> np.ndarray | None:
        """Open3D FPFH + RANSAC of the frame against the local map (world←sensor guess)."""
        import open3d as o3d

        o = self.options
        reg = o3d.pipelines.registration
        v = o.voxel_m

        def cloud(p: np.ndarray):
            pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p)).voxel_down_sample(v)
            pc.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=2 * v, max_nn=30))
            f = reg.compute_fpfh_feature(pc, o3d.geometry.KDTreeSearchParamHybrid(radius=o.fpfh_radius_m, max_nn=100))
            return pc, f

        near = self.local_map.point_cloud()
        near = near[np.linalg.norm(near - self.last_pose[:3, 3], axis=1) < o.max_range_m]
        if len(near) < 100 or len(frame) < 100:
            return None
        src, fs = cloud(frame)
        tgt, ft = cloud(near)
        res = reg.registration_ransac_based_on_feature_matching(
            src, tgt, fs, ft, True, 1.5 * v, reg.TransformationEstimationPointToPoint(False), 3,
            [reg.CorrespondenceCheckerBasedOnEdgeLength(0.9), reg.CorrespondenceCheckerBasedOnDistance(1.5 * v)],
            reg.RANSACConvergenceCriteria(o.ransac_iterations, 0.999))
        T = np.asarray(res.transformation)
        return T if res.fitness > 0 and np.all(np.isfinite(T)) else None

    # ---------------------------------------------------------------- one frame
    def register(self, points: np.ndarray, t: float, motion: np.ndarray | None = None,
                 index: int | None = None) -> tuple[np.ndarray, FrameHealth]:
        """Register one frame (sensor-frame points at time `t`); `motion` replaces the constant
        velocity prediction (last←this, e.g. from prior poses); `index`: the frame's number in
        the run (default: how many frames this odometry has seen). Returns (pose, health)."""
        k = self._index if index is None else index
        self._index += 1
        frame, source = self.preprocess(points)
        prediction = self.last_pose @ self._pending @ (self.last_delta if motion is None else motion)
        if len(source) < self.options.min_points:
            # nothing to register (all points out of range or not finite): no "first" frame, no map
            log.warning("odometry: frame %d (t=%.3f s) failed: %d usable points (finite, %g-%g m, voxelised), "
                        "fewer than odometry.min_points=%d; pose carried from the prediction, frame left out "
                        "of the map", k, t, len(source), self.options.min_range_m, self.options.max_range_m,
                        self.options.min_points)
            return self._lost(prediction), FrameHealth(k, t, "failed", 0.0, 0.0, 0.0, 0.0, False, False)
        if self.local_map.empty():
            self._update(frame, prediction, None)
            return prediction.copy(), FrameHealth(k, t, "first", 1.0, 0.0, 0.0, 1.0, False, True)
        # a rough prior: bounds grow with its step (`prior_bounds`), coarse-to-fine from it on failure
        bounds = None if motion is None else self.prior_bounds(self._pending @ motion)
        sigma = self.threshold._compute_threshold()
        pose = self.align(source, prediction, 3.0 * sigma, sigma)
        fit = self.fitness(source, pose)
        ok, cm, cd = self.judge(fit, prediction, pose, bounds)
        checked = motion is None and self.options.search_every_frame and self.options.grid_radius_m > 0
        if ok and not checked:
            self._update(frame, pose, np.linalg.inv(prediction) @ pose)
            return pose, FrameHealth(k, t, "tracking" if motion is None else "prior", fit, cm, cd, fit, False, True)
        if motion is not None:
            # large distances first; where they slide out of the prior's bounds (a street whose
            # walls do not fix the position along it), the same schedule from a smaller first step
            sched = self.options.coarse_to_fine_m
            for first in range(len(sched)):
                T = self.coarse_to_fine(source, prediction, sched[first:])
                f = self.fitness(source, T)
                ok2, cm2, cd2 = self.judge(f, prediction, T, bounds)
                if ok2:
                    self._update(frame, T, None)
                    log.info("odometry: frame %d registered coarse-to-fine from the prior from %.1f m (fitness %.3f, "
                             "correction %.2f m / %.1f°)", k, sched[first], f, cm2, cd2)
                    return T, FrameHealth(k, t, "coarse", f, cm2, cd2, fit, True, True)
        found = self.recover(source, frame, prediction, bounds, tracked=(fit, pose))
        if found is None:
            log.warning("odometry: frame %d (t=%.3f s) failed: tracking fitness %.3f, correction %.2f m / %.1f°, "
                        "no consistent recovery; pose carried from the prediction, frame left out of the map%s",
                        k, t, fit, cm, cd, self._search_hint())
            return self._lost(prediction), FrameHealth(k, t, "failed", fit, cm, cd, fit, True, False)
        method, pose, f = found
        corr = np.linalg.inv(prediction) @ pose
        self._update(frame, pose, None)
        log.info("odometry: frame %d recovered by %s (fitness %.3f, tracking fitness %.3f)", k, method, f, fit)
        return pose, FrameHealth(k, t, method, f, float(np.linalg.norm(corr[:3, 3])), _angle_deg(corr), fit, True, True)

    def _lost(self, prediction: np.ndarray) -> np.ndarray:
        """A failed frame's pose, its prediction: the map and the last good pose stay, and the
        next prediction carries this frame's motion too."""
        self._pending = np.linalg.inv(self.last_pose) @ prediction
        return prediction.copy()

    def _search_hint(self) -> str:
        """Said with the first lost frame while the correlative search is off: without it every
        frame after a lost one is predicted from ever further back, and each costs a full recovery."""
        if self.options.grid_radius_m > 0 or self._hinted:
            return ""
        self._hinted = True
        return ("; scans metres apart need odometry.grid_radius_m (--grid-radius-m) about the largest step, "
                "and frames after a lost one are tracked on their own only with it")

    def rejoin(self, frames: list[np.ndarray], poses: list[np.ndarray]) -> tuple[np.ndarray, float] | None:
        """(correction world←segment world, fitness) that places a segment on this map, or None.

        A segment is the stretch tracked by an odometry of its own since a frame this one lost
        (`frames`: voxelised sensor-frame points, `poses`: their poses in the segment's world,
        which starts at the lost frame's prediction). Its frames together, seen from its first
        pose, overlap the map more than any one of them; they are searched for around the last
        good pose, out to the first frame's predicted distance from it plus `grid_radius_m` (at
        most three times that), and checked like a frame (`search`, `_consistent`), the rays
        being the first frame's: the one nearest the map, whose rays reach into it."""
        from kiss_icp.voxelization import voxel_down_sample

        o = self.options
        to_first = np.linalg.inv(poses[0])
        rel = [to_first @ P for P in poses]
        pts = np.vstack([f @ T[:3, :3].T + T[:3, 3] for f, T in zip(frames, rel, strict=True)])
        frame = voxel_down_sample(pts, o.voxel_m * 0.5)
        source = voxel_down_sample(frame, o.voxel_m * 1.5)
        gap = float(np.linalg.norm(poses[0][:3, 3] - self.last_pose[:3, 3]))
        radius = min(3 * o.grid_radius_m, o.grid_radius_m + gap)
        best = self._consistent(self.search(source, frame, frames[0], self.last_pose, radius),
                                max(o.min_fitness, o.rejoin_min_fitness))
        if best is None:
            return None
        fitness, pose = best
        return pose @ to_first, fitness

    def adopt(self, frames: list[np.ndarray], poses: list[np.ndarray]) -> None:
        """Add frames at their (world) poses to the map; the last one is the last good pose."""
        for f, P in zip(frames, poses, strict=True):
            self.local_map.update(f, P)
        self._tree = None
        self.last_pose = poses[-1]
        self.last_delta = np.eye(4)  # the segment's own motion is no velocity to carry on with
        self._pending = np.eye(4)

    def _update(self, frame: np.ndarray, pose: np.ndarray, deviation: np.ndarray | None) -> None:
        if deviation is not None:  # a recovery's jump is no model deviation of normal tracking
            self.threshold._update_model_deviation(model_deviation=deviation)
        self.local_map.update(frame, pose)
        self._tree = None
        self.last_delta = np.linalg.inv(self.last_pose @ self._pending) @ pose
        self._pending = np.eye(4)
        self.last_pose = pose


def _best_first(results: list[tuple[float, float, np.ndarray]], agrees: Callable[[np.ndarray], bool]
                ) -> list[tuple[float, float, np.ndarray]]:
    """(score, fitness, pose) `results` whose pose `agrees`, highest score first.

    No `fitness_share_of_best` floor here: this ranking picks which coarse candidates the fine
    ICP refines, and a coarse fitness (`coarse_points`, `coarse_to_fine_m`) is too rough to drop a basin on;
    the floor applies where a result is accepted (`_consistent`), on the refined fitnesses."""
    return sorted((r for r in results if agrees(r[2])), key=lambda r: -r[0])


class _Segment:
    """Frames tracked by an odometry of their own after the main one lost a frame (`rejoin`)."""

    def __init__(self, options: RecoveryOptions, start_pose: np.ndarray) -> None:
        self.odometry = CheckedOdometry(options, start_pose)
        self.indices: list[int] = []
        self.frames: list[np.ndarray] = []
        self.poses: list[np.ndarray] = []
        self.health: list[FrameHealth] = []

    def add(self, k: int, points: np.ndarray, t: float) -> bool:
        """Track frame `k` in the segment; False when the segment's own odometry lost it."""
        pose, h = self.odometry.register(points, t, index=k)
        if not h.accepted:
            return False
        self.indices.append(k)
        self.frames.append(self.odometry.preprocess(points)[0])
        self.poses.append(pose)
        self.health.append(h)
        return True


def checked_odometry(frames: Iterable[tuple], options: RecoveryOptions = RecoveryOptions(),
                     initial_pose: np.ndarray | None = None, priors: np.ndarray | None = None,
                     progress: Callable | None = None, total: int | None = None) -> OdometryResult:
    """Register (points, t) frames in order; one pose (world←sensor) and one health record each.

    `priors` (N,4,4): rough poses per frame (e.g. `--initial-poses`); their relative motion
    replaces the constant-velocity prediction and the first one is the initial pose.
    """
    if priors is not None:
        priors = np.asarray(priors, dtype=np.float64)
        initial_pose = priors[0] if initial_pose is None else initial_pose
    odo = CheckedOdometry(options, initial_pose)
    segments = priors is None and options.grid_radius_m > 0 and options.rejoin_frames > 0
    seg: _Segment | None = None
    piece = 0
    times, poses, health = [], [], []
    it = progress(frames, total=total, desc="odometry", unit="frame") if progress else frames
    for k, item in enumerate(it):  # (points, t) or (points, t, intensity)
        pts, t = item[0], item[1]
        motion = None
        if priors is not None and k > 0:
            motion = np.linalg.inv(priors[k - 1]) @ priors[k]
        if seg is not None and not seg.add(k, pts, float(t)):
            log.warning("odometry: the segment of frames %s lost frame %d; a new one starts there",
                        _ranges(seg.indices), k)
            seg = None
        if seg is None:
            pose, h = odo.register(pts, float(t), motion, index=k)
            h = dataclasses.replace(h, piece=piece)
            if not h.accepted and segments:
                seg = _Segment(options, pose)
                seg.add(k, pts, float(t))
        else:
            pose = seg.poses[-1]
            h = dataclasses.replace(seg.health[-1], method="failed", recovered=True, accepted=False)
        times.append(float(t))
        poses.append(pose)
        health.append(h)
        if seg is not None and options.rejoin_frames <= len(seg.indices) < options.rejoin_frames + REJOIN_ATTEMPTS:
            joined = odo.rejoin(seg.frames, seg.poses)
            if joined is not None:
                C, fitness = joined
                world = [C @ P for P in seg.poses]
                odo.adopt(seg.frames, world)
                for j, P in zip(seg.indices, world, strict=True):
                    corr = np.linalg.inv(poses[j]) @ P
                    poses[j] = P
                    health[j] = dataclasses.replace(health[j], method="rejoined", fitness=fitness,
                                                    correction_m=float(np.linalg.norm(corr[:3, 3])),
                                                    correction_deg=_angle_deg(corr), recovered=True, accepted=True,
                                                    piece=piece)
                log.info("odometry: frames %s rejoined the map (fitness %.3f)", _ranges(seg.indices), fitness)
                seg = None
            elif len(seg.indices) == options.rejoin_frames + REJOIN_ATTEMPTS - 1:
                piece += 1
                log.warning("odometry: frames %s fit nowhere on the map; they go on as piece %d, placed where frame "
                            "%d was predicted (unverified)", _ranges(seg.indices), piece, seg.indices[0])
                for j, hj in zip(seg.indices, seg.health, strict=True):
                    health[j] = dataclasses.replace(hj, piece=piece, method="piece" if j == seg.indices[0] else hj.method)
                odo, seg = seg.odometry, None
    if len(times) < 2:
        raise ValueError("odometry: fewer than two frames")
    res = OdometryResult(Trajectory(np.asarray(times), np.stack(poses)), health)
    (log.warning if res.failed else log.info)(res.summary())
    return res
