"""Issue 17: degenerate inputs fail (InputError, exit 2) or warn instead of a silent answer."""

from __future__ import annotations

import numpy as np
import pytest

from toolkit.calibration import CalibrationProblem, GroundTruth, SolverConfig, StationData, calibrate_problem
from toolkit.calibration.observability import (
    Observability,
    WrongBasinError,
    angle_coverage,
    backward_share,
    check_normal_equations,
)
from toolkit.calibration.optimise import ConvergenceError
from toolkit.calibration.pose_search import InitialSearch
from toolkit.errors import InputError
from toolkit.geometry.tait_bryan import pose_from_tait_bryan

pytestmark = pytest.mark.slow  # simulates calibration stations and solves (~35 s)

FAST = dict(max_points_per_station=4000, coarse_points_per_station=2000, radius_m=[0.5, 0.2, 0.1])


@pytest.fixture(scope="module")
def stations(scene, station_poses):
    out = []
    for i, name in enumerate(("s2", "s3")):
        T = pose_from_tait_bryan(station_poses[name])
        raw, th, _ = scene.scan(T, 0.5, 0.02, seed=40 + i)
        out.append(StationData(name, raw, th, T, np.arange(len(th)) * 1e-5))
    return out


@pytest.fixture(scope="module")
def gt(scene):
    return GroundTruth.build(scene.gt)


def _solve(scene, gt, stations, **solver):
    prob = CalibrationProblem(scene.gt, stations, [], encoder_harmonics=0)
    return calibrate_problem(prob, SolverConfig(**(FAST | solver)), ground_truth=gt)


def test_a_ten_point_station_is_an_input_error(scene, gt, stations):
    s = stations[0]
    tiny = StationData("tiny", s.raw[:10], s.theta[:10], s.pose)
    with pytest.raises(InputError, match="station tiny: only 10 usable points"):
        _solve(scene, gt, [tiny, stations[1]])


def test_a_stuck_encoder_is_an_input_error(scene, gt, stations):
    s = stations[0]
    stuck = StationData("stuck", s.raw, np.full(len(s.theta), 1.234), s.pose)
    with pytest.raises(InputError, match="stuck: the mirror angle never changes"):
        _solve(scene, gt, [stuck, stations[1]])


def test_an_encoder_running_backwards_in_time_is_an_input_error(scene, gt, stations):
    s = stations[0]
    # from the middle on the count runs the other way (a direction bit lost by the host's unwrapping)
    h = len(s.theta) // 2
    theta = s.theta.copy()
    theta[h:] = np.mod(2 * s.theta[h] - s.theta[h:], 2 * np.pi)
    wrong = StationData("s2", s.raw, theta, s.pose, s.t)
    assert backward_share(wrong.theta, wrong.t) > 0.4
    assert backward_share(s.theta, s.t) < 0.01
    with pytest.raises(InputError, match="read or unwrapped wrongly"):
        _solve(scene, gt, [wrong, stations[1]])


def test_a_single_plane_ground_truth_is_an_input_error(scene, stations):
    floor = scene.gt[np.abs(scene.gt[:, 2]) < 0.01]
    assert len(floor) > 1000
    prob = CalibrationProblem(floor, stations, [], encoder_harmonics=0)
    with pytest.raises(InputError, match="fewer than three independent directions"):
        calibrate_problem(prob, SolverConfig(**FAST))


def test_angle_coverage_counts_filled_bins():
    assert angle_coverage(np.linspace(0, 2 * np.pi, 1000, endpoint=False)) == 1.0
    assert angle_coverage(np.linspace(0, np.pi / 2, 1000)) == pytest.approx(10 / 36)


def test_near_singular_normal_equations_fail_and_name_the_weak_parameters():
    rng = np.random.default_rng(0)
    J = rng.normal(size=(200, 3))
    J = np.column_stack([J, J[:, 0] + 1e-9 * rng.normal(size=200)])  # 4th unknown = 1st
    report = Observability()
    with pytest.raises(InputError, match="not determined") as exc:
        check_normal_equations(J.T @ J, 4, ["a", "b", "c", "d"], report, 1e12, 1e8)
    assert "a" in str(exc.value) and "d" in str(exc.value)
    report = Observability()
    check_normal_equations(J[:, :3].T @ J[:, :3], 3, ["a", "b", "c"], report, 1e12, 1e8)
    assert report.condition_number < 10 and not report.warnings


def test_good_data_pass_the_checks_with_the_figures_recorded(scene, gt, stations):
    res = _solve(scene, gt, stations)
    o = res.observability
    assert o.condition_number is not None and o.condition_number < 1e6
    assert set(o.stations) == {"s2", "s3"}
    assert all(v["angle_coverage"] == 1.0 and v["inlier_share"] > 0.9 for v in o.stations.values())
    assert min(o.ground_truth["normal_eigenvalues"]) > 0.05
    assert res.to_calibration().model_extra["observability"]["condition_number"] == o.condition_number


def test_a_wrong_basin_is_rejected_not_reported_as_a_small_rms(scene, gt, stations, station_poses):
    """1 m / 30° off and no pose search: the solver converges somewhere wrong; it must say so."""
    T = pose_from_tait_bryan(station_poses["s2"])
    off = T.copy()
    c, s = np.cos(np.radians(30)), np.sin(np.radians(30))
    off[:3, :3] = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]) @ T[:3, :3]
    off[:3, 3] += [0.8, -0.6, 0.0]
    bad = StationData("s2", stations[0].raw, stations[0].theta, off)
    with pytest.raises(ConvergenceError) as exc:
        _solve(scene, gt, [bad, stations[1]], pose_search="off")
    assert isinstance(exc.value, WrongBasinError) or "correspondences" in str(exc.value)


def test_a_retry_after_a_wrong_basin_keeps_only_its_own_warnings(scene, gt, stations, monkeypatch):
    """auto: when solving from the given poses ends in a wrong basin, the poses are searched and
    solved again; what the abandoned attempt warned about is not left in the record."""
    from toolkit.calibration import pipeline

    real, calls = pipeline.check_inliers, []

    def first_fails(name, share, radius_m, report, min_share, warn_share):
        calls.append(name)
        if len(calls) == 1:
            report.warn("abandoned attempt: weak")
            raise WrongBasinError("forced for the test")
        return real(name, share, radius_m, report, min_share, warn_share)

    def given_back(ctx, samples, *args):  # the search itself is not under test: it returns the given poses
        return InitialSearch(None, {st.name: st.pose for st in samples}, {}, np.zeros(0), np.zeros(0), 1.0, 1.0, 0)

    monkeypatch.setattr(pipeline, "check_inliers", first_fails)
    monkeypatch.setattr(pipeline, "search_calibration_poses", given_back)
    # harmonics left to the default: too few points at FAST, so each attempt warns they are off
    res = calibrate_problem(CalibrationProblem(scene.gt, stations, []), SolverConfig(**FAST), ground_truth=gt)
    w = res.observability.warnings
    assert "calibration" in res.pose_searches and len(calls) == 1 + len(stations)
    assert not any(x.startswith("abandoned attempt") for x in w)
    assert sum(x.startswith("encoder harmonics off") for x in w) == 1, w
