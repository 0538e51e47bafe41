"""Training: it learns, it resumes exactly, DDP ranks agree, the stage and the inference API."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.multiprocessing as mp

from fixtures_learning import TINY_OVERRIDES, write_sequences
from meshedup.core import store
from meshedup.core.config import load_params
from meshedup.learn.data import CropDataset, DataError, SequenceFrames, compute_stats, expand_features
from meshedup.learn.losses import berhu
from meshedup.learn.model import build_model, model_from_config
from meshedup.learn.predict import Predictor
from meshedup.learn.checkpoint import CHECKPOINT_NAME
from meshedup.learn.train import OnEpoch, train_fold, train_model
from meshedup.learn.validation import ValDepth, validate
from pipeline import train as stage
from pipeline._stage import run_stage
from pipeline.train import LiveLogger

FEATURES = ["rgb", "invdepth", "area", "normal", "edge_ratio", "view_angle"]


@pytest.fixture(scope="module")
def stores(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    return write_sequences(tmp_path_factory.mktemp("stores"), n=4, h=36, w=44)


def params(*extra: str):
    return load_params("params.yaml", TINY_OVERRIDES + list(extra))


def state_equal(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def test_tiny_network_overfits_tiny_batch(stores: tuple[Path, Path]) -> None:
    fdir, gdir = stores
    torch.manual_seed(0)
    torch.set_num_threads(1)
    ch = expand_features(FEATURES)
    src = [SequenceFrames(fdir / "00.zarr", gdir / "00.zarr", 0.25, ch, 100.0)]
    stats = compute_stats(src, [[0, 1, 2, 3]])
    ds = CropDataset(src, [[0, 1]], stats, 32, 32, 2, seed=0)
    x, d, m = (torch.stack(t) for t in zip(*(ds[i] for i in range(4))))
    net = build_model(len(ch), 0.0625, [1, 1, 1, 1], True)
    opt = torch.optim.Adam(net.parameters(), lr=3e-3)
    losses = []
    for _ in range(60):
        loss = berhu(net(x)[:, 0], d, m, 0.2)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert losses[-1] < losses[0] / 10, losses[::10]


def test_resume_gives_same_weights(stores: tuple[Path, Path], tmp_path: Path) -> None:
    fdir, gdir = stores
    p = params()  # 2 epochs at lr + 1 at lr_low
    full = train_fold(p, "06", fdir, gdir, tmp_path / "full", checkpoint_dir=tmp_path / "ck_full")
    assert full.finished and full.epochs_run == 3
    assert not (tmp_path / "ck_full").exists()  # removed once model.pt is published

    ck = tmp_path / "ck"
    live = tmp_path / "resumed" / "live"

    def kill(epoch: int, metrics: dict) -> None:
        raise KeyboardInterrupt("killed after the first epoch")

    with pytest.raises(KeyboardInterrupt):
        train_fold(p, "06", fdir, gdir, tmp_path / "resumed", checkpoint_dir=ck,
                   callbacks=[LiveLogger(live), OnEpoch(kill)])
    assert (ck / CHECKPOINT_NAME).is_file() and not (tmp_path / "resumed" / "model.pt").exists()
    # the resumed process starts with a different global RNG state: the checkpoint restores it
    torch.manual_seed(12345)
    rest = train_fold(p, "06", fdir, gdir, tmp_path / "resumed", checkpoint_dir=ck, callbacks=[LiveLogger(live)])
    assert rest.finished and rest.epochs_run == 2
    assert state_equal(full.model.state_dict(), rest.model.state_dict())
    assert [h["train/loss"] for h in full.history] == [h["train/loss"] for h in rest.history]
    # same params and data -> the same model.pt, byte for byte
    assert (tmp_path / "full" / "model.pt").read_bytes() == (tmp_path / "resumed" / "model.pt").read_bytes()
    # DVCLive logs are complete after the resume (rebuilt from the checkpoint's history)
    tsv = (live / "plots" / "metrics" / "train" / "loss.tsv").read_text()
    assert len(tsv.strip().splitlines()) == 1 + 3


def test_checkpoint_of_other_run_is_ignored(stores: tuple[Path, Path], tmp_path: Path) -> None:
    fdir, gdir = stores
    ck = tmp_path / "ck"
    part = train_fold(params(), "06", fdir, gdir, tmp_path / "a", checkpoint_dir=ck, stop_after=1)
    assert not part.finished and part.model_path is None and (ck / CHECKPOINT_NAME).is_file()
    res = train_fold(params("train.lr=5e-4"), "06", fdir, gdir, tmp_path / "a", checkpoint_dir=ck)
    assert res.epochs_run == 3  # started afresh: the checkpoint had another fingerprint


def test_checkpoint_of_other_code_is_ignored(stores: tuple[Path, Path], tmp_path: Path,
                                             monkeypatch: pytest.MonkeyPatch) -> None:
    """A checkpoint left by an interrupted run of other code (same config and data) starts a
    fresh run: resuming would carry the other code's numerics into this model.pt."""
    import meshedup.learn.checkpoint as mc

    fdir, gdir = stores
    ck = tmp_path / "ck"
    monkeypatch.setattr(mc, "code_identity", lambda: "an older tree")
    train_fold(params(), "06", fdir, gdir, tmp_path / "a", checkpoint_dir=ck, stop_after=1)
    monkeypatch.undo()
    res = train_fold(params(), "06", fdir, gdir, tmp_path / "a", checkpoint_dir=ck)
    assert res.epochs_run == 3   # resuming would have run 2


