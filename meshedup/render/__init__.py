"""Feature rasters of meshes seen by a virtual camera (README, "Conventions"; :mod:`.camera`).

- :mod:`.camera`: pinhole views, scaled intrinsics, the pixel-centre convention.
- :mod:`.triangles`: meshes, per-triangle geometry, exact id refinement, per-pixel features.
- :mod:`.backends`: which triangle each pixel sees — :mod:`.pyrender_backend` (OpenGL, EGL or
  OSMesa via :mod:`.gl`) or :mod:`.raycast_backend` (open3d, CPU); both build on :mod:`.base`
  (interface, error, local origin), the registry imports them only when opened.
- :mod:`.gl`: the headless OpenGL platform (``render.platform``) and the OpenCV -> OpenGL axis
  flip, for every pyrender user (features, synthetic cameras, fused-mesh previews).
- :mod:`.sequence`: a whole sequence at every scale into a zarr store and EXR files.
- :mod:`.features`: channel names and units (the contract with the other stages).
- :mod:`.fixtures`: small synthetic scenes for tests and benchmarks.
"""
