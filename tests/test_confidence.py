"""The per-pixel confidence and the gate: the Laplace likelihood, a confidence head that leaves
the correction as it was, the gate chosen on validation frames, and sparsification curves
(meshedup.learn.losses.laplace_nll, meshedup.learn.predict.gate, meshedup.learn.validation.choose_gate,
meshedup.depth.sparsification)."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest
import torch

from fixtures_learning import TINY_OVERRIDES, build_groundtruth, learnable_frames, write_feature_store, write_sequences
from meshedup.core import store
from meshedup.core.config import load_params
from meshedup.depth.fillers import fill
from asserts import raises_bug
from meshedup.depth.sparsification import sparsification
from meshedup.learn import train as mt
from meshedup.learn import validation as mv
from meshedup.learn.losses import laplace_nll
from meshedup.learn.predict import Predictor, gate


def test_laplace_nll_is_minimal_at_the_absolute_residual():
    r = torch.tensor([[[0.3, -0.05]]])
    mask = torch.ones_like(r, dtype=torch.bool)
    log_b = torch.log(r.abs()).requires_grad_(True)
    loss = laplace_nll(log_b, r, mask)
    # |r|/b + log b at b = |r|: 1 + log|r|, mean over the two pixels
    assert loss.item() == pytest.approx(1 + np.mean(np.log([0.3, 0.05])), rel=1e-6)
    loss.backward()
    np.testing.assert_allclose(log_b.grad.numpy(), 0.0, atol=1e-6)
    for off in (-0.2, 0.2):  # any other scale is worse
        assert laplace_nll(torch.log(r.abs()) + off, r, mask).item() > loss.item()
    empty = laplace_nll(log_b, r, torch.zeros_like(mask))
    assert empty.item() == 0.0 and empty.requires_grad
    with pytest.raises(ValueError, match="shapes differ"):
        laplace_nll(log_b, r[..., :1], mask)


def test_gate_applies_the_output_only_where_it_exceeds_k_times_its_scale():
    out = np.array([0.1, -0.3, 0.05, 0.0], np.float32)
    b = np.array([0.2, 0.1, 0.01, 0.1], np.float32)
    np.testing.assert_array_equal(gate(out, b, 0.0), out)
    np.testing.assert_array_equal(gate(out, b, 1.0), np.array([0.0, -0.3, 0.05, 0.0], np.float32))
    np.testing.assert_array_equal(gate(out, b, None), 0.0)
    np.testing.assert_array_equal(gate(out, b, float("inf")), 0.0)


def test_an_overflowed_scale_is_never_applied():
    """exp(log b) past float32's range gives b = inf: at k = 0 (\"everywhere\") as at any other
    k that pixel keeps the prior (0), with no invalid-value warning (0 * inf)."""
    out = np.array([0.1, -0.3, 0.05], np.float32)
    b = np.array([0.2, np.inf, 0.01], np.float32)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        np.testing.assert_array_equal(gate(out, b, 0.0), np.array([0.1, 0.0, 0.05], np.float32))
        np.testing.assert_array_equal(gate(out, b, 1.0), np.array([0.0, 0.0, 0.05], np.float32))


def test_gate_with_an_abstaining_method_keeps_it_where_the_output_is_not_far_enough_from_it():
    """With ``model.abstain`` the gate compares the output with the abstaining method's output
    r0: kept where |out - r0| > k b, else r0; None gives r0 everywhere; r0 = 0 is the plain gate."""
    out = np.array([0.1, -0.3, 0.05, 0.0], np.float32)
    b = np.array([0.2, 0.1, 0.01, 0.1], np.float32)
    r0 = np.array([0.35, -0.25, 0.05, -0.5], np.float32)
    # |out - r0| = 0.25, 0.05, 0, 0.5 against k b = 0.2, 0.1, 0.01, 0.1
    np.testing.assert_array_equal(gate(out, b, 1.0, r0), np.array([0.1, -0.25, 0.05, 0.0], np.float32))
    np.testing.assert_array_equal(gate(out, b, 0.0, r0), np.array([0.1, -0.3, 0.05, 0.0], np.float32))
    np.testing.assert_array_equal(gate(out, b, None, r0), r0)
    np.testing.assert_array_equal(gate(out, b, 1.0, np.zeros_like(out)), gate(out, b, 1.0))


ZERO = {"val/rmse_zero": 0.040, "val/delta1_zero": 0.85, "val/delta1_surface_zero": 0.90}


def _rows(*rows):
    return [dict(zip(("k", "rmse", "delta1", "delta1_surface"), r)) for r in rows]


def test_choose_gate_takes_the_best_gate_that_beats_the_prior():
    # ungated: lower RMSE but lower surface δ1; k = 1 beats the prior; k = 2 too, less so
    m = {**ZERO, "val/rmse": 0.035, "val/delta1": 0.86, "val/delta1_surface": 0.88,
         "gates": _rows((0.0, 0.035, 0.86, 0.88), (1.0, 0.037, 0.86, 0.905), (2.0, 0.039, 0.855, 0.90))}
    assert mv.choose_gate(m, fallback=True) == (1.0, None)
    # no gate beats the prior: the prior everywhere, with the reason; without fallback the best RMSE
    bad = {**ZERO, "val/rmse": 0.05, "val/delta1": 0.8, "val/delta1_surface": 0.8,
           "gates": _rows((0.0, 0.05, 0.8, 0.8), (1.0, 0.041, 0.86, 0.9))}
    k, why = mv.choose_gate(bad, fallback=True)
    assert k is None and "rmse 0.05 vs the prior's 0.04" in why and "no gate k in [0.0, 1.0]" in why
    assert mv.choose_gate(bad, fallback=False) == (1.0, None)
    # a network without a confidence channel: the ungated network is the one candidate
    assert mv.choose_gate({k: v for k, v in m.items() if k != "gates"}, fallback=True)[0] is None
    assert mv.choose_gate({**ZERO, "val/rmse": 0.03, "val/delta1": 0.9, "val/delta1_surface": 0.95},
                          fallback=True) == (0.0, None)


@pytest.fixture(scope="module")
def stores(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    return write_sequences(tmp_path_factory.mktemp("stores"), n=4, h=36, w=44)


def _train(stores, tmp: Path, *extra):
    fdir, gdir = stores
    p = load_params("params.yaml", TINY_OVERRIDES + ["model.prior=nearest", *extra])
    feats, gts = mt.fold_stores(p, "06", fdir, gdir)
    return mt.train_model(p, feats, gts, tmp / "m", checkpoint_dir=tmp / "ck").model_path


def test_the_confidence_head_leaves_the_correction_as_it_was(stores, tmp_path):
    """Trained with and without the confidence channel, every other weight is the same bit for bit
    (its input and residual are detached, it draws no random number), so the gate is the only
    thing the confidence changes."""
    with_c = torch.load(_train(stores, tmp_path / "a", "model.confidence=true"), weights_only=True)
    without = torch.load(_train(stores, tmp_path / "b", "model.confidence=false"), weights_only=True)
    assert set(with_c["state_dict"]) - set(without["state_dict"]) == {"confidence.weight", "confidence.bias"}
    for k, v in without["state_dict"].items():
        assert torch.equal(with_c["state_dict"][k], v), k
    assert with_c["state_dict"]["confidence.weight"].abs().sum() > 0  # it trained (initialised at 0)
    rows = with_c["gate"]["rows"]
    assert [r["k"] for r in rows] == load_params("params.yaml").train.gate
    # k = 0 is the ungated network: the same validation score as the history's last epoch
    assert rows[0]["rmse"] == pytest.approx(with_c["history"][-1]["val/rmse"], rel=1e-6)
    assert rows[0]["applied"] == 1.0 and all(r["applied"] <= 1.0 for r in rows)
    assert without["gate"]["rows"] == [] and without["gate"]["k"] in (0.0, None)


def test_the_shipped_gate_keeps_the_prior_where_the_network_abstains(stores, tmp_path, monkeypatch):
    path = _train(stores, tmp_path, "model.confidence=true", "train.fallback=false")
    ck = torch.load(path, weights_only=True)
    ck["gate"]["k"], ck["fallback"] = 1.0, None
    torch.save(ck, path)
    p = Predictor.load(path)
    assert p.gate_k == 1.0
    arr = store.open_group(stores[0] / "06.zarr", "s0.25")["features"]
    frames, channels = np.asarray(arr[:2]), list(arr.attrs["channels"])
    inv_c = frames[:, channels.index("invdepth")]
    inv_c[:, 5:9, 5:9] = 0
    pr = p.predict_all(frames, channels)
    prior = inv_c - fill("nearest", inv_c, p.prior.references)
    scale = np.where(inv_c - prior > 0, inv_c - prior, 1.0)  # the relative residual's scale (filled)
    r = (pr.raw - prior) / scale
    b = pr.scale / scale
    np.testing.assert_array_equal(pr.applied, np.abs(r) > b)
    np.testing.assert_allclose(pr.delta[~pr.applied], prior[~pr.applied], atol=1e-7)
    np.testing.assert_array_equal(pr.delta[pr.applied], pr.raw[pr.applied])
    np.testing.assert_array_equal(p.predict(frames, channels), pr.delta)


def test_a_model_abstains_to_model_abstain(stores, tmp_path):
    """``model.abstain=guided_fill`` under ``model.prior=guided``: training is the same bit for
    bit (the network corrects the guided reference either way), validation's "zero" is the
    unsmoothed camera surface, and where the gate abstains, or the model falls back, the model
    ships guided_fill's Δ, not guided's."""
    from meshedup.depth.shift import learnt_reference

    extra = ("model.prior=guided", "model.confidence=true", "train.fallback=false")
    plain = torch.load(_train(stores, tmp_path / "a", *extra), weights_only=True)
    path = _train(stores, tmp_path / "b", *extra, "model.abstain=guided_fill")
    ck = torch.load(path, weights_only=True)
    assert ck["abstain"] == "guided_fill" and "abstain" not in plain
    for k, v in plain["state_dict"].items():
        assert torch.equal(ck["state_dict"][k], v), k
    last, last0 = ck["history"][-1], plain["history"][-1]
    assert last["val/rmse"] == pytest.approx(last0["val/rmse"], rel=1e-6)
    assert last["val/rmse_surface_zero"] != pytest.approx(last0["val/rmse_surface_zero"], rel=1e-3)

    ck["gate"]["k"], ck["fallback"] = 1.0, None
    torch.save(ck, path)
    p = Predictor.load(path)
    assert p.prior.abstain == "guided_fill"
    arr = store.open_group(stores[0] / "06.zarr", "s0.25")["features"]
    frames, channels = np.asarray(arr[:2]), list(arr.attrs["channels"])
    inv_c = frames[:, channels.index("invdepth")]
    inv_c[:, 5:9, 5:9] = 0
    rgb = frames[:, [channels.index(c) for c in ("rgb.R", "rgb.G", "rgb.B")]]
    pr_ = p.prior
    fill_of = {m: learnt_reference(m, inv_c, rgb, pr_.offset, pr_.references, pr_.A, pr_.min_inv)
               for m in ("guided", "guided_fill")}
    off, off0 = inv_c - fill_of["guided"], inv_c - fill_of["guided_fill"]
    pr = p.predict_all(frames, channels)
    scale = np.where(fill_of["guided"] > 0, fill_of["guided"], 1.0)
    r, r0, b = (pr.raw - off) / scale, (off0 - off) / scale, pr.scale / scale
    np.testing.assert_array_equal(pr.applied, np.abs(r - r0) > b)
    assert 0 < pr.applied.mean() < 1
    np.testing.assert_allclose(pr.delta[~pr.applied], off0[~pr.applied], atol=1e-6)
    np.testing.assert_array_equal(pr.delta[pr.applied], pr.raw[pr.applied])
    surface = inv_c > 0
    assert np.abs(off0[surface] - off0[surface].flat[0]).max() < 1e-6  # guided_fill: the shift only
    assert np.abs(off - off0)[surface].max() > 1e-4                  # guided smooths the surface

    ck["fallback"] = "the prior wins"
    torch.save(ck, path)
    np.testing.assert_allclose(Predictor.load(path).predict(frames, channels), off0, atol=1e-6)


def test_at_k_zero_the_shipped_model_skips_an_overflowed_scale(stores, tmp_path):
    """k = 0 ships the network everywhere, except where its scale overflowed (b = inf): there
    the prior, as validation scored it (gate), not the saturated output."""
    path = _train(stores, tmp_path, "model.confidence=true", "train.fallback=false")
    ck = torch.load(path, weights_only=True)
    ck["gate"]["k"], ck["fallback"] = 0.0, None
    torch.save(ck, path)
    p = Predictor.load(path)
    arr = store.open_group(stores[0] / "06.zarr", "s0.25")["features"]
    frames, channels = np.asarray(arr[:2]), list(arr.attrs["channels"])
    assert p.predict_all(frames, channels).applied.all()  # finite scales: everywhere
    net = p.model

    class Saturated(torch.nn.Module):  # the log-scale channel past float32's exp at one pixel
        def forward(self, x):
            y = net(x).clone()
            y[:, 1, 3, 4] = 200.0
            return y

    p.model = Saturated()
    p.model.spec = net.spec
    pr = p.predict_all(frames, channels)
    assert np.isinf(pr.scale[:, 3, 4]).all() and not pr.applied[:, 3, 4].any()
    assert pr.applied.sum() == pr.applied.size - 2
    inv_c = frames[:, channels.index("invdepth")]
    prior = inv_c - fill("nearest", inv_c, p.prior.references)
    np.testing.assert_allclose(pr.delta[:, 3, 4], prior[:, 3, 4], atol=1e-7)
    np.testing.assert_array_equal(pr.delta[pr.applied], pr.raw[pr.applied])


def test_other_scales_get_the_training_scale_output_resized(tmp_path):
    """A network trained at 0.25 never runs on 0.5 frames: it runs on the same frames at 0.25,
    its output and log-confidence are resized to the 0.5 grid and gated with its one k, and the
    prior is the 0.5 frames' own. Without the 0.25 frames the 0.5 ones are refused; a fallback
    gives the prior at every scale."""
    from meshedup.learn.data import DataError
    from meshedup.learn.predict import resize_frames

    fdir, gdir = tmp_path / "features", tmp_path / "gt"
    for k, s in enumerate(("00", "05", "06")):
        write_feature_store(fdir / f"{s}.zarr", {0.25: learnable_frames(4, 36, 44, seed=k),
                                                 0.5: learnable_frames(4, 72, 88, seed=10 + k)})
        build_groundtruth(fdir / f"{s}.zarr", gdir / f"{s}.zarr", 1.0)
    path = _train((fdir, gdir), tmp_path, "model.confidence=true", "train.fallback=false")
    ck = torch.load(path, weights_only=True)
    assert "scales" not in ck["gate"]  # one gate: the training scale's
    p = Predictor.load(path)
    assert p.runs_at(0.5) == p.runs_at(0.25) == 0.25 and p.gate_at(0.5) == p.gate_k
    half, quarter = (store.open_group(fdir / "06.zarr", g)["features"] for g in ("s0.5", "s0.25"))
    channels = list(half.attrs["channels"])
    x, c = np.asarray(half[:2]), np.asarray(quarter[:2])
    with pytest.raises(DataError, match="coarse"):
        p.predict_all(x, channels, scale=0.5)
    pr = p.predict_all(x, channels, scale=0.5, coarse=c)
    assert pr.raw.shape == (2, 72, 88)
    out, log_b, _ = p._network(c, channels, (), log_scale=True)
    ci = channels.index("invdepth")
    _, off, sc = p.prior.inputs(np.ascontiguousarray(x[:, ci]), None)
    np.testing.assert_allclose(pr.raw, off + sc * resize_frames(out, (72, 88)), rtol=0, atol=1e-6)
    np.testing.assert_allclose(pr.scale, np.abs(sc) * np.exp(resize_frames(log_b, (72, 88))), rtol=1e-5)
    # the 0.25 frames themselves: the network's own output, as before
    np.testing.assert_array_equal(p.predict_all(c, channels, scale=0.25).raw, p.predict_all(c, channels).raw)
    ck["gate"]["k"] = 1e9  # a gate that never applies: the prior's Δ at 0.5 too
    torch.save(ck, path)
    q = Predictor.load(path)
    gated = q.predict_all(x, channels, scale=0.5, coarse=c)
    assert not gated.applied.any()
    np.testing.assert_allclose(gated.delta, off, rtol=0, atol=1e-7)
    ck["fallback"], ck["gate"]["k"] = "rmse worse at 0.25", None
    torch.save(ck, path)
    q = Predictor.load(path)
    assert q.gate_at(0.25) is None and q.gate_at(0.5) is None
    assert not q.predict_all(x, channels, scale=0.5, coarse=c).applied.any()
    # a store without the network's scale cannot be scored at 0.5: the error names store and group
    from meshedup.core.store import StoreError
    from meshedup.eval.evaluate import evaluate_fold

    write_feature_store(fdir / "07.zarr", {0.5: learnable_frames(2, 72, 88, seed=30)})
    build_groundtruth(fdir / "07.zarr", gdir / "07.zarr", 1.0)
    params = load_params("params.yaml", TINY_OVERRIDES)
    with pytest.raises(StoreError, match=r"07\.zarr: no group 's0\.25'"):
        evaluate_fold(p, "07", fdir / "07.zarr", gdir / "07.zarr", params, tmp_path / "ev", ablation=False,
                      outputs=[], scales=[0.5], references=False, out_of_domain="apply")


def test_resize_frames_is_bilinear_with_aligned_pixel_centres():
    """2x upsampling: fine pixel j's centre lies at coarse coordinate j/2 - 1/4; a linear ramp
    stays that ramp inside, a constant stays constant, the border is held."""
    from meshedup.learn.predict import resize_frames

    ramp = np.tile(np.arange(8, dtype=np.float32), (3, 1))[None]          # (1, 3, 8): f(x) = x
    up = resize_frames(ramp, (6, 16))
    assert up.shape == (1, 6, 16) and up.dtype == np.float32
    np.testing.assert_allclose(up[0, :, 1:15], np.tile(np.arange(1, 15) / 2 - 0.25, (6, 1)), atol=1e-6)
    assert up[0, 0, 0] == 0.0 and up[0, 0, 15] == 7.0
    np.testing.assert_array_equal(resize_frames(np.full((2, 4, 5), 3.5, np.float32), (8, 10)), 3.5)


def test_an_overflowed_log_scale_resized_is_never_applied_and_never_nan():
    """An ensemble's log b is +inf where its mixture variance overflows float32 (seen on the
    real 13b fold, train.members=3). Resized 2x, the fine pixels whose bilinear stencil holds it
    (coarse pixel 1 reaches fine pixels 1-4) get b = inf, never NaN (0 * inf), and every other
    pixel the b it has without it."""
    from meshedup.learn.predict import resize_frames, resize_log_scale

    log_b = np.log(np.linspace(0.01, 0.05, 16, dtype=np.float32)).reshape(1, 4, 4)
    finite = resize_log_scale(log_b, (8, 8))
    np.testing.assert_allclose(finite, np.exp(resize_frames(log_b, (8, 8))), rtol=1e-6)
    log_b[0, 1, 1] = np.inf
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        b = resize_log_scale(log_b, (8, 8))
    near = np.zeros((8, 8), bool)
    near[1:5, 1:5] = True
    assert not np.isnan(b).any()
    np.testing.assert_array_equal(np.isinf(b[0]), near)
    np.testing.assert_array_equal(b[0][~near], finite[0][~near])
    assert not gate(np.ones_like(b), b, 0.0)[0][near].any()


def test_sparsification_of_a_perfect_and_of_an_uninformative_confidence():
    rng = np.random.default_rng(0)
    err = rng.normal(0, 1, 10_000)
    fr = [0.0, 0.25, 0.5, 0.75]
    perfect = sparsification(err, np.abs(err), fr)
    assert perfect["ause"] == pytest.approx(0.0, abs=1e-12)
    assert perfect["curve"][0] == pytest.approx(np.sqrt(np.mean(err ** 2)))
    assert perfect["aurg"] > 0 and perfect["curve"] == sorted(perfect["curve"], reverse=True)
    blind = sparsification(err, np.zeros_like(err), fr)  # every pixel tied: removal in pixel order
    assert abs(blind["aurg"]) < 0.05 and blind["ause"] > perfect["ause"] + 0.3
    # known answer: errors 1, 2, 3, 4; removing the largest half leaves RMSE sqrt((1 + 4) / 2)
    small = sparsification([1, 2, 3, 4], [0.1, 0.2, 0.3, 0.4], [0.0, 0.5])
    assert small["curve"] == pytest.approx([np.sqrt(30 / 4), np.sqrt(5 / 2)])
    inverted = sparsification([1, 2, 3, 4], [0.4, 0.3, 0.2, 0.1], [0.0, 0.5])
    assert inverted["curve"][1] == pytest.approx(np.sqrt(25 / 2)) and inverted["ause"] > 0
    # an overflowed scale (+inf) is the least confident pixel: removed first
    assert sparsification([1, 2, 3, 4], [0.1, 0.2, 0.3, np.inf], [0.0, 0.5])["curve"] == small["curve"]
    for bad in (([1.0], [1.0, 2.0], fr), ([], [], fr), ([np.nan], [1.0], fr), ([1.0], [np.nan], fr),
                ([1.0], [1.0], [0.5, 0.2])):
        with raises_bug("sparsification"):
            sparsification(*bad)


def test_the_laplace_loss_pulls_each_pixel_by_its_confidence():
    """train.loss=laplace: the gradient on the correction is sign(r) / b per pixel (an L1 loss
    weighted by the learnt confidence), so a pixel the network trusts 4x less pulls 4x less."""
    pred = torch.tensor([[[0.3, -0.2, 5.0]]], requires_grad=True)
    target = torch.zeros(1, 1, 3)
    b = torch.tensor([[[0.1, 0.4, 1.0]]])
    mask = torch.tensor([[[True, True, False]]])
    laplace_nll(torch.log(b), pred - target, mask).backward()
    assert pred.grad.tolist() == [[[pytest.approx(10.0 / 2), pytest.approx(-2.5 / 2), 0.0]]]


def test_the_laplace_loss_trains_the_correction(stores, tmp_path):
    """With train.loss=laplace the likelihood, not BerHu, trains the correction: the weights
    differ from BerHu's, the logged loss is the likelihood, and it needs the confidence channel."""
    lap = torch.load(_train(stores, tmp_path / "a", "model.confidence=true", "train.loss=laplace"),
                     weights_only=True)
    ber = torch.load(_train(stores, tmp_path / "b", "model.confidence=true"), weights_only=True)
    assert not torch.equal(lap["state_dict"]["final.weight"], ber["state_dict"]["final.weight"])
    assert all(np.isfinite(h["train/loss"]) for h in lap["history"])
    assert lap["history"][0]["train/loss"] != pytest.approx(ber["history"][0]["train/loss"])
    from meshedup.core.config import ConfigError
    with pytest.raises(ConfigError, match="train.loss=laplace needs model.confidence"):
        load_params("params.yaml", ["model.confidence=false", "train.loss=laplace"])
