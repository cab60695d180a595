"""Load a reference CSV log and project it with the mirror model (eq. 4-12) into the world frame.

Uses the simulated station s1 and the true calibration of sample_data/ (its truth.json is a
calibration file). Prints the point counts and the projected cloud's centroid and extent.
Run: python examples/project_log.py
"""

import numpy as np

import toolkit
from toolkit.data import sample

log = toolkit.read_log(sample("station1"))  # dict of columns x y z angle intensity t
res = toolkit.run_project(toolkit.ProjectConfig(log=sample("station1"), calibration=sample("calibration_truth"),
                                                station="s1", drop_no_return=True))
xyz = res.xyz  # (N, 3) world points of the returned rows

print(f"rows = {len(log['x'])}")
print(f"points = {res.statistics['count']}")
for axis, c, lo, hi in zip("xyz", xyz.mean(axis=0), xyz.min(axis=0), xyz.max(axis=0), strict=True):
    print(f"centroid_{axis} = {c:.6f}")
    print(f"extent_{axis} = {hi - lo:.6f}")
print(f"median_distance_from_centroid = {np.median(np.linalg.norm(xyz - xyz.mean(axis=0), axis=1)):.6f}")
