"""eq. 13 end to end on the synthetic room: nominal start + azimuth search, joint solve,
validation stations by eq. 3, both mirror models, and the result / JSON content."""

from __future__ import annotations

import numpy as np
import pytest

from toolkit.calibration import (
    CalibrationProblem,
    GroundTruth,
    MirrorParams,
    SolverConfig,
    StationData,
    calibrate_problem,
    register_station,
)
from toolkit.geometry.mirror import axis_pose, project
from toolkit.geometry.se3 import invert_pose, log_se3
from toolkit.geometry.tait_bryan import pose_from_tait_bryan
from toolkit.io.calibration_file import load_calibration, save_calibration

pytestmark = pytest.mark.slow  # full calibrations (~22 s)


@pytest.fixture(scope="module")
def data(scene, station_poses, perturbed):
    STATION_POSES, perturb = station_poses, perturbed
    rng = np.random.default_rng(11)
    truth, stations = {}, []
    for i, name in enumerate(("s2", "s3")):
        T = pose_from_tait_bryan(STATION_POSES[name])
        raw, th, _ = scene.scan(T, 1.0, 0.02, seed=i + 1)
        truth[name] = T
        stations.append(StationData(name, raw, th, perturb(STATION_POSES[name], rng, 0.05, 0.5)))
    Tv = pose_from_tait_bryan(STATION_POSES["s1"])
    raw, th, _ = scene.scan(Tv, 0.5, 0.02, seed=7)
    truth["s1"] = Tv
    validation = [StationData("s1", raw, th, perturb(STATION_POSES["s1"], rng, 0.05, 0.5))]
    exact_raw, exact_theta, exact_livox = scene.scan(Tv, 0.3, 0.0, seed=8)
    gt = GroundTruth.build(scene.gt)
    return dict(stations=stations, validation=validation, truth=truth, gt=gt,
                exact=(exact_raw, exact_theta, exact_livox))


@pytest.fixture(scope="module")
def result(scene, data):
    prob = CalibrationProblem(scene.gt, data["stations"], data["validation"])
    return calibrate_problem(prob, SolverConfig(), ground_truth=data["gt"])


def _livox_errors(res, data):
    raw, theta, livox = data["exact"]
    P = project(raw, theta, res.mirror_plane, axis_pose(*res.axis), res.model)
    return np.linalg.norm(P - livox, axis=1)


def _pose_error(T_est, T_true):
    return (np.linalg.norm(T_est[:3, 3] - T_true[:3, 3]),
            np.rad2deg(np.linalg.norm(log_se3(T_est @ invert_pose(T_true))[3:])))


def test_calibration_from_nominal_design_recovers_the_mirror(scene, data, result):
    # the coarse search found the normal's azimuth about the axis (true 63°) and the tilt (52.1°)
    assert abs(np.rad2deg(result.initial_azimuth_rad) - np.rad2deg(scene.truth_azimuth)) < 2.0
    assert abs(result.initial_tilt_deg - 52.1) < 0.5
    e = _livox_errors(result, data)
    assert np.sqrt(np.mean(e**2)) < 2e-3 and np.percentile(e, 95) < 4e-3
    np.testing.assert_allclose(result.mirror_plane, scene.truth_plane, atol=2e-3)
    np.testing.assert_allclose(result.axis[:2], scene.truth_axis[:2], atol=2e-3)
    np.testing.assert_allclose(result.axis[2:], scene.truth_axis[2:], atol=np.deg2rad(0.05))
    for name in ("s2", "s3"):
        dt, da = _pose_error(result.stations[name].pose, data["truth"][name])
        assert dt < 3e-3 and da < 0.02, (name, dt, da)
    assert result.converged
    assert 0.008 < result.rms_m < 0.02  # point-to-plane residual of 2 cm range noise


def test_validation_station_is_registered_with_the_calibration_fixed(data, result):
    v = result.stations["s1"]
    assert v.role == "validation" and v.n_correspondences > 1000
    dt, da = _pose_error(v.pose, data["truth"]["s1"])
    assert dt < 5e-3 and da < 0.03
    stages = {h.stage for h in result.history}
    assert stages == {"calibration", "validation:s1"}
    assert result.calibration_stations()[0].role == "calibration"


