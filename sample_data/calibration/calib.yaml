# simulated calibration experiment (mirrorlidar simulate calibration)
# initial poses are the true ones moved ~5 cm and turned ~0.5 deg; near fi = -90 deg
# that small turn can swing the Tait-Bryan om and ka a lot (gimbal lock)
ground_truth: gt.pcd
model: physical
stations:
- name: s2
  log: station2.csv
  pose_tait_bryan: [13.509954, 6.451136, 1.103643, -0.18367, -1.541021, -0.209118]
- name: s3
  log: station3.csv
  pose_tait_bryan: [16.466418, 6.025555, 0.923182, 0.163771, -1.597433, 0.200206]
validation:
- name: s1
  log: station1.csv
  pose_tait_bryan: [10.993586, 5.188591, 1.001743, 0.492614, -1.562442, 0.465539]
- name: s4
  log: station4.csv
  pose_tait_bryan: [19.03501, 7.013904, 1.182878, 0.015182, -1.561976, -0.01845]
- name: s5
  log: station5.csv
  pose_tait_bryan: [14.956676, 8.49821, 0.975104, 0.459868, -1.586254, 0.488921]
solver:
  iterations: 50
  radius_m: [0.5, 0.3, 0.1]
  min_range_m: 3.0
  voxel_m: 0.1
  residual: point_to_plane
  robust: cauchy
