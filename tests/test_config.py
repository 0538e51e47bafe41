"""params.yaml composes, validates and rejects bad keys with a message naming them."""

import shlex
import shutil
from pathlib import Path

import pytest
import yaml

from meshedup.core.config import ConfigError, Params, load_params

PARAMS = Path(__file__).resolve().parents[1] / "params.yaml"


def test_default_is_cpu_profile():
    p = load_params(PARAMS)
    assert isinstance(p, Params)
    assert p.profile == "cpu"
    assert p.fusion.voxel_length == pytest.approx(0.2)  # the paper's voxel
    assert p.folds == ["06", "05", "00"]
    assert set(p.folds) <= set(p.data.sequences)


def _leaves(d: dict, prefix: tuple = ()) -> dict[tuple, object]:
    out = {}
    for k, v in d.items():
        out.update(_leaves(v, prefix + (k,)) if isinstance(v, dict) else {prefix + (k,): v})
    return out


def _get(p: Params, key: tuple) -> object:
    for k in key:
        p = getattr(p, k)
    return p


def test_paper_profile_overlays_the_papers_schedule():
    cpu, paper = load_params(PARAMS), load_params(PARAMS, ["profile=paper"])
    # the paper's schedule and network (Table III; its training section)
    assert (paper.train.epochs, paper.train.epochs_low) == (250, 50)
    assert (paper.train.lr, paper.train.lr_low) == (1e-4, 1e-5)
    assert paper.model.width == 1.0 and paper.model.blocks == [3, 4, 6, 3]
    # every key of profiles.paper takes the profile's value under profile=paper and the
    # section's own value under cpu; the keys whose values differ are the ones that show it
    raw = yaml.safe_load(PARAMS.read_text())
    overlay = _leaves(raw["profiles"]["paper"])
    for key, value in overlay.items():
        base = _leaves(raw[key[0]])[key[1:]]
        assert _get(paper, key) == value, key
        assert _get(cpu, key) == base, key
    differing = {key for key, value in overlay.items() if value != _leaves(raw[key[0]])[key[1:]]}
    assert {("train", "epochs"), ("train", "lr"), ("model", "width"), ("model", "blocks")} <= differing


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
    ("seed_spread=[0]", "seed_spread"),   # train.seed is 0: the same model twice
    ("seed_spread=[1,1]", "seed_spread"),
    ("model.prior=bilateral", r"model\.prior: unknown prior 'bilateral'.*'guided'"),
    ("model.abstain=median", r"model\.abstain: unknown method 'median'.*'guided_fill'"),
    ("model.prior=none", "model.relative needs a model.prior"),
    (["model.prior=none", "model.relative=false", "model.abstain=guided_fill"],
     "model.abstain needs a model.prior"),
    (["model.prior=nearest", "model.abstain=guided_fill"], "model.prior must be one too"),
    ("references.shift_filler=guided", r"references\.shift_filler: unknown filler"),
])
def test_cross_field_checks(override, match):
    with pytest.raises(ConfigError, match=match):
        load_params(PARAMS, override if isinstance(override, list) else [override])


# ----------------------------------------------------------------------------- one source of numbers
def _schema_leaves(cls: type, prefix: str = "") -> dict[str, "dataclasses.Field"]:
    """Every leaf field of the sections reachable from ``cls`` by dataclass-typed fields
    (``{'synth.lidar.rings': Field, ...}``); list elements (``data.kitti_raw`` entries) are
    user data, not sections, and are not walked."""
    import dataclasses
    import typing

    hints = typing.get_type_hints(cls)
    out = {}
    for f in dataclasses.fields(cls):
        key = prefix + f.name
        if dataclasses.is_dataclass(hints[f.name]):
            out[f"{key}"] = f
            out.update(_schema_leaves(hints[f.name], key + "."))
        else:
            out[key] = f
    return out


def test_no_field_has_a_code_default():
    """params.yaml is the only source: no section field carries a default in code."""
    import dataclasses

    leaves = _schema_leaves(Params)
    assert len(leaves) > 200 and "synth.lidar.fov_up" in leaves and "train.epochs" in leaves
    with_default = [k for k, f in leaves.items()
                    if f.default is not dataclasses.MISSING or f.default_factory is not dataclasses.MISSING]
    assert not with_default, f"fields with a code default (put the value in params.yaml): {with_default}"


def test_params_yaml_sets_every_field():
    """Every schema leaf is a key of params.yaml itself (not only reachable after composing)."""
    import dataclasses
    import typing

    raw = yaml.safe_load(PARAMS.read_text())
    absent = []
    for key, f in _schema_leaves(Params).items():
        node = raw
        for part in key.split("."):
            if not isinstance(node, dict) or part not in node:
                absent.append(key)
                break
            node = node[part]
    assert not absent, f"params.yaml lacks {absent}"
    # and the structured schema alone is all missing: nothing can come from code
    from omegaconf import OmegaConf

    schema = OmegaConf.structured(Params)
    assert all(OmegaConf.is_missing(schema, k) for k in schema), "a top-level key has a code default"
    assert {f.name for f in dataclasses.fields(Params)} == set(typing.get_type_hints(Params))


