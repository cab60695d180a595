"""Vertical differences of the rig's terrain cloud to the DEM, and two cross sections through it (Figs. 19-21).

Run: python examples/dem_cross_section.py
"""

import toolkit
from toolkit.data import sample

res = toolkit.run_dem(toolkit.DEMConfig(cloud=sample("rig_cloud"), dem=sample("dem"), auto_sections=True))
s = res.statistics

print(f"count = {s['count']}")
print(f"excluded = {s['excluded']}")
print(f"median_dz_cm = {s['median'] * 100:.6g}")
print(f"rms_dz_cm = {s['rms'] * 100:.6g}")
for cs in s["cross_sections"]:
    name = cs["name"].replace("-", "_")
    print(f"{name}_points = {cs['n_points']}")
    print(f"{name}_length_m = {cs['length_m']:.6g}")
    print(f"{name}_median_dz_cm = {cs['dz']['median'] * 100:.6g}")
