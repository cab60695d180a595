"""The simulated Livox Mid-40 pattern: Snell refraction, timing, and agreement with a real Mid-40."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from toolkit.sim import livox


@pytest.fixture(scope="module")
def real_off_axis(realdata) -> np.ndarray:
    """Off-axis angles of the real Mid-40 cloud (binary PCD; its WIDTH/HEIGHT header is 0)."""
    pcd = realdata / "livox-mid40" / "mid40_static_scene2.pcd"
    if not pcd.exists():
        pytest.skip(f"{pcd} not available")
    raw = pcd.read_bytes()
    start = raw.index(b"DATA binary\n") + len(b"DATA binary\n")
    pts = np.frombuffer(raw[start:], dtype="<f4").reshape(-1, 4)[:, :3].astype(np.float64)
    pts = pts[np.linalg.norm(pts, axis=1) > 0.1]
    return livox.off_axis_deg(pts)


def test_refract_obeys_snell_law():
    rng = np.random.default_rng(1)
    inc = rng.normal(size=(500, 3))
    inc /= np.linalg.norm(inc, axis=1, keepdims=True)
    nrm = np.tile([0.0, 0.0, 1.0], (500, 1))
    inc = inc[np.abs(inc[:, 2]) > 0.2]
    nrm = nrm[: len(inc)]
    n1, n2 = 1.0, 1.51
    out = livox.refract(inc, nrm, n1 / n2)
    sin_in = np.hypot(inc[:, 0], inc[:, 1])
    sin_out = np.hypot(out[:, 0], out[:, 1])
    np.testing.assert_allclose(n1 * sin_in, n2 * sin_out, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(out, axis=1), 1.0, atol=1e-12)
    # refracted ray stays in the plane of incidence and keeps travelling through the face
    np.testing.assert_allclose(np.einsum("ij,ij->i", np.cross(inc, nrm), out), 0, atol=1e-12)
    assert np.all(np.sign(out[:, 2]) == np.sign(inc[:, 2]))


def test_aligned_prisms_give_max_deviation_of_two_thin_wedges():
    # with both wedges' thick ends together the deviation is the largest of the whole pattern;
    # for thin prisms it is (n-1)(a1+a2) to first order
    # (faces normals at phase 0 put the two thick ends opposite, so the wedges cancel)
    p = livox.RisleyParams(wedge1_deg=2.0, wedge2_deg=2.0, rate1_hz=0.0, rate2_hz=0.0, phase2_rad=np.pi)
    d = livox.risley_directions(np.zeros(1), p)
    assert livox.off_axis_deg(d)[0] == pytest.approx(0.51 * 4.0, rel=0.02)
    opposed = livox.risley_directions(np.zeros(1), livox.RisleyParams(wedge1_deg=2.0, wedge2_deg=2.0))
    assert livox.off_axis_deg(opposed)[0] < 0.01


def test_pattern_timing_and_field_of_view():
    t, d = livox.livox_pattern(0.5)
    assert len(t) == 50_000
    np.testing.assert_allclose(np.diff(t), 1e-5, rtol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-12)
    off = livox.off_axis_deg(d)
    assert 19.0 < off.max() < 19.9  # 38.4° circular field of view
    assert off.min() < 1.0  # the rosette passes through the centre


def test_pattern_matches_real_mid40(real_off_axis):
    real = real_off_axis
    _, d = livox.livox_pattern(1.0)
    off = livox.off_axis_deg(d)
    ks = stats.ks_2samp(off, real).statistic
    assert ks <= 0.08
    assert abs(off.max() - real.max()) <= 0.7


def test_ks_statistic_equals_scipy():
    rng = np.random.default_rng(3)
    a, b = np.sort(rng.normal(size=3000)), np.sort(rng.normal(0.1, 1.1, size=5000))
    assert livox.ks_statistic(a, b) == pytest.approx(stats.ks_2samp(a, b).statistic, abs=1e-12)


@pytest.mark.slow
def test_fitted_wedges_improve_ks(real_off_axis):
    real = real_off_axis
    fitted, ks_fit = livox.fit_wedge_angles(real, seconds=0.2, maxiter=40)
    _, d = livox.livox_pattern(1.0)
    ks0 = stats.ks_2samp(livox.off_axis_deg(d), real).statistic
    ks1 = stats.ks_2samp(livox.off_axis_deg(livox.risley_directions(np.arange(100_000) * 1e-5, fitted)), real).statistic
    assert ks1 < ks0 and ks1 < 0.06
    assert abs(fitted.wedge1_deg - 18.7481) / 18.7481 < 0.06
