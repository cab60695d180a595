"""C2C honesty (issues 18, 19): capped points counted and kept out of the within-cap statistics,
undefined local planes counted as undefined, bad bounds rejected as input errors."""

from __future__ import annotations

import numpy as np
import pytest

from toolkit.errors import InputError
from toolkit.evaluation.c2c import c2c_distances
from toolkit.evaluation.stats import distance_statistics


def _plane(n, rng, lo=0.0, hi=10.0):
    return np.column_stack([rng.uniform(lo, hi, n), rng.uniform(lo, hi, n), np.zeros(n)])


def test_within_max_statistics_leave_the_capped_points_out():
    rng = np.random.default_rng(0)
    ref = _plane(20000, rng)
    cmp_ = _plane(1000, rng, 1, 9)
    cmp_[:, 2] = rng.normal(0, 0.02, 1000)
    cmp_[:50, 2] += 5.0  # 50 outliers 5 m above the surface
    res = c2c_distances(cmp_, ref, max_distance=1.0)
    s = res.summary()
    exact = c2c_distances(cmp_, ref).distances
    assert s["n_beyond_max"] == 50 and s["share_beyond_max"] == pytest.approx(0.05)
    # The documented keys still include the capped points at the cap, as CloudCompare does ...
    assert s["count"] == 1000 and s["max"] == 1.0
    assert s["mean"] == pytest.approx(np.minimum(exact, 1.0).mean(), abs=1e-12)
    # ... and within_max is the statistics of the other 950 points alone.
    inside = distance_statistics(exact[50:])
    assert s["within_max"]["count"] == 950
    for key in ("mean", "std", "median", "rms", "max"):
        assert s["within_max"][key] == pytest.approx(inside[key], abs=1e-12), key
    assert s["within_max"]["max"] < 0.2
    assert set(s["within_max"]["percentiles"]) == set(s["percentiles"])
    assert "within_max" not in c2c_distances(cmp_, ref).summary()


def test_local_plane_on_duplicate_reference_points_is_undefined_not_a_number():
    # A reference of 40 distinct points, each stored 10 times: the 6 nearest neighbours of a
    # compared point are one point repeated, so no plane is defined (issue 18: mean -3.95 m, 0 undefined).
    rng = np.random.default_rng(1)
    base = _plane(40, rng)
    ref = np.repeat(base, 10, axis=0)
    cmp_ = _plane(200, rng, 1, 9) + [0, 0, 0.3]
    res = c2c_distances(cmp_, ref, method="local_plane", k=6)
    s = res.summary()
    assert s["n_undefined"] == 200 and s["count"] == 0
    assert np.isnan(res.distances).all()
    # With enough distinct neighbours the planes are defined again: k=30 spans three or more points.
    res30 = c2c_distances(cmp_, ref, method="local_plane", k=30, viewpoint=[5, 5, 50])
    assert res30.summary()["n_undefined"] == 0
    np.testing.assert_allclose(res30.distances, 0.3, atol=1e-9)


def test_local_plane_with_too_few_neighbours_within_the_bound_is_undefined():
    rng = np.random.default_rng(2)
    ref = _plane(5000, rng)
    cmp_ = _plane(100, rng, 1, 9)
    ref = np.vstack([ref, [[50.0, 50.0, 0.0], [50.05, 50.0, 0.0]]])  # two isolated points
    cmp_ = np.vstack([cmp_, [[50.0, 50.0, 0.2]]])
    res = c2c_distances(cmp_, ref, method="local_plane", k=6, max_distance=1.0)
    assert np.isnan(res.distances[-1]) and res.summary()["n_undefined"] == 1
    assert np.isfinite(res.distances[:-1]).all()


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), 0.0, -1.0])
def test_max_distance_must_be_positive_and_finite(bad):
    with pytest.raises(InputError, match="max distance"):
        c2c_distances(np.zeros((3, 3)), np.ones((3, 3)), max_distance=bad)


def test_local_plane_with_one_reference_point_is_an_input_error():
    with pytest.raises(InputError, match="at least 3 reference points"):
        c2c_distances(np.zeros((3, 3)), np.ones((1, 3)), method="local_plane")