def _ddp_worker(rank: int, world: int, port: int, fdir: str, gdir: str, out: str) -> None:
    os.environ.update({"RANK": str(rank), "WORLD_SIZE": str(world), "LOCAL_RANK": str(rank),
                       "MASTER_ADDR": "127.0.0.1", "MASTER_PORT": str(port)})
    p = params("train.epochs=1", "train.epochs_low=0")
    res = train_model(p, [Path(fdir) / "00.zarr"], [Path(gdir) / "00.zarr"], Path(out) / "model",
                      checkpoint_dir=Path(out) / "ck")
    torch.save(res.model.state_dict(), Path(out) / f"rank{rank}.pt")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.slow
def test_ddp_two_cpu_processes_agree(stores: tuple[Path, Path], tmp_path: Path) -> None:
    fdir, gdir = stores
    # fork: the workers inherit the imported modules (spawn would re-import torch twice)
    mp.start_processes(_ddp_worker, args=(2, _free_port(), str(fdir), str(gdir), str(tmp_path)),
                       nprocs=2, start_method="fork")
    a = torch.load(tmp_path / "rank0.pt", weights_only=True)
    b = torch.load(tmp_path / "rank1.pt", weights_only=True)
    assert state_equal(a, b)
    # it did train: the weights moved away from the initialisation train_model starts from
    # (same params, same seed), which is reproducible, so only training can explain a difference
    p = params()
    torch.manual_seed(p.train.seed)
    init = model_from_config(p.model, a["conv1.weight"].shape[1]).state_dict()
    torch.manual_seed(p.train.seed)
    assert state_equal(init, model_from_config(p.model, a["conv1.weight"].shape[1]).state_dict())
    assert init.keys() == a.keys()
    assert not torch.equal(a["conv1.weight"], init["conv1.weight"])
    assert (tmp_path / "model" / "model.pt").is_file()


