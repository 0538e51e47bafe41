# Every number a stage uses. Units and meaning: meshedup/config.py (one docstring per field).
# Profiles: `profile: cpu` (default; whole pipeline in minutes on 2 cores) or `profile: paper`
# (the paper's schedule and full network, for a GPU). A profile is merged over the sections
# below (the sections below *are* the cpu profile, so `-S train.lr=...` acts on it directly);
# switch with `dvc exp run -S profile=paper`, and tune paper's own values with
# `-S profiles.paper.train.epochs=...`.
# The file is kept in the form `dvc exp run -S` writes (block lists, comments on their own
# line), so setting a value changes that line only (tests/test_config.py).
profile: cpu
profiles:
  cpu: {}   # the sections below are the cpu profile
  paper:
    model:
      width: 1.0
      blocks:
      - 3
      - 4
      - 6
      - 3
      refine: 0   # the paper's FCRN exactly; 16 adds the refinement head of the cpu profile
      skips: false
      prior: none
      relative: false
      confidence: false   # the paper's network exactly (the gate then has only k = 0)
    train:
      epochs: 250
      epochs_low: 50
      lr: 1.0e-4
      lr_low: 1.0e-5
      batch_size: 16
      crops_per_frame: 1
      scale: 0.5
    evaluate:
      finetune_epochs: 50
      channels_last: false   # on the 2-core CPU 0.75-1.84x NCHW's time across runs (bench_eval); not measured on a GPU

# held-out sequence of split 1, 2, 3 (the paper's order)
folds:
- '06'
- '05'
- '00'
seed_spread: []   # further training seeds per fold, for the spread over seeds (stage seeds; docs/results.md)
data:
  source: synthetic
  kitti_root:   # empty = null
  # source kitti_raw: [{drive: <date>/<date>_drive_XXXX_sync, first: 0, last: null}, ...], one per sequence
  kitti_raw: []
  # per-sequence sources: a sequence listed here comes from its entry, whatever `source` says
  # (so synthetic, odometry and raw drives can share one run); entries of sequences not in
  # `sequences` are a catalogue. The real KITTI sequences below are laid out by
  # ../shared/real-kitti/extract.sh under real_root (docs/kitti.md, "Real leave-one-out").
  # the frame step of every inputs entry when set, their own `step` then unused: one override for
  # all (-S data.inputs_step=1), since DVC's -S cannot address entries named 13a or '09'
  inputs_step:   # empty = null: each entry's own step
  real_root:   # the folder extract.sh wrote (an absolute path); empty = null
  inputs:
    13a:
      source: kitti_raw
      drive: raw/2011_09_26/2011_09_26_drive_0013_sync
      first: 0
      last: 71
      step: 2
    13b:
      source: kitti_raw
      drive: raw/2011_09_26/2011_09_26_drive_0013_sync
      first: 72
      last: 143
      step: 2
    '09':
      source: kitti_raw
      drive: raw/2011_09_26/2011_09_26_drive_0009_sync
      first: 0
      last: 50
      step: 2
    '04':
      source: kitti
      root: odometry
      first: 0
      last: 50
      step: 2
  # every sequence the data stages build; the last is realism.sequence, the real drive scored for
  # transfer (never trained on, never a fold)
  sequences:
  - '00'
  - '05'
  - '06'
  - real
  A: 1.0
  # laser-mesh surfaces that are targets (training and scoring): none = every one (the paper);
  # nearest_return = not those nearer than the sequence's nearest Velodyne return in image_2
  # less one fusion.voxel_length (the laser measured nothing there; docs/kitti.md)
  laser_support: none
  features:
  - rgb
  - invdepth
  - area
  - normal
  - edge_ratio
  - view_angle
