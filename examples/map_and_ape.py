"""Map the NPP-hall loop (unwarp, submaps, NDT, factor graph) and grade the trajectory against the truth (APE).

Run: python examples/map_and_ape.py
"""

import tempfile
from pathlib import Path

import toolkit
from toolkit.data import sample

out = Path(tempfile.mkdtemp()) / "map"
mapped = toolkit.run_map(toolkit.MapStageConfig(map_config=sample("map_config"), output=out))
ape = toolkit.run_trajectory(toolkit.TrajectoryConfig(reference=sample("truth_trajectory"),
                                                      estimate=out / "trajectory_tum.txt", max_diff_s=0.05))

print(f"nodes = {mapped.statistics['nodes']}")
print(f"loop_closures = {mapped.statistics['loop_closures']}")
print(f"map_points = {mapped.statistics['map_points']}")
print(f"ape_rmse_cm = {ape.statistics['ape']['rmse'] * 100:.6g}")
print(f"ape_max_cm = {ape.statistics['ape']['max'] * 100:.6g}")
print(f"rpe_rmse_cm = {ape.statistics['rpe']['rmse'] * 100:.6g}")
