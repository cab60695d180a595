"""A short synthetic mobile-mapping run in the simulator's NPP hall, shared by the mapping tests.

The sensor here is a stand-in with the mirror rig's field of view (a 360° band from −34.5° to
+3.9° elevation, swept at 200 RPM, 2 cm range noise) ray-cast from the truth trajectory of the
robot simulator, so the mapping stages are graded independently of the rig simulator; the
end-to-end test on the real rig simulation is in tests/sim/test_mapping_dataset.py.
"""

from __future__ import annotations

import numpy as np
import pytest

from tests.helpers.mapping import SyntheticRun, band_scan
from toolkit.odometry import ekf_localization
from toolkit.sim.robot import ahrs, drive_path, wheel_odometry


@pytest.fixture(scope="session")
def npp_scene():
    from toolkit.sim.scenes import build_scene

    return build_scene("npp")


@pytest.fixture(scope="session")
def synthetic_run(npp_scene) -> SyntheticRun:
    """A 71 m loop (≈ 150 s) around a block of the hall, 20 000 points/s."""
    wp = np.array([[10.0, 10.0], [40.0, 10.0], [40.0, 16.0], [10.0, 16.0]])
    drive = drive_path(wp, loop=True, seed=2)
    imu = ahrs(drive, seed=2)
    ekf = ekf_localization(wheel_odometry(drive, seed=2), imu)
    ext = np.eye(4)
    ext[:3, 3] = [0.1, 0.0, 0.8]
    t = np.arange(0.0, drive.trajectory.t[-1], 1.0 / 20_000)
    pts, tt = band_scan(npp_scene, drive.trajectory, ext, t, seed=2)
    return SyntheticRun(npp_scene, drive.trajectory, ekf, ext, tt, pts, imu)
