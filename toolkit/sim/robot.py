"""A Husky-like ground robot for the mapping simulation (paper §5, Fig. 8).

- `drive_path`: the truth trajectory of base_link following a waypoint path with a pure-pursuit
  controller at about 0.5 m/s, accelerating and braking smoothly, stopping every few tens of
  metres and turning (in place at sharp corners); roll and pitch rock a little with the
  suspension, as on a real floor.
- `wheel_odometry`: what the Husky's velocity controller reports: forward speed and yaw rate
  with a scale error, a yaw-rate bias (skid-steer slip) and noise, integrated in the plane.
- `ahrs`: an AHRS/IMU: roll and pitch with correlated noise of 0.2° (standing) / 0.5° (moving)
  1σ, yaw with a slow drift, gyro and accelerometer readings.
- the filter that fuses these into the "filtered odometry" the paper uses (§5) is
  `toolkit.odometry.ekf_localization`; the simulator calls it, it never depends on the simulator.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from scipy.spatial.transform import Rotation

from toolkit.geometry.trajectory import Trajectory
from toolkit.odometry import AhrsReadings, WheelOdometry
from toolkit.odometry.messages import wrap_angle, yaw_angles

GRAVITY = 9.80665


@dataclasses.dataclass(frozen=True)
class RobotConfig:
    """Motion of the truth path."""

    speed_mps: float = 0.5
    accel_mps2: float = 0.3
    max_yaw_rate: float = 0.5
    yaw_accel: float = 1.0
    lookahead_m: float = 0.8
    turn_in_place_deg: float = 50.0
    stop_every_m: float = 25.0
    stop_s: float = 2.0
    rate_hz: float = 100.0
    wobble_deg: float = 0.4
    max_seconds: float = 3600.0


@dataclasses.dataclass(frozen=True)
class RobotNoise:
    """Errors of the proprioceptive sensors."""

    odom_rate_hz: float = 50.0
    odom_scale_error: float = 0.02
    odom_yaw_scale_error: float = 0.04
    odom_yaw_rate_bias: float = math.radians(0.1)
    odom_v_sigma: float = 0.01
    odom_w_sigma: float = 0.01
    imu_rate_hz: float = 100.0
    ahrs_rp_static_deg: float = 0.2
    ahrs_rp_dynamic_deg: float = 0.5
    ahrs_rp_tau_s: float = 1.0
    ahrs_yaw_drift_deg_per_min: float = 0.5
    ahrs_yaw_sigma_deg: float = 0.05
    gyro_sigma: float = 0.002
    gyro_bias: float = math.radians(0.02)
    accel_sigma: float = 0.02


@dataclasses.dataclass(frozen=True)
class DriveTruth:
    """Truth of a drive: base_link poses, forward speed and yaw rate at `rate_hz`."""

    trajectory: Trajectory
    speed: np.ndarray
    yaw_rate: np.ndarray
    distance: np.ndarray


def drive_path(waypoints: np.ndarray, config: RobotConfig = RobotConfig(), seed: int = 0,
               loop: bool = False, start_s: float = 0.0) -> DriveTruth:
    """Truth trajectory following the polyline `waypoints` (K,2|3) (closed if `loop`).

    Pure pursuit on the path, speed limited by heading error (turns in place beyond
    `turn_in_place_deg`), acceleration-limited, with a stop every `stop_every_m`. The robot
    starts at rest on the first waypoint facing the second. Time starts at `start_s`.
    """
    wp = np.asarray(waypoints, dtype=np.float64)[:, :2]
    if loop:
        wp = np.vstack([wp, wp[:1]])
    if len(wp) < 2:
        raise ValueError("drive_path: need at least two waypoints")
    seg = np.diff(wp, axis=0)
    seg_len = np.linalg.norm(seg, axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg_len)])
    total = float(cum[-1])
    rng = np.random.default_rng(seed)
    phases = rng.uniform(0, 2 * np.pi, 4)

    ds = 0.02
    dense_s = np.linspace(0.0, total, max(int(total / ds), 2) + 1)
    k = np.clip(np.searchsorted(cum, dense_s, side="right") - 1, 0, len(seg) - 1)
    a = np.where(seg_len[k] > 0, (dense_s - cum[k]) / np.maximum(seg_len[k], 1e-12), 0.0)
    dense = wp[k] + a[:, None] * seg[k]
    n_dense = len(dense)
    look = max(int(config.lookahead_m / (total / (n_dense - 1))), 1)

    dt = 1.0 / config.rate_hz
    x, y = float(wp[0, 0]), float(wp[0, 1])
    yaw = math.atan2(seg[0, 1], seg[0, 0])
    v = w = 0.0
    i_prog = 0
    travelled = 0.0
    next_stop = config.stop_every_m
    stop_until = -1.0
    out = []
    t = 0.0
    n_max = int(config.max_seconds * config.rate_hz)
    for _ in range(n_max):
        out.append((t, x, y, yaw, v, w, travelled))
        # progress: nearest dense path sample within the next 2 m (local search)
        win = dense[i_prog:i_prog + 101]
        i_prog += int(np.argmin((win[:, 0] - x) ** 2 + (win[:, 1] - y) ** 2))
        remaining = total - dense_s[i_prog]
        if remaining < 0.05 and abs(v) < 1e-3 and abs(w) < 1e-3:
            break
        tx, ty = dense[min(i_prog + look, n_dense - 1)]
        err = wrap_angle(math.atan2(ty - y, tx - x) - yaw) if remaining > 0.05 else 0.0
        w_des = max(-config.max_yaw_rate, min(config.max_yaw_rate, 1.5 * err))
        if abs(err) > math.radians(config.turn_in_place_deg):
            v_des = 0.0
        else:
            v_des = config.speed_mps * max(0.0, math.cos(err)) ** 2
        # brake to stop at the end and at the scheduled stops
        v_des = min(v_des, math.sqrt(max(0.0, 2 * config.accel_mps2 * max(remaining - 0.02, 0.0))))
        if travelled >= next_stop and stop_until < 0:
            stop_until = t + config.stop_s + v / config.accel_mps2
        if stop_until >= 0:
            if t < stop_until:
                v_des, w_des = 0.0, 0.0
            else:
                stop_until = -1.0
                next_stop += config.stop_every_m
        dv = max(-config.accel_mps2 * dt, min(config.accel_mps2 * dt, v_des - v))
        dw = max(-config.yaw_accel * dt, min(config.yaw_accel * dt, w_des - w))
        v += dv
        w += dw
        yaw_mid = yaw + 0.5 * w * dt
        x += v * math.cos(yaw_mid) * dt
        y += v * math.sin(yaw_mid) * dt
        yaw = wrap_angle(yaw + w * dt)
        travelled += abs(v) * dt
        t += dt
    arr = np.asarray(out)
    tt, xs, ys, yaws, vs, ws, dist = (arr[:, i] for i in range(7))
    amp = math.radians(config.wobble_deg)
    roll = amp * (0.6 * np.sin(2 * np.pi * dist / 2.3 + phases[0]) + 0.4 * np.sin(2 * np.pi * dist / 0.9 + phases[1]))
    pitch = amp * (0.6 * np.sin(2 * np.pi * dist / 3.1 + phases[2]) + 0.4 * np.sin(2 * np.pi * dist / 1.3 + phases[3]))
    poses = np.tile(np.eye(4), (len(tt), 1, 1))
    poses[:, :3, :3] = Rotation.from_euler("ZYX", np.column_stack([np.unwrap(yaws), pitch, roll])).as_matrix()
    poses[:, 0, 3] = xs
    poses[:, 1, 3] = ys
    return DriveTruth(Trajectory(tt + start_s, poses), vs, ws, dist)


def wheel_odometry(truth: DriveTruth, noise: RobotNoise = RobotNoise(), seed: int = 0) -> WheelOdometry:
    """Wheel odometry at `odom_rate_hz`: speed and yaw rate with scale errors, bias and noise,
    integrated in the plane from the true start pose (the odom frame = the world at start)."""
    rng = np.random.default_rng(seed + 101)
    tr = truth.trajectory
    t = np.arange(tr.t[0], tr.t[-1], 1.0 / noise.odom_rate_hz)
    v_true = np.interp(t, tr.t, truth.speed)
    w_true = np.interp(t, tr.t, truth.yaw_rate)
    moving = (np.abs(v_true) > 1e-3) | (np.abs(w_true) > 1e-3)
    v = v_true * (1 + noise.odom_scale_error) + moving * rng.normal(0, noise.odom_v_sigma, len(t))
    w = (w_true * (1 + noise.odom_yaw_scale_error) + moving * noise.odom_yaw_rate_bias * np.sign(v_true + 1e-9)
         + moving * rng.normal(0, noise.odom_w_sigma, len(t)))
    dt = np.diff(t, prepend=t[0])
    yaw0 = yaw_angles(tr.rotations[:1])[0]
    yaw = yaw0 + np.cumsum(w * dt) - w[0] * dt[0]
    yaw_mid = yaw - 0.5 * w * dt
    x = tr.positions[0, 0] + np.cumsum(v * np.cos(yaw_mid) * dt)
    y = tr.positions[0, 1] + np.cumsum(v * np.sin(yaw_mid) * dt)
    poses = np.tile(np.eye(4), (len(t), 1, 1))
    poses[:, :3, :3] = Rotation.from_euler("z", yaw[:, None]).as_matrix()
    poses[:, 0, 3], poses[:, 1, 3], poses[:, 2, 3] = x, y, tr.positions[0, 2]
    return WheelOdometry(t, Trajectory(t, poses), v, w)


def _gauss_markov(rng: np.random.Generator, sigma: np.ndarray, dt: float, tau: float) -> np.ndarray:
    """First-order Gauss-Markov noise with time-varying stationary std `sigma` (vectorised
    with scipy.signal.lfilter for a constant coefficient)."""
    from scipy.signal import lfilter  # 0.9 s to import (scipy.stats): only when noise is drawn

    phi = math.exp(-dt / tau)
    white = rng.normal(0.0, 1.0, len(sigma)) * math.sqrt(1 - phi * phi)
    white[0] = rng.normal()
    unit = lfilter([1.0], [1.0, -phi], white)
    return unit * sigma


def ahrs(truth: DriveTruth, noise: RobotNoise = RobotNoise(), seed: int = 0) -> AhrsReadings:
    """AHRS readings at `imu_rate_hz`: attitude with 0.2°/0.5° (static/moving) roll-pitch noise
    and drifting yaw; gyro with bias and noise; accelerometer (gravity + forward accel)."""
    rng = np.random.default_rng(seed + 202)
    tr = truth.trajectory
    dt = 1.0 / noise.imu_rate_hz
    t = np.arange(tr.t[0], tr.t[-1], dt)
    rot = Rotation.from_matrix(tr.interpolate(t)[:, :3, :3])
    ypr = rot.as_euler("ZYX")
    v = np.interp(t, tr.t, truth.speed)
    w = np.interp(t, tr.t, truth.yaw_rate)
    moving = (np.abs(v) > 0.02) | (np.abs(w) > 0.02)
    sig = np.deg2rad(np.where(moving, noise.ahrs_rp_dynamic_deg, noise.ahrs_rp_static_deg))
    roll = ypr[:, 2] + _gauss_markov(rng, sig, dt, noise.ahrs_rp_tau_s)
    pitch = ypr[:, 1] + _gauss_markov(rng, sig, dt, noise.ahrs_rp_tau_s)
    drift = math.radians(noise.ahrs_yaw_drift_deg_per_min) / 60.0 * rng.choice([-1.0, 1.0])
    yaw = (ypr[:, 0] + drift * (t - t[0])
           + _gauss_markov(rng, np.full(len(t), math.radians(noise.ahrs_yaw_sigma_deg)), dt, 0.5))
    orient = Rotation.from_euler("ZYX", np.column_stack([yaw, pitch, roll]))
    # body angular velocity from consecutive true attitudes
    rel = (rot[:-1].inv() * rot[1:]).as_rotvec() / dt
    omega = np.vstack([rel, rel[-1:]])
    gyro = omega + rng.normal(0, noise.gyro_sigma, omega.shape)
    gyro[:, 2] += noise.gyro_bias
    acc_fwd = np.gradient(v, dt)
    acc = rot.inv().apply(np.tile([0.0, 0.0, GRAVITY], (len(t), 1)))
    acc[:, 0] += acc_fwd
    acc[:, 1] += v * w
    acc += rng.normal(0, noise.accel_sigma, acc.shape)
    return AhrsReadings(t, orient, gyro, acc, moving)


__all__ = ["DriveTruth", "RobotConfig", "RobotNoise", "ahrs", "drive_path", "wheel_odometry"]
