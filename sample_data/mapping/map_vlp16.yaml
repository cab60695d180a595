# mirrorlidar map config written by `mirrorlidar simulate mapping` (paths relative to this file)
lidar:
  kind: vlp16
  pcap: vlp16.pcap
  time_offset_file: vlp16_time.json
  extrinsic_tait_bryan: [0.25, 0, 1.2, -0, 0, 1.57079633]   # base_link <- VLP-16 (decoded frame)
  min_range_m: 1.0
  max_range_m: 80.0
  decimate: 1
trajectory:
  source: csv            # csv | bag | ekf | kiss_icp
  csv: odometry_filtered.csv
  bag: odometry.bag
  odometry_topic: /odometry/filtered
  wheel_topic: /husky_velocity_controller/odom
  imu_topic: /imu/data
attitude: accelerometer  # roll/pitch priors from the bag's IMU accelerometer (or: imu, trajectory, none)
mapping:
  submap_distance_m: 1.5
  loop_radius_m: 5.0
output:
  map_voxel_m: 0.05
  las: false
