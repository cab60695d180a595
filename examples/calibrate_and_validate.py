"""Calibrate the mirror (eq. 13) on stations s2, s3 and validate on s1, s4, s5 (eq. 3).

The calibration YAML of sample_data/ starts from rough station poses and no initial mirror;
the result is compared with the simulator's truth. Run: python examples/calibrate_and_validate.py
"""

import numpy as np

import toolkit
from toolkit.data import sample

res = toolkit.run_calibrate(toolkit.CalibrateConfig(calibration_config=sample("calibration_config")))
calib, fit = res.calibration, res.fits[res.model]
truth = toolkit.load_calibration(sample("calibration_truth"))

print(f"rms_mm = {fit.rms_m * 1000:.6g}")
print(f"validation_rms_mm = {res.statistics['models'][res.model]['validation_rms_m'] * 1000:.6g}")
for s in fit.stations.values():
    print(f"station_{s.name}_rms_mm = {s.rms_m * 1000:.6g}")
normal_err = np.degrees(np.arccos(np.clip(np.dot(calib.mirror_plane[:3], truth.mirror_plane[:3]), -1, 1)))
print(f"mirror_normal_error_deg = {normal_err:.6g}")
print(f"mirror_d_error_mm = {(calib.mirror_plane[3] - truth.mirror_plane[3]) * 1000:.6g}")
