"""params.yaml composes, validates and rejects bad keys with a message naming them."""

from pathlib import Path

import pytest

from meshedup.config import ConfigError, Params, load_params

PARAMS = Path(__file__).resolve().parents[1] / "params.yaml"


def test_default_is_cpu_profile():
    p = load_params(PARAMS)
    assert isinstance(p, Params)
    assert p.profile == "cpu"
    assert p.fusion.voxel_length == pytest.approx(0.2)  # the paper's voxel
    assert p.folds == ["06", "05", "00"]
    assert set(p.folds) <= set(p.data.sequences)


def test_paper_profile_overlays_the_papers_schedule():
    p = load_params(PARAMS, ["profile=paper"])
    assert (p.train.epochs, p.train.epochs_low) == (250, 50)
    assert (p.train.lr, p.train.lr_low) == (1e-4, 1e-5)
    assert p.train.batch_size == 16 and p.train.weight_decay == 1e-6
    assert p.model.width == 1.0 and p.model.blocks == [3, 4, 6, 3]


def test_override_acts_on_default_profile():
    assert load_params(PARAMS, ["train.lr=3e-4"]).train.lr == pytest.approx(3e-4)


def test_command_line_override_wins_over_profile():
    assert load_params(PARAMS, ["profile=paper", "train.epochs=3"]).train.epochs == 3


def test_unknown_key_names_the_key():
    with pytest.raises(ConfigError, match=r"train\.epoch"):
        load_params(PARAMS, ["+train.epoch=3"])


def test_unknown_key_in_file_names_file_and_key(tmp_path):
    bad = tmp_path / "params.yaml"
    bad.write_text(PARAMS.read_text() + "\nstereo_typo:\n  x: 1\n")
    with pytest.raises(ConfigError, match=r"params\.yaml.*stereo_typo"):
        load_params(bad)


def test_wrong_type_names_the_key():
    with pytest.raises(ConfigError, match=r"train\.epochs"):
        load_params(PARAMS, ["train.epochs=many"])


def test_unknown_profile():
    with pytest.raises(ConfigError, match="gpu"):
        load_params(PARAMS, ["profile=gpu"])


def test_missing_file(tmp_path):
    with pytest.raises(ConfigError, match="not found"):
        load_params(tmp_path / "nope.yaml")


@pytest.mark.parametrize("override,match", [
    ("data.source=lidar", "data.source"),
    ("data.source=kitti", "kitti_root"),
    ("render.backend=vulkan", "render.backend"),
    ("folds=[07]", "fold '07'"),
])
def test_cross_field_checks(override, match):
    with pytest.raises(ConfigError, match=match):
        load_params(PARAMS, [override])
