"""A small synthetic calibration scene for the calibration tests (independent of toolkit.sim).

A 24 × 14 × 3.5 m room with pillars and a few tilted boxes is ray-cast with Open3D from the
Livox pattern reflected by a known mirror; the raw Livox point of a world hit W (Livox frame)
is its reflection across the mirror plane at θ (the physical model is its own inverse), with
Gaussian noise on the measured range. The TLS cloud is a dense uniform sample of the meshes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import open3d as o3d
import pytest

from toolkit.geometry.mirror import axis_pose, mirror_plane_at, nominal_mirror_plane
from toolkit.geometry.se3 import invert_pose, transform_points
from toolkit.geometry.tait_bryan import pose_from_tait_bryan, rot_x, rot_y, rot_z, tait_bryan_from_pose
from toolkit.sim.livox import livox_pattern

RPM = 120.0


def _box(extent, center, rpy=(0.0, 0.0, 0.0)) -> o3d.geometry.TriangleMesh:
    m = o3d.geometry.TriangleMesh.create_box(*extent)
    m.translate(-np.asarray(extent) / 2.0)
    R = rot_x(rpy[0]) @ rot_y(rpy[1]) @ rot_z(rpy[2])
    m.rotate(R, center=(0, 0, 0))
    m.translate(center)
    return m


def room_meshes() -> list[o3d.geometry.TriangleMesh]:
    """Walls, floor, ceiling (thin boxes), pillars and tilted boxes: planes in all directions."""
    L, W, H = 24.0, 14.0, 3.5
    t = 0.2
    meshes = [
        _box((L, W, t), (0, 0, -t / 2)), _box((L, W, t), (0, 0, H + t / 2)),
        _box((t, W, H), (-L / 2 - t / 2, 0, H / 2)), _box((t, W, H), (L / 2 + t / 2, 0, H / 2)),
        _box((L, t, H), (0, -W / 2 - t / 2, H / 2)), _box((L, t, H), (0, W / 2 + t / 2, H / 2)),
    ]
    for x in (-8.0, -2.5, 3.0, 8.5):
        for y in (-3.5, 3.5):
            meshes.append(_box((0.6, 0.6, H), (x, y, H / 2), (0, 0, 0.1 * x)))
    meshes += [
        _box((2.0, 1.2, 1.0), (-5.0, 5.5, 0.5), (0.0, 0.0, 0.5)),
        _box((1.5, 1.5, 1.4), (5.5, -5.0, 0.7), (0.0, 0.0, -0.3)),
        _box((3.0, 0.4, 1.6), (0.5, 0.0, 1.2), (0.35, 0.2, 0.8)),
        _box((1.0, 2.5, 0.8), (10.0, 2.0, 2.8), (0.0, 0.4, 0.0)),
    ]
    return meshes


@dataclass
class Scene:
    gt: np.ndarray
    truth_plane: np.ndarray
    truth_axis: np.ndarray  # (py, pz, fi, ka)
    truth_azimuth: float
    raycaster: o3d.t.geometry.RaycastingScene

    def scan(self, pose: np.ndarray, seconds: float, noise_m: float, seed: int,
             model_plane: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Raw Livox points, mirror angles and noise-free Livox-frame hits of one station."""
        rng = np.random.default_rng(seed)
        t, b = livox_pattern(seconds, t0=0.37 * seed)
        theta = np.mod(2 * np.pi * RPM / 60.0 * t + rng.uniform(0, 2 * np.pi), 2 * np.pi)
        axT = axis_pose(*self.truth_axis)
        planes = mirror_plane_at(self.truth_plane, axT, theta)
        n, d = planes[:, :3], planes[:, 3]
        s = np.einsum("ij,ij->i", n, b)
        t_hit = -d / s
        r = b - 2.0 * s[:, None] * n
        origin = t_hit[:, None] * b
        o_w = transform_points(pose, origin)
        r_w = r @ pose[:3, :3].T
        rays = o3d.core.Tensor(np.hstack([o_w, r_w]).astype(np.float32))
        hit = self.raycaster.cast_rays(rays)["t_hit"].numpy().astype(float)
        ok = np.isfinite(hit) & (t_hit > 0)
        W_world = o_w[ok] + hit[ok, None] * r_w[ok]
        W = transform_points(invert_pose(pose), W_world)  # Livox frame
        th = theta[ok]
        e = np.einsum("ij,ij->i", n[ok], W) + d[ok]
        raw = W - 2.0 * e[:, None] * n[ok]  # reflection = inverse of the physical model
        L = np.linalg.norm(raw, axis=1)
        raw *= ((L + rng.normal(0.0, noise_m, len(L))) / L)[:, None]
        return raw, th, W


