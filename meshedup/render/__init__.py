"""Feature rasters of meshes seen by a virtual camera (``design.md`` §4).

- :mod:`.camera`: pinhole views, scaled intrinsics, the pixel-centre convention.
- :mod:`.triangles`: meshes, per-triangle geometry, exact id refinement, per-pixel features.
- :mod:`.backends`: which triangle each pixel sees — :mod:`.pyrender_backend` (OpenGL, EGL or
  OSMesa via :mod:`.gl`) or :mod:`.raycast_backend` (open3d, CPU).
- :mod:`.sequence`: a whole sequence at every scale into a zarr store and EXR files.
- :mod:`.features`: channel names and units (the contract with the other stages).
- :mod:`.fixtures`: small synthetic scenes for tests and benchmarks.
"""
