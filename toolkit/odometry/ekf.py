"""Filtered odometry: an extended Kalman filter like robot_localization's `ekf_localization_node`,
fusing wheel odometry twist and AHRS attitude + gyro yaw rate (paper §5: the "filtered
odometry" that removes motion distortion and gives the pose graph its initial guesses).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from scipy.spatial.transform import Rotation

from toolkit.geometry.trajectory import Trajectory
from toolkit.odometry.messages import AhrsReadings, WheelOdometry, wrap_angle, yaw_angles


@dataclasses.dataclass(frozen=True)
class EkfConfig:
    """Measurement and process noise of the EKF (1σ; process noises per √s).

    The AHRS attitude error is correlated over about a second, so treating every 100 Hz sample
    as independent would let it leak into the filter within a few samples; its variance is
    inflated to the white-noise equivalent σ·√(2τ·rate) (0.5° → about 7°), which leaves the
    short-term attitude to the gyro and the long-term one to the AHRS (a complementary filter).
    """

    odom_v_sigma: float = 0.02
    odom_w_sigma: float = 0.03
    imu_rp_sigma: float = math.radians(7.0)
    imu_yaw_sigma: float = math.radians(3.0)
    gyro_sigma: float = 0.003
    accel_noise: float = 0.5
    rate_noise: float = 0.3
    attitude_noise: float = math.radians(0.001)


# state layout: position 0:3, attitude (roll, pitch, yaw) 3:6, forward speed 6, body rates 7:10
_N = 10


def ekf_localization(odom: WheelOdometry, imu: AhrsReadings, config: EkfConfig = EkfConfig(),
                     initial_pose: np.ndarray | None = None) -> Trajectory:
    """Fuse wheel twist and AHRS attitude + gyro rates with an EKF (robot_localization style).

    State [x, y, z, roll, pitch, yaw, v, ωx, ωy, ωz]: constant-velocity motion in 3-D along the
    body heading, attitude propagated with the body rates; predictions at every IMU sample, wheel
    updates (v, ωz) at the odometry rate, AHRS updates (roll, pitch, yaw, gyro ω). Returns the
    filtered world←base_link trajectory at the IMU times. The loop is over messages (time
    steps), not over points.
    """
    x = np.zeros(_N)
    if initial_pose is not None:
        x[0:3] = initial_pose[:3, 3]
        ypr = Rotation.from_matrix(initial_pose[:3, :3]).as_euler("ZYX")
        x[3], x[4], x[5] = ypr[2], ypr[1], ypr[0]
    else:
        x[0:3] = odom.trajectory.positions[0]
        x[5] = yaw_angles(odom.trajectory.rotations[:1])[0]
        rpy0 = imu.orientation[:1].as_euler("ZYX")[0]
        x[3], x[4] = rpy0[2], rpy0[1]
    P = np.diag([1e-6, 1e-6, 1e-6, 1e-4, 1e-4, 1e-6, 1e-4, 1e-4, 1e-4, 1e-4])
    imu_rpy = imu.orientation.as_euler("ZYX")[:, ::-1]
    h_odom = np.zeros((2, _N))
    h_odom[0, 6] = h_odom[1, 9] = 1.0
    r_odom = np.diag([config.odom_v_sigma**2, config.odom_w_sigma**2])
    h_imu = np.zeros((6, _N))
    for r, c in enumerate((3, 4, 5, 7, 8, 9)):
        h_imu[r, c] = 1.0
    r_imu = np.diag([config.imu_rp_sigma**2, config.imu_rp_sigma**2, config.imu_yaw_sigma**2]
                    + [config.gyro_sigma**2] * 3)
    ti = imu.t
    oi = 0
    n_odom = len(odom.t)
    t_prev = ti[0]
    out = np.empty((len(ti), _N))
    eye = np.eye(_N)
    for k in range(len(ti)):
        tk = ti[k]
        # wheel odometry messages up to tk, each after a prediction to its time
        while oi < n_odom and odom.t[oi] <= tk:
            x, P = _ekf_predict(x, P, odom.t[oi] - t_prev, config)
            t_prev = odom.t[oi]
            innov = np.array([odom.speed[oi] - x[6], odom.yaw_rate[oi] - x[9]])
            x, P = _ekf_update(x, P, innov, h_odom, r_odom, eye)
            oi += 1
        x, P = _ekf_predict(x, P, tk - t_prev, config)
        t_prev = tk
        z = imu_rpy[k]
        g = imu.angular_velocity[k]
        innov = np.array([wrap_angle(z[0] - x[3]), wrap_angle(z[1] - x[4]), wrap_angle(z[2] - x[5]),
                          g[0] - x[7], g[1] - x[8], g[2] - x[9]])
        x, P = _ekf_update(x, P, innov, h_imu, r_imu, eye)
        out[k] = x
    poses = np.tile(np.eye(4), (len(ti), 1, 1))
    poses[:, :3, :3] = Rotation.from_euler("ZYX", np.column_stack([np.unwrap(out[:, 5]), out[:, 4], out[:, 3]])).as_matrix()
    poses[:, :3, 3] = out[:, 0:3]
    return Trajectory(ti, poses)


def _ekf_predict(x: np.ndarray, P: np.ndarray, dt: float, cfg: EkfConfig) -> tuple[np.ndarray, np.ndarray]:
    if dt <= 0:
        return x, P
    roll, pitch, yaw, v = x[3], x[4], x[5], x[6]
    wx, wy, wz = x[7], x[8], x[9]
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp, cy, sy = math.cos(pitch), math.sin(pitch), math.cos(yaw), math.sin(yaw)
    tp = sp / cp
    x = x.copy()
    x[0] += v * cp * cy * dt
    x[1] += v * cp * sy * dt
    x[2] += -v * sp * dt
    # Euler-angle rates from body rates (ZYX convention)
    x[3] = wrap_angle(roll + (wx + (wy * sr + wz * cr) * tp) * dt)
    x[4] = wrap_angle(pitch + (wy * cr - wz * sr) * dt)
    x[5] = wrap_angle(yaw + (wy * sr + wz * cr) / cp * dt)
    F = np.eye(_N)
    F[0, 4], F[0, 5], F[0, 6] = -v * sp * cy * dt, -v * cp * sy * dt, cp * cy * dt
    F[1, 4], F[1, 5], F[1, 6] = -v * sp * sy * dt, v * cp * cy * dt, cp * sy * dt
    F[2, 4], F[2, 6] = -v * cp * dt, -sp * dt
    F[3, 7], F[3, 8], F[3, 9] = dt, sr * tp * dt, cr * tp * dt
    F[4, 8], F[4, 9] = cr * dt, -sr * dt
    F[5, 8], F[5, 9] = sr / cp * dt, cr / cp * dt
    q = np.empty(_N)
    q[0:3] = 1e-6 * dt
    q[3:6] = cfg.attitude_noise**2 * dt
    q[6] = cfg.accel_noise**2 * dt
    q[7:10] = cfg.rate_noise**2 * dt
    P = F @ P @ F.T + np.diag(q)
    return x, P


def _ekf_update(x: np.ndarray, P: np.ndarray, innov: np.ndarray, H: np.ndarray, R: np.ndarray,
                eye: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    S = H @ P @ H.T + R
    K = np.linalg.solve(S, H @ P).T
    x = x + K @ innov
    x[3:6] = [(a + math.pi) % (2 * math.pi) - math.pi for a in x[3:6]]
    IKH = eye - K @ H
    P = IKH @ P @ IKH.T + K @ R @ K.T
    return x, P


__all__ = ["EkfConfig", "ekf_localization"]
