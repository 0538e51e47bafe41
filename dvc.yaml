# The pipeline (see README "Data flow"). Paths live here, numbers in params.yaml.
# deps list every project file a stage's module imports, at module level or lazily, and the
# package __init__ files on the way (meshedup/config.py imports meshedup/references.py for its
# checks); tests/test_dvc_deps.py walks the imports and fails on a missing one.
stages:
  synthesize:
    foreach: ${data.sequences}
    do:
      cmd: python -m pipeline.synthesize ${item} data/raw/${item}
      deps:
        - pipeline/synthesize.py
        - pipeline/__init__.py
        - pipeline/_stage.py
        - meshedup/__init__.py
        - meshedup/config.py
        - meshedup/errors.py
        - meshedup/references.py
        - meshedup/progress.py
        - meshedup/store.py
        - meshedup/synth
        - meshedup/kitti.py
        - meshedup/kitti_raw.py
        - meshedup/render/__init__.py
        - meshedup/render/gl.py
      params:
        - data.source
        - data.kitti_root
        - data.kitti_raw
        - synth
        - render.platform
      outs:
        - data/raw/${item}

  stereo:
    foreach: ${data.sequences}
    do:
      cmd: python -m pipeline.stereo data/raw/${item} data/stereo/${item}.zarr
      deps:
        - pipeline/stereo.py
        - pipeline/__init__.py
        - pipeline/_stage.py
        - meshedup/__init__.py
        - meshedup/config.py
        - meshedup/errors.py
        - meshedup/references.py
        - meshedup/progress.py
        - meshedup/store.py
        - meshedup/stereo.py
        - meshedup/kitti.py
        - meshedup/workers.py
        - data/raw/${item}
      params:
        - stereo
      outs:
        - data/stereo/${item}.zarr

  fuse:
    foreach: ${data.sequences}
    do:
      cmd: python -m pipeline.fuse data/raw/${item} data/stereo/${item}.zarr data/fused/${item} --timing data/fused/${item}.timing.json
      deps:
        - pipeline/fuse.py
        - pipeline/__init__.py
        - pipeline/_stage.py
        - meshedup/__init__.py
        - meshedup/config.py
        - meshedup/errors.py
        - meshedup/references.py
        - meshedup/progress.py
        - meshedup/store.py
        - meshedup/fusion.py
        - meshedup/quality.py
        - meshedup/preview.py
        - meshedup/kitti.py
        - meshedup/render/__init__.py
        - meshedup/render/gl.py
        - data/raw/${item}
        - data/stereo/${item}.zarr
      params:
        - fusion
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
        - pipeline/render.py
        - pipeline/__init__.py
        - pipeline/_stage.py
        - meshedup/__init__.py
        - meshedup/config.py
        - meshedup/errors.py
        - meshedup/references.py
        - meshedup/progress.py
        - meshedup/store.py
        - meshedup/render
        - meshedup/exr.py
        - meshedup/kitti.py
        - meshedup/workers.py
        - data/raw/${item}
        - data/fused/${item}/camera.ply
        - data/fused/${item}/laser.ply
      params:
        - data.A
        - render
      outs:
        - data/features/${item}.zarr
        - data/features/${item}/exr

  truth:
    foreach: ${data.sequences}
    do:
      cmd: python -m pipeline.truth data/raw/${item} data/truth/${item}.zarr
      deps:
        - pipeline/truth.py
        - pipeline/__init__.py
        - pipeline/_stage.py
        - meshedup/__init__.py
        - meshedup/config.py
        - meshedup/errors.py
        - meshedup/references.py
        - meshedup/store.py
        - meshedup/truth.py
        - meshedup/synth
        - meshedup/render/__init__.py
        - meshedup/render/camera.py
        - meshedup/render/gl.py
        - meshedup/kitti.py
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
      cmd: python -m pipeline.groundtruth data/features/${item}.zarr data/gt/${item}.zarr
      deps:
        - pipeline/groundtruth.py
        - pipeline/__init__.py
        - pipeline/_stage.py
        - meshedup/__init__.py
        - meshedup/config.py
        - meshedup/errors.py
        - meshedup/references.py
        - meshedup/store.py
        - meshedup/groundtruth.py
        - data/features/${item}.zarr
      params:
        - data.A
      outs:
        - data/gt/${item}.zarr

  train:
    foreach: ${folds}
    do:
      cmd: python -m pipeline.train --checkpoints data/checkpoints/${item} ${item} data/features data/gt data/models/${item}
      deps:
        - pipeline/train.py
        - pipeline/__init__.py
        - pipeline/_stage.py
        - meshedup/__init__.py
        - meshedup/config.py
        - meshedup/errors.py
        - meshedup/references.py
        - meshedup/store.py
        - meshedup/train.py
        - meshedup/device.py
        - meshedup/model.py
        - meshedup/losses.py
        - meshedup/data.py
        - meshedup/metrics.py
        - meshedup/predict.py
        - meshedup/prior.py
        - meshedup/render/__init__.py
        - meshedup/render/features.py
        - data/features
        - data/gt
      params:
        - data.features
        - data.sequences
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

  evaluate:
    foreach: ${folds}
    do:
      cmd: python -m pipeline.evaluate ${item} data/models/${item} data/features data/gt data/eval/${item} --truth data/truth --metrics data/metrics/${item}.json
      deps:
        - pipeline/evaluate.py
        - pipeline/__init__.py
        - pipeline/_stage.py
        - meshedup/__init__.py
        - meshedup/config.py
        - meshedup/errors.py
        - meshedup/references.py
        - meshedup/progress.py
        - meshedup/store.py
        - meshedup/evaluate.py
        - meshedup/metrics.py
        - meshedup/scoring.py
        - meshedup/prior.py
        - meshedup/viz.py
        - meshedup/predict.py
        - meshedup/device.py
        - meshedup/model.py
        - meshedup/data.py
        - meshedup/render/__init__.py
        - meshedup/render/features.py
        - data/models/${item}/model.pt
        - data/features/${item}.zarr
        - data/gt/${item}.zarr
        - data/truth/${item}.zarr
      params:
        - evaluate
        - references
        - data.A
        - data.features
        - render.zfar
        - train.scale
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
        - pipeline/finetune.py
        - pipeline/evaluate.py
        - pipeline/__init__.py
        - pipeline/_stage.py
        - meshedup/__init__.py
        - meshedup/config.py
        - meshedup/errors.py
        - meshedup/references.py
        - meshedup/progress.py
        - meshedup/store.py
        - meshedup/train.py
        - meshedup/device.py
        - meshedup/model.py
        - meshedup/losses.py
        - meshedup/data.py
        - meshedup/predict.py
        - meshedup/evaluate.py
        - meshedup/metrics.py
        - meshedup/scoring.py
        - meshedup/prior.py
        - meshedup/viz.py
        - meshedup/render/__init__.py
        - meshedup/render/features.py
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
        - pipeline/remesh.py
        - pipeline/__init__.py
        - pipeline/_stage.py
        - meshedup/__init__.py
        - meshedup/config.py
        - meshedup/errors.py
        - meshedup/references.py
        - meshedup/progress.py
        - meshedup/store.py
        - meshedup/remesh.py
        - meshedup/mesh_metrics.py
        - meshedup/evaluate.py
        - meshedup/metrics.py
        - meshedup/scoring.py
        - meshedup/render/features.py
        - meshedup/quality.py
        - meshedup/fusion.py
        - meshedup/kitti.py
        - meshedup/viz.py
        - meshedup/preview.py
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
        - stereo.min_depth
        - train.scale
        - data.A
        - references
      outs:
        - data/corrected/${item}

  realism:
    # the real drive (params realism.drive) is read where it is; like data.source kitti, DVC
    # does not watch it: `dvc repro -f realism` after it changes
    cmd: python -m pipeline.realism data/features data/gt data/models data/realism
    deps:
      - pipeline/realism.py
      - pipeline/__init__.py
      - pipeline/_stage.py
      - meshedup/__init__.py
      - meshedup/config.py
      - meshedup/errors.py
      - meshedup/references.py
      - meshedup/progress.py
      - meshedup/store.py
      - meshedup/realism.py
      - meshedup/real_drive.py
      - meshedup/exr.py
      - meshedup/kitti.py
      - meshedup/kitti_raw.py
      - meshedup/stereo.py
      - meshedup/workers.py
      - meshedup/fusion.py
      - meshedup/quality.py
      - meshedup/preview.py
      - meshedup/groundtruth.py
      - meshedup/render
      - meshedup/evaluate.py
      - meshedup/metrics.py
      - meshedup/scoring.py
      - meshedup/prior.py
      - meshedup/viz.py
      - meshedup/predict.py
      - meshedup/device.py
      - meshedup/model.py
      - meshedup/data.py
      - data/features
      - data/gt
      - data/models
    params:
      - realism
      - data
      - stereo
      - fusion
      - render
      - evaluate
      - references
      - folds
      - train.scale
      - train.threads
      - train.device
      - profile
      - profiles
    outs:
      - data/realism/real
      - data/realism/transfer
      - data/realism/realism.json:
          cache: false
      - data/realism/realism.md:
          cache: false

  report:
    cmd: python -m pipeline.report data/eval data/report --metrics data/metrics/mean.json --meshes data/corrected --realism data/realism/realism.json
    deps:
      - pipeline/report.py
      - pipeline/__init__.py
      - pipeline/_stage.py
      - meshedup/__init__.py
      - meshedup/config.py
      - meshedup/errors.py
      - meshedup/references.py
      - meshedup/progress.py
      - meshedup/store.py
      - meshedup/report.py
      - meshedup/mesh_report.py
      - meshedup/realism.py
      - meshedup/viz.py
      - meshedup/evaluate.py
      - meshedup/metrics.py
      - meshedup/scoring.py
      - meshedup/render/__init__.py
      - meshedup/render/features.py
      - data/eval
      - data/corrected
      - data/realism/realism.json
    params:
      - folds
      - evaluate
      - references
      - data.A
      - data.source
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
