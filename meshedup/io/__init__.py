"""Readers and writers: KITTI odometry and raw layouts, EXR."""