synth:
  frames: 50
  seeds: {'00': 0, '05': 5, '06': 6}
  seed_base: 0   # a sequence not in seeds, e.g. 07, gets seed_base + 7 (README "Configuration")
  image_width: 1241
  image_height: 376
  focal: 718.856
  cx: 607.1928
  cy: 185.2157
  baseline: 0.54
  grey_baseline: 0.537
  cam2_offset: 0.06
  znear: 0.1
  zfar: 300.0
  step: 1.0
  frame_rate: 10.0
  image_noise: 2.0
  texture_strength: 1.0
  moving_cars: 1
  calib_error_deg: 0.1
  stereo_yaw_deg: 0.04   # calibrated to real KITTI (README "Realism"): the real camera mesh lies ~0.002 1/m behind the laser
  stereo_yaw_spread_deg: 0.0   # domain randomisation: each sequence's yaw uniform in stereo_yaw_deg ± this (docs/kitti.md)
  png_compression: 1
  lidar:
    rings: 128
    fov_up: 22.5
    fov_down: -22.5
    azimuth_steps: 2048
    min_range: 2.0
    max_range: 120.0
    range_noise: 0.02
    dropout: 0.05
    offset:
    - 0.0
    - -0.08
    - -0.27
  vehicle:
    cam0_height: 1.65
    step_jitter: 0.05
    lateral_wobble: 0.15
    yaw_wobble: 1.0
    pitch_roll: 0.3
    wobble_period:
    - 20.0
    - 60.0
    segment_length:
    - 25.0
    - 70.0
    curve_radius:
    - 60.0
    - 200.0
    straight_prob: 0.35
    centreline_step: 0.25
  scene:
    margin_behind: 25.0
    margin_ahead: 90.0
    lanes: 2
    lane_width: 3.5
    parking_width: 2.2
    curb_height: 0.15
    curb_width: 0.2
    sidewalk_width:
    - 2.0
    - 4.0
    yard_depth: 30.0
    setback:
    - 0.0
    - 7.0
    building_length:
    - 8.0
    - 22.0
    building_height:
    - 6.0
    - 20.0
    building_depth:
    - 8.0
    - 14.0
    building_gap:
    - 0.0
    - 8.0
    floor_height:
    - 2.8
    - 3.6
    window_width:
    - 0.9
    - 1.6
    window_height:
    - 1.2
    - 1.8
    pier_min: 0.6
    sill_height: 0.9
    door_width: 1.2
    door_height: 2.2
    relief_depth: 0.2
    cornice: 0.3
    fence_prob: 0.4
    fence_height:
    - 0.9
    - 1.6
    fence_post_spacing: 2.5
    slat_width: 0.08
    slat_gap: 0.07
    slat_depth: 0.02
    car_spacing:
    - 0.8
    - 12.0
    car_length:
    - 3.8
    - 4.9
    car_width:
    - 1.65
    - 1.9
    car_height:
    - 1.4
    - 1.6
    wheel_radius: 0.32
    moving_car_speed:
    - 0.5
    - 1.2
    moving_car_start:
    - 15.0
    - 50.0
    pole_spacing:
    - 15.0
    - 35.0
    pole_height:
    - 4.0
    - 8.0
    pole_radius: 0.08
    tree_spacing:
    - 7.0
    - 25.0
    trunk_height:
    - 1.5
    - 3.0
    trunk_radius:
    - 0.1
    - 0.25
    crown_radius:
    - 1.2
    - 3.0
    bush_prob: 0.5
    bush_radius:
    - 0.4
    - 1.0
    blob_roughness: 0.25
    blob_subdivisions: 2
    cylinder_segments: 10
    strip_step: 1.0
    texture_px: 256
    texture_tile: 3.0
    road_texel: 0.02
    dash_length: 3.0
    dash_period: 12.0
    line_width: 0.12
    brick_size:
    - 0.25
    - 0.075
    paving_slab: 0.3
    panel_size: 1.5
    wall_tints:
    - - 1.0
      - 0.97
      - 0.90
    - - 0.95
      - 0.95
      - 0.95
    - - 1.0
      - 0.92
      - 0.75
    - - 0.95
      - 0.85
      - 0.82
    - - 0.80
      - 0.85
      - 0.90
    - - 0.75
      - 0.75
      - 0.72
    - - 0.98
      - 0.90
      - 0.85
    car_tints:
    - - 0.95
      - 0.95
      - 0.95
    - - 0.12
      - 0.12
      - 0.13
    - - 0.65
      - 0.66
      - 0.68
    - - 0.70
      - 0.10
      - 0.08
    - - 0.12
      - 0.22
      - 0.55
    - - 0.15
      - 0.35
      - 0.20
    - - 0.85
      - 0.80
      - 0.65
    glass_tint:
    - 0.7
    - 0.7
    - 0.75
    pole_tint:
    - 0.6
    - 0.62
    - 0.65
    fence_tint:
    - 0.6
    - 1.0
    car_clearance: 0.16
    car_belt: 0.55
    car_cabin:
    - -0.3
    - 0.2
    car_cabin_inset: 0.06
    tyre_width: 0.22
    axle_inset: 1.3
    pole_curb_offset: 0.5
    pole_arm:
    - 1.5
    - 0.15
    tree_edge_offset: 0.8
    fence_rails:
    - 0.2
    - 0.8
    rail_height: 0.08
  lighting:
    sun_elevation:
    - 20.0
    - 65.0
    sun_intensity:
    - 0.45
    - 0.75
    ambient:
    - 0.3
    - 0.5
    sky_rgb:
    - 0.55
    - 0.7
    - 0.9
    sky_jitter: 0.08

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
  mode: sgbm_3way
  shard_frames: 16

