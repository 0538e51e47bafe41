"""Reconstruction: stereo matching, TSDF fusion, mesh quality, previews."""
