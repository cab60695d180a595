"""Simulated scenes as triangle meshes, ray-cast with Open3D's RaycastingScene.

* ``parking`` — an underground garage 70 × 30 × 3 m with pillars, parked cars, a ramp, an
  elevator core and a partition wall: the calibration experiment (5 stations, planar features
  A–F at about 55, 6, 4, 4, 16 and 35 m like the paper's Table 1).
* ``npp`` — an industrial hall 120 × 60 × 15 m with machinery, tanks, galleries and corridors,
  with a ≥ 200 m closed robot path around the central machinery block.
* ``terrain`` — a 400 × 400 m heightfield with buildings and trees (DEM comparison, > 150 m
  range).

Every triangle carries a diffuse reflectivity (0–1) and a class label (ground, wall, object,
building, vegetation) so sensors can report intensity and ALS-like clouds can be classified.
"""

from __future__ import annotations

import dataclasses
import logging

import numpy as np

log = logging.getLogger(__name__)

SCENES = ("parking", "npp", "terrain")

# class labels (ASPRS-like codes, used for the ALS cloud)
GROUND, WALL, OBJECT, BUILDING, VEGETATION = 2, 20, 21, 6, 5


@dataclasses.dataclass
class MeshBuilder:
    """Accumulates triangles with reflectivity and class labels."""

    vertices: list = dataclasses.field(default_factory=list)
    triangles: list = dataclasses.field(default_factory=list)
    reflectivity: list = dataclasses.field(default_factory=list)
    labels: list = dataclasses.field(default_factory=list)
    _n: int = 0

    def add(self, vertices: np.ndarray, triangles: np.ndarray, reflectivity: float, label: int) -> None:
        """Append a mesh part (vertices (V,3), triangles (T,3) indexing them)."""
        vertices = np.asarray(vertices, dtype=np.float64)
        triangles = np.asarray(triangles, dtype=np.int64)
        self.vertices.append(vertices)
        self.triangles.append(triangles + self._n)
        self.reflectivity.append(np.full(len(triangles), reflectivity))
        self.labels.append(np.full(len(triangles), label, dtype=np.int32))
        self._n += len(vertices)

    def box(self, lo, hi, reflectivity: float, label: int, rotation: np.ndarray | None = None,
            pivot=None) -> None:
        """An axis-aligned box [lo, hi], optionally rotated by `rotation` about `pivot`."""
        lo, hi = np.asarray(lo, float), np.asarray(hi, float)
        corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
        if rotation is not None:
            p = np.asarray(pivot if pivot is not None else lo, float)
            corners = (corners - p) @ np.asarray(rotation).T + p
        # faces wound outwards (index = 4·ix + 2·iy + iz)
        tris = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                         [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])
        self.add(corners, tris, reflectivity, label)

    def o3d_mesh(self, mesh, reflectivity: float, label: int, translate=(0.0, 0.0, 0.0)) -> None:
        """Append an Open3D legacy TriangleMesh (e.g. create_cylinder) moved by `translate`."""
        v = np.asarray(mesh.vertices) + np.asarray(translate, float)
        self.add(v, np.asarray(mesh.triangles), reflectivity, label)

    def heightfield(self, x: np.ndarray, y: np.ndarray, z: np.ndarray, reflectivity: float, label: int) -> None:
        """A regular grid surface z[iy, ix] over coordinates x (nx,), y (ny,)."""
        ny, nx = z.shape
        xx, yy = np.meshgrid(x, y)
        verts = np.column_stack([xx.ravel(), yy.ravel(), z.ravel()])
        idx = np.arange(ny * nx).reshape(ny, nx)
        a, b = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel()
        c, d = idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
        tris = np.concatenate([np.column_stack([a, b, d]), np.column_stack([a, d, c])])
        self.add(verts, tris, reflectivity, label)

    def build(self, name: str, **extra) -> Scene:
        """Freeze into a Scene."""
        return Scene(name=name, vertices=np.concatenate(self.vertices), triangles=np.concatenate(self.triangles),
                     reflectivity=np.concatenate(self.reflectivity), labels=np.concatenate(self.labels), **extra)


