"""Atomic outputs and the zarr frame-store schema."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from meshedup.core import store
from meshedup.core.store import StoreError


def _write_store(path: Path, n: int = 5, shard: int = 2) -> np.ndarray:
    data = np.random.default_rng(0).normal(size=(n, 2, 4, 6)).astype(np.float32)
    with store.atomic_dir(path) as tmp:
        g = store.create_group(tmp, {"A": 1.0}, group="s0.25")
        w = store.FrameWriter(g, "features", n, (2, 4, 6), shard, {"channels": ["a", "b"]})
        for frame in data:
            w.append(frame)
        w.close()
    return data


def test_frames_round_trip_with_schema(tmp_path):
    path = tmp_path / "f.zarr"
    data = _write_store(path)
    g = store.open_group(path, "s0.25")
    arr = g["features"]
    assert arr.shape == (5, 2, 4, 6)
    assert arr.chunks == (1, 2, 4, 6) and arr.shards == (2, 2, 4, 6)
    assert tuple(arr.metadata.dimension_names) == store.DIMS_FCYX
    assert g.attrs["A"] == 1.0
    np.testing.assert_array_equal(store.read_frames(arr, slice(None), path), data)
    assert store.channel_index(arr, ["b"], path) == [1]
    with pytest.raises(StoreError, match=r"no channel\(s\) \['c'\]"):
        store.channel_index(arr, ["c"], path)


def test_opens_with_xarray(tmp_path):
    import xarray as xr

    path = tmp_path / "f.zarr"
    data = _write_store(path)
    ds = xr.open_zarr(path, group="s0.25", consolidated=False)
    assert ds["features"].dims == store.DIMS_FCYX
    np.testing.assert_array_equal(ds["features"].values, data)


def test_failed_block_leaves_nothing(tmp_path):
    out = tmp_path / "out"
    with pytest.raises(RuntimeError):
        with store.atomic_dir(out) as tmp:
            (tmp / "half").write_text("x")
            raise RuntimeError("boom")
    assert list(tmp_path.iterdir()) == []


def test_replaces_previous_output_only_when_complete(tmp_path):
    out = tmp_path / "out"
    with store.atomic_dir(out) as tmp:
        (tmp / "v").write_text("1")
    with pytest.raises(KeyboardInterrupt):
        with store.atomic_dir(out) as tmp:
            (tmp / "v").write_text("2")
            raise KeyboardInterrupt
    assert (out / "v").read_text() == "1"


def test_sigkill_leaves_no_output_and_next_run_cleans(tmp_path):
    out = tmp_path / "out.zarr"
    code = (
        "import time, sys\nfrom meshedup.core import store\n"
        f"with store.atomic_dir(r'{out}') as tmp:\n"
        "    (tmp / 'zarr.json').write_text('{}')\n    print('ready', flush=True)\n    time.sleep(60)\n"
    )
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "ready"
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert not out.exists()
    assert [p.name for p in tmp_path.iterdir()] == [f".out.zarr.tmp-{proc.pid}"]
    _write_store(out)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.zarr"]


def test_corrupt_shard_names_the_file(tmp_path):
    path = tmp_path / "f.zarr"
    _write_store(path)
    shard = next(p for p in sorted((path / "s0.25" / "features").rglob("*")) if p.is_file()
                 and p.name != "zarr.json")
    shard.write_bytes(shard.read_bytes()[: shard.stat().st_size // 2])
    arr = store.open_group(path, "s0.25")["features"]
    with pytest.raises(StoreError, match=r"f\.zarr/s0\.25/features: cannot read frames"):
        store.read_frames(arr, slice(0, 2), path)


def test_not_a_store(tmp_path):
    with pytest.raises(StoreError, match="not a zarr v3 store"):
        store.open_group(tmp_path)
    _write_store(tmp_path / "f.zarr")
    with pytest.raises(StoreError, match="no group 's0.5'"):
        store.open_group(tmp_path / "f.zarr", "s0.5")


@pytest.mark.parametrize("group", [None, "s0.25"])
def test_corrupt_member_metadata_names_the_store(tmp_path, group):
    """A truncated zarr.json of an array is a StoreError naming the store when it is opened, not
    a JSONDecodeError (a ValueError, but not bad input's class) when the array is first used."""
    path = tmp_path / "f.zarr"
    _write_store(path)
    (path / "s0.25" / "features" / "zarr.json").write_text("{ truncated")
    with pytest.raises(StoreError, match=rf"{path}: cannot open store \(JSONDecodeError"):
        store.open_group(path, group)


def test_writer_rejects_wrong_frame_shape_and_short_writes(tmp_path):
    g = store.create_group(tmp_path / "g.zarr")
    w = store.FrameWriter(g, "depth", 3, (4, 6), 2)
    with pytest.raises(ValueError, match=r"frame shape \(4, 5\)"):
        w.append(np.zeros((4, 5)))
    w.append(np.zeros((4, 6)))
    with pytest.raises(StoreError, match="wrote 1 of 3 frames"):
        w.close()
    assert tuple(w.array.metadata.dimension_names) == store.DIMS_FYX


def test_scale_group_names():
    assert store.scale_group(0.25) == "s0.25" and store.scale_group(0.5) == "s0.5"
