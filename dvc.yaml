# The pipeline (see README "Data flow"). Paths live here, numbers in params.yaml.
stages:
  synthesize:
    foreach: ${data.sequences}
    do:
      cmd: python -m pipeline.synthesize ${item} data/raw/${item}
      deps:
        - pipeline/synthesize.py
        - meshedup/synth
        - meshedup/kitti.py
        - meshedup/render/gl.py
      params:
        - data.source
        - data.kitti_root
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
        - meshedup/stereo.py
        - meshedup/workers.py
        - data/raw/${item}
      params:
        - stereo
      outs:
        - data/stereo/${item}.zarr

  fuse:
    foreach: ${data.sequences}
    do:
      cmd: python -m pipeline.fuse data/raw/${item} data/stereo/${item}.zarr data/fused/${item}
      deps:
        - pipeline/fuse.py
        - meshedup/fusion.py
        - meshedup/quality.py
        - meshedup/preview.py
        - data/raw/${item}
        - data/stereo/${item}.zarr
      params:
        - fusion
        - stereo.min_depth
        - stereo.max_depth
      outs:
        - data/fused/${item}

  render:
    foreach: ${data.sequences}
    do:
      cmd: python -m pipeline.render data/raw/${item} data/fused/${item} data/features/${item}.zarr data/features/${item}/exr
      deps:
        - pipeline/render.py
        - meshedup/render
        - meshedup/exr.py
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
        - meshedup/truth.py
        - meshedup/synth/scene.py
        - meshedup/render/camera.py
        - meshedup/kitti.py
        - meshedup/store.py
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
        - meshedup/train.py
        - meshedup/model.py
        - meshedup/losses.py
        - meshedup/data.py
        - meshedup/predict.py
        - meshedup/prior.py
        - meshedup/references.py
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
      metrics:
        - data/models/${item}/live/metrics.json:
            cache: false
      plots:
        - data/models/${item}/live/plots/metrics:
            cache: false
            x: step

  evaluate:
    foreach: ${folds}
    do:
      cmd: python -m pipeline.evaluate ${item} data/models/${item} data/features data/gt data/eval/${item} --truth data/truth
      deps:
        - pipeline/evaluate.py
        - meshedup/evaluate.py
        - meshedup/metrics.py
        - meshedup/scoring.py
        - meshedup/references.py
        - meshedup/prior.py
        - meshedup/viz.py
        - meshedup/predict.py
        - meshedup/model.py
        - meshedup/data.py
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
      metrics:
        - data/eval/${item}/metrics.json:
            cache: false
        - data/eval/${item}/timing.json:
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
        - meshedup/train.py
        - meshedup/model.py
        - meshedup/losses.py
        - meshedup/data.py
        - meshedup/predict.py
        - meshedup/evaluate.py
        - meshedup/metrics.py
        - meshedup/scoring.py
        - meshedup/references.py
        - meshedup/prior.py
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
      metrics:
        - data/eval/${item}_reduced/metrics.json:
            cache: false

  report:
    cmd: python -m pipeline.report data/eval data/report
    deps:
      - pipeline/report.py
      - meshedup/report.py
      - meshedup/viz.py
      - meshedup/evaluate.py
      - meshedup/scoring.py
      - data/eval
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
    metrics:
      - data/report/metrics.json:
          cache: false
