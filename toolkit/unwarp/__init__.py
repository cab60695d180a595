"""Per-point motion unwarping from a trajectory (paper §5).

- `Trajectory`: world←body poses at times, vectorised SLERP + linear interpolation.
- `unwarp(points, t, trajectory, reference_pose, extrinsic)`: points in the world frame or in a
  submap's reference frame; `distort` is its inverse (for building test streams).
"""

from toolkit.geometry.trajectory import Trajectory  # re-exported: the one trajectory type
from toolkit.unwarp.deskew import distort, unwarp

__all__ = ["Trajectory", "unwarp", "distort"]
