"""EXR frames: named float32 channels and header metadata read back bit-exact."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from meshedup.io.exr import ExrError, frame_path, read_frame, write_frame
from meshedup.core.channels import CHANNELS


def _frame(h: int = 12, w: int = 20) -> np.ndarray:
    rng = np.random.default_rng(3)
    f = rng.standard_normal((len(CHANNELS), h, w)).astype(np.float32)
    f[:, :2] = 0.0
    f[0, 5, 5] = np.float32(np.nextafter(np.float32(1), np.float32(2)))   # one ulp above 1
    return f


def test_round_trip_is_bit_exact(tmp_path: Path) -> None:
    feats = _frame()
    K = np.array([[179.7, 0, 151.9], [0, 180.1, 46.1], [0, 0, 1]])
    pose = np.eye(4)
    pose[:3, 3] = [1.25, -0.5, 300.125]
    path = frame_path(tmp_path, 0.25, 7)
    assert path == tmp_path / "s0.25" / "000007.exr"
    write_frame(path, feats, CHANNELS, K=K, pose=pose, A=1.0, scale=0.25, frame=7)
    chans, header = read_frame(path)
    assert sorted(chans) == sorted(CHANNELS)
    for k, name in enumerate(CHANNELS):
        assert chans[name].dtype == np.float32 and chans[name].shape == (12, 20)
        assert chans[name].tobytes() == feats[k].tobytes(), name
    np.testing.assert_array_equal(header["K"], K)
    np.testing.assert_array_equal(header["pose"], pose)
    assert header["scale"] == 0.25 and header["frame"] == 7 and header["A"] == 1.0
    assert "m^2" in header["units"]
    assert not list(tmp_path.rglob(".*tmp-*"))


def test_plain_openexr_sees_named_channels(tmp_path: Path) -> None:
    import OpenEXR

    path = tmp_path / "f.exr"
    write_frame(path, _frame(), CHANNELS, K=np.eye(3), pose=np.eye(4), A=2.0, scale=0.5, frame=0)
    with OpenEXR.File(str(path), separate_channels=True) as f:
        names = set(f.channels())
        kinds = {v.type() for v in f.channels().values()}
    assert {"invdepth", "area", "normal.X", "normal.Y", "normal.Z", "edge_ratio"} <= names
    assert kinds == {OpenEXR.FLOAT}


def test_bad_input(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match=r"\(C=16, H, W\)"):
        write_frame(tmp_path / "a.exr", np.zeros((3, 4, 4), np.float32), CHANNELS,
                    K=np.eye(3), pose=np.eye(4), A=1.0, scale=1.0, frame=0)
    with pytest.raises(ValueError, match="pose"):
        write_frame(tmp_path / "a.exr", _frame(), CHANNELS, K=np.eye(3), pose=np.eye(3), A=1.0,
                    scale=1.0, frame=0)
    assert not (tmp_path / "a.exr").exists()
    with pytest.raises(ExrError, match="missing.exr: EXR file not found"):
        read_frame(tmp_path / "missing.exr")
    (tmp_path / "bad.exr").write_bytes(b"not an exr")
    with pytest.raises(ExrError, match="bad.exr: unreadable"):
        read_frame(tmp_path / "bad.exr")
