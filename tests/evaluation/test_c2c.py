"""C2C distances against brute force, analytic planes and the CloudCompare CLI."""

from __future__ import annotations

import json
import shutil
import subprocess

import numpy as np
import pyarrow.parquet as pq
import pytest

from toolkit.evaluation.c2c import c2c_distances, distance_colors
from toolkit.evaluation.stats import distance_statistics


def _clouds(seed=0, n_ref=20000, n_cmp=4000, n_out=80):
    rng = np.random.default_rng(seed)
    ref = np.column_stack([rng.uniform(0, 10, n_ref), rng.uniform(0, 10, n_ref), 0.01 * rng.standard_normal(n_ref)])
    cmp_ = np.column_stack([rng.uniform(0, 10, n_cmp), rng.uniform(0, 10, n_cmp), 0.05 * rng.standard_normal(n_cmp)])
    cmp_[:n_out, 2] += rng.uniform(2, 6, n_out)  # outliers far from the surface
    return ref, cmp_


def test_nearest_equals_brute_force():
    ref, cmp_ = _clouds(n_ref=3000, n_cmp=500, n_out=10)
    brute = np.sqrt(((cmp_[:, None, :] - ref[None, :, :]) ** 2).sum(-1)).min(axis=1)
    res = c2c_distances(cmp_, ref)
    np.testing.assert_allclose(res.distances, brute, rtol=0, atol=1e-12)
    assert res.statistics["count"] == 500
    assert res.statistics["mean"] == pytest.approx(brute.mean(), abs=1e-12)
    assert res.statistics["std"] == pytest.approx(brute.std(), abs=1e-12)
    assert not res.beyond_max.any()


def test_max_distance_clips_like_cloudcompare():
    ref, cmp_ = _clouds(n_ref=3000, n_cmp=500, n_out=10)
    brute = np.sqrt(((cmp_[:, None, :] - ref[None, :, :]) ** 2).sum(-1)).min(axis=1)
    res = c2c_distances(cmp_, ref, max_distance=1.0)
    np.testing.assert_allclose(res.distances, np.minimum(brute, 1.0), atol=1e-12)
    np.testing.assert_array_equal(res.beyond_max, brute > 1.0)
    assert res.summary()["n_beyond_max"] == int((brute > 1.0).sum()) == 10


def test_local_plane_signed_distance_to_known_plane():
    rng = np.random.default_rng(3)
    # Reference: exact tilted plane z = 0.1 x + 0.2 y + 1; compared points offset along the normal.
    n = np.array([-0.1, -0.2, 1.0])
    n /= np.linalg.norm(n)
    uv = rng.uniform(0, 5, (20000, 2))
    ref = np.column_stack([uv, 0.1 * uv[:, 0] + 0.2 * uv[:, 1] + 1.0])
    base = np.column_stack([rng.uniform(1, 4, (300, 2)), np.zeros(300)])
    base[:, 2] = 0.1 * base[:, 0] + 0.2 * base[:, 1] + 1.0
    offset = rng.uniform(-0.02, 0.02, 300)
    cmp_ = base + offset[:, None] * n
    # Viewpoint above the plane: positive distances are on the viewpoint's side (+n).
    res = c2c_distances(cmp_, ref, method="local_plane", k=8, viewpoint=[0, 0, 50])
    np.testing.assert_allclose(res.distances, offset, atol=1e-9)
    res_below = c2c_distances(cmp_, ref, method="local_plane", k=8, viewpoint=[0, 0, -50])
    np.testing.assert_allclose(res_below.distances, -offset, atol=1e-9)
    # The nearest-neighbour distance of the same points is larger (sampling gaps).
    nn = c2c_distances(cmp_, ref)
    assert np.all(nn.distances >= np.abs(offset) - 1e-12)


def test_statistics_share_and_percentiles():
    rng = np.random.default_rng(5)
    v = rng.exponential(0.05, 10001)
    s = distance_statistics(v, percentiles=(50, 95), thresholds=(0.1,))
    assert s["share_below"]["0.1"] == pytest.approx(np.mean(v < 0.1))
    assert s["percentiles"]["p50"] == pytest.approx(np.sort(v)[5000])
    assert s["median"] == pytest.approx(np.sort(v)[5000])
    assert s["rms"] == pytest.approx(np.sqrt(np.mean(v**2)))
    assert distance_statistics(np.array([np.nan, 1.0, 3.0]))["mean"] == 2.0


@pytest.mark.slow
def test_save_writes_contract_files(tmp_path):
    ref, cmp_ = _clouds(n_ref=2000, n_cmp=300, n_out=5)
    res = c2c_distances(cmp_, ref, max_distance=1.0)
    paths = res.save(tmp_path)
    js = json.loads((tmp_path / "c2c.json").read_text())
    for key in ("count", "mean", "std", "median", "rms", "max", "percentiles"):
        assert key in js
    assert js["count"] == 300 and js["n_beyond_max"] == 5
    table = pq.read_table(tmp_path / "distances.parquet")
    assert table.column_names == ["distance"]
    np.testing.assert_array_equal(table.column("distance").to_numpy(), res.distances)
    assert (tmp_path / "c2c_histogram.png").stat().st_size > 1000
    assert (tmp_path / "c2c_histogram.svg").read_text().lstrip().startswith("<?xml")
    assert set(paths) >= {"json", "parquet", "png", "svg"}


