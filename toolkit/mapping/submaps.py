"""Submaps (paper §5): undistorted points aggregated over a travelled distance into one node.

Each submap k starts when the platform has travelled k·D metres (D an option, e.g. 1–2 m); its
reference pose is the trajectory pose at that moment ("the filtered odometry at the moment of
the beginning of the aggregation is the initial guess for this node pose"), and its points are
unwarped (toolkit.unwarp) into that reference frame.

With a `store` folder the builder keeps a run's memory flat in its length (issue 16): the
points of a submap the stream has moved past go to disk, and the finished submaps are
`StoredSubmap`s that read their points from disk on each access (one NDT pair in memory).
"""

from __future__ import annotations

import dataclasses
import logging
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from toolkit.geometry.trajectory import Trajectory

log = logging.getLogger(__name__)

#: at most this many submaps per run (each is a factor-graph node with NDT candidates)
MAX_NODES = 100_000


@dataclasses.dataclass
class Submap:
    """One factor-graph node: points (N,3) in the frame of `pose` (world←body at `t0`)."""

    id: int
    t0: float
    pose: np.ndarray
    points: np.ndarray
    times: np.ndarray
    intensity: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.points)

    def intensity_dtype(self) -> np.dtype | None:
        """The intensities' dtype, None without intensities (a stored submap does not read them)."""
        return None if self.intensity is None else np.asarray(self.intensity).dtype

    def cloud(self, voxel_m: float):
        """Open3D point cloud of the points, voxel-downsampled (cached per voxel size)."""
        import open3d as o3d

        cache = self.__dict__.setdefault("_clouds", {})
        if voxel_m not in cache:
            pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(self.points.astype(np.float64)))
            cache[voxel_m] = pc.voxel_down_sample(voxel_m) if voxel_m > 0 else pc
        return cache[voxel_m]


class StoredSubmap(Submap):
    """A `Submap` whose points and times live in ``<folder>/<id>_points.npy`` / ``_times.npy``.

    `points` and `times` are read from disk on every access and not kept, and `cloud` keeps its
    downsampled points in ``<id>_cloud_<voxel>.npy`` (the same float64 points Open3D gave), so
    the memory of a run's submaps does not grow with their number.
    """

    def __init__(self, id: int, t0: float, pose: np.ndarray, folder: Path, n: int,  # noqa: A002
                 has_intensity: bool = False) -> None:
        self.id, self.t0, self.pose = id, t0, pose
        self.folder, self._n, self._has_intensity = Path(folder), n, has_intensity

    @classmethod
    def save(cls, folder: Path, id: int, t0: float, pose: np.ndarray, points: np.ndarray,  # noqa: A002
             times: np.ndarray, intensity: np.ndarray | None = None) -> StoredSubmap:
        """Write the points (float32), times and intensity (when given) of submap `id` into
        `folder`; its stored view."""
        folder = Path(folder)
        for stale in [*folder.glob(f"{id}_cloud_*.npy"), folder / f"{id}_intensity.npy"]:  # of an earlier `id`
            stale.unlink(missing_ok=True)
        np.save(folder / f"{id}_points.npy", np.asarray(points, dtype=np.float32))
        np.save(folder / f"{id}_times.npy", np.asarray(times, dtype=np.float64))
        if intensity is not None:
            np.save(folder / f"{id}_intensity.npy", np.asarray(intensity))
        return cls(id, t0, pose, folder, len(points), intensity is not None)

    @property
    def intensity(self) -> np.ndarray | None:  # type: ignore[override]
        return np.load(self.folder / f"{self.id}_intensity.npy") if self._has_intensity else None

    def intensity_dtype(self) -> np.dtype | None:
        if not self._has_intensity:
            return None
        return np.load(self.folder / f"{self.id}_intensity.npy", mmap_mode="r").dtype  # the header only

    @property
    def points(self) -> np.ndarray:  # type: ignore[override]
        return np.load(self.folder / f"{self.id}_points.npy")

    @property
    def times(self) -> np.ndarray:  # type: ignore[override]
        return np.load(self.folder / f"{self.id}_times.npy")

    def __len__(self) -> int:
        return self._n

    def __repr__(self) -> str:
        return f"StoredSubmap(id={self.id}, t0={self.t0}, n={self._n}, folder={str(self.folder)!r})"

    def cloud(self, voxel_m: float):
        """Open3D point cloud of the points, voxel-downsampled (cached on disk per voxel size)."""
        import open3d as o3d

        path = self.folder / f"{self.id}_cloud_{voxel_m!r}.npy"
        if not path.is_file():
            np.save(path, np.asarray(Submap.cloud(self, voxel_m).points))
            self.__dict__.pop("_clouds", None)
        return o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.load(path)))


