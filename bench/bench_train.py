"""Benchmark: training and loader throughput, and inference latency per half-size KITTI frame.

    .venv/bin/python bench/bench_train.py [--features-dir data/features --gt-dir data/gt]
        [--paper-steps 2] [--compile] [--params params.yaml]

Prints, on the device in use (CUDA when present, timings synchronised; else CPU):

1. training samples/s (forward + BerHu + backward + Adam step, batch ``train.batch_size`` of
   ``crop_height x crop_width`` crops) of the cpu-profile network and of the paper network;
2. the data loader's samples/s on the same crops (DataLoader over CropDataset, cached in
   memory and lazy from zarr), and the ratio loader / model (aim >= 5);
3. inference ms per 1 x F x 188 x 620 frame (the paper's 72 ms on a Titan Xp is for this),
   paper network: eager fp32 (train-mode module in eval, no_grad) beside inference_mode,
   channels_last, conv-BN folding, torch.compile (``--compile``), bf16 autocast where the
   CPU/GPU has it, each checked against eager fp32.

Without ``--features-dir`` it writes KITTI-sized synthetic stores (60 frames of 94x310, the
render stage's schema) to a temporary folder.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # as pipeline/__init__.py (before torch loads)

import argparse  # noqa: E402
import platform  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Callable  # noqa: E402

import torch  # noqa: E402
from torch.utils.data import DataLoader  # noqa: E402

from meshedup.core.config import Params, load_params  # noqa: E402
from meshedup.learn.data import CropDataset, SequenceFrames, collate, compute_stats, expand_features  # noqa: E402
from meshedup.learn.losses import berhu  # noqa: E402
from meshedup.learn.model import count_parameters, fold_batchnorm, model_from_config, pad_to_stride  # noqa: E402

DEV = torch.device("cuda" if torch.cuda.is_available() else "cpu")


def sync() -> None:
    if DEV.type == "cuda":
        torch.cuda.synchronize()


def timeit(fn: Callable[[], object], reps: int, warmup: int = 1) -> float:
    """Best-of-``reps`` seconds of ``fn`` after ``warmup`` calls (synchronised)."""
    for _ in range(warmup):
        fn()
    sync()
    best = float("inf")
    for _ in range(reps):
        t = time.perf_counter()
        fn()
        sync()
        best = min(best, time.perf_counter() - t)
    return best


def synthetic_stores(root: Path, n: int = 60, h: int = 94, w: int = 310) -> tuple[list[Path], list[Path]]:
    import importlib.util

    path = Path(__file__).resolve().parents[1] / "tests" / "fixtures_learning.py"
    spec = importlib.util.spec_from_file_location("fixtures_learning", path)
    fx = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(fx)  # the tests' store writers (render-stage schema)
    from meshedup.targets.groundtruth import build_groundtruth
    fs, gs = [], []
    for k, s in enumerate(("00", "05")):
        f, g = root / f"{s}.zarr", root / f"{s}_gt.zarr"
        fx.write_feature_store(f, {0.25: fx.learnable_frames(n, h, w, seed=k)}, shard_frames=16)
        build_groundtruth(f, g, 1.0)
        fs.append(f)
        gs.append(g)
    return fs, gs


def train_rate(p: Params, F: int, steps: int, bf16: bool = False) -> float:
    tp = p.train
    torch.manual_seed(0)
    net = model_from_config(p.model, F).to(DEV).train()
    opt = torch.optim.Adam(net.parameters(), lr=tp.lr, weight_decay=tp.weight_decay)
    x = torch.randn(tp.batch_size, F, tp.crop_height, tp.crop_width, device=DEV)
    d = torch.randn(tp.batch_size, tp.crop_height, tp.crop_width, device=DEV) * 0.05
    m = torch.rand(tp.batch_size, tp.crop_height, tp.crop_width, device=DEV) > 0.3

    def step() -> None:
        with torch.autocast(DEV.type, dtype=torch.bfloat16, enabled=bf16):
            out = net(x)[:, 0]
        loss = berhu(out.float(), d, m, tp.berhu_c)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    return tp.batch_size / timeit(step, steps)


def loader_rate(ds: CropDataset, batch: int, epochs: int = 2) -> float:
    n = 0
    t = time.perf_counter()
    for e in range(epochs):
        ds.set_epoch(e)
        for x, _, _ in DataLoader(ds, batch_size=batch, shuffle=True, num_workers=0,
                                     collate_fn=collate):
            n += x.shape[0]
    return n / (time.perf_counter() - t)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--params", default="params.yaml")
    ap.add_argument("--features-dir", type=Path)
    ap.add_argument("--gt-dir", type=Path)
    ap.add_argument("--seqs", nargs="+", default=["00", "05"])
    ap.add_argument("--steps", type=int, default=5, help="timed steps, cpu-profile network")
    ap.add_argument("--paper-steps", type=int, default=2, help="timed steps, paper network")
    ap.add_argument("--infer-reps", type=int, default=3)
    ap.add_argument("--compile", action="store_true", help="also time torch.compile (slow to build)")
    ap.add_argument("--infer-only", action="store_true", help="skip the loader and training parts")
    a = ap.parse_args()
    p = load_params(a.params)
    paper = load_params(a.params, ["profile=paper"])
    torch.set_num_threads(p.train.threads)
    ch = expand_features(p.data.features)
    F = len(ch)
    print(f"device: {DEV} ({torch.cuda.get_device_name() if DEV.type == 'cuda' else platform.processor() or platform.machine()}), "
          f"torch {torch.__version__}, threads {torch.get_num_threads()}, F={F}, "
          f"batch {p.train.batch_size} x {p.train.crop_height}x{p.train.crop_width}")

    if not a.infer_only:
        bench_training(a, p, paper, ch)
    bench_inference(a, paper, F)


def bench_training(a: argparse.Namespace, p: Params, paper: Params, ch: list[str]) -> None:
    F = len(ch)
    # ---- loader
    with tempfile.TemporaryDirectory() as tmp:
        if a.features_dir:
            fs = [a.features_dir / f"{s}.zarr" for s in a.seqs]
            gs = [a.gt_dir / f"{s}.zarr" for s in a.seqs]
        else:
            t = time.perf_counter()
            fs, gs = synthetic_stores(Path(tmp))
            print(f"synthetic stores: 2 x 60 frames of 94x310 ({time.perf_counter() - t:.1f} s)")
        rates = {}
        for mode, mb in (("cached", p.train.cache_mb), ("lazy", 0.0)):
            t = time.perf_counter()
            src = [SequenceFrames(f, g, p.train.scale, ch, mb) for f, g in zip(fs, gs)]
            frames = [list(range(s.n_frames)) for s in src]
            stats = compute_stats(src, frames)
            setup = time.perf_counter() - t
            ds = CropDataset(src, frames, stats, p.train.crop_height, p.train.crop_width,
                             p.train.crops_per_frame, p.train.seed, p.train.hflip)
            rates[mode] = loader_rate(ds, p.train.batch_size, epochs=2 if mode == "cached" else 1)
            print(f"loader {mode:6s}: {rates[mode]:8.0f} samples/s  (set-up incl. stats {setup:.2f} s, "
                  f"{len(ds)} crops/epoch)")

    # ---- training
    cpu_rate = train_rate(p, F, a.steps)
    n_cpu = count_parameters(model_from_config(p.model, F))
    print(f"train cpu-profile net (width {p.model.width}, blocks {list(p.model.blocks)}, refine {p.model.refine}, "
          f"{n_cpu:,} params): {cpu_rate:7.1f} samples/s")
    bf16_ok = bf16_available()
    if bf16_ok:
        r = train_rate(p, F, a.steps, bf16=True)
        print(f"train cpu-profile net, bf16 autocast:          {r:7.1f} samples/s ({r / cpu_rate:.2f}x fp32)")
    paper_rate = train_rate(paper, F, a.paper_steps)
    print(f"train paper net (140.7M params):                {paper_rate:7.2f} samples/s")
    for mode, r in rates.items():
        print(f"ratio loader({mode}) / model: cpu-profile {r / cpu_rate:6.1f}, paper {r / paper_rate:8.1f}")



def bf16_available() -> bool:
    return DEV.type == "cuda" or bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())


def bench_inference(a: argparse.Namespace, paper: Params, F: int) -> None:
    # ---- inference, paper network, one half-size KITTI frame
    bf16_ok = bf16_available()
    torch.manual_seed(0)
    net = model_from_config(paper.model, F).to(DEV)
    net.train()
    with torch.no_grad():  # non-trivial BN statistics so folding is tested for real
        for _ in range(2):
            net(torch.randn(2, F, 64, 96, device=DEV))
    net.eval()
    x = torch.randn(1, F, 188, 620, device=DEV)
    xp, (h, w) = pad_to_stride(x)

    def run(model: torch.nn.Module, inp: torch.Tensor, mode: str = "no_grad", bf16: bool = False) -> torch.Tensor:
        ctx = torch.inference_mode() if mode == "inference" else torch.no_grad()
        with ctx, torch.autocast(DEV.type, dtype=torch.bfloat16, enabled=bf16):
            return model(inp)[:, 0, :h, :w].float()

    ref = run(net, xp)
    t_eager = timeit(lambda: run(net, xp), a.infer_reps)
    print(f"inference 1x{F}x188x620 (padded {tuple(xp.shape[-2:])}), paper net:")
    print(f"  eager fp32 no_grad:                    {t_eager * 1e3:8.1f} ms")
    folded = fold_batchnorm(net)
    cl = folded.to(memory_format=torch.channels_last)
    xcl = xp.contiguous(memory_format=torch.channels_last)
    variants: list[tuple[str, Callable[[], torch.Tensor], float]] = [
        ("inference_mode", lambda: run(net, xp, "inference"), 1e-5),
        ("inference_mode + BN folded", lambda: run(folded, xp, "inference"), 1e-3),
        ("  + channels_last", lambda: run(cl, xcl, "inference"), 1e-3),
    ]
    if bf16_ok:
        import copy

        cl16 = copy.deepcopy(cl).to(torch.bfloat16)
        x16 = xcl.to(torch.bfloat16)
        variants.append(("  + channels_last + bf16 autocast", lambda: run(cl, xcl, "inference", True), 5e-2))
        variants.append(("  + channels_last + bf16 weights", lambda: run(cl16, x16, "inference"), 5e-2))
    if a.compile:
        comp = torch.compile(cl)
        variants.append(("  + channels_last + torch.compile", lambda: run(comp, xcl, "inference"), 1e-3))
        if bf16_ok:
            comp16 = torch.compile(cl16)
            variants.append(("  + channels_last + bf16 weights + compile", lambda: run(comp16, x16, "inference"), 5e-2))
    scale = float(ref.abs().max())
    for name, fn, tol in variants:
        try:
            out = fn()
            err = float((out - ref).abs().max()) / scale
            t = timeit(fn, a.infer_reps)
            ok = "agrees" if err <= tol else "DISAGREES"
            print(f"  {name:38s} {t * 1e3:8.1f} ms  ({t_eager / t:4.2f}x; max rel. diff {err:.1e}, {ok})")
        except Exception as exc:  # a path this machine lacks (e.g. no compiler for compile)
            print(f"  {name:38s} unavailable: {type(exc).__name__}: {str(exc).splitlines()[0][:80]}")
    print("paper (TensorFlow, Titan Xp): 72 ms per half-size KITTI frame")


if __name__ == "__main__":
    main()