def test_distance_colors_ramp():
    rgb = distance_colors(np.array([0.0, 0.5, 1.0, 7.0]), vmax=1.0)
    assert rgb.dtype == np.uint8 and rgb.shape == (4, 3)
    np.testing.assert_array_equal(rgb[2], rgb[3])  # clipped at vmax
    assert not np.array_equal(rgb[0], rgb[2])


def test_bad_input():
    with pytest.raises(ValueError):
        c2c_distances(np.zeros((3, 2)), np.zeros((3, 3)))
    with pytest.raises(ValueError):
        c2c_distances(np.zeros((3, 3)), np.zeros((3, 3)), method="m3c2x")
    with pytest.raises(ValueError):
        c2c_distances(np.zeros((3, 3)), np.zeros((3, 3)), max_distance=-1)


CLOUDCOMPARE = shutil.which("CloudCompare")
XVFB = shutil.which("xvfb-run")


@pytest.mark.slow
@pytest.mark.skipif(CLOUDCOMPARE is None or XVFB is None, reason="CloudCompare CLI or xvfb-run not installed")
@pytest.mark.parametrize("max_dist", [None, 1.0])
def test_equals_cloudcompare_cli(tmp_path, max_dist):
    ref, cmp_ = _clouds(seed=11)
    # CloudCompare reads text; compare on exactly the coordinates it reads.
    np.savetxt(tmp_path / "ref.xyz", ref, fmt="%.6f")
    np.savetxt(tmp_path / "cmp.xyz", cmp_, fmt="%.6f")
    ref = np.loadtxt(tmp_path / "ref.xyz")
    cmp_ = np.loadtxt(tmp_path / "cmp.xyz")
    cmd = [XVFB, "-a", CLOUDCOMPARE, "-SILENT", "-AUTO_SAVE", "OFF", "-C_EXPORT_FMT", "ASC", "-PREC", "9",
           "-O", "cmp.xyz", "-O", "ref.xyz", "-C2C_DIST"]
    if max_dist is not None:
        cmd += ["-MAX_DIST", str(max_dist)]
    cmd += ["-SAVE_CLOUDS", "FILE", "cc_cmp.asc cc_ref.asc"]
    subprocess.run(cmd, cwd=tmp_path, check=True, capture_output=True, timeout=300)
    cc = np.loadtxt(tmp_path / "cc_cmp.asc")
    assert cc.shape == (cmp_.shape[0], 4)
    cc_d = cc[:, 3]
    res = c2c_distances(cmp_, ref, max_distance=max_dist)
    assert res.statistics["mean"] == pytest.approx(cc_d.mean(), abs=1e-5)
    assert res.statistics["std"] == pytest.approx(cc_d.std(), abs=1e-5)
    np.testing.assert_allclose(res.distances, cc_d, atol=1e-5)


def test_m3c2_offset_between_parallel_planes(tmp_path):
    pytest.importorskip("py4dgeo")
    from toolkit.evaluation.c2c import m3c2_distances

    rng = np.random.default_rng(7)
    ref = np.column_stack([rng.uniform(0, 10, (40000, 2)), rng.normal(0, 0.004, 40000)])
    cmp_ = np.column_stack([rng.uniform(1, 9, (3000, 2)), 0.05 + rng.normal(0, 0.004, 3000)])
    res = m3c2_distances(cmp_, ref, normal_radius=0.5, cylinder_radius=0.3, max_distance=1.0)
    assert res.distances.shape == (3000,) and np.isfinite(res.distances).mean() > 0.98
    # M3C2 averages the cylinder: the offset (+5 cm along +Z) to well under the noise.
    assert res.statistics["mean"] == pytest.approx(0.05, abs=0.001)
    assert res.summary()["share_significant"] > 0.95
    down = m3c2_distances(cmp_, ref, orientation=[0, 0, -1])
    assert down.statistics["mean"] == pytest.approx(-0.05, abs=0.001)
    res.save(tmp_path)
    assert pq.read_table(tmp_path / "distances.parquet").column_names == ["distance", "level_of_detection"]