def node_times(trajectory: Trajectory, distance_m: float) -> np.ndarray:
    """Times at which the travelled distance crosses 0, D, 2D, … (the submap starts)."""
    if not (np.isfinite(distance_m) and distance_m > 0):
        raise ValueError(f"submap distance must be a positive number, got {distance_m}")
    d = trajectory.travelled_distance()
    if d[-1] / distance_m > MAX_NODES:  # issue 18: 1e-6 m asked for 3.65 GB before failing
        raise ValueError(f"submap distance {distance_m} m over a {d[-1]:.1f} m path gives "
                         f"{d[-1] / distance_m:.3g} submaps (limit {MAX_NODES}); use a larger mapping.submap_distance_m")
    marks = np.arange(0.0, d[-1], distance_m)
    # first knot where d >= mark; interpolate inside the step for a continuous start time
    i = np.clip(np.searchsorted(d, marks, side="left"), 1, len(d) - 1)
    step = np.maximum(d[i] - d[i - 1], 1e-12)
    a = np.clip((marks - d[i - 1]) / step, 0.0, 1.0)
    t = trajectory.t[i - 1] + a * (trajectory.t[i] - trajectory.t[i - 1])
    t[0] = trajectory.t[0]
    return t


class SubmapBuilder:
    """Accumulate sensor points chunk by chunk into distance-based submaps (§5).

    `extrinsic` is body←sensor. Points are unwarped with `trajectory` and stored (float32) in
    their submap's reference frame; `voxel_m` > 0 keeps one point per voxel per chunk and
    submap (the first one, so its time is a real measurement time).

    `store`: a folder (e.g. a temporary one inside the run's output) for the points. The parts of
    every submap older than the oldest one a chunk touches are written there, and `finish`
    returns `StoredSubmap`s: the same submaps as without a store, in memory bounded by the
    submaps a chunk spans instead of the run's length.
    """

    def __init__(self, trajectory: Trajectory, distance_m: float, extrinsic: np.ndarray | None = None,
                 voxel_m: float = 0.0, store: str | Path | None = None):
        self.trajectory = trajectory
        self.distance_m = distance_m
        self.extrinsic = np.eye(4) if extrinsic is None else np.asarray(extrinsic, dtype=np.float64)
        self.voxel_m = voxel_m
        self.t_nodes = node_times(trajectory, distance_m)
        self.node_poses = trajectory.interpolate(self.t_nodes)
        self._inv_rot = Rotation.from_matrix(self.node_poses[:, :3, :3]).inv()
        self._parts: dict[int, list[tuple[np.ndarray, np.ndarray, np.ndarray | None]]] = {}
        self.store = None if store is None else Path(store)
        self._spilled: dict[int, list[Path]] = {}  # submap id -> part files, in order of arrival
        self._n_parts: dict[int, int] = {}  # submap id -> chunks added (a spilled file holds several)
        if self.store is not None:
            self.store.mkdir(parents=True, exist_ok=True)

    def add(self, points: np.ndarray, t: np.ndarray, intensity: np.ndarray | None = None) -> None:
        """Add sensor-frame points (N,3) with times (N,) and, optionally, intensities (N,) (a submap
        keeps intensities when every chunk of it had them)."""
        if len(points) == 0:
            return
        ok = np.isfinite(points).all(axis=1) & (t >= self.trajectory.t[0]) & (t <= self.trajectory.t[-1])
        points, t = points[ok], t[ok]
        inten = None if intensity is None else np.asarray(intensity)[ok]
        if len(t) == 0:  # the chunk lies outside the trajectory's time span
            return
        ext = self.extrinsic
        body = points @ ext[:3, :3].T + ext[:3, 3]
        rot, trans = self.trajectory.rotation_translation_at(t)
        world = rot.apply(body) + trans
        ids = np.clip(np.searchsorted(self.t_nodes, t, side="right") - 1, 0, len(self.t_nodes) - 1)
        order = np.argsort(ids, kind="stable")
        ids, world, t = ids[order], world[order], t[order]
        inten = None if inten is None else inten[order]
        bounds = np.flatnonzero(np.diff(ids)) + 1
        for s, e in zip(np.r_[0, bounds], np.r_[bounds, len(ids)], strict=True):
            k = int(ids[s])
            local = self._inv_rot[k].apply(world[s:e] - self.node_poses[k, :3, 3])
            tt = t[s:e]
            ii = None if inten is None else inten[s:e]
            if self.voxel_m > 0:
                keep = _first_per_voxel(local, self.voxel_m)
                local, tt = local[keep], tt[keep]
                ii = None if ii is None else ii[keep]
            self._parts.setdefault(k, []).append((local.astype(np.float32), tt, ii))
            self._n_parts[k] = self._n_parts.get(k, 0) + 1
        if self.store is not None:
            self._spill(int(ids[0]))

    def _spill(self, before: int) -> None:
        """Write the in-memory parts of submaps < `before` to the store, one file per submap."""
        for k in [k for k in self._parts if k < before]:
            parts = self._parts.pop(k)
            path = self.store / f"part_{k}_{len(self._spilled.get(k, []))}.npz"
            inten = _joined([i for _, _, i in parts])
            np.savez(path, points=np.concatenate([p for p, _, _ in parts]), times=np.concatenate([t for _, t, _ in parts]),
                     **({} if inten is None else {"intensity": inten}))
            self._spilled.setdefault(k, []).append(path)

    def _take(self, k: int) -> list[tuple[np.ndarray, np.ndarray, np.ndarray | None]]:
        """All parts of submap k in order of arrival (spilled files first), removed from the builder."""
        parts = []
        for path in self._spilled.pop(k, []):
            with np.load(path) as f:
                parts.append((f["points"], f["times"], f["intensity"] if "intensity" in f.files else None))
            path.unlink()
        return parts + self._parts.pop(k, [])

    def finish(self, min_points: int = 100) -> list[Submap]:
        """The submaps with at least `min_points` points, in order of id (re-numbered 0…)."""
        out: list[Submap] = []
        for k in sorted(set(self._parts) | set(self._spilled)):
            parts = self._take(k)
            pts = np.concatenate([p for p, _, _ in parts])
            tt = np.concatenate([t for _, t, _ in parts])
            inten = _joined([i for _, _, i in parts])
            chunks = self._n_parts.pop(k, 0)
            if self.voxel_m > 0 and chunks > 1:
                keep = _first_per_voxel(pts, self.voxel_m)
                pts, tt = pts[keep], tt[keep]
                inten = None if inten is None else inten[keep]
            del parts
            if len(pts) < min_points:
                log.info("submap at t=%.2f s has %d points (< %d): skipped", self.t_nodes[k], len(pts), min_points)
                continue
            if self.store is not None:
                out.append(StoredSubmap.save(self.store, len(out), float(self.t_nodes[k]), self.node_poses[k].copy(),
                                             pts, tt, inten))
            else:
                out.append(Submap(len(out), float(self.t_nodes[k]), self.node_poses[k].copy(), pts, tt, inten))
        return out


def _joined(parts: list[np.ndarray | None]) -> np.ndarray | None:
    """The parts' intensities concatenated, or None when a part has none."""
    return None if any(i is None for i in parts) else np.concatenate(parts)  # type: ignore[arg-type]


def _first_per_voxel(points: np.ndarray, voxel_m: float) -> np.ndarray:
    """Indices (sorted) of the first point in each occupied voxel."""
    keys = np.floor(points / voxel_m).astype(np.int64)
    keys -= keys.min(axis=0)
    dims = keys.max(axis=0) + 1
    lin = (keys[:, 0] * dims[1] + keys[:, 1]) * dims[2] + keys[:, 2]
    _, first = np.unique(lin, return_index=True)
    return np.sort(first)
