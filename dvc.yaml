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
      params:
        - data.source
        - data.kitti_root
        - synth
      outs:
        - data/raw/${item}

  stereo:
    foreach: ${data.sequences}
    do:
      cmd: python -m pipeline.stereo data/raw/${item} data/stereo/${item}.zarr
      deps:
        - pipeline/stereo.py
        - meshedup/stereo.py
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
        - data/raw/${item}
        - data/stereo/${item}.zarr
      params:
        - fusion
      outs:
        - data/fused/${item}

  render:
    foreach: ${data.sequences}
    do:
      cmd: python -m pipeline.render data/raw/${item} data/fused/${item} data/features/${item}.zarr data/features/${item}/exr
      deps:
        - pipeline/render.py
        - meshedup/render
        - data/raw/${item}
        - data/fused/${item}
      params:
        - data.A
        - render
      outs:
        - data/features/${item}.zarr
        - data/features/${item}/exr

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
