"""Table 1 (planar features) of the validation stations and a cloud-to-cloud histogram against the TLS cloud.

Projects stations s1, s4, s5 with the true calibration (`project`), evaluates the planar
features of sample_data/, each seen from the nearest station (`evaluate planes`), and the C2C
distances of s1 to the TLS cloud (`evaluate c2c`).
Run: python examples/planes_and_c2c.py
"""

import tempfile
from pathlib import Path

import numpy as np

import toolkit
from toolkit.data import sample

tmp = Path(tempfile.mkdtemp())
clouds = [tmp / f"s{i}.parquet" for i in (1, 4, 5)]
for i, cloud in zip((1, 4, 5), clouds, strict=True):
    toolkit.run_project(toolkit.ProjectConfig(log=sample(f"station{i}"), calibration=sample("calibration_truth"),
                                              station=f"s{i}", drop_no_return=True, output=cloud))
planes = toolkit.run_planes(toolkit.PlanesConfig(reference=sample("ground_truth"), clouds=clouds,
                                                 features=sample("features"), stations=["s1", "s4", "s5"],
                                                 stations_from=sample("calibration_truth")))
c2c = toolkit.run_c2c(toolkit.C2CConfig(compared=clouds[0], reference=sample("ground_truth"), max_distance_m=0.5))

for row in planes.rows:
    print(f"{row['feature']}_sigma_sys_mm = {row['sigma_sys_m'] * 1000:.6g}")
    print(f"{row['feature']}_n_sys = {row['n_sys']}")
s = c2c.statistics
print(f"c2c_count = {s['count']}")
print(f"c2c_mean_cm = {s['mean'] * 100:.6g}")
print(f"c2c_median_cm = {s['median'] * 100:.6g}")
counts, edges = np.histogram(c2c.distances, bins=10, range=(0.0, 0.5))
for n, lo in zip(counts, edges, strict=False):
    print(f"  {lo * 100:5.1f} cm  {'#' * int(60 * n / counts.max())}")
