"""Odometry for the mapping stage: the sensor messages and the EKF that fuses them.

- `WheelOdometry`, `AhrsReadings`: the messages (from a bag or from the simulator).
- `ekf_localization(odom, imu, EkfConfig())`: world←base_link filtered odometry (`Trajectory`).
"""

from toolkit.odometry.ekf import EkfConfig, ekf_localization
from toolkit.odometry.messages import AhrsReadings, WheelOdometry

__all__ = ["AhrsReadings", "EkfConfig", "WheelOdometry", "ekf_localization"]
