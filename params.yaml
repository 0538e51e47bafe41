# Every number a stage uses. Units and meaning: meshedup/config.py (one docstring per field).
# Profiles: `profile: cpu` (default; whole pipeline in minutes on 2 cores) or `profile: paper`
# (the paper's schedule and full network, for a GPU). A profile is merged over the sections
# below (the sections below *are* the cpu profile, so `-S train.lr=...` acts on it directly);
# switch with `dvc exp run -S profile=paper`, and tune paper's own values with
# `-S profiles.paper.train.epochs=...`.
profile: cpu
profiles:
  cpu: {}   # the sections below are the cpu profile
  paper:
    model:
      width: 1.0
      blocks: [3, 4, 6, 3]
    train:
      epochs: 250
      epochs_low: 50
      lr: 1.0e-4
      lr_low: 1.0e-5
      batch_size: 16
      crops_per_frame: 1
    evaluate:
      finetune_epochs: 50

folds: ["06", "05", "00"]   # held-out sequence of split 1, 2, 3 (the paper's order)

data:
  source: synthetic
  kitti_root: null
  sequences: ["00", "05", "06"]
  A: 1.0
  features: [rgb, invdepth, area, normal, edge_ratio, view_angle]

synth:
  frames: 60
  seeds: {"00": 0, "05": 5, "06": 6}
  image_width: 1241
  image_height: 376
  focal: 718.856
  cx: 607.1928
  cy: 185.2157
  baseline: 0.54
  cam2_offset: 0.06
  step: 1.0
  frame_rate: 10.0
  image_noise: 2.0
  texture_strength: 1.0
  moving_cars: 1
  calib_error_deg: 0.1
  lidar_rings: 64
  lidar_fov_up: 2.0
  lidar_fov_down: -24.9
  lidar_azimuth_steps: 2048
  lidar_max_range: 120.0
  lidar_range_noise: 0.02
  lidar_dropout: 0.05

stereo:
  num_disparities: 128
  block_size: 5
  p1_factor: 8
  p2_factor: 32
  uniqueness_ratio: 10
  speckle_window_size: 100
  speckle_range: 2
  disp12_max_diff: 1
  lr_check: true
  min_depth: 1.0
  max_depth: 60.0
  workers: 1

fusion:
  voxel_length: 0.2
  sdf_trunc: 0.6
  depth_max: 40.0
  laser_depth_max: 80.0
  laser_image_width: 1024
  laser_image_height: 128
  laser_views: 4
  laser_stride: 1
  camera_stride: 4

render:
  backend: pyrender
  platform: egl
  scales: [0.25, 0.5]
  znear: 0.1
  zfar: 200.0
  write_exr: true
  shard_frames: 16
  workers: 1

model:
  width: 0.25
  blocks: [1, 1, 1, 1]
  crelu: true

train:
  scale: 0.25
  epochs: 6
  epochs_low: 2
  lr: 1.0e-3
  lr_low: 1.0e-4
  batch_size: 16
  weight_decay: 1.0e-6
  crop_height: 64
  crop_width: 96
  crops_per_frame: 4
  berhu_c: 0.2
  seed: 0
  num_workers: 0
  threads: 2

evaluate:
  scales: [0.25, 0.5]
  depth_cap: 80.0
  thresholds: [1.25, 1.5625, 1.953125]
  median_filter: 5
  ablation: [rgb, invdepth, area, normal, edge_ratio, view_angle]
  reduced_features: [rgb, invdepth, normal]
  finetune_epochs: 2
