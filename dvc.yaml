# The pipeline (see README "Data flow"). Paths live here, numbers in params.yaml.
# deps list every project file a stage's module imports, at module level or lazily, and the
# package __init__ files on the way (meshedup/core/config.py imports meshedup/depth/fillers.py for its
# checks); tests/test_dvc_deps.py walks the imports and fails on a missing one.
stages:
  synthesize:
    # real inputs (data.inputs, realism.drive) are read where they are; DVC does not watch
    # them: `dvc repro -f synthesize@<seq>` after one changes on disk
    foreach: ${data.sequences}
    do:
      cmd: python -m pipeline.synthesize ${item} data/raw/${item}
      deps:
        - pipeline/__init__.py
        - pipeline/_stage.py
        - pipeline/synthesize.py
        - meshedup/__init__.py
        - meshedup/core/__init__.py
        - meshedup/core/config.py
        - meshedup/core/errors.py
        - meshedup/core/exact.py
        - meshedup/core/isa.py
        - meshedup/core/progress.py
        - meshedup/core/store.py
        - meshedup/io/__init__.py
        - meshedup/io/kitti.py
        - meshedup/io/kitti_raw.py
        - meshedup/render/__init__.py
        - meshedup/render/gl.py
        - meshedup/synth
      params:
        - data.source
        - data.kitti_root
        - data.kitti_raw
        - data.inputs
        - data.inputs_step
        - data.real_root
        - realism.sequence
        - realism.drive
        - realism.calib_dir
        - realism.first
        - realism.last
        - synth
        - render.platform
      outs:
        - data/raw/${item}

  stereo:
    foreach: ${data.sequences}
    do:
      cmd: python -m pipeline.stereo data/raw/${item} data/stereo/${item}.zarr
      deps:
        - pipeline/__init__.py
        - pipeline/_stage.py
        - pipeline/stereo.py
        - meshedup/__init__.py
        - meshedup/core/__init__.py
        - meshedup/core/config.py
        - meshedup/core/errors.py
        - meshedup/core/isa.py
        - meshedup/core/progress.py
        - meshedup/core/store.py
        - meshedup/core/workers.py
        - meshedup/io/__init__.py
        - meshedup/io/kitti.py
        - meshedup/recon/__init__.py
        - meshedup/recon/stereo.py
        - data/raw/${item}
      params:
        - stereo
      outs:
        - data/stereo/${item}.zarr

  fuse:
    foreach: ${data.sequences}
    do:
      cmd: python -m pipeline.fuse ${item} data/raw/${item} data/stereo/${item}.zarr data/fused/${item} --timing data/fused/${item}.timing.json
      deps:
        - pipeline/__init__.py
        - pipeline/_stage.py
        - pipeline/fuse.py
        - meshedup/__init__.py
        - meshedup/core/__init__.py
        - meshedup/core/config.py
        - meshedup/core/errors.py
        - meshedup/core/isa.py
        - meshedup/core/progress.py
        - meshedup/core/store.py
        - meshedup/io/__init__.py
        - meshedup/io/kitti.py
        - meshedup/recon/__init__.py
        - meshedup/recon/fusion.py
        - meshedup/recon/carving.py
        - meshedup/recon/preview.py
        - meshedup/recon/quality.py
        - meshedup/render/__init__.py
        - meshedup/render/gl.py
        - data/raw/${item}
        - data/stereo/${item}.zarr
      params:
        - fusion
        - data.inputs   # a sequence's own camera truncation (config.sequence_fusion)
        - realism.sequence
        - realism.camera_sdf_trunc
        - stereo.min_depth
        - stereo.max_depth
        - render.platform
      outs:
        - data/fused/${item}
        - data/fused/${item}.timing.json:   # wall-clock times: uncached, apart from the cached folder
            cache: false

  render:
    foreach: ${data.sequences}
    do:
      cmd: python -m pipeline.render data/raw/${item} data/fused/${item} data/features/${item}.zarr data/features/${item}/exr
      deps:
        - pipeline/__init__.py
        - pipeline/_stage.py
        - pipeline/render.py
        - meshedup/__init__.py
        - meshedup/core/__init__.py
        - meshedup/core/channels.py
        - meshedup/core/config.py
        - meshedup/core/errors.py
        - meshedup/core/isa.py
        - meshedup/core/progress.py
        - meshedup/core/store.py
        - meshedup/core/workers.py
        - meshedup/io/__init__.py
        - meshedup/io/exr.py
        - meshedup/io/kitti.py
        - meshedup/render
        - data/raw/${item}
        - data/fused/${item}/camera.ply
        - data/fused/${item}/laser.ply
      params:
        - data.A
        - render
        - stereo.num_disparities
        - stereo.min_depth
        - fusion.voxel_length
      outs:
        - data/features/${item}.zarr
        - data/features/${item}/exr

  truth:
    foreach: ${data.sequences}
    do:
      cmd: python -m pipeline.truth data/raw/${item} data/truth/${item}.zarr
      deps:
        - pipeline/__init__.py
        - pipeline/_stage.py
        - pipeline/truth.py
        - meshedup/__init__.py
        - meshedup/core/__init__.py
        - meshedup/core/config.py
        - meshedup/core/errors.py
        - meshedup/core/exact.py
        - meshedup/core/isa.py
        - meshedup/core/store.py
        - meshedup/io/__init__.py
        - meshedup/io/kitti.py
        - meshedup/render/__init__.py
        - meshedup/render/camera.py
        - meshedup/render/gl.py
        - meshedup/synth
        - meshedup/targets/__init__.py
        - meshedup/targets/truth.py
        - data/raw/${item}
      params:
        - data.A
        - render.scales
        - render.znear
        - render.zfar
        - render.shard_frames
      outs:
        - data/truth/${item}.zarr

  groundtruth:
    foreach: ${data.sequences}
    do:
      cmd: python -m pipeline.groundtruth data/features/${item}.zarr data/gt/${item}.zarr --raw data/raw/${item}
      deps:
        - pipeline/__init__.py
        - pipeline/_stage.py
        - pipeline/groundtruth.py
        - meshedup/__init__.py
        - meshedup/core/__init__.py
        - meshedup/core/config.py
        - meshedup/core/errors.py
        - meshedup/core/isa.py
        - meshedup/core/store.py
        - meshedup/io/__init__.py
        - meshedup/io/kitti.py
        - meshedup/targets/__init__.py
        - meshedup/targets/groundtruth.py
        - data/raw/${item}
        - data/features/${item}.zarr
      params:
        - data.A
        - data.laser_support
        - fusion.laser_min_depth
        - fusion.voxel_length
      outs:
        - data/gt/${item}.zarr

  train:
    foreach: ${folds}
    do:
      cmd: python -m pipeline.train --checkpoints data/checkpoints/${item} ${item} data/features data/gt data/models/${item}
      deps:
        - pipeline/__init__.py
        - pipeline/_stage.py
        - pipeline/train.py
        - meshedup/__init__.py
        - meshedup/core/__init__.py
        - meshedup/core/channels.py
        - meshedup/core/config.py
        - meshedup/core/device.py
        - meshedup/core/errors.py
        - meshedup/core/isa.py
        - meshedup/core/store.py
        - meshedup/depth/__init__.py
        - meshedup/depth/fillers.py
        - meshedup/depth/metrics.py
        - meshedup/depth/shift.py
        - meshedup/learn/__init__.py
        - meshedup/learn/data.py
        - meshedup/learn/domain.py
        - meshedup/learn/losses.py
        - meshedup/learn/model.py
        - meshedup/learn/predict.py
        - meshedup/learn/prior.py
        - meshedup/learn/checkpoint.py
        - meshedup/learn/distributed.py
        - meshedup/learn/train.py
        - meshedup/learn/validation.py
        - data/features
        - data/gt
      params:
        - data.features
        - data.sequences
        - realism.sequence
        - data.A
        - model
        - references
        - train
        - evaluate.thresholds
        - render.zfar
        - profile
        - profiles
      outs:
        - data/models/${item}/model.pt
        - data/models/${item}/live/metrics.json:
            cache: false
      plots:
        - data/models/${item}/live/plots/metrics:
            cache: false
            x: step

  seeds:
    # the spread over training seeds: the fold trained again with each seed of seed_spread
    foreach: ${folds}
    do:
      cmd: python -m pipeline.seeds --checkpoints data/checkpoints/${item}_seeds ${item} data/features data/gt data/seeds/${item}
      deps:
        - pipeline/__init__.py
        - pipeline/_stage.py
        - pipeline/seeds.py
        - meshedup/__init__.py
        - meshedup/core/__init__.py
        - meshedup/core/channels.py
        - meshedup/core/config.py
        - meshedup/core/device.py
        - meshedup/core/errors.py
        - meshedup/core/isa.py
        - meshedup/core/store.py
        - meshedup/depth/__init__.py
        - meshedup/depth/fillers.py
        - meshedup/depth/metrics.py
        - meshedup/depth/shift.py
        - meshedup/learn/__init__.py
        - meshedup/learn/data.py
        - meshedup/learn/domain.py
        - meshedup/learn/losses.py
        - meshedup/learn/model.py
        - meshedup/learn/predict.py
        - meshedup/learn/prior.py
        - meshedup/learn/checkpoint.py
        - meshedup/learn/distributed.py
        - meshedup/learn/train.py
        - meshedup/learn/validation.py
        - data/features
        - data/gt
      params:
        - seed_spread
        - data.features
        - data.sequences
        - realism.sequence
        - data.A
        - model
        - references
        - train
        - evaluate.thresholds
        - render.zfar
        - profile
        - profiles
      outs:
        - data/seeds/${item}

  evaluate:
    foreach: ${folds}
    do:
      cmd: python -m pipeline.evaluate ${item} data/models/${item} data/features data/gt data/eval/${item} --truth data/truth --seeds data/seeds/${item} --metrics data/metrics/${item}.json
      deps:
        - pipeline/__init__.py
        - pipeline/_stage.py
        - pipeline/evaluate.py
        - meshedup/__init__.py
        - meshedup/core/__init__.py
        - meshedup/core/channels.py
        - meshedup/core/config.py
        - meshedup/core/device.py
        - meshedup/core/errors.py
        - meshedup/core/isa.py
        - meshedup/core/progress.py
        - meshedup/core/store.py
        - meshedup/depth/__init__.py
        - meshedup/depth/bootstrap.py
        - meshedup/depth/fillers.py
        - meshedup/depth/metrics.py
        - meshedup/depth/scoring.py
        - meshedup/depth/shift.py
        - meshedup/depth/sparsification.py
        - meshedup/eval/__init__.py
        - meshedup/eval/evaluate.py
        - meshedup/eval/figures.py
        - meshedup/eval/seeds.py
        - meshedup/learn/__init__.py
        - meshedup/learn/data.py
        - meshedup/learn/domain.py
        - meshedup/learn/model.py
        - meshedup/learn/predict.py
        - meshedup/learn/prior.py
        - data/models/${item}/model.pt
        - data/seeds/${item}
        - data/features/${item}.zarr
        - data/gt/${item}.zarr
        - data/truth/${item}.zarr
      params:
        - evaluate
        - seed_spread
        - train.seed
        - references
        - data.A
        - data.features
        - render.zfar
        - train.threads
        - train.device
        - profile
        - profiles
      outs:
        - data/eval/${item}/pred.zarr
        - data/eval/${item}/figures
        - data/eval/${item}/details.json:
            cache: false
        - data/eval/${item}/metrics.json:
            cache: false
        - data/eval/${item}/timing.json:
            cache: false
        - data/eval/${item}/seeds.json:
            cache: false
      metrics:   # git-tracked (not cached), so commits and experiments carry them
        - data/metrics/${item}.json:
            cache: false
      plots:
        - data/eval/${item}/plots:
            cache: false
            x: depth_m
            y: corrected_rmse
            x_label: laser depth (m), bin centre
            y_label: inverse-depth RMSE after correction (1/m)

  finetune:
    foreach: ${folds}
    do:
      cmd: python -m pipeline.finetune ${item} data/models/${item} data/features data/gt data/models/${item}_reduced data/eval/${item}_reduced
      deps:
        - pipeline/__init__.py
        - pipeline/_stage.py
        - pipeline/finetune.py
        - meshedup/__init__.py
        - meshedup/core/__init__.py
        - meshedup/core/channels.py
        - meshedup/core/config.py
        - meshedup/core/device.py
        - meshedup/core/errors.py
        - meshedup/core/isa.py
        - meshedup/core/progress.py
        - meshedup/core/store.py
        - meshedup/depth/__init__.py
        - meshedup/depth/bootstrap.py
        - meshedup/depth/fillers.py
        - meshedup/depth/metrics.py
        - meshedup/depth/scoring.py
        - meshedup/depth/shift.py
        - meshedup/depth/sparsification.py
        - meshedup/eval/__init__.py
        - meshedup/eval/evaluate.py
        - meshedup/eval/figures.py
        - meshedup/learn/__init__.py
        - meshedup/learn/data.py
        - meshedup/learn/domain.py
        - meshedup/learn/losses.py
        - meshedup/learn/model.py
        - meshedup/learn/predict.py
        - meshedup/learn/prior.py
        - meshedup/learn/checkpoint.py
        - meshedup/learn/distributed.py
        - meshedup/learn/train.py
        - meshedup/learn/validation.py
        - data/models/${item}/model.pt
        - data/features
        - data/gt
      params:
        - evaluate
        - references
        - data
        - model
        - train
        - render.zfar
        - profile
        - profiles
      outs:
        - data/models/${item}_reduced/model.pt
        - data/eval/${item}_reduced/details.json:
            cache: false
        - data/eval/${item}_reduced/metrics.json:
            cache: false

  remesh:
    foreach: ${folds}
    do:
      cmd: python -m pipeline.remesh ${item} data/features/${item}.zarr data/eval/${item} data/fused/${item} data/raw/${item} data/corrected/${item} --truth data/truth/${item}.zarr
      deps:
        - pipeline/__init__.py
        - pipeline/_stage.py
        - pipeline/remesh.py
        - meshedup/__init__.py
        - meshedup/core/__init__.py
        - meshedup/core/channels.py
        - meshedup/core/config.py
        - meshedup/core/errors.py
        - meshedup/core/isa.py
        - meshedup/core/progress.py
        - meshedup/core/store.py
        - meshedup/depth/__init__.py
        - meshedup/depth/bootstrap.py
        - meshedup/depth/fillers.py
        - meshedup/depth/metrics.py
        - meshedup/depth/scoring.py
        - meshedup/depth/shift.py
        - meshedup/depth/sparsification.py
        - meshedup/eval/__init__.py
        - meshedup/eval/evaluate.py
        - meshedup/eval/figures.py
        - meshedup/eval/mesh_metrics.py
        - meshedup/eval/remesh.py
        - meshedup/io/__init__.py
        - meshedup/io/kitti.py
        - meshedup/learn/__init__.py
        - meshedup/learn/domain.py
        - meshedup/recon/__init__.py
        - meshedup/recon/fusion.py
        - meshedup/recon/carving.py
        - meshedup/recon/preview.py
        - meshedup/recon/quality.py
        - meshedup/render/__init__.py
        - meshedup/render/gl.py
        - data/features/${item}.zarr
        - data/eval/${item}/pred.zarr
        - data/eval/${item}/details.json
        - data/fused/${item}
        - data/raw/${item}
        - data/truth/${item}.zarr
      params:
        - remesh
        - fusion
        - data.inputs   # the fold's own camera truncation, as fused
        - stereo.min_depth
        - data.A
        - references
      outs:
        - data/corrected/${item}

  realism:
    # compares the training sequences with the real drive of realism.sequence (built by the data
    # stages above, like every sequence) and scores every fold's model on it
    cmd: python -m pipeline.realism data/features data/gt data/models data/realism
    deps:
      - meshedup/__init__.py
      - meshedup/core/__init__.py
      - meshedup/core/channels.py
      - meshedup/core/config.py
      - meshedup/core/device.py
      - meshedup/core/errors.py
      - meshedup/core/isa.py
      - meshedup/core/progress.py
      - meshedup/core/store.py
      - meshedup/depth/__init__.py
      - meshedup/depth/bootstrap.py
      - meshedup/depth/fillers.py
      - meshedup/depth/metrics.py
      - meshedup/depth/scoring.py
      - meshedup/depth/shift.py
      - meshedup/depth/sparsification.py
      - meshedup/eval/__init__.py
      - meshedup/eval/evaluate.py
      - meshedup/eval/figures.py
      - meshedup/eval/realism.py
      - meshedup/learn/__init__.py
      - meshedup/learn/data.py
      - meshedup/learn/domain.py
      - meshedup/learn/model.py
      - meshedup/learn/predict.py
      - meshedup/learn/prior.py
      - pipeline/__init__.py
      - pipeline/_stage.py
      - pipeline/realism.py
      - data/features
      - data/gt
      - data/models
    params:
      - realism
      - data
      - render.zfar
      - evaluate
      - references
      - folds
      - train.threads
      - train.device
      - profile
      - profiles
    outs:
      - data/realism/transfer
      - data/realism/realism.json:
          cache: false
      - data/realism/realism.md:
          cache: false

  report:
    cmd: python -m pipeline.report data/eval data/report --metrics data/metrics/mean.json --meshes data/corrected --realism data/realism/realism.json
    deps:
      - pipeline/__init__.py
      - pipeline/_stage.py
      - pipeline/report.py
      - meshedup/__init__.py
      - meshedup/core/__init__.py
      - meshedup/core/channels.py
      - meshedup/core/config.py
      - meshedup/core/errors.py
      - meshedup/core/isa.py
      - meshedup/core/progress.py
      - meshedup/core/store.py
      - meshedup/depth/__init__.py
      - meshedup/depth/bootstrap.py
      - meshedup/depth/fillers.py
      - meshedup/depth/metrics.py
      - meshedup/depth/scoring.py
      - meshedup/depth/shift.py
      - meshedup/depth/sparsification.py
      - meshedup/eval/__init__.py
      - meshedup/eval/evaluate.py
      - meshedup/eval/figures.py
      - meshedup/eval/realism.py
      - meshedup/eval/seeds.py
      - meshedup/learn/__init__.py
      - meshedup/learn/domain.py
      - meshedup/report/__init__.py
      - meshedup/report/meshes.py
      - meshedup/report/summary.py
      - data/eval
      - data/corrected
      - data/realism/realism.json
    params:
      - folds
      - evaluate
      - references
      - data.A
      - data.source
      - data.sequences
      - data.inputs
      - data.inputs_step
      - data.kitti_raw
      - realism.sequence
      - data.features
      - model
      - train.scale
      - profile
      - profiles
    outs:
      - data/report/figures
      - data/report/report.md:
          cache: false
      - data/report/details.json:
          cache: false
      - data/report/metrics.json:
          cache: false
    metrics:
      - data/metrics/mean.json:
          cache: false
