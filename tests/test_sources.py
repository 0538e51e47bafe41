"""Per-sequence sources (``data.inputs``): synthetic, KITTI odometry and KITTI raw sequences in
one configuration, frame selections, and named errors (meshedup.core.config.sequence_input,
stage synthesize)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from meshedup.core.config import ConfigError, load_params, sequence_input
from meshedup.io import kitti, kitti_raw
from pipeline import synthesize as stage
from pipeline._stage import run_stage

ROOT = Path(__file__).resolve().parents[1]
SNIPPET = ROOT / "tests/data/kitti_raw/2011_09_26/2011_09_26_drive_0013_sync"


def _hydra(v) -> str:
    """A value in Hydra's override grammar (strings quoted)."""
    if isinstance(v, dict):
        return "{" + ",".join(f"{k}:{_hydra(x)}" for k, x in v.items()) + "}"
    return f"'{v}'" if isinstance(v, str) else str(v)


def _params(tmp_path: Path, *extra: str, **inputs):
    over = [*(f"++data.inputs.{k}={_hydra(v)}" for k, v in inputs.items()), f"data.real_root='{tmp_path}'",
            "data.sequences=[" + ",".join(["'00'", *inputs]) + "]", "folds=['00']", *extra]
    return over, load_params("params.yaml", over)


def test_both_layouts_and_synthetic_in_one_configuration(tmp_path):
    kitti_raw.convert(SNIPPET, tmp_path / "odometry", "13")        # the snippet as odometry 13
    over, p = _params(tmp_path,
                      rw={"source": "kitti_raw", "drive": str(SNIPPET), "first": 0, "last": 2, "step": 2},
                      od={"source": "kitti", "root": "odometry", "seq": "13", "first": 1, "last": 2})
    assert sequence_input(p, "00").source == "synthetic"            # not listed: data.source
    assert sequence_input(p, "od").root == str(tmp_path / "odometry")  # relative to real_root
    for seq in ("rw", "od"):
        run_stage("synthesize", stage._paths, stage.main, [seq, str(tmp_path / "raw" / seq), *over])
    rw, od = (kitti.open_raw(tmp_path / "raw" / s).validate() for s in ("rw", "od"))
    assert len(rw) == 2 and len(od) == 2
    # the same real frames, byte for byte: raw frames 0, 2 and odometry frames 1, 2 of 0..2
    assert rw.image_path(2, 1).read_bytes() == (SNIPPET / "image_02/data/0000000002.png").read_bytes()
    assert od.image_path(2, 0).read_bytes() == (SNIPPET / "image_02/data/0000000001.png").read_bytes()
    # each selection's world is the cam0 of its first frame; the step keeps the real motion
    full = kitti_raw.read_drive(SNIPPET)
    np.testing.assert_allclose(od.poses[0], np.eye(4), atol=1e-12)
    np.testing.assert_allclose(od.poses[1], np.linalg.inv(full.poses[1]) @ full.poses[2], atol=1e-9)
    np.testing.assert_allclose(rw.poses[1], full.poses[2], atol=1e-9)
    meta = json.loads((tmp_path / "raw/od/meta.json").read_text())
    assert meta["frames_of"] == {"seq": "13", "first": 1, "last": 2, "step": 1}


def test_a_whole_odometry_sequence_is_read_where_it_is(tmp_path):
    kitti_raw.convert(SNIPPET, tmp_path / "odometry", "13")
    over, _ = _params(tmp_path, od={"source": "kitti", "root": "odometry", "seq": "13"})
    run_stage("synthesize", stage._paths, stage.main, ["od", str(tmp_path / "raw/od"), *over])
    assert not (tmp_path / "raw/od/dataset").exists()
    assert kitti.open_raw(tmp_path / "raw/od").root == tmp_path / "odometry"


def test_inputs_step_sets_every_entrys_step(tmp_path):
    entries = {"rw": {"source": "kitti_raw", "drive": str(SNIPPET), "first": 0, "last": 2, "step": 2},
               "od": {"source": "kitti", "root": "odometry", "first": 1, "last": 2}}
    _, own = _params(tmp_path, **entries)
    assert [sequence_input(own, s).step for s in ("rw", "od")] == [2, 1]  # null: each entry's own
    over, p = _params(tmp_path, "data.inputs_step=3", **entries)
    assert [sequence_input(p, s).step for s in ("rw", "od")] == [3, 3]
    assert sequence_input(p, "00").step == 1                      # not an entry: untouched
    run_stage("synthesize", stage._paths, stage.main, ["rw", str(tmp_path / "raw/rw"), *over])
    rw = kitti.open_raw(tmp_path / "raw/rw").validate()
    assert len(rw) == 1                                            # raw frame 0 of 0..2 at step 3
    with pytest.raises(ConfigError, match=r"data\.inputs_step must be >= 1"):
        _params(tmp_path, "data.inputs_step=0", **entries)


@pytest.mark.parametrize("entry, match", [
    ({"source": "kitti"}, r"data\.inputs\.x: source kitti needs 'root'"),
    ({"source": "kitti_raw", "drive": "d", "first": 3, "last": 1}, r"data\.inputs\.x: frame range 3\.\.1"),
    ({"source": "kitti_raw", "drive": "d", "step": 0}, "step < 1"),
    ({"source": "lidar"}, r"data\.inputs\.x: source must be one of"),
])
def test_bad_entries_are_named(tmp_path, entry, match):
    with pytest.raises(ConfigError, match=match):
        _params(tmp_path, x=entry)


def test_a_selection_beyond_the_files_names_the_file(tmp_path):
    kitti_raw.convert(SNIPPET, tmp_path / "odometry", "13")
    over, _ = _params(tmp_path, od={"source": "kitti", "root": "odometry", "seq": "13", "first": 0, "last": 5})
    with pytest.raises(SystemExit) as exc:
        run_stage("synthesize", stage._paths, stage.main, ["od", str(tmp_path / "raw/od"), *over])
    assert exc.value.code == 2 and not (tmp_path / "raw/od").exists()