@dataclasses.dataclass
class Scene:
    """A triangle-mesh scene with per-triangle reflectivity and labels, ray-cast with Open3D."""

    name: str
    vertices: np.ndarray
    triangles: np.ndarray
    reflectivity: np.ndarray
    labels: np.ndarray
    stations: dict = dataclasses.field(default_factory=dict)
    features: list = dataclasses.field(default_factory=list)
    path: np.ndarray | None = None
    bounds: tuple | None = None
    _rc: object = dataclasses.field(default=None, repr=False)
    _fn: np.ndarray | None = dataclasses.field(default=None, repr=False)

    @property
    def raycaster(self):
        """The Open3D RaycastingScene (built on first use)."""
        if self._rc is None:
            import open3d as o3d

            rc = o3d.t.geometry.RaycastingScene()
            rc.add_triangles(o3d.core.Tensor(self.vertices.astype(np.float32)),
                             o3d.core.Tensor(self.triangles.astype(np.uint32)))
            self._rc = rc
        return self._rc

    def cast(self, origins: np.ndarray, directions: np.ndarray, chunk: int = 1 << 20
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Cast rays; returns distance (inf on miss), reflectivity, unit normal, label per ray.

        `directions` must be unit vectors, so distance is metric.
        """
        import open3d as o3d

        n = len(origins)
        dist = np.full(n, np.inf)
        refl = np.zeros(n)
        normal = np.zeros((n, 3))
        label = np.zeros(n, dtype=np.int32)
        for s in range(0, n, chunk):
            e = min(n, s + chunk)
            rays = np.hstack([origins[s:e], directions[s:e]]).astype(np.float32)
            ans = self.raycaster.cast_rays(o3d.core.Tensor(rays))
            d = ans["t_hit"].numpy().astype(np.float64)
            hit = np.isfinite(d)
            prim = ans["primitive_ids"].numpy()[hit].astype(np.int64)
            # refine the float32 hit distance on the triangle's plane in float64
            fn = self.face_normals[prim]
            v0 = self.vertices[self.triangles[prim, 0]]
            o, u = origins[s:e][hit], directions[s:e][hit]
            den = np.einsum("ij,ij->i", fn, u)
            with np.errstate(divide="ignore", invalid="ignore"):
                exact = np.einsum("ij,ij->i", fn, v0 - o) / den
            good = np.isfinite(exact) & (np.abs(exact - d[hit]) < 1e-3 + 1e-5 * d[hit])
            dist[s:e][hit] = np.where(good, exact, d[hit])
            refl[s:e][hit] = self.reflectivity[prim]
            label[s:e][hit] = self.labels[prim]
            normal[s:e][hit] = fn
        return dist, refl, normal, label

    @property
    def face_normals(self) -> np.ndarray:
        """Unit triangle normals (float64)."""
        if self._fn is None:
            v = self.vertices
            tri = self.triangles
            n = np.cross(v[tri[:, 1]] - v[tri[:, 0]], v[tri[:, 2]] - v[tri[:, 0]])
            self._fn = n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
        return self._fn

    def legacy_mesh(self):
        """The scene as an Open3D legacy TriangleMesh (for sampling or viewing)."""
        import open3d as o3d

        m = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(self.vertices),
                                      o3d.utility.Vector3iVector(self.triangles.astype(np.int32)))
        return m


# ---------------------------------------------------------------------------------------------
# parking garage (calibration experiment)

PARKING_SIZE = (70.0, 30.0, 3.0)
#: station Tait-Bryan poses (px, py, pz, om, fi, ka) of the rig's Livox frame, Livox pointing up
#: (fi ≈ −90° maps the Livox X axis onto world Z; om and ka then both tilt it about world X)
PARKING_STATIONS = {
    "s1": [11.0, 5.2, 1.05, np.radians(1.2), np.radians(-89.6), np.radians(-0.8)],
    "s2": [13.5, 6.5, 1.10, np.radians(2.0), np.radians(-88.0), np.radians(0.5)],
    "s3": [16.5, 6.0, 0.95, np.radians(-1.5), np.radians(-91.5), np.radians(1.0)],
    "s4": [19.0, 7.0, 1.15, np.radians(0.6), np.radians(-89.0), np.radians(-1.4)],
    "s5": [15.0, 8.5, 1.00, np.radians(-0.7), np.radians(-90.5), np.radians(0.9)],
}
#: planar features like the paper's Table 1 (boxes in the world frame; distances from the
#: calibration stations s2/s3)
PARKING_FEATURES = [
    {"name": "A", "kind": "wall, far", "box": [69.7, 3.0, 0.3, 70.05, 21.0, 2.7], "distance_m": 55.0},
    {"name": "B", "kind": "wall, close", "box": [13.0, -0.05, 0.3, 17.0, 0.3, 2.7], "distance_m": 6.0},
    {"name": "C", "kind": "floor, close", "box": [17.5, 6.8, -0.05, 19.5, 8.8, 0.05], "distance_m": 4.0},
    {"name": "D", "kind": "wall, close", "box": [11.95, 2.2, 0.3, 12.3, 4.3, 2.7], "distance_m": 4.0},
    {"name": "E", "kind": "wall, middle", "box": [-0.05, 8.5, 0.3, 0.3, 11.5, 2.7], "distance_m": 16.0},
    {"name": "F", "kind": "wall, middle", "box": [49.7, 0.5, 0.3, 50.05, 3.0, 2.7], "distance_m": 35.0},
]


def _parking(seed: int) -> Scene:
    rng = np.random.default_rng(seed)
    L, W, H = PARKING_SIZE
    b = MeshBuilder()
    b.box([-1, -1, -0.3], [L + 1, W + 1, 0.0], 0.25, GROUND)  # floor
    b.box([-1, -1, H], [L + 1, W + 1, H + 0.3], 0.35, WALL)  # ceiling
    b.box([-0.4, -1, 0], [0.0, W + 1, H], 0.45, WALL)  # back wall (E)
    b.box([L, -1, 0], [L + 0.4, W + 1, H], 0.45, WALL)  # far wall (A)
    b.box([-1, -0.4, 0], [L + 1, 0.0, H], 0.5, WALL)  # side wall (B)
    b.box([-1, W, 0], [L + 1, W + 0.4, H], 0.5, WALL)
    b.box([50.0, 0.0, 0], [54.0, 3.5, H], 0.55, WALL)  # elevator core (F on its x=50 face)
    b.box([11.8, 2.0, 0], [12.0, 4.5, H], 0.6, WALL)  # partition wall (D on its x=12 face)
    for x in np.arange(6.0, L - 2, 8.0):  # two rows of pillars
        for y in (13.0, 21.0):
            b.box([x - 0.3, y - 0.3, 0], [x + 0.3, y + 0.3, H], 0.5, WALL)
    for y0, flip in ((24.0, False), (14.6, True)):  # rows of parked cars
        for x in np.arange(3.0, 48.0, 2.9):
            if rng.random() < 0.25:
                continue
            yb = y0 + (0.0 if not flip else 0.0)
            lo = np.array([x, yb, 0.0])
            b.box(lo + [0, 0, 0.15], lo + [1.8, 4.5, 0.8], float(rng.uniform(0.1, 0.7)), OBJECT)
            b.box(lo + [0.1, 1.2, 0.8], lo + [1.7, 3.5, 1.45], float(rng.uniform(0.05, 0.3)), OBJECT)
    ramp = np.radians(8.0)  # ramp up to the next level
    c, s = np.cos(ramp), np.sin(ramp)
    R = np.array([[c, 0, -s], [0, 1, 0], [s, 0, c]])
    b.box([56.0, 23.0, -0.2], [70.0, 29.5, 0.0], 0.3, GROUND, rotation=R, pivot=[56.0, 23.0, 0.0])
    return b.build("parking", stations={k: list(map(float, v)) for k, v in PARKING_STATIONS.items()},
                   features=[dict(f) for f in PARKING_FEATURES], bounds=((0, 0, 0), (L, W, H)))


# ---------------------------------------------------------------------------------------------
# nuclear-power-plant-like hall (mobile mapping)

NPP_SIZE = (120.0, 60.0, 15.0)


def _npp(seed: int) -> Scene:
    import open3d as o3d

    rng = np.random.default_rng(seed)
    L, W, H = NPP_SIZE
    b = MeshBuilder()
    b.box([-1, -1, -0.3], [L + 1, W + 1, 0.0], 0.3, GROUND)
    b.box([-1, -1, H], [L + 1, W + 1, H + 0.3], 0.3, WALL)
    for lo, hi in (([-0.5, -1, 0], [0, W + 1, H]), ([L, -1, 0], [L + 0.5, W + 1, H]),
                   ([-1, -0.5, 0], [L + 1, 0, H]), ([-1, W, 0], [L + 1, W + 0.5, H])):
        b.box(lo, hi, 0.5, WALL)
    # galleries along the long walls at 5 m, with railings
    for y0, y1 in ((0.0, 3.0), (57.0, 60.0)):
        b.box([0, y0, 5.0], [L, y1, 5.3], 0.4, OBJECT)
        yr = y1 if y0 == 0.0 else y0
        b.box([0, yr - 0.05, 5.3], [L, yr + 0.05, 6.4], 0.3, OBJECT)
        for x in np.arange(5.0, L, 10.0):
            b.box([x - 0.2, yr - 0.2, 0], [x + 0.2, yr + 0.2, 5.0], 0.5, OBJECT)
    # corridor walls dividing the hall ends (with doorways on the path)
    for x in (4.0, 116.0):
        b.box([x - 0.15, 18.0, 0], [x + 0.15, 42.0, 8.0], 0.55, WALL)
    # central machinery block: turbine casings, tanks, pipes
    for x in np.arange(24.0, 98.0, 12.0):
        h = float(rng.uniform(3.0, 7.0))
        b.box([x, 22.0, 0], [x + 8.0, 28.0, h], float(rng.uniform(0.2, 0.6)), OBJECT)
        tank = o3d.geometry.TriangleMesh.create_cylinder(radius=float(rng.uniform(1.5, 2.5)), height=8.0,
                                                         resolution=32, split=1)
        b.o3d_mesh(tank, float(rng.uniform(0.3, 0.7)), OBJECT, translate=(x + 4.0, 36.0, 4.0))
        b.box([x + 1.0, 30.0, 0], [x + 7.0, 31.0, 2.0], 0.4, OBJECT)
    pipe = o3d.geometry.TriangleMesh.create_cylinder(radius=0.4, height=80.0, resolution=16, split=1)
    pipe.rotate(o3d.geometry.get_rotation_matrix_from_xyz((0.0, np.pi / 2, 0.0)), center=(0, 0, 0))
    b.o3d_mesh(pipe, 0.5, OBJECT, translate=(60.0, 32.0, 9.0))
    # clutter near the walls
    for _ in range(40):
        x = float(rng.uniform(5, L - 5))
        y = float(rng.choice([rng.uniform(3.5, 5.0), rng.uniform(55.0, 56.5)]))
        s = rng.uniform(0.5, 1.5, 3)
        b.box([x, y, 0], [x + s[0], y + s[1], s[2]], float(rng.uniform(0.1, 0.8)), OBJECT)
    path = np.array([[10.0, 10.0], [110.0, 10.0], [110.0, 50.0], [10.0, 50.0], [10.0, 10.0]])
    return b.build("npp", path=path, bounds=((0, 0, 0), (L, W, H)))


# ---------------------------------------------------------------------------------------------
# outdoor terrain (DEM comparison)

TERRAIN_SIZE = 400.0


def terrain_height(x: np.ndarray, y: np.ndarray, seed: int = 0) -> np.ndarray:
    """Bare-earth height of the terrain scene (smooth hills), metres."""
    rng = np.random.default_rng(seed + 101)
    z = 2.0 * np.sin(x / 60.0) * np.cos(y / 45.0) + 0.006 * x + 0.004 * y
    for _ in range(6):
        cx, cy = rng.uniform(0, TERRAIN_SIZE, 2)
        amp, sig = rng.uniform(-3.0, 5.0), rng.uniform(25.0, 70.0)
        z = z + amp * np.exp(-((x - cx) ** 2 + (y - cy) ** 2) / (2 * sig ** 2))
    return z


def _terrain(seed: int) -> Scene:
    import open3d as o3d

    rng = np.random.default_rng(seed)
    S = TERRAIN_SIZE
    b = MeshBuilder()
    g = np.arange(0.0, S + 0.5, 2.0)
    xx, yy = np.meshgrid(g, g)
    b.heightfield(g, g, terrain_height(xx, yy, seed), 0.3, GROUND)
    buildings = []
    for _ in range(14):
        cx, cy = rng.uniform(30, S - 30, 2)
        if np.hypot(cx - S / 2, cy - S / 2) < 25:
            continue
        w, d, h = rng.uniform(8, 25), rng.uniform(8, 20), rng.uniform(4, 15)
        z0 = float(terrain_height(np.array(cx), np.array(cy), seed)) - 1.0
        b.box([cx - w / 2, cy - d / 2, z0], [cx + w / 2, cy + d / 2, z0 + 1.0 + h], float(rng.uniform(0.3, 0.7)), BUILDING)
        buildings.append([cx - w / 2, cy - d / 2, cx + w / 2, cy + d / 2])
    # bright warehouses far from the centre (the > 150 m range claim)
    for cx, cy, w, d in ((375.0, 200.0, 12.0, 50.0), (200.0, 22.0, 50.0, 12.0), (70.0, 335.0, 30.0, 30.0)):
        z0 = float(terrain_height(np.array(cx), np.array(cy), seed)) - 1.0
        b.box([cx - w / 2, cy - d / 2, z0], [cx + w / 2, cy + d / 2, z0 + 16.0], 0.8, BUILDING)
        buildings.append([cx - w / 2, cy - d / 2, cx + w / 2, cy + d / 2])
    trees = []
    for _ in range(60):
        cx, cy = rng.uniform(10, S - 10, 2)
        if np.hypot(cx - S / 2, cy - S / 2) < 15:
            continue
        z0 = float(terrain_height(np.array(cx), np.array(cy), seed))
        r = float(rng.uniform(2.0, 4.0))
        crown = o3d.geometry.TriangleMesh.create_sphere(radius=r, resolution=8)
        b.o3d_mesh(crown, 0.45, VEGETATION, translate=(cx, cy, z0 + 3.0 + r))
        trunk = o3d.geometry.TriangleMesh.create_cylinder(radius=0.2, height=3.5, resolution=8, split=1)
        b.o3d_mesh(trunk, 0.3, VEGETATION, translate=(cx, cy, z0 + 1.75))
        trees.append([cx, cy, r])
    sc = b.build("terrain", bounds=((0, 0, None), (S, S, None)))
    sc.features = [{"buildings": buildings, "trees": trees}]
    return sc


def build_scene(name: str, seed: int = 0) -> Scene:
    """Build scene `name` ('parking', 'npp' or 'terrain'); the same seed gives the same mesh."""
    builders = {"parking": _parking, "npp": _npp, "terrain": _terrain}
    if name not in builders:
        from toolkit.errors import InputError

        raise InputError(f"--scene: unknown scene {name!r} (choose from {', '.join(SCENES)})")
    scene = builders[name](seed)
    log.info("scene %s: %d triangles", name, len(scene.triangles))
    return scene
