# planar features like Table 1 (world frame of gt.pcd)
# A: wall, far, about 55 m
# B: wall, close, about 6 m
# C: floor, close, about 4 m
# D: wall, close, about 4 m
# E: wall, middle, about 16 m
# F: wall, middle, about 35 m
features:
- name: A
  box: [69.7, 3.0, 0.3, 70.05, 21.0, 2.7]
- name: B
  box: [13.0, -0.05, 0.3, 17.0, 0.3, 2.7]
- name: C
  box: [17.5, 6.8, -0.05, 19.5, 8.8, 0.05]
- name: D
  box: [11.95, 2.2, 0.3, 12.3, 4.3, 2.7]
- name: E
  box: [-0.05, 8.5, 0.3, 0.3, 11.5, 2.7]
- name: F
  box: [49.7, 0.5, 0.3, 50.05, 3.0, 2.7]