@pytest.mark.parametrize("parts", [2, 3, 5])
@pytest.mark.parametrize("max_distance", [None, 0.3, 2.0])
def test_reference_slabs_equal_an_independent_tree(parts, max_distance):
    """The slab trees (parallel build) give each point the distance SciPy's single tree gives,
    bit for bit: far outliers, points right on the slab cuts, and a reference whose coordinate
    along the cut axis repeats (many points on a few planes x = const)."""
    from scipy.spatial import cKDTree

    from toolkit.evaluation.c2c import ReferenceSlabs

    rng = np.random.default_rng(parts)
    ref = np.column_stack([rng.uniform(0, 30, 6000), rng.uniform(0, 10, 6000), 0.01 * rng.standard_normal(6000)])
    ref[:1500, 0] = rng.integers(0, 4, 1500) * 7.5  # repeated x values, some exactly at cell boundaries
    cmp_ = np.column_stack([rng.uniform(-3, 33, 3000), rng.uniform(-1, 11, 3000), 0.05 * rng.standard_normal(3000)])
    cmp_[:200, 2] += rng.uniform(1, 20, 200)  # outliers: their nearest point may lie in another slab
    slabs = ReferenceSlabs(ref, parts=parts, min_points=1000)
    assert len(slabs.trees) >= 2 and slabs.axis == 0
    assert sum(t.n for t in slabs.trees) == len(ref)
    cmp_[200:260, 0] = np.repeat(slabs.lo, 60 // len(slabs.lo) + 1)[:60]  # exactly on the slab starts
    want = cKDTree(ref).query(cmp_, distance_upper_bound=np.inf if max_distance is None else max_distance)[0]
    got = slabs.nearest(cmp_, np.inf if max_distance is None else max_distance)
    np.testing.assert_array_equal(got, want)
    res = c2c_distances(cmp_, ref, max_distance=max_distance, workers=1)  # one tree, the other path
    np.testing.assert_array_equal(res.distances, np.where(np.isfinite(want), want, max_distance or np.inf))


def test_histogram_png_and_svg_draw_the_counts(tmp_path):
    """The Pillow/SVG histogram: the PNG's bar heights (pixels of the bar colour in a bin's
    column) follow the bin counts; the SVG is XML with one bar per non-empty bin."""
    import xml.etree.ElementTree as ET

    from PIL import Image

    from toolkit.evaluation.figures import _HIST_BOX, HIST_SIZE_PX, histogram

    v = np.concatenate([np.full(400, 0.05), np.full(100, 0.25), np.full(200, 0.65)])
    h = histogram(v, "distance [m]", "t", bins=10, value_range=(0.0, 1.0), marks=(0.1,))
    np.testing.assert_array_equal(h.counts, [400, 0, 100, 0, 0, 0, 200, 0, 0, 0])
    png, svg = h.save(tmp_path, "hist")
    img = np.asarray(Image.open(png).convert("RGB")).astype(int)
    assert img.shape[:2] == HIST_SIZE_PX[::-1]
    x0, y0, x1, y1 = _HIST_BOX
    bar = np.array([0x3A, 0x7D, 0xC9])
    heights = []
    for i in range(10):
        col = img[y0:y1, int(x0 + (i + 0.5) * (x1 - x0) / 10)]
        heights.append(int(np.all(np.abs(col - bar) < 8, axis=1).sum()))
    plot_h = (y1 - y0) / 1.05  # the tallest bar reaches 1/1.05 of the plot area
    np.testing.assert_allclose(heights, np.asarray(h.counts) / 400 * plot_h, atol=2)
    root = ET.parse(svg).getroot()
    paths = [e for e in root.iter() if e.tag.endswith("path")]
    assert len(paths) == 1 and paths[0].get("d").count("Z") == 3
    assert any((e.text or "") == "10 cm" for e in root.iter())


def test_reference_slabs_refuse_nan_on_the_cut_axis():
    """A NaN coordinate would make a slab's extent NaN, and a NaN extent proves nothing about
    which slab holds a point's nearest neighbour: a one-line InputError, not a silent miss."""
    from toolkit.errors import InputError
    from toolkit.evaluation.c2c import ReferenceSlabs

    ref = np.random.default_rng(0).uniform(0, 10, (4000, 3)) * [3, 1, 1]
    ref[17, 0] = np.nan
    with pytest.raises(InputError, match="non-finite"):
        ReferenceSlabs(ref, parts=2, min_points=1000)


def test_reference_slabs_stay_in_process_whatever_the_dask_address_says(monkeypatch):
    """The slab trees are built on this process's threads (their results live in its memory):
    with $DASK_SCHEDULER_ADDRESS naming a scheduler that does not exist, C2C neither tries to
    reach it nor differs from SciPy by a bit."""
    from scipy.spatial import cKDTree

    from toolkit.evaluation.c2c import ReferenceSlabs

    monkeypatch.setenv("DASK_SCHEDULER_ADDRESS", "tcp://127.0.0.1:9")
    rng = np.random.default_rng(3)
    ref = rng.uniform(0, 10, (8000, 3)) * [4, 1, 0.1]
    cmp_ = rng.uniform(-1, 11, (2000, 3)) * [4, 1, 0.1]
    slabs = ReferenceSlabs(ref, parts=4, min_points=1000)
    assert len(slabs.trees) == 4
    np.testing.assert_array_equal(slabs.nearest(cmp_, 0.5), cKDTree(ref).query(cmp_, distance_upper_bound=0.5)[0])