@pytest.mark.slow
def test_torchrun_two_processes(stores: tuple[Path, Path], tmp_path: Path) -> None:
    # The README's multi-GPU command, on CPU (gloo): torchrun -> pipeline.train with 2 ranks.
    fdir, gdir = stores
    mdir = tmp_path / "models" / "05"
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc-per-node=2",
           "-m", "pipeline.train", "--checkpoints", str(tmp_path / "ck"), "05", str(fdir), str(gdir),
           str(mdir), *TINY_OVERRIDES, "train.epochs=1", "train.epochs_low=0"]
    res = subprocess.run(cmd, cwd=Path(__file__).resolve().parents[1], capture_output=True, text=True,
                         timeout=600, env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert res.returncode == 0, res.stderr[-3000:]
    ckpt = torch.load(mdir / "model.pt", weights_only=False)
    assert ckpt["world_size"] == 2
    assert (mdir / "live" / "metrics.json").is_file() and not (tmp_path / "ck").exists()


def test_stage_and_predictor(stores: tuple[Path, Path], tmp_path: Path) -> None:
    fdir, gdir = stores
    mdir = tmp_path / "models" / "05"
    run_stage("train", stage._paths, stage.main,
              ["--checkpoints", str(tmp_path / "ck"), "05", str(fdir), str(gdir), str(mdir), *TINY_OVERRIDES])
    assert (mdir / "live" / "metrics.json").is_file()
    pred = Predictor.load(mdir / "model.pt")
    assert pred.features == FEATURES and pred.scale == 0.25
    assert pred.meta["train_sequences"] == [str(fdir / "00.zarr"), str(fdir / "06.zarr")]
    arr = store.open_group(fdir / "05.zarr", "s0.25")["features"]
    frames, channels = np.asarray(arr[:3]), list(arr.attrs["channels"])
    out = pred.predict(frames, channels)
    assert out.shape == (3, 36, 44) and out.dtype == np.float32 and np.isfinite(out).all()
    # disabling a group equals feeding its training mean
    x = frames.copy()
    for j, c in enumerate(channels):
        if c == "area":
            x[:, j] = pred.stats.mean[pred.channels.index("area")]
    np.testing.assert_allclose(pred.predict(frames, channels, disabled=["area"]),
                               pred.predict(x, channels), rtol=1e-5, atol=1e-6)
    # bad inputs
    with pytest.raises(DataError, match=r"lack \['area'\]"):
        pred.predict(frames[:, [j for j, c in enumerate(channels) if c != "area"]],
                     [c for c in channels if c != "area"])
    with pytest.raises(DataError, match="unknown feature"):
        pred.predict(frames, channels, disabled=["colour"])
    with pytest.raises(DataError, match="shape"):
        pred.predict(frames[0], channels)
    # a model file whose normalisation disagrees with its channels, or is not a model
    ck = torch.load(mdir / "model.pt", weights_only=True)
    ck["norm"]["channels"] = list(reversed(ck["norm"]["channels"]))
    torch.save(ck, tmp_path / "bad.pt")
    with pytest.raises(DataError, match="disagree with the saved normalisation"):
        Predictor.load(tmp_path / "bad.pt")
    (tmp_path / "junk.pt").write_bytes(b"not a model")
    with pytest.raises(DataError, match="junk.pt"):
        Predictor.load(tmp_path / "junk.pt")
    with pytest.raises(FileNotFoundError, match="missing.pt"):
        Predictor.load(tmp_path / "missing.pt")


def test_stage_empty_fold_fails_cleanly(stores: tuple[Path, Path], tmp_path: Path,
                                        caplog: pytest.LogCaptureFixture) -> None:
    fdir, gdir = stores
    argv = ["06", str(fdir), str(gdir), str(tmp_path / "m"), *TINY_OVERRIDES,
            "data.sequences=[06]", "folds=[06]"]
    with pytest.raises(SystemExit) as exc:
        run_stage("train", stage._paths, stage.main, argv)
    assert exc.value.code == 2 and "training set is empty" in caplog.text
    assert not (tmp_path / "m" / "model.pt").exists()


def test_finetune_with_reduced_features(stores: tuple[Path, Path], tmp_path: Path) -> None:
    fdir, gdir = stores
    p = params()
    base = train_fold(p, "06", fdir, gdir, tmp_path / "base")
    reduced = ["rgb", "invdepth", "normal"]
    ft = train_model(p, [fdir / "00.zarr"], [gdir / "00.zarr"], tmp_path / "ft", features=reduced,
                     init_from=base.model_path, epochs=1, epochs_low=0)
    assert ft.epochs_run == 1
    pr = Predictor.load(ft.model_path)
    from meshedup.learn.prior import Prior, input_channels

    assert pr.features == reduced and pr.channels == input_channels(expand_features(reduced), Prior.from_params(p))
    old = base.model.state_dict()
    new0 = torch.load(ft.model_path, weights_only=True)["state_dict"]
    n_prior = len(pr.channels) - len(expand_features(reduced))   # the prior's channels follow
    assert new0["conv1.weight"].shape[1] == 7 + n_prior and old["conv1.weight"].shape[1] == 10 + n_prior


class _Constant(torch.nn.Module):
    """A stand-in network that outputs a fixed Δ* map."""

    def __init__(self, out: torch.Tensor) -> None:
        super().__init__()
        self.out = out

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.out[:, None]


def test_validation_delta1_hand_computed() -> None:
    # Camera plane at 2 m (inverse depth 0.5) on a 1x4 frame; laser at 1/0.45 m, 1/0.45 m, 4 m
    # and (a camera hole, inverse depth 0) 2 m. Uncorrected ratios 1.11, 1.11, 2, hole -> far
    # plane: δ1_zero = 2/4. Δ* = Δgt = inv_c - inv_l everywhere -> δ1 = 1.
    inv_c = torch.tensor([[[0.5, 0.5, 0.5, 0.0]]])
    inv_l = torch.tensor([[[0.45, 0.45, 0.25, 0.5]]])
    mean, std = 0.3, 0.2
    x = ((inv_c - mean) / std)[:, None]
    delta, mask = inv_c - inv_l, torch.ones_like(inv_c, dtype=torch.bool)
    depth = ValDepth(0, mean, std, 1 / 300.0, 1.25)
    exact = validate(_Constant(delta), [(x, delta, mask)], torch.device("cpu"), 0.2, depth)
    assert exact["val/delta1"] == pytest.approx(1.0)
    assert exact["val/delta1_zero"] == pytest.approx(0.5)
    assert exact["val/rmse"] == pytest.approx(0.0, abs=1e-7)
    # Δ* = 0 through the same path: the corrected score equals the uncorrected one.
    zero = validate(_Constant(torch.zeros_like(delta)), [(x, delta, mask)], torch.device("cpu"), 0.2, depth)
    assert zero["val/delta1"] == pytest.approx(0.5) and zero["val/delta1_zero"] == pytest.approx(0.5)
    # Without the depth description only the Δ scores are reported.
    assert "val/delta1" not in validate(_Constant(delta), [(x, delta, mask)], torch.device("cpu"), 0.2)


@pytest.mark.parametrize("relative", [False, True])
def test_prior_network_with_zero_output_is_the_filler(stores: tuple[Path, Path], tmp_path: Path,
                                                      relative: bool) -> None:
    # model.prior: the network learns the residual over the filler; with its last layer zeroed
    # the predictor's corrected inverse depth is exactly the filled image
    from meshedup.learn.prior import PRIOR_CHANNELS
    from meshedup.depth.fillers import fill

    fdir, gdir = stores
    mdir = tmp_path / "m"
    over = TINY_OVERRIDES + ["model.prior=nearest", "model.skips=true", f"model.relative={str(relative).lower()}"]
    run_stage("train", stage._paths, stage.main,
              ["--checkpoints", str(tmp_path / "ck"), "05", str(fdir), str(gdir), str(mdir), *over])
    pred = Predictor.load(mdir / "model.pt")
    assert pred.prior.filler == "nearest" and pred.channels[-2:] == list(PRIOR_CHANNELS)
    assert pred.prior.relative == relative
    assert pred.model.spec.skips
    arr = store.open_group(fdir / "05.zarr", "s0.25")["features"]
    frames, channels = np.asarray(arr[:2]), list(arr.attrs["channels"])
    inv_c = frames[:, channels.index("invdepth")].copy()
    inv_c[:, 5:9, 5:9] = 0                                        # punch a camera hole
    frames[:, channels.index("invdepth")] = inv_c
    with torch.no_grad():
        pred.model.final.weight.zero_()
        pred.model.final.bias.zero_()
    delta = pred.predict(frames, channels)
    np.testing.assert_allclose(inv_c - delta, fill("nearest", inv_c, pred.prior.references), atol=1e-6)
    # a prior model needs the store's invdepth even when its features do not list it
    with pytest.raises(DataError, match="invdepth"):
        keep = [j for j, c in enumerate(channels) if c != "invdepth"]
        pred.predict(frames[:, keep], [channels[j] for j in keep])


def test_predictor_folds_batchnorm_and_fills_once_per_batch(stores: tuple[Path, Path], tmp_path: Path,
                                                            monkeypatch: pytest.MonkeyPatch) -> None:
    from meshedup.learn.model import FCRN, FCRNSpec, pad_to_stride
    from meshedup.learn.predict import load_checkpoint
    from meshedup.learn.prior import Prior

    fdir, gdir = stores
    mdir = tmp_path / "m"
    run_stage("train", stage._paths, stage.main,
              ["--checkpoints", str(tmp_path / "ck"), "05", str(fdir), str(gdir), str(mdir),
               *TINY_OVERRIDES, "model.prior=nearest", "model.skips=true", "model.refine=4"])
    pred = Predictor.load(mdir / "model.pt")
    assert not any(isinstance(m, torch.nn.BatchNorm2d) for m in pred.model.modules())
    ckpt = load_checkpoint(mdir / "model.pt")
    eager = FCRN(FCRNSpec.from_dict(ckpt["spec"]))
    eager.load_state_dict(ckpt["state_dict"])
    eager.eval()
    arr = store.open_group(fdir / "05.zarr", "s0.25")["features"]
    frames, channels = np.asarray(arr[:2]), list(arr.attrs["channels"])
    calls = []
    real_inputs = Prior.inputs
    monkeypatch.setattr(Prior, "inputs", lambda self, inv, guide=None: calls.append(1) or real_inputs(self, inv, guide))
    x, (h, w), (off, scale) = pred.input_tensor(frames, channels)
    xp, _ = pad_to_stride(torch.from_numpy(np.ascontiguousarray(x[:, :, :h, :w])))
    assert torch.equal(xp, torch.from_numpy(x))          # padded as pad_to_stride pads
    with torch.no_grad():
        want = off + scale * eager(xp)[:, 0, :h, :w].numpy()
    np.testing.assert_allclose(pred.predict(frames, channels), want, rtol=1e-4, atol=1e-5)
    pred.predict(frames, channels, disabled=["area"])   # the ablation's passes: same frames
    assert len(calls) == 1
    pred.predict(frames[:1], channels)                  # other frames: filled again
    assert len(calls) == 2
    # served channels-last (evaluate.channels_last): the same input values in NHWC memory,
    # the same Δ* up to float rounding
    nhwc = Predictor.load(mdir / "model.pt", channels_last=True)
    xc, hw, _ = nhwc.input_tensor(frames, channels)
    assert hw == (h, w) and torch.from_numpy(xc).is_contiguous(memory_format=torch.channels_last)
    assert np.array_equal(xc, x)
    np.testing.assert_allclose(nhwc.predict(frames, channels), pred.predict(frames, channels),
                               rtol=1e-5, atol=1e-6)


def test_pieces_alone(stores: tuple[Path, Path]) -> None:
    """The trainer's pieces without the loop: data set-up uses training frames only, the run
    fingerprint follows what changes results and ignores what does not, one epoch trains."""
    from meshedup.learn.prior import Prior, input_channels
    from meshedup.learn.checkpoint import run_fingerprint
    from meshedup.learn.distributed import Dist
    from meshedup.learn.train import prepare_data, train_epoch

    fdir, gdir = stores
    p = params()
    feats, gts = [fdir / "00.zarr", fdir / "05.zarr"], [gdir / "00.zarr", gdir / "05.zarr"]
    channels = input_channels(expand_features(FEATURES), Prior.from_params(p))
    data = prepare_data(p, feats, gts, channels, Prior.from_params(p))
    n = data.sources[0].n_frames
    for tr, va in zip(data.train_frames, data.val_frames):
        assert sorted(tr + va) == list(range(n)) and not set(tr) & set(va) and va == sorted(va)[-len(va):]
    assert len(data.crops) == sum(map(len, data.train_frames)) * p.train.crops_per_frame

    def fp(q):
        return run_fingerprint(q, FEATURES, (2, 1, 1e-3), feats, gts, None, 1)

    assert fp(p) == fp(params("train.cache_mb=1.0"))      # a resource setting: same run
    assert fp(p) != fp(params("train.lr_low=5e-5"))       # a schedule setting: another run
    assert fp(p) != fp(params("model.width=0.125"))
    torch.manual_seed(0)
    model = model_from_config(p.model, len(channels))
    before = {k: v.clone() for k, v in model.state_dict().items()}
    optim = torch.optim.Adam(model.parameters(), lr=1e-3)
    loss = train_epoch(model, data.crops, 0, p, Dist(), optim, torch.device("cpu"))
    assert np.isfinite(loss) and loss > 0
    assert not state_equal(before, model.state_dict())
