"""A deep ensemble (``train.members``): its output, its members' seeds, resume, load and fine-tune."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch
from torch import nn

from fixtures_learning import TINY_OVERRIDES, write_sequences
from meshedup.core import store
from meshedup.core.config import ConfigError, load_params
from meshedup.learn.checkpoint import CHECKPOINT_NAME
from meshedup.learn.data import DataError
from meshedup.learn.model import Ensemble, FCRN, FCRNSpec, fold_batchnorm, member_states
from meshedup.learn.predict import Predictor, load_checkpoint
from meshedup.learn.train import _init_from, member_params, train_fold

CONF = ["model.confidence=true", "train.loss=laplace"]


def params(*extra: str):
    return load_params("params.yaml", TINY_OVERRIDES + CONF + list(extra))


class Constant(nn.Module):
    """A stand-in member: Δ* = mu and log b = log(b) on every pixel."""

    def __init__(self, mu: float, b: float) -> None:
        super().__init__()
        self.spec = FCRNSpec(3, confidence=True)
        self.mu, self.b = mu, b

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        n, _, h, w = x.shape
        return torch.stack([torch.full((n, h, w), self.mu), torch.full((n, h, w), math.log(self.b))], 1)


def test_output_is_the_mean_and_the_mixture_scale() -> None:
    x = torch.zeros(2, 3, 32, 32)
    # mu 0 and 2, b 1 each: mean 1; variance mean(2 b^2 + mu^2) - 1 = (2 + 6) / 2 - 1 = 3 = 2 b^2
    y = Ensemble([Constant(0.0, 1.0), Constant(2.0, 1.0)])(x)
    assert y.shape == (2, 2, 32, 32)
    assert torch.allclose(y[:, 0], torch.ones(2, 32, 32))
    assert torch.allclose(torch.exp(y[:, 1]), torch.full((2, 32, 32), math.sqrt(1.5)))
    # members that agree: the ensemble says what each says
    same = Ensemble([Constant(0.3, 0.02), Constant(0.3, 0.02), Constant(0.3, 0.02)])(x)
    assert torch.allclose(same[:, 0], torch.full((2, 32, 32), 0.3))
    assert torch.allclose(torch.exp(same[:, 1]), torch.full((2, 32, 32), 0.02), rtol=1e-4)


def test_needs_two_members_of_one_spec() -> None:
    with pytest.raises(Exception, match="two or more members"):
        Ensemble([Constant(0.0, 1.0)])
    other = FCRN(FCRNSpec(3, width=0.0625, blocks=(1, 1, 1, 1)))
    with pytest.raises(Exception, match="differ in their spec"):
        Ensemble([Constant(0.0, 1.0), other])


def test_without_confidence_the_mean_and_batchnorm_folds_per_member() -> None:
    torch.manual_seed(0)
    nets = [FCRN(FCRNSpec(3, width=0.0625, blocks=(1, 1, 1, 1))).eval() for _ in range(2)]
    ens = Ensemble(nets).eval()
    x = torch.randn(1, 3, 32, 64)
    with torch.no_grad():
        want = (nets[0](x) + nets[1](x)) / 2
        assert torch.allclose(ens(x), want, atol=1e-6)
        assert torch.allclose(fold_batchnorm(ens)(x), want, atol=1e-4)


def test_member_seeds() -> None:
    assert [m.train.seed for m in member_params(params("train.seed=1", "train.members=3"))] == [3, 4, 5]
    assert all(m.train.members == 1 for m in member_params(params("train.members=3")))
    one = params()
    assert member_params(one) == [one]


def test_members_must_be_positive() -> None:
    with pytest.raises(ConfigError, match="train.members"):
        params("train.members=0")


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory):
    """Stores, the networks of seeds 0 and 1 trained alone, and an ensemble of two trained with
    an interruption after its first member and one epoch of its second."""
    root = tmp_path_factory.mktemp("ens")
    fdir, gdir = write_sequences(root / "stores", n=4, h=36, w=44)
    singles = [train_fold(params(f"train.seed={s}"), "06", fdir, gdir, root / f"seed{s}") for s in (0, 1)]
    ck = root / "ck"
    p = params("train.members=2")
    part = train_fold(p, "06", fdir, gdir, root / "ens", checkpoint_dir=ck, stop_after=4)
    state = {"part": part, "ck_files": sorted(str(f.relative_to(ck)) for f in ck.rglob(CHECKPOINT_NAME)),
             "model_after_part": (root / "ens" / "model.pt").exists()}
    torch.manual_seed(12345)   # the resumed run starts from another global RNG state
    rest = train_fold(p, "06", fdir, gdir, root / "ens", checkpoint_dir=ck)
    return root, fdir, gdir, singles, rest, state


def test_members_are_the_single_seed_networks_and_resume(trained) -> None:
    root, _, _, singles, rest, state = trained
    part = state["part"]
    assert not part.finished and part.epochs_run == 4 and part.model_path is None
    assert not state["model_after_part"]
    assert state["ck_files"] == [f"m0/{CHECKPOINT_NAME}", f"m1/{CHECKPOINT_NAME}"]
    assert rest.finished and rest.epochs_run == 2   # member 0 from its checkpoint, member 1's last two
    assert isinstance(rest.model, Ensemble)
    for single, member in zip(singles, rest.model.members):
        a, b = single.model.state_dict(), member.state_dict()
        assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    assert [h["member"] for h in rest.history] == [0, 0, 0, 1, 1, 1]
    assert [h["train/loss"] for h in rest.history] == [h["train/loss"] for s in singles for h in s.history]
    assert not (root / "ck").exists()


def test_model_pt_loads_as_the_ensemble(trained) -> None:
    root, fdir, _, singles, rest, _ = trained
    ckpt = load_checkpoint(root / "ens" / "model.pt")
    assert ckpt["members"] == 2 and load_checkpoint(root / "seed0" / "model.pt")["members"] == 1
    # gate and fallback are the average's: its validation scores, not a member's last epoch
    assert set(ckpt["gate"]["scores"]) >= {"val/rmse", "val/rmse_zero"}
    ens = Predictor.load(root / "ens" / "model.pt")
    ones = [Predictor.load(root / f"seed{s}" / "model.pt") for s in (0, 1)]
    assert isinstance(ens.model, Ensemble)
    arr = store.open_group(fdir / "06.zarr", "s0.25")["features"]
    feats, ch = np.asarray(arr[:2]), list(arr.attrs["channels"])
    raw = [p.predict_all(feats, ch).raw for p in ones]
    assert np.allclose(ens.predict_all(feats, ch).raw, (raw[0] + raw[1]) / 2, atol=1e-5)


def test_fine_tuning_from_an_ensemble_takes_a_member(trained) -> None:
    root, *_ = trained
    ckpt = load_checkpoint(root / "ens" / "model.pt")
    spec = FCRNSpec.from_dict(ckpt["spec"])
    net = FCRN(spec)
    _init_from(net, root / "ens" / "model.pt", list(ckpt["channels"]), member=3)   # 3 mod 2: member 1
    want = member_states(ckpt["state_dict"], 2)[1]
    assert all(torch.equal(net.state_dict()[k], v) for k, v in want.items())


def test_members_that_do_not_match_the_weights_are_refused(trained, tmp_path: Path) -> None:
    root, *_ = trained
    ckpt = load_checkpoint(root / "ens" / "model.pt")
    bad = tmp_path / "model.pt"
    for members in (3, 0):
        ckpt["members"] = members
        torch.save(ckpt, bad)
        with pytest.raises(DataError, match=f"{bad}: weights do not match its spec and {members} member"):
            Predictor.load(bad)


def test_the_report_says_a_seed_is_an_average() -> None:
    from meshedup.report.summary import seed_lines

    summary = {"seeds": {"folds": {"06": {"seeds": [0, 1, 2], "train_seed": 0}}, "mean": {}}}
    one = "\n".join(seed_lines(summary, ["06"], ["s0.25"]))
    three = "\n".join(seed_lines(summary, ["06"], ["s0.25"], members=3))
    assert "average" not in one
    assert "an average of 3 networks" in three and "seeds 3s to 3s + 2" in three