fusion:
  voxel_length: 0.2
  sdf_trunc: 0.6
  camera_sdf_trunc: 0.6
  depth_max: 50.0   # = laser_depth_max: no camera holes built in by configuration (README, "Design decisions")
  laser_depth_max: 50.0
  laser_min_depth: 2.0
  laser_views: 6
  laser_view_fov_deg: 60.0
  laser_fov_up_deg: 22.5
  laser_fov_down_deg: -24.9
  laser_pixel_deg_x: 0.18
  laser_pixel_deg_y: 0.35
  laser_stride: 1
  camera_stride: 4
  carve_views: 0   # free-space carving of both meshes (moving objects' trails; meshedup/recon/carving.py); 0 = off
  carve_ratio: 1.0   # a vertex goes when >= carve_views views see through it, and more than this x the views that see it
  volume_unit_resolution: 16
  prefetch: 2
  quality_pixel_stride: 4
  quality_sample_voxel: 0.1
  completeness_tol: 0.2
  ratio_threshold: 1.25
  preview_frame: 0.3
  preview_back: 6.0
  preview_up: 5.0
  preview_pitch_deg: 20.0
  preview_width: 960
  preview_height: 540
  preview_focal: 500.0
  preview_zfar: 150.0

render:
  backend: pyrender
  platform: egl
  scales:
  - 0.25
  - 0.5
  znear: 0.1
  camera_near: none   # or stereo_range: the camera mesh clipped at the stereo's nearest measurable depth
  zfar: 200.0
  write_exr: true
  shard_frames: 16
  workers: 2   # frame pool: identical output, faster on 2 cores (bench/results.md)

model:
  width: 0.125
  blocks:
  - 2
  - 2
  - 2
  - 2
  crelu: true
  refine: 16   # full-resolution refinement head (meshedup/model.py); chosen on training-data validation (README)
  skips: true      # encoder-decoder skips (meshedup/model.py); chosen on training-data validation (README)
  prior: guided   # the network corrects this method's output: guided (the one-number reference), shifted, a references.fillers name, or none (docs/configuration.md)
  abstain: prior   # what ships where the gate abstains or the model falls back: prior, or another method (guided_fill: the camera surface kept; docs/configuration.md)
  relative: true   # the residual is relative to the filled inverse depth (README)
  confidence: true   # per-pixel confidence channel (Laplace scale of the residual); gates the correction

train:
  scale: 0.25
  per_scale: false   # also train a network at every other evaluate.scales scale, applied there (the paper trains per scale)
  # leave camera-surface pixels off by more than this depth factor out of training (0 = none)
  outlier_ratio: 0
  # ship the prior, not a network that does not beat it on validation frames with any gate
  fallback: true
  gate_on: frames   # what gate and fallback are chosen on: frames (each training sequence's last val_fraction) or sequences (each held out in turn; one training more each)
  # apply the correction where |r| > k b (b: its confidence's expected error); k chosen on
  # validation frames at train.scale among these (0 = everywhere); fine below 0.5, where the
  # real models' |r| / b lies (docs/kitti.md, "Averaged in the train stage")
  gate:
  - 0.0
  - 0.05
  - 0.1
  - 0.15
  - 0.2
  - 0.25
  - 0.3
  - 0.4
  - 0.5
  - 1.0
  - 1.5
  - 2.0
  - 3.0
  epochs: 5   # 5 + 2 at 12 crops per frame: the time budget (README, validation table)
  epochs_low: 2
  lr: 0.001
  lr_low: 1.0e-4
  batch_size: 16
  weight_decay: 1.0e-6
  crop_height: 64
  crop_width: 96
  crops_per_frame: 12   # 3x the crops of 4: the largest validation gain found (README)
  loss: berhu   # or laplace: the confidence's likelihood trains the correction too (needs model.confidence)
  berhu_c: 0.2
  seed: 0
  members: 1   # networks averaged per model (a deep ensemble; member i has seed seed * members + i)
  num_workers: 0
  threads: 2
  val_fraction: 0.1
  hflip: true
  cache_mb: 2048.0
  infer_batch: 4
  device: auto

