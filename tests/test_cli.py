"""``meshedup inspect``: store summaries and PNG previews."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from meshedup.apps.cli import _style, channel_stats, main
from meshedup.core.store import FrameWriter, create_group, open_group


def _store(path: Path) -> Path:
    """A feature-like group (3 channels, one signed) and a (frame, y, x) root array."""
    g = create_group(path, {"A": 1.0}, group="s0.5")
    fw = FrameWriter(g, "features", 2, (3, 6, 8), 2, {"channels": ["invdepth", "delta", "valid"]})
    for i in range(2):
        f = np.zeros((3, 6, 8), np.float32)
        f[0, :3] = 0.5 + i
        f[1, :, :4], f[1, :, 4:] = -0.25, 0.75
        f[2, :3] = 1.0
        fw.append(f)
    fw.close()
    root = create_group(path, {"source": "test"})
    dw = FrameWriter(root, "depth", 2, (6, 8), 2, {"units": "m"})
    dw.append(np.full((6, 8), 2.0, np.float32))
    dw.append(np.zeros((6, 8), np.float32))
    dw.close()
    return path


def test_inspect_summarises_channels(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    store = _store(tmp_path / "x.zarr")
    assert main(["inspect", str(store)]) == 0
    out = capsys.readouterr().out
    assert "group /s0.5" in out and "@A: 1.0" in out and "@source: 'test'" in out
    assert "array features: shape [2, 3, 6, 8] float32 dims ['frame', 'channel', 'y', 'x']" in out
    stats = {s["channel"]: s for s in channel_stats(open_group(store, "s0.5")["features"], store)}
    assert stats["invdepth"]["min"] == 0 and stats["invdepth"]["max"] == 1.5
    assert stats["valid"]["valid"] == pytest.approx(0.5)
    assert stats["delta"]["min"] == -0.25 and stats["delta"]["mean"] == pytest.approx(0.25)
    depth = channel_stats(open_group(store)["depth"], store)[0]
    assert depth["valid"] == pytest.approx(0.5) and depth["max"] == 2.0


def test_integer_ids_count_non_negative_as_valid(tmp_path: Path) -> None:
    g = create_group(tmp_path / "i.zarr", group="s1")
    fw = FrameWriter(g, "ids", 1, (2, 2, 2), 1, {"channels": ["camera_id", "laser_id"]}, dtype="int32")
    fw.append(np.array([[[-1, 0], [5, -1]], [[-1, -1], [-1, 7]]], np.int32))
    fw.close()
    stats = channel_stats(open_group(tmp_path / "i.zarr", "s1")["ids"], tmp_path / "i.zarr")
    assert [s["valid"] for s in stats] == [0.5, 0.25]
    assert stats[0]["min"] == -1 and stats[1]["max"] == 7


def test_export_frame_writes_previews(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    store = _store(tmp_path / "x.zarr")
    out = tmp_path / "png"
    assert main(["inspect", str(store), "--export-frame", "1", "--out", str(out)]) == 0
    files = {p.relative_to(out).as_posix() for p in out.rglob("*.png")}
    assert {"s0.5/features/invdepth.png", "s0.5/features/delta.png", "s0.5/features.png",
            "root/depth/depth.png", "root/depth.png"} <= files
    from PIL import Image

    delta = np.asarray(Image.open(out / "s0.5/features/delta.png"))
    left, right = delta[0, 0, :3].astype(int), delta[0, -1, :3].astype(int)
    assert left[2] > left[0] and right[0] > right[2]       # diverging: negative blue, positive red


def test_styles() -> None:
    signed = np.array([[-1.0, 0.5], [0.0, 2.0]])
    assert _style("delta", signed, np.float32)["cmap"] == "RdBu_r"
    st = _style("delta", signed, np.float32)
    assert st["vmin"] == -st["vmax"]
    assert _style("valid", np.array([[0.0, 1.0]]), np.float32)["cmap"] == "gray"
    assert _style("invdepth", np.array([[0.1, 0.5]]), np.float32)["cmap"] == "viridis"


def test_bad_paths_give_clear_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["inspect", str(tmp_path / "nope.zarr")]) == 2
    assert "nope.zarr: not a zarr v3 store" in capsys.readouterr().err
    store = _store(tmp_path / "x.zarr")
    assert main(["inspect", str(store), "--export-frame", "5", "--out", str(tmp_path / "o")]) == 2
    assert "frame 5 out of range" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        main(["inspect", str(store), "--export-frame", "0"])
    assert "--export-frame needs --out DIR" in str(exc.value.code)   # the message, not a bare exit