def test_docstring_values_agree_with_params_yaml():
    """The fields whose old code defaults disagreed with params.yaml read params.yaml's values."""
    p = load_params(PARAMS)
    assert p.fusion.laser_pixel_deg_y == pytest.approx(45 / 127, abs=5e-3)  # docstring: 45/127 = 0.35
    assert (p.synth.lidar.rings, p.synth.lidar.fov_up, p.synth.lidar.fov_down) == (128, 22.5, -22.5)
    assert p.fusion.depth_max == p.fusion.laser_depth_max          # docstring: equal in params.yaml


@pytest.mark.parametrize("key", ["fusion.laser_pixel_deg_y", "synth.lidar.rings", "evaluate.finetune_epochs",
                                 "train.device", "profile"])
def test_missing_key_is_an_error_naming_it(key):
    with pytest.raises(ConfigError, match=rf"params\.yaml: missing key '{key}'"):
        load_params(PARAMS, [f"~{key}"])


@pytest.mark.parametrize("line,key", [("  laser_pixel_deg_y:", "fusion.laser_pixel_deg_y"),
                                      ("  kitti_root:", "data.kitti_root")])  # null: Optional, still required
def test_missing_key_in_file_names_file_and_key(tmp_path, line, key):
    bad = tmp_path / "params.yaml"
    lines = PARAMS.read_text().splitlines(keepends=True)
    kept = [ln for ln in lines if not ln.startswith(line)]
    assert len(kept) == len(lines) - 1
    bad.write_text("".join(kept))
    with pytest.raises(ConfigError, match=rf"{tmp_path}/params\.yaml: missing key '{key}'"):
        load_params(bad)


def test_missing_section_is_an_error_naming_it():
    with pytest.raises(ConfigError, match="missing key 'references'"):
        load_params(PARAMS, ["~references"])


def test_sections_cannot_be_built_from_code_defaults():
    from meshedup.core.config import ReferencesConfig, SynthLidarConfig

    for cls in (ReferencesConfig, SynthLidarConfig, Params):
        with pytest.raises(TypeError, match="missing"):
            cls()


def test_params_file_round_trips_through_dvc_set(tmp_path: Path) -> None:
    """``dvc exp run -S key=value`` rewrites params.yaml; the file is kept in the form DVC
    writes, so setting a value changes that line only (no reformatting, no drifting comment)."""
    from dvc.utils.hydra import apply_overrides

    src = Path(__file__).resolve().parents[1] / "params.yaml"
    same, changed = tmp_path / "same.yaml", tmp_path / "changed.yaml"
    shutil.copy(src, same)
    shutil.copy(src, changed)
    apply_overrides(str(same), [f"train.epochs={load_params(src).train.epochs}"])
    assert same.read_text() == src.read_text()
    apply_overrides(str(changed), ["train.epochs=2"])
    diff = [(a, b) for a, b in zip(src.read_text().splitlines(), changed.read_text().splitlines()) if a != b]
    assert len(diff) == 1 and diff[0][1].startswith("  epochs: 2") and "#" in diff[0][1]
    assert len(src.read_text().splitlines()) == len(changed.read_text().splitlines())


def _documented_runs(name: str) -> dict[str, list[str]]:
    """The ``-S`` overrides of every ``dvc exp run -n <name>`` command in the README and the
    docs, by file (a command continued over lines with backslashes)."""
    root = Path(__file__).resolve().parents[1]
    found: dict[str, list[str]] = {}
    for doc in [root / "README.md", *sorted((root / "docs").glob("*.md"))]:
        text = doc.read_text().replace("\\\n", " ")
        for line in text.splitlines():
            words = shlex.split(line.strip()) if f"dvc exp run -n {name} " in line else []
            if words:
                found[f"{doc.name}: {line.strip()[:60]}"] = [w for a, w in zip(words, words[1:]) if a == "-S"]
    return found


def test_the_documented_real_leave_one_out_command_loads(tmp_path: Path) -> None:
    """The README's real leave-one-out command (and docs/kitti.md's copy of it) names keys that
    exist and values that validate: a mistyped key in the one command users copy would stop
    their run only after the data stages; README and docs give the same overrides."""
    runs = _documented_runs("real-loo")
    readme = [v for k, v in runs.items() if k.startswith("README.md")]
    assert len(readme) == 1, runs
    docs = [v for k, v in runs.items() if k.startswith("kitti.md")]
    assert docs and all(v == readme[0] for v in docs), runs
    overrides = [o if not o.startswith("data.real_root=") else f"data.real_root={tmp_path}"
                 for o in readme[0]]
    assert any(o.startswith("data.real_root=") for o in overrides), overrides
    p = load_params(Path(__file__).resolve().parents[1] / "params.yaml", overrides)
    assert p.folds == ["13a", "13b", "09", "04"] and p.data.real_root == str(tmp_path)
    with pytest.raises(ConfigError, match="trian"):
        load_params(Path(__file__).resolve().parents[1] / "params.yaml", [*overrides, "trian.epochs=1"])
