"""Benchmark of the evaluation harness (prints figures and ratios; not a test).

1. The median-filter reference corrector (``meshedup.depth.metrics.median_reference``, which ignores
   pixels without a surface) per half-size frame, beside ``scipy.ndimage.median_filter`` on the
   same frame (which lets the 0 of "no surface" into the window) — the ratio is the price of
   handling holes correctly.
2. Metric accumulation (``MetricAccumulator.add``) per half-size frame, beside one plain numpy
   RMSE over the same pixels; and the evaluate stage's scoring of a frame (``Scoreboard.add``,
   7 correctors on the three laser sets) beside a plain RMSE per corrector and set.
3. Inference per half-size frame (``Predictor.predict`` with the profile's prior, random
   weights) of the network of the ``cpu`` profile and of the ``paper`` profile (full ResNet-50
   FCRN) as :meth:`Predictor.load` serves it (BatchNorm folded into the convolutions, in the
   memory format ``evaluate.channels_last`` picks per profile), beside the other memory format
   (the two interleaved) and the eager network it was trained as (same weights, same run),
   with the largest output difference, and the paper's 72 ms.
4. A frame of ``--scale`` corrected as the evaluation does it when that is not the training
   scale (the network on the training-scale frame, its output resized; ``Predictor.predict``
   with ``coarse``), beside the network run on the frame itself (cpu profile).

Usage::

    python bench/bench_eval.py              # half-size KITTI frame (0.5 x 1241 x 376)
    python bench/bench_eval.py --repeats 10
"""

from __future__ import annotations

import argparse
import time
from typing import Callable

import numpy as np

from targets import report

from meshedup.core.config import load_params
from meshedup.depth.metrics import MetricAccumulator, correct, median_reference
from meshedup.core.channels import CHANNELS
from meshedup.depth.scoring import Scoreboard


def _time(fn: Callable[[], object], repeats: int) -> float:
    """Median ms of ``fn`` over ``repeats`` runs after one warm-up."""
    return _time_interleaved({"": fn}, repeats)[""]