evaluate:
  scales:
  - 0.25
  - 0.5
  depth_cap: 80.0
  thresholds:
  - 1.25
  - 1.5625
  - 1.953125
  median_filter: 5
  ablation:
  - rgb
  - invdepth
  - area
  - normal
  - edge_ratio
  - view_angle
  reduced_features:
  - rgb
  - invdepth
  - normal
  finetune_epochs: 1   # 12 crops per frame: 1 epoch = 3 of the earlier 4-crop epochs; set for the time budget, not tuned
  range_edges:
  - 0.0
  - 5.0
  - 10.0
  - 20.0
  - 40.0
  - 80.0
  batch_frames: 4
  channels_last: true
  shard_frames: 16
  figure_frames: 3
  timing_repeats: 5
  timing_scale: 0.5
  realism_delta1:
  - 0.70
  - 0.90
  target_rmse_gain: 0.10
  sparsification:   # shares of X removed, least confident first (the confidence's sparsification curve)
  - 0.0
  - 0.1
  - 0.2
  - 0.3
  - 0.4
  - 0.5
  - 0.6
  - 0.7
  - 0.8
  - 0.9
  bootstrap_samples: 2000   # paired bootstrap over frames, network against the strongest reference (meshedup/depth/bootstrap.py)
  bootstrap_seed: 0
  bootstrap_level: 0.95

references:   # non-learnt hole fillers scored beside the network (meshedup/depth/fillers.py)
  fillers:
  - nearest
  - inpaint
  - ipbasic
  inpaint_radius: 3.0
  ipbasic_max_depth: 100.0
  ipbasic_dilate: 5
  ipbasic_close: 5
  ipbasic_small_fill: 7
  ipbasic_large_fill: 31
  ipbasic_median: 5
  ipbasic_extend_top: true
  # one-number references (meshedup/depth/shift.py): the camera surface shifted by the training
  # sequences' median surface error, holes filled by shift_filler; `guided` then smooths it with
  # a colour-guided filter, `guided_fill` smooths only the holes (the shifted surface kept)
  shift_filler: inpaint   # the strongest filler on X on every synthetic fold
  # the offset is the first share of the median whose shift, learnt without a training sequence,
  # lowers no training sequence's camera-surface δ1 (leave one sequence out; none: 0; []: unchecked)
  offset_check:
  - 1.0
  - 0.5
  - 0.25
  guided_radius: 2
  guided_eps: 0.01

remesh:   # re-fusion of corrected inverse depth, mesh scores (meshedup/eval/remesh.py, stage remesh@fold)
  fill_max_px: 8.0
  depth_stride: 1
  taus:
  - 0.1
  - 0.2
  - 0.5
  sample_spacing: 0.1   # tau/2 of the headline tau 0.2 (0.05 = half the smallest: ~1 min per fold, over budget)
  seed: 0
  error_cap: 1.0
  figure_points: 200000

realism:   # training data against a real drive, and transfer to it (meshedup/eval/realism.py, stage realism)
  sequence: real   # the drive's sequence name: one of data.sequences, built by the same stages
  drive: tests/data/kitti_raw/2011_09_26/2011_09_26_drive_0013_sync   # 3 real frames in the repository
  calib_dir:
  first: 0
  last:
  camera_sdf_trunc: 1.5   # real data's camera truncation (README "Camera-mesh completeness")
  spread:
  - 0.1
  - 0.9
  edge_ratio: 1.1
  edge_px: 2
  delta_edges:
  - -0.1
  - -0.05
  - -0.02
  - -0.01
  - -0.005
  - 0.0
  - 0.005
  - 0.01
  - 0.02
  - 0.05
  - 0.1
