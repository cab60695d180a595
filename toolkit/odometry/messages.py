"""The messages the odometry filter fuses: wheel odometry and AHRS/IMU readings.

Made by the simulator (`toolkit.sim.robot`) and by the bag readers of the map stage alike, so
the filter does not know where its data came from.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from scipy.spatial.transform import Rotation

from toolkit.geometry.trajectory import Trajectory


@dataclasses.dataclass(frozen=True)
class WheelOdometry:
    """Wheel odometry messages: planar pose (world←odom), forward speed, yaw rate."""

    t: np.ndarray
    trajectory: Trajectory
    speed: np.ndarray
    yaw_rate: np.ndarray


@dataclasses.dataclass(frozen=True)
class AhrsReadings:
    """AHRS/IMU messages: orientation (world←imu), angular velocity and acceleration (body)."""

    t: np.ndarray
    orientation: Rotation
    angular_velocity: np.ndarray
    linear_acceleration: np.ndarray
    moving: np.ndarray


def wrap_angle(a: float) -> float:
    """An angle wrapped to [-π, π)."""
    return (a + math.pi) % (2 * math.pi) - math.pi


def yaw_angles(rot: Rotation) -> np.ndarray:
    """Yaw (ZYX Euler, about world Z) of each rotation."""
    return rot.as_euler("ZYX")[:, 0]


__all__ = ["AhrsReadings", "WheelOdometry", "wrap_angle", "yaw_angles"]
