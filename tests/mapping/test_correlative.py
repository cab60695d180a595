"""The correlative heading × translation search and its free-space check (issue 16)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from toolkit.geometry.tait_bryan import pose_from_tait_bryan
from toolkit.mapping.correlative import _cells_best_first, correlative_search, see_through_share
from toolkit.mapping.ndt import _angle_deg


def _wall(x: float, y0: float, y1: float, z1: float, step: float = 0.1) -> np.ndarray:
    y, z = np.meshgrid(np.arange(y0, y1, step), np.arange(0.0, z1, step))
    return np.c_[np.full(y.size, x), y.ravel(), z.ravel()]


def test_see_through_counts_rays_that_pass_a_map_surface():
    tree = cKDTree(_wall(10.0, -20.0, 20.0, 10.0))
    rng = np.random.default_rng(0)
    # upward rays (3.5–6 m up) from the origin to returns behind the wall, and in front of it
    behind = np.c_[np.full(200, 15.0), rng.uniform(-5, 5, 200), rng.uniform(3.5, 6.0, 200)]
    front = behind * np.array([0.6, 0.6, 0.6])  # x = 9 m: short of the wall
    assert see_through_share(tree, behind, np.eye(4), 0.3) == pytest.approx(1.0)
    assert see_through_share(tree, front, np.eye(4), 0.3) == 0.0
    # rays that only run along the ground are not counted: they would contradict any pose
    flat = behind * np.array([1.0, 1.0, 0.0])
    assert see_through_share(tree, flat, np.eye(4), 0.3) == 0.0


def test_search_finds_a_stop_and_go_step_with_any_heading(npp_scene):
    from toolkit.sim.mapping_dataset import multibeam_scan

    rng = np.random.default_rng(3)
    a = pose_from_tait_bryan(np.array([12.0, 12.0, 0.8, 0.0, 0.0, 0.0]))
    b = pose_from_tait_bryan(np.array([19.0, 16.5, 0.8, 0.0, 0.0, np.radians(115.0)]))
    map_world = multibeam_scan(npp_scene, a, 30_000, rng) @ a[:3, :3].T + a[:3, 3]
    frame = multibeam_scan(npp_scene, b, 30_000, rng)
    found = correlative_search(map_world, frame, a, radius_m=12.0, candidates=5)
    assert len(found) == 5 and all(s1 >= s2 for (s1, _), (s2, _) in zip(found, found[1:], strict=False))
    err = np.linalg.inv(b) @ found[0][1]
    assert np.linalg.norm(err[:2, 3]) <= 1.5 and _angle_deg(err) <= 2.0  # a cell diagonal, a heading step
    # within a heading window around the centre only: the 115° turn is outside ±60°
    near = correlative_search(map_world, frame, a, radius_m=12.0, max_heading_deg=60.0, candidates=3)
    assert all(_angle_deg(np.linalg.inv(b) @ T) > 50.0 for _, T in near)


def test_free_space_tells_a_street_place_from_a_slid_one():
    """Two facades along x and end walls at x = ±24 m seen from earlier scans: a frame at x = 0
    that sees 20 m fits the facades anywhere along the street; slid by 12 m or more, its rays
    pass through an end wall."""
    facades = np.vstack([_wall(0.0, -40.0, 40.0, 8.0)[:, [1, 0, 2]] + [0, y, 0] for y in (-6.0, 6.0)])
    ends = np.vstack([_wall(x, -6.0, 6.0, 8.0) for x in (-24.0, 24.0)])
    map_world = np.vstack([facades, ends])
    frame = facades[(np.abs(facades[:, 0]) < 20.0) & (facades[:, 2] > 1.0)][::3]
    center = np.eye(4)
    occupancy = correlative_search(map_world, frame, center, 15.0, 10.0, candidates=12, free_weight=0.0)
    free = correlative_search(map_world, frame, center, 15.0, 10.0, candidates=12)
    # occupancy alone: as good 12 m along, and a cell across the street
    assert max(s for s, T in occupancy if abs(T[0, 3]) >= 12.0) == pytest.approx(occupancy[0][0])
    assert any(s == pytest.approx(occupancy[0][0]) and abs(T[1, 3]) == 1.0 for s, T in occupancy)
    # the search's free-space term: the across-street offset is fixed, the slid places rank lower
    top = [T for s, T in free if s == pytest.approx(free[0][0])]
    assert all(T[1, 3] == 0.0 and abs(T[0, 3]) <= 8.0 for T in top)
    assert max(s for s, T in free if abs(T[0, 3]) >= 12.0) < free[0][0]
    # the check after ICP (fine: 0.3 m): no ray sees through at the true place, more the farther slid
    tree = cKDTree(map_world)
    share = []
    for x in (0.0, 4.0, 12.0, 16.0):
        T = np.eye(4)
        T[0, 3] = x
        share.append(see_through_share(tree, frame, T, 0.3))
    assert share[0] == 0.0 and share[1] == 0.0 and 0.05 < share[2] < share[3]



@pytest.mark.parametrize("shape, block", [((5, 7, 7), 10), ((3, 5, 5), 4096), ((40, 61, 61), 4096)])
def test_cells_best_first_orders_every_cell_by_score_then_least_motion(shape, block):
    # the partial sort must hand out the order of a full sort, past its first block too; ties go
    # to the offset nearest the centre, then to the smallest turn
    rng = np.random.default_rng(1)
    scores = rng.normal(size=shape).astype(np.float32)
    scores[0, 0, 0] = -np.inf
    r = (shape[1] - 1) // 2
    scores[1, r, r + 1] = scores[1, r + 2, r + 2] = scores[0, r, r + 1] = 10.0  # tied best
    heads = np.linspace(-10.0, 10.0, shape[0]) if shape[0] > 2 else np.array([0.0, 5.0, -3.0])[: shape[0]]
    got = list(_cells_best_first(scores, heads, block))
    assert sorted(got) == list(range(scores.size))
    a, i, j = np.unravel_index(np.arange(scores.size), shape)
    assert got == np.lexsort((np.abs(heads[a]), (i - r) ** 2 + (j - r) ** 2, -scores.ravel())).tolist()
    ties = [np.ravel_multi_index(ix, shape) for ix in ((0, r, r + 1), (1, r, r + 1), (1, r + 2, r + 2))]
    assert set(got[:3]) == set(ties) and got[2] == ties[2]  # two cells off after one off, whatever the turn


def test_slab_counts_equal_an_independent_histogram():
    """The compiled rasteriser against NumPy's histogramdd of the rotated points (edges at whole
    cells about the centre, slabs from z0), points on and beyond the grid's edges included."""
    from toolkit.mapping._slab_kernel import slab_counts

    rng = np.random.default_rng(3)
    p = np.c_[rng.normal(0, 40, (50_000, 2)), rng.uniform(-8, 30, 50_000)]
    p[:5] = [np.nan, 0, 0], [0, np.inf, 0], [1e30, 0, 0], [0, 0, -1e30], [5.0, -3.0, 2.0]
    R = pose_from_tait_bryan([0, 0, 0, 0.02, -0.01, 1.1])[:3, :3]
    n, n_slabs, cell, slab, z0 = 101, 9, 1.5, 2.0, -4.0
    got = slab_counts(p, R, cell, slab, n, n_slabs, z0)
    q = p[np.isfinite(p).all(axis=1)] @ R.T
    edges_xy = (np.arange(n + 1) - n // 2) * cell
    want, _ = np.histogramdd(q[:, [2, 0, 1]], bins=(z0 + np.arange(n_slabs + 1) * slab, edges_xy, edges_xy))
    assert got.dtype == np.float32 and got.shape == (n_slabs, n, n)
    assert got.sum() > 10_000 and np.array_equal(got, want.astype(np.float32))