def _frame(h: int, w: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A street-like camera / laser inverse-depth pair: ground plane, sky, a hole, noise."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:h, 0:w]
    horizon = int(0.4 * h)
    inv_l = np.where(yy > horizon, 0.02 + 0.6 * (yy - horizon) / (h - horizon), 0).astype(np.float32)
    inv_c = np.where(inv_l > 0, inv_l + rng.normal(0, 0.01, (h, w)), 0).astype(np.float32).clip(0)
    inv_c[-h // 5:, : w // 10] = 0  # a mesh hole
    return inv_c, inv_l


def _predictors(profile: str, threads: int):
    """Predictors of one profile's network (random weights, the profile's prior): ``eager`` as
    trained (BatchNorm layers), ``nchw`` and ``nhwc`` as :func:`meshedup.learn.predict.serving_model`
    serves it (BN folded) in each memory format; ``evaluate.channels_last`` picks the served one."""
    import torch

    from meshedup.learn.data import NormStats
    from meshedup.learn.model import model_from_config
    from meshedup.learn.predict import Predictor, serving_model
    from meshedup.learn.prior import Prior, input_channels
    from meshedup.core.channels import channels_of

    p = load_params("params.yaml", [f"profile={profile}"])
    prior = Prior.from_params(p)
    chans = input_channels(channels_of(p.data.features), prior)
    torch.manual_seed(0)
    model = model_from_config(p.model, len(chans))
    for m in model.modules():  # BN statistics as after training, so folding changes the weights
        if isinstance(m, torch.nn.BatchNorm2d):
            m.running_mean.uniform_(-0.5, 0.5)
            m.running_var.uniform_(0.5, 2.0)
    model.eval()
    torch.set_num_threads(threads)
    stats = NormStats(chans, np.zeros(len(chans)), np.ones(len(chans)))
    feats = list(p.data.features)
    cpu = torch.device("cpu")

    def make(net, channels_last: bool = False) -> Predictor:
        return Predictor(net, feats, chans, p.train.scale, stats, batch=1, prior=prior,
                         channels_last=channels_last)

    return {"eager": make(model), "nchw": make(serving_model(model, cpu)),
            "nhwc": make(serving_model(model, cpu, True), True)}, p


def _time_interleaved(fns: dict[str, Callable[[], object]], repeats: int) -> dict[str, float]:
    """Median ms of each function, run in turn ``repeats`` times (after one warm-up each), so a
    change in the machine's speed hits every variant alike."""
    for fn in fns.values():
        fn()
    ts: dict[str, list[float]] = {k: [] for k in fns}
    for _ in range(repeats):
        for k, fn in fns.items():
            t0 = time.perf_counter()
            fn()
            ts[k].append(time.perf_counter() - t0)
    return {k: float(np.median(v)) * 1e3 for k, v in ts.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--scale", type=float, default=0.5)
    args = ap.parse_args()
    params = load_params("params.yaml")
    ev = params.evaluate
    h, w = int(round(params.synth.image_height * args.scale)), int(round(params.synth.image_width * args.scale))
    inv_c, inv_l = _frame(h, w)
    print(f"frame {w} x {h} (scale {args.scale:g}), median of {args.repeats} runs")

    import scipy.ndimage as ndi

    ours = _time(lambda: median_reference(inv_c, ev.median_filter), args.repeats)
    base = _time(lambda: ndi.median_filter(inv_c, ev.median_filter), args.repeats)
    print(f"1. median reference {ev.median_filter}x{ev.median_filter}: hole-aware {ours:.1f} ms/frame, "
          f"scipy.ndimage.median_filter {base:.1f} ms/frame, ratio {ours / base:.1f}x")

    corr, cl = correct(inv_c, median_reference(inv_c, ev.median_filter), params.data.A / params.render.zfar)
    mask = (inv_c > 0) & (inv_l > 0)
    acc = MetricAccumulator(params.data.A, ev.thresholds, ev.depth_cap, ev.range_edges)
    t_acc = _time(lambda: acc.add(corr, inv_l, mask, inv_c, cl), args.repeats)
    t_np = _time(lambda: np.sqrt(np.mean((corr[mask] - inv_l[mask]) ** 2)), args.repeats)
    print(f"2. metrics per frame: MetricAccumulator.add {t_acc:.2f} ms, plain numpy RMSE {t_np:.2f} ms, "
          f"ratio {t_acc / t_np:.1f}x (all metrics, ranges, per-frame values)")

    # the evaluate stage's scoring of one frame: 7 correctors on the three laser sets
    names = [f"c{k}" for k in range(7)]
    preds = {n: (corr, cl) for n in names}
    board = Scoreboard(names, params.data.A, ev.thresholds, ev.depth_cap, ev.range_edges)
    x = inv_l > 0                                   # the laser surface: holes included
    t_board = _time(lambda: board.add(preds, inv_c, inv_l, x, params.data.A / params.render.zfar),
                    args.repeats)
    sets = [x, x & (inv_c > 0), x & ~(inv_c > 0)]
    t_plain = _time(lambda: [np.sqrt(np.mean((corr[m] - inv_l[m]) ** 2)) for _ in names for m in sets],
                    args.repeats)
    print(f"2b. scoring per frame, {len(names)} correctors x 3 laser sets: Scoreboard.add {t_board:.1f} ms, "
          f"plain numpy RMSE per corrector and set {t_plain:.1f} ms, ratio {t_board / t_plain:.1f}x")

    feats = np.zeros((1, len(CHANNELS), h, w), np.float32)
    feats[0, CHANNELS.index("invdepth")] = inv_c
    res = {}
    for profile in ("cpu", "paper"):
        preds, p = _predictors(profile, params.train.threads)
        # the eager pass on its own first: its large transient allocations (BatchNorm outputs kept
        # for nothing) would otherwise fall on whichever variant runs after it in each round
        t = {"eager": _time(lambda: preds["eager"].predict(feats, CHANNELS), args.repeats)}
        t.update(_time_interleaved({k: (lambda q=preds[k]: q.predict(feats, CHANNELS))
                                    for k in ("nchw", "nhwc")}, args.repeats))
        out = {k: q.predict(feats, CHANNELS) for k, q in preds.items()}
        diff = {k: float(np.max(np.abs(out[k] - out["eager"]))) for k in ("nchw", "nhwc")}
        served = "nhwc" if p.evaluate.channels_last else "nchw"
        res[profile] = t[served]
        print(f"3. inference, {profile} profile (width {p.model.width:g}, blocks {list(p.model.blocks)}, "
              f"prior {p.model.prior}), ms/frame, {params.train.threads} CPU threads: eager {t['eager']:.1f}; "
              f"BN folded NCHW {t['nchw']:.1f} ({t['nchw'] / t['eager']:.2f}x eager, max |Δ* difference| "
              f"{diff['nchw']:.1e} 1/m); BN folded channels-last {t['nhwc']:.1f} ({t['nhwc'] / t['nchw']:.2f}x "
              f"NCHW, max |Δ* difference| {diff['nhwc']:.1e} 1/m to eager)")
        print(f"   as served (evaluate.channels_last={str(p.evaluate.channels_last).lower()}): "
              f"{t[served]:.1f} ms/frame, {t[served] / t['eager']:.2f}x eager")
        if profile == "cpu":
            report("network: cpu profile per 620x188 frame, as served, 2 threads", res[profile], 50,
                   at_most=True, unit=" ms")
            q = preds[served]
            if not np.isclose(args.scale, q.scale):  # as the evaluation corrects a frame of another scale
                hc, wc = int(round(params.synth.image_height * q.scale)), int(round(params.synth.image_width * q.scale))
                coarse = np.zeros((1, len(CHANNELS), hc, wc), np.float32)
                coarse[0, CHANNELS.index("invdepth")] = _frame(hc, wc)[0]
                tr = _time_interleaved({"run": lambda: q.predict(feats, CHANNELS),
                                        "resized": lambda: q.predict(feats, CHANNELS, scale=args.scale, coarse=coarse)},
                                       args.repeats)
                print(f"4. a {w}x{h} frame corrected as the evaluation does it (the network on the {wc}x{hc} frame "
                      f"of its training scale {q.scale:g}, output and confidence resized, the prior at {args.scale:g}): "
                      f"{tr['resized']:.1f} ms, the network run on the {w}x{h} frame {tr['run']:.1f} ms, "
                      f"ratio {tr['resized'] / tr['run']:.2f}x")
    print(f"   paper/cpu network ratio {res['paper'] / res['cpu']:.1f}x; the paper reports 72 ms per half-size "
          f"frame (TensorFlow, its GPU); the full network here takes {res['paper'] / 72.0:.1f}x that")

if __name__ == "__main__":
    main()