def test_history_covariance_and_json(tmp_path, result):
    cal = [h for h in result.history if h.stage == "calibration"]
    assert len(cal) == result.iterations and cal[0].rms_m > cal[-1].rms_m
    assert [h.radius_m for h in cal] == sorted((h.radius_m for h in cal), reverse=True)
    C = result.covariance
    assert C.shape == (8 + len(result.encoder_harmonics),) * 2 and np.allclose(C, C.T)
    assert np.all(np.linalg.eigvalsh(C) > -1e-18) and np.all(np.diag(C)[3:] > 0)
    # the plane normal's covariance lies in the tangent plane of the unit sphere
    n = result.mirror_plane[:3]
    assert abs(n @ C[:3, :3] @ n) < 1e-6 * np.trace(C[:3, :3])
    path = tmp_path / "calib.json"
    save_calibration(path, result.to_calibration())
    calib = load_calibration(path)
    assert calib.model == "physical" and calib.iterations == result.iterations
    np.testing.assert_allclose(calib.mirror_plane, result.mirror_plane)
    np.testing.assert_allclose(calib.station_pose("s2"), result.stations["s2"].pose, atol=1e-9)
    assert set(calib.stations) == set(result.stations) == {"s1", "s2", "s3"}
    assert calib.stations["s1"].model_extra["role"] == "validation"
    assert calib.stations["s2"].model_extra["role"] == "calibration"
    assert calib.stations["s2"].model_extra["n_correspondences"] == result.stations["s2"].n_correspondences
    assert np.array(calib.stations["s2"].model_extra["covariance_se3"]).shape == (6, 6)
    assert len(calib.model_extra["history"]) == len(result.history)


def test_physical_model_fits_physical_data_better_than_the_paper_form(scene, data, result):
    solver = SolverConfig(max_points_per_station=10000, radius_m=[0.5, 0.1])
    fits = {m: calibrate_problem(CalibrationProblem(scene.gt, data["stations"], [], model=m), solver,
                                 ground_truth=data["gt"]) for m in ("physical", "paper")}
    assert fits["paper"].model == "paper"
    # eq. 11 as printed mislocates every point by −2·P_int: the pose absorbs the mean, not the spread
    assert fits["paper"].rms_m > 1.3 * fits["physical"].rms_m, {m: r.rms_m for m, r in fits.items()}
    assert abs(fits["physical"].rms_m - result.rms_m) < 0.1 * result.rms_m


@pytest.mark.parametrize("method", ["lm", "gn"])
def test_register_station_pose_only_at_gimbal_lock(scene, data, station_poses, perturbed, method):
    """eq. 3 from 0.1 m / 1° off with the true mirror; fi = −90° exactly does no harm."""
    STATION_POSES, perturb = station_poses, perturbed
    rng = np.random.default_rng(5)
    tb = list(STATION_POSES["s1"])
    tb[3:] = [0.0, -np.pi / 2, 0.0]
    T = pose_from_tait_bryan(tb)
    raw, th, _ = scene.scan(T, 0.4, 0.02, seed=21)
    st = StationData("s1", raw, th, perturb(tb, rng, 0.1, 1.0))
    mirror = MirrorParams(scene.truth_plane, scene.truth_axis)
    res, hist = register_station(data["gt"], st, mirror, "physical",
                                 SolverConfig(radius_m=[1.0, 0.5, 0.2, 0.1], method=method))
    dt, da = _pose_error(res.pose, T)
    assert dt < 3e-3 and da < 0.02
    assert res.covariance.shape == (6, 6) and hist[-1].stage == "validation:s1"


