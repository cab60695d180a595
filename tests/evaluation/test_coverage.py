"""Angular coverage on synthetic directions with known statistics."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from toolkit.evaluation.coverage import (
    LIVOX_MID40,
    VLP16,
    CellGrid,
    FieldOfView,
    angular_coverage,
    coverage_comparison,
    range_statistics,
)


def _uniform_cap(rng, n, axis_frame, half_angle):
    """Directions uniform on a spherical cap about the frame's third row."""
    cz = rng.uniform(math.cos(half_angle), 1.0, n)
    phi = rng.uniform(-math.pi, math.pi, n)
    s = np.sqrt(1 - cz**2)
    local = np.column_stack([s * np.cos(phi), s * np.sin(phi), cz])
    return local @ axis_frame


def _uniform_band(rng, n, axis_frame, el_min, el_max):
    sz = rng.uniform(math.sin(el_min), math.sin(el_max), n)
    phi = rng.uniform(-math.pi, math.pi, n)
    c = np.sqrt(1 - sz**2)
    return np.column_stack([c * np.cos(phi), c * np.sin(phi), sz]) @ axis_frame


@pytest.mark.slow
@pytest.mark.parametrize("fov", [LIVOX_MID40, FieldOfView.cone((0.3, -0.2, 1.0), 30.0), VLP16])
def test_cells_are_equal_area(fov):
    rng = np.random.default_rng(0)
    grid = CellGrid(fov, math.radians(1.0))
    n = 400_000
    if fov.kind == "cone":
        d = _uniform_cap(rng, n, fov.frame(), fov.half_angle)
    else:
        d = _uniform_band(rng, n, fov.frame(), fov.el_min, fov.el_max)
    idx = grid.cell_index(d)
    counts = np.bincount(idx[idx >= 0], minlength=grid.inside.size).reshape(grid.shape)
    # Interior cells (all 8 neighbours inside too) must receive Poisson(n a / A) hits each.
    inner = grid.inside.copy()
    if fov.kind == "cone":
        for di in (-1, 1):
            inner &= np.roll(grid.inside, di, 0) & np.roll(grid.inside, di, 1)
    c = counts[inner]
    expected = n * grid.cell_solid_angle / fov.solid_angle
    assert c.mean() == pytest.approx(expected, rel=0.02)
    assert c.std() == pytest.approx(math.sqrt(expected), rel=0.15)  # no area variation beyond Poisson
    # Every ray inside the FOV lands in a cell; none outside.
    assert (idx >= 0).mean() > 0.97
    assert fov.contains(d).all()
    outside = -d if fov.kind == "cone" else np.tile(fov.frame()[2], (10, 1))
    assert (grid.cell_index(outside) == -1).all()


def test_band_coverage_follows_occupancy_law():
    rng = np.random.default_rng(1)
    fov = FieldOfView.band((1, 0, 0), -34.5, 3.9)
    n = 300_000
    d = _uniform_band(rng, n, fov.frame(), fov.el_min, fov.el_max)
    t = np.arange(n) / 100_000.0
    cov = angular_coverage(d, t, fov, resolution_deg=0.5, eval_times=np.array([0.1, 0.5, 1.0, 2.0, 2.99999]))
    m = cov.n_cells
    k = np.floor(cov.times * 100_000) + 1
    expected = 1 - (1 - 1 / m) ** k  # each ray hits one of m equal cells uniformly
    np.testing.assert_allclose(cov.coverage, expected, atol=0.01)
    assert cov.time_to(0.5) == pytest.approx(math.log(2) * m / 100_000, rel=0.05)
    ext = cov.extent
    assert ext["observed_el_min_deg"] == pytest.approx(-34.5, abs=0.1)
    assert ext["observed_el_max_deg"] == pytest.approx(3.9, abs=0.1)
    assert ext["azimuth_sectors_hit"] == 1.0


def test_repetitive_pattern_saturates():
    # VLP-16-like: 16 rings 2° apart, 0.2° azimuth steps, 10 Hz — the same rays every 0.1 s.
    el = np.radians(np.arange(-15, 16, 2))
    az = np.radians(np.arange(0, 360, 0.2))
    A, E = np.meshgrid(az, el, indexing="ij")
    one = np.column_stack([np.cos(E.ravel()) * np.cos(A.ravel()), np.cos(E.ravel()) * np.sin(A.ravel()),
                           np.sin(E.ravel())])
    d = np.tile(one, (10, 1))
    t = np.repeat(np.arange(10) * 0.1, len(one)) + np.tile(np.arange(len(one)) / len(one) * 0.1, 10)
    cov = angular_coverage(d, t, VLP16, resolution_deg=0.5, eval_times=np.array([0.1, 0.5, 0.99]))
    rows = cov.grid.n_s
    np.testing.assert_allclose(cov.coverage, 16 / rows, atol=1e-12)  # one row of cells per ring, never more
    assert cov.extent["observed_el_span_deg"] == pytest.approx(30.0)