def sample_surface(mesh: o3d.geometry.TriangleMesh, spacing_m: float,
                   rng: np.random.Generator) -> np.ndarray:
    """Uniform random sample of a mesh surface, about one point per spacing² (the TLS cloud)."""
    V = np.asarray(mesh.vertices)
    F = np.asarray(mesh.triangles)
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    n = rng.poisson(area / spacing_m**2)
    tri = np.repeat(np.arange(len(F)), n)
    u, v = rng.random(len(tri)), rng.random(len(tri))
    flip = u + v > 1
    u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
    return a[tri] + u[:, None] * (b - a)[tri] + v[:, None] * (c - a)[tri]


def build_scene() -> Scene:
    """The room, its TLS sample (4 cm) and the true mirror (azimuth 63°, tilt 52.1°)."""
    meshes = room_meshes()
    rc = o3d.t.geometry.RaycastingScene()
    merged = o3d.geometry.TriangleMesh()
    for m in meshes:
        rc.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(m))
        merged += m
    gt = sample_surface(merged, spacing_m=0.04, rng=np.random.default_rng(7))
    az = np.deg2rad(63.0)
    plane = nominal_mirror_plane(az, tilt_deg=52.1, distance_m=0.153)
    axis = np.array([0.004, -0.003, np.deg2rad(0.4), np.deg2rad(-0.3)])
    return Scene(gt, plane, axis, az, rc)


@pytest.fixture(scope="session")
def scene() -> Scene:
    return build_scene()


def upright_pose(x: float, y: float, z: float, heading: float, tilt: float = 0.0) -> list[float]:
    """Tait-Bryan pose of a rig with the Livox axis pointing up (fi ≈ −90°), turned by `heading`
    about the vertical and tipped by `tilt` (rad)."""
    T = np.eye(4)
    T[:3, :3] = rot_z(heading) @ rot_x(tilt) @ rot_y(-np.pi / 2)
    T[:3, 3] = (x, y, z)
    return [float(v) for v in tait_bryan_from_pose(T)]


STATION_POSES = {
    "s1": upright_pose(-6.0, -1.5, 1.2, 0.4),
    "s2": upright_pose(4.0, 2.0, 1.0, 2.0, 0.03),
    "s3": upright_pose(0.0, -4.0, 1.4, -1.1, -0.05),
}


def perturb(tb: list[float], rng: np.random.Generator, dt: float, da_deg: float) -> np.ndarray:
    """Pose off by `dt` metres and `da_deg` degrees in random directions (left perturbation)."""
    T = pose_from_tait_bryan(tb)
    u = rng.normal(size=3)
    v = rng.normal(size=3)
    from toolkit.geometry.se3 import exp_se3

    xi = np.concatenate([dt * u / np.linalg.norm(u), np.deg2rad(da_deg) * v / np.linalg.norm(v)])
    # rotate about the station origin, then shift: keep the translation error exactly dt
    R = exp_se3(np.concatenate([[0, 0, 0], xi[3:]]))[:3, :3]
    out = T.copy()
    out[:3, :3] = R @ T[:3, :3]
    out[:3, 3] = T[:3, 3] + xi[:3]
    return out


@pytest.fixture(scope="session")
def station_poses() -> dict[str, list[float]]:
    return STATION_POSES


@pytest.fixture(scope="session")
def perturbed():
    return perturb
