"""Geometry core: SE(3) and so(3), Tait-Bryan poses, planes and the rotating-mirror model."""

from toolkit.geometry.mirror import (
    COUNTS_PER_REV,
    NOMINAL_DISTANCE_M,
    NOMINAL_TILT_DEG,
    axis_pose,
    mirror_plane_at,
    nominal_mirror_plane,
    project,
    project_jacobians,
)
from toolkit.geometry.plane import fit_plane_pca, point_plane_distance, transform_plane
from toolkit.geometry.se3 import (
    exp_se3,
    exp_so3,
    invert_pose,
    log_se3,
    log_so3,
    make_pose,
    skew,
    transform_points,
)
from toolkit.geometry.tait_bryan import pose_from_tait_bryan, rot_x, rot_y, rot_z, tait_bryan_from_pose
from toolkit.geometry.trajectory import Trajectory

__all__ = [
    "COUNTS_PER_REV", "NOMINAL_DISTANCE_M", "NOMINAL_TILT_DEG", "axis_pose", "mirror_plane_at",
    "nominal_mirror_plane", "project", "project_jacobians", "fit_plane_pca", "point_plane_distance",
    "transform_plane", "exp_se3", "exp_so3", "invert_pose", "log_se3", "log_so3", "make_pose", "skew",
    "transform_points", "Trajectory", "pose_from_tait_bryan", "rot_x", "rot_y", "rot_z", "tait_bryan_from_pose",
]