def test_livox_pattern_is_non_repetitive():
    from toolkit.sim.livox import livox_pattern

    t, d = livox_pattern(1.0)
    cov = angular_coverage(d, t, LIVOX_MID40, resolution_deg=0.2, eval_times=np.array([0.1, 0.5, 1.0]))
    # Non-repetitive: new cells keep being hit (HELIOS++ Risley model, 0.2° cells).
    assert cov.coverage[0] < 0.3 and cov.coverage[1] > 0.5 and cov.coverage[2] > 0.7
    assert cov.extent["observed_apex_deg"] == pytest.approx(38.4, abs=1.5)


def test_range_statistics():
    rng = np.random.default_rng(2)
    r = rng.exponential(40.0, 10000)
    r[:5] = np.nan
    r[5:10] = 0.0
    s = range_statistics(r)
    v = r[10:]
    assert s["count"] == 9990 and s["no_return"] == 10
    assert s["max_m"] == v.max() and s["median_m"] == pytest.approx(np.median(v))
    assert s["share_beyond"]["150"] == pytest.approx(np.mean(v > 150))
    assert s["count_beyond"]["100"] == int(np.sum(v > 100))


@pytest.mark.slow
def test_comparison_saves(tmp_path):
    rng = np.random.default_rng(3)
    d1 = _uniform_cap(rng, 20000, LIVOX_MID40.frame(), LIVOX_MID40.half_angle)
    d2 = _uniform_band(rng, 20000, VLP16.frame(), VLP16.el_min, VLP16.el_max)
    t = np.arange(20000) * 1e-5
    res = coverage_comparison({"livox": (d1, t, LIVOX_MID40), "vlp16": (d2, t * 3, VLP16)}, resolution_deg=1.0,
                              ranges={"livox": rng.uniform(1, 200, 1000)})
    assert res.sensors["livox"].times[-1] == pytest.approx(res.sensors["vlp16"].times[-1])
    res.save(tmp_path)
    js = json.loads((tmp_path / "coverage.json").read_text())
    assert set(js["sensors"]) == {"livox", "vlp16"} and "150" in js["ranges"]["livox"]["share_beyond"]
    for f in ("coverage.csv", "coverage.png", "coverage.svg", "coverage_map_livox.png", "coverage_map_vlp16.svg"):
        assert (tmp_path / f).exists(), f


def test_resolution_checked_against_memory_before_allocation():
    import tracemalloc

    from toolkit.errors import InputError
    from toolkit.evaluation.coverage import MAX_GRID_CELLS, MIRROR_RIG

    # traced peak, not ru_maxrss: the process's earlier peak (other tests) would hide an allocation
    tracemalloc.start()
    for fov, res_deg in ((MIRROR_RIG, 0.005), (LIVOX_MID40, 0.001), (VLP16, 0.001)):
        need = CellGrid.cells_needed(fov, math.radians(res_deg))
        assert need > MAX_GRID_CELLS
        with pytest.raises(InputError, match=r"limit is [\d,]+ cells") as info:
            angular_coverage(np.array([[1.0, 0, 0]]), np.zeros(1), fov, resolution_deg=res_deg)
        assert "\n" not in str(info.value)
        # the resolution it proposes does fit
        suggested = float(str(info.value).rsplit("at least ", 1)[1].rstrip("°"))
        assert CellGrid.cells_needed(fov, math.radians(suggested * 1.001)) <= MAX_GRID_CELLS
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert peak < 200e6  # bytes (NumPy reports its buffers to tracemalloc): nothing grid-sized was allocated
    # the number of cells predicted is the number built
    for fov, shape in ((LIVOX_MID40, (78, 78)), (MIRROR_RIG, (720, 73))):
        g = CellGrid(fov, math.radians(0.5))
        assert g.inside.size == CellGrid.cells_needed(fov, math.radians(0.5))
        # 2·ceil(2 sin(19.2°/2) / 0.5°) square; ceil(360° / 0.5°) × ceil((sin 3.9° + sin 34.5°) / 0.5°)
        assert g.shape == shape
    for bad in (0.0, -1.0, float("nan")):
        with pytest.raises(InputError, match="positive finite"):
            CellGrid(VLP16, math.radians(bad))