@pytest.mark.parametrize("tilt_off, refine", [(0.5, False), (2.0, True)])
def test_initial_mirror_from_the_config(scene, data, tilt_off, refine):
    """A given initial mirror (axis zero) is used as is, or first refined in tilt and azimuth:
    2° off in tilt, used as is, the solver would settle with both stations ~0.2 m low."""
    from toolkit.calibration.initialise import design_from_plane
    from toolkit.geometry.mirror import nominal_mirror_plane

    plane = nominal_mirror_plane(scene.truth_azimuth + 0.01, 52.1 + tilt_off, 0.153)
    np.testing.assert_allclose(design_from_plane(-plane), (scene.truth_azimuth + 0.01, 52.1 + tilt_off, 0.153))
    prob = CalibrationProblem(scene.gt, data["stations"], [], initial=MirrorParams(plane, [0, 0, 0, 0]))
    res = calibrate_problem(prob, SolverConfig(max_points_per_station=20000, refine_initial=refine),
                            ground_truth=data["gt"])
    if refine:
        assert abs(res.initial_tilt_deg - 52.1) < 0.4
    else:
        assert res.initial_azimuth_rad is None and res.initial_tilt_deg is None
    e = _livox_errors(res, data)
    assert np.sqrt(np.mean(e**2)) < 2e-3
    for name in ("s2", "s3"):
        assert _pose_error(res.stations[name].pose, data["truth"][name])[0] < 3e-3


def test_search_finds_azimuth_and_tilt_of_an_off_nominal_mirror(scene, data):
    """Design tilt 2.5° away from the rig's (52.1°): the search recovers azimuth and tilt."""
    from toolkit.calibration.initialise import search_mirror

    rng = np.random.default_rng(0)
    samples = []
    for st in data["stations"]:
        rows = rng.choice(np.flatnonzero(np.linalg.norm(st.raw, axis=1) > 3.0), 2000, replace=False)
        samples.append((st.raw[rows], st.theta[rows], st.pose))
    params, found = search_mirror(data["gt"], samples, np.zeros(4), tilt_deg=54.6, distance_m=0.15,
                                  tilt_range_deg=4.0, cap_m=0.5)
    assert abs(np.rad2deg(found.azimuth_rad - scene.truth_azimuth)) < 1.0
    assert abs(found.tilt_deg - 52.1) < 0.4
    assert found.tried.shape[1] == 3 and found.score_m == found.tried[:, 2].min()
    np.testing.assert_allclose(np.linalg.norm(params.plane[:3]), 1.0)


def test_problem_from_config_reads_files(tmp_path, scene, data):
    """Config → arrays through toolkit.io (CSV logs, PCD), initial values and model carried over."""
    import yaml

    from toolkit.calibration import load_config, problem_from_config
    from toolkit.geometry.tait_bryan import tait_bryan_from_pose
    from toolkit.io.clouds import write_cloud
    from toolkit.io.csvlog import write_log

    st = data["stations"][0]
    write_cloud(tmp_path / "gt.pcd", scene.gt[::50])
    n = 1000
    write_log(tmp_path / "s2.csv", {"x": st.raw[:n, 0], "y": st.raw[:n, 1], "z": st.raw[:n, 2],
                                    "angle": st.theta[:n], "intensity": np.zeros(n), "t": np.arange(n) * 1e-5})
    cfg = {"ground_truth": "gt.pcd", "model": "paper",
           "initial": {"mirror_plane": [float(v) for v in scene.truth_plane], "axis": {"py": 0.001}},
           "stations": [{"name": "s2", "log": "s2.csv",
                         "pose_tait_bryan": [float(v) for v in tait_bryan_from_pose(st.pose)]}]}
    (tmp_path / "calib.yaml").write_text(yaml.safe_dump(cfg))
    prob = problem_from_config(load_config(tmp_path / "calib.yaml"))
    assert prob.model == "paper" and len(prob.ground_truth) == len(scene.gt[::50])
    np.testing.assert_allclose(prob.stations[0].raw, st.raw[:n], atol=1e-6)
    np.testing.assert_allclose(prob.stations[0].pose, st.pose, atol=1e-6)
    np.testing.assert_allclose(prob.initial.plane, scene.truth_plane, atol=1e-9)
    assert prob.initial.axis[0] == 0.001
