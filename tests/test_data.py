"""Dataset over the stores: channel selection, train-only normalisation, crops, padding, errors."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from fixtures_learning import TINY_OVERRIDES, learnable_frames, write_feature_store, write_sequences
from meshedup.core import store
from meshedup.core.config import load_params
from meshedup.learn.data import (CropDataset, DataError, FrameDataset, NormStats, SequenceFrames, compute_stats,
                           expand_features, split_frames)
from meshedup.targets.groundtruth import build_groundtruth
from meshedup.core.channels import CHANNELS
from meshedup.learn.train import fold_stores, train_fold

FEATURES = ["rgb", "invdepth", "area", "normal", "edge_ratio", "view_angle"]


@pytest.fixture
def stores(tmp_path: Path) -> tuple[Path, Path]:
    return write_sequences(tmp_path, n=4, h=36, w=44)


def sources(fdir: Path, gdir: Path, seqs: list[str], cache_mb: float = 100.0) -> list[SequenceFrames]:
    ch = expand_features(FEATURES)
    return [SequenceFrames(fdir / f"{s}.zarr", gdir / f"{s}.zarr", 0.25, ch, cache_mb) for s in seqs]


def test_stats_are_over_valid_training_pixels(stores: tuple[Path, Path]) -> None:
    fdir, gdir = stores
    src = sources(fdir, gdir, ["00", "05"])
    frames = [[0, 1, 2], [0, 1, 2]]
    stats = compute_stats(src, frames)
    # independent numpy computation on the raw store arrays
    raw = [np.asarray(store.open_group(fdir / f"{s}.zarr", "s0.25")["features"][:3]) for s in ("00", "05")]
    ch = expand_features(FEATURES)
    idx = [CHANNELS.index(c) for c in ch]
    vals = np.concatenate([r[:, idx].transpose(1, 0, 2, 3)[:, r[:, CHANNELS.index("valid")] > 0.5]
                           for r in raw], axis=1)
    np.testing.assert_allclose(stats.mean, vals.mean(axis=1), rtol=1e-5, atol=1e-7)
    std = vals.std(axis=1)
    std[std < 1e-12] = 1.0  # constant channels (normal.X/Y of a fronto-parallel plane)
    np.testing.assert_allclose(stats.std, std, rtol=1e-4, atol=1e-6)
    assert stats.channels == ch


def test_fold_never_reads_held_out_store(stores: tuple[Path, Path], tmp_path: Path) -> None:
    """Training set-up of fold 06 must not touch data of 06: corrupt its stores and the fold
    still trains, with normalisation equal to that of 00 and 05 alone."""
    fdir, gdir = stores
    p = load_params("params.yaml", TINY_OVERRIDES + ["train.epochs=1", "train.epochs_low=0"])
    for d in (fdir / "06.zarr", gdir / "06.zarr"):
        shutil.rmtree(d)
        d.mkdir()
        (d / "zarr.json").write_text("garbage")
    feats, gts = fold_stores(p, "06", fdir, gdir)
    assert [f.name for f in feats] == ["00.zarr", "05.zarr"]
    res = train_fold(p, "06", fdir, gdir, tmp_path / "m06")
    saved = torch.load(res.model_path, weights_only=True)
    from meshedup.learn.prior import Prior, input_channels

    prior = Prior.from_params(p, saved.get("prior_offset") or 0.0)  # a one-number prior's offset too
    ch = input_channels(expand_features(FEATURES), prior)
    src = [SequenceFrames(fdir / f"{s}.zarr", gdir / f"{s}.zarr", 0.25, ch, 100.0, prior) for s in ("00", "05")]
    tr = [split_frames(s.n_frames, p.train.val_fraction)[0] for s in src]
    np.testing.assert_allclose(saved["norm"]["mean"], compute_stats(src, tr).mean, rtol=1e-6)
    # and the corrupt store really is unreadable: the test would fail had it been opened
    with pytest.raises(store.StoreError, match="06.zarr"):
        sources(fdir, gdir, ["06"])


def test_split_is_tail_of_training_sequence() -> None:
    assert split_frames(10, 0.2) == (list(range(8)), [8, 9])
    assert split_frames(3, 0.0) == ([0, 1, 2], [])
    with pytest.raises(DataError):
        split_frames(3, 1.0)


def test_crops_seeded_per_epoch_and_mirrored(stores: tuple[Path, Path]) -> None:
    fdir, gdir = stores
    src = sources(fdir, gdir, ["00"])
    stats = compute_stats(src, [[0, 1, 2, 3]])
    ds = CropDataset(src, [[0, 1]], stats, 32, 32, 3, seed=7)
    assert len(ds) == 6
    x, d, m = ds[0]
    assert x.shape == (len(stats.channels), 32, 32) and d.shape == (32, 32) and m.dtype == torch.bool
    ds.set_epoch(1)
    e1 = (ds.y0.copy(), ds.x0.copy(), ds.flip.copy())
    ds.set_epoch(2)
    assert not (np.array_equal(e1[0], ds.y0) and np.array_equal(e1[1], ds.x0))
    ds2 = CropDataset(src, [[0, 1]], stats, 32, 32, 3, seed=7)
    ds2.set_epoch(1)
    assert np.array_equal(ds2.y0, e1[0]) and np.array_equal(ds2.flip, e1[2])
    # a mirrored crop equals the reversed un-mirrored crop, with normal.X negated
    j = int(np.flatnonzero(ds2.flip)[0])
    a = ds2[j]
    ds2.flip[j] = False
    b = ds2[j]
    sign = torch.tensor([-1.0 if c == "normal.X" else 1.0 for c in stats.channels])[:, None, None]
    torch.testing.assert_close(a[0], b[0].flip(-1) * sign)
    torch.testing.assert_close(a[1], b[1].flip(-1))


def test_lazy_equals_cached(stores: tuple[Path, Path]) -> None:
    fdir, gdir = stores
    cached, lazy = sources(fdir, gdir, ["05"], 100.0)[0], sources(fdir, gdir, ["05"], 0.0)[0]
    assert cached.cached and not lazy.cached
    stats = compute_stats([cached], [[0, 1]])
    assert np.array_equal(stats.mean, compute_stats([lazy], [[0, 1]]).mean)
    a, b = CropDataset([cached], [[0, 1]], stats, 32, 32, 2, 0), CropDataset([lazy], [[0, 1]], stats, 32, 32, 2, 0)
    for j in range(len(a)):
        for u, v in zip(a[j], b[j]):
            assert torch.equal(u, v)


def test_full_frames_padded_to_stride(stores: tuple[Path, Path]) -> None:
    fdir, gdir = stores
    src = sources(fdir, gdir, ["00"])
    stats = compute_stats(src, [[0, 1]])
    x, d, m = FrameDataset(src, [[2, 3]], stats)[1]
    assert x.shape[-2:] == (64, 64) and d.shape == (64, 64)
    assert not m[36:].any() and not m[:, 44:].any()  # padding never counts
    raw_d, raw_m = src[0].target(3)
    assert np.array_equal(d[:36, :44].numpy(), raw_d) and np.array_equal(m[:36, :44].numpy(), raw_m)


def test_bad_inputs(stores: tuple[Path, Path], tmp_path: Path) -> None:
    fdir, gdir = stores
    with pytest.raises(DataError, match="unknown feature"):
        expand_features(["rgb", "colour"])
    # a store lacking a requested channel: the error names the store and the channel
    chans = [c for c in CHANNELS if c != "area"]
    x = learnable_frames(2, 36, 44)[:, [CHANNELS.index(c) for c in chans]]
    write_feature_store(tmp_path / "noarea.zarr", {0.25: x}, channels=chans)
    with pytest.raises(store.StoreError, match=r"noarea.zarr.*\['area'\]"):
        SequenceFrames(tmp_path / "noarea.zarr", None, 0.25, expand_features(FEATURES))
    # a scale that was not rendered
    with pytest.raises(store.StoreError, match="no group 's0.5'"):
        SequenceFrames(fdir / "00.zarr", gdir / "00.zarr", 0.5, ["rgb.R"])
    # empty training set of a fold
    p = load_params("params.yaml", ["data.sequences=[06]", "folds=[06]"])
    with pytest.raises(DataError, match="training set is empty"):
        fold_stores(p, "06", fdir, gdir)
    # channels that disagree with saved normalisation
    src = sources(fdir, gdir, ["00"])
    wrong = NormStats(["rgb.R"], [0.0], [1.0])
    with pytest.raises(DataError, match="disagree with the saved normalisation"):
        CropDataset(src, [[0]], wrong, 32, 32, 1, 0)
    # ground truth that does not match the features
    write_feature_store(tmp_path / "small.zarr", {0.25: learnable_frames(2, 36, 40)})
    build_groundtruth(tmp_path / "small.zarr", tmp_path / "small_gt.zarr", 1.0)
    with pytest.raises(store.StoreError, match="does not match features"):
        SequenceFrames(fdir / "00.zarr", tmp_path / "small_gt.zarr", 0.25, ["rgb.R"])
    # crops larger than the frames
    with pytest.raises(DataError, match="smaller than the crop"):
        CropDataset(src, [[0]], compute_stats(src, [[0]]), 64, 96, 1, 0)


def test_prior_channels_and_residual_target(tmp_path: Path) -> None:
    # camera plane at 0.4 with a hole, laser plane at 0.5: the nearest fill puts 0.4 in the hole,
    # so the residual target there is 0.4 - 0.5 = -0.1 (Δgt itself is 0 - 0.5 = -0.5)
    from fixtures_learning import plane_frames
    from meshedup.learn.prior import PRIOR_CHANNELS, Prior

    x = plane_frames(2, 36, 44, 0.4, 0.5, camera_hole=(slice(10, 20), slice(10, 20)))
    fs = write_feature_store(tmp_path / "f.zarr", {0.25: x})
    build_groundtruth(fs, tmp_path / "g.zarr", 1.0)
    ch = expand_features(["invdepth"]) + list(PRIOR_CHANNELS)
    for cache_mb in (100.0, 0.0):
        src = SequenceFrames(fs, tmp_path / "g.zarr", 0.25, ch, cache_mb, prior=Prior("nearest", load_params("params.yaml").references))
        f = src.features(1)
        assert f.shape == (3, 36, 44)
        assert np.allclose(f[1], 0.4)                                   # filled everywhere
        assert np.array_equal(f[2] > 0.5, f[0] == 0)                    # hole channel
        t, m = src.target(1)
        assert np.allclose(t[10:20, 10:20], -0.1, atol=1e-6) and m[10:20, 10:20].all()
        assert np.allclose(t[m & (f[0] > 0)], -0.1, atol=1e-6)          # surface: Δgt unchanged
    with pytest.raises(DataError, match="must end with the prior"):
        SequenceFrames(fs, tmp_path / "g.zarr", 0.25, expand_features(["invdepth"]), 0.0, prior=Prior("nearest", load_params("params.yaml").references))


def test_collate_pads_frames_of_different_sizes():
    """Validation batches may mix sequences of different image sizes (odometry vs raw drives)."""
    import torch

    from meshedup.learn.data import collate

    a = (torch.ones(2, 3, 4), torch.ones(3, 4), torch.ones(3, 4, dtype=torch.bool))
    b = (torch.full((2, 2, 5), 2.0), torch.full((2, 5), 2.0), torch.ones(2, 5, dtype=torch.bool))
    x, d, m = collate([a, b])
    assert x.shape == (2, 2, 3, 5) and d.shape == (2, 3, 5) and m.shape == (2, 3, 5)
    assert (x[0, :, :, 4] == 1).all() and (x[1, :, 2] == 2).all()      # inputs edge-padded
    assert d[0, :, 4].eq(0).all() and not m[1, 2].any()                 # targets, masks: zeros
    same = collate([a, a])
    assert torch.equal(same[0][0], a[0]) and torch.equal(same[1][1], a[1])


def test_outlier_ratio_leaves_gross_surface_disagreements_out_of_the_targets(tmp_path: Path) -> None:
    # camera plane at inverse depth 0.4 against a laser plane at 0.5 (ratio 1.25), but a patch of
    # the camera surface at 1.2 (ratio 2.4: a moving car, or a laser seeing through a fence)
    from fixtures_learning import plane_frames

    x = plane_frames(2, 36, 44, 0.4, 0.5, camera_hole=(slice(2, 6), slice(2, 6)))
    x[:, CHANNELS.index("invdepth"), 20:24, 20:24] = 1.2
    fs = write_feature_store(tmp_path / "f.zarr", {0.25: x})
    build_groundtruth(fs, tmp_path / "g.zarr", 1.0)
    ch = expand_features(["invdepth"])
    for cache_mb in (100.0, 0.0):
        _, all_px = SequenceFrames(fs, tmp_path / "g.zarr", 0.25, ch, cache_mb).target(1)
        _, kept = SequenceFrames(fs, tmp_path / "g.zarr", 0.25, ch, cache_mb, outlier_ratio=1.953125).target(1)
        assert all_px[20:24, 20:24].all() and not kept[20:24, 20:24].any()   # the outlier patch
        assert np.array_equal(kept | (all_px & ~kept), all_px)
        assert (all_px & ~kept).sum() == 16                                   # nothing else
        assert kept[2:6, 2:6].all()                                           # holes always kept
