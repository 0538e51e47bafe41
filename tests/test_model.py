"""FCRN: Table III shapes and parameter count, fast up-projection, CReLU, BN folding."""

from __future__ import annotations

import pytest
import torch

from meshedup.core.config import load_params
from meshedup.learn.model import (CReLU, FCRN, FCRNSpec, build_model, count_parameters, fast_unpool_conv5x5,
                            fold_batchnorm, model_from_config, pad_to_stride, unpool_conv5x5_reference,
                            unpool_phase_weights)
from meshedup.core.channels import channels_of

PAPER_F = 10  # rgb 3 + invdepth 1 + area 1 + normal 3 + edge_ratio 1 + view_angle 1


def table3_parameter_count(F: int) -> int:
    """Parameters of the paper's network counted from Table III by hand (independent of
    meshedup.learn.model): ResNet-50 encoder, five up-projections with CReLU (half filters before
    it), final 3x3 conv with bias. BN: scale + shift per channel."""
    def conv(k: int, cin: int, cout: int, bias: bool = False) -> int:
        return k * k * cin * cout + (cout if bias else 0)

    def bn(c: int) -> int:
        return 2 * c

    total = conv(7, F, 64) + bn(64)
    inplanes = 64
    for n_blocks, planes in ((3, 64), (4, 128), (6, 256), (3, 512)):
        for b in range(n_blocks):
            total += conv(1, inplanes, planes) + bn(planes)
            total += conv(3, planes, planes) + bn(planes)
            total += conv(1, planes, 4 * planes) + bn(4 * planes)
            if b == 0:  # projection shortcut (channels change in every stage's first block)
                total += conv(1, inplanes, 4 * planes) + bn(4 * planes)
            inplanes = 4 * planes
    for out in (1024, 512, 256, 128, 32):
        total += conv(5, inplanes, out // 2) + bn(out // 2)   # upper branch 5x5 -> CReLU
        total += conv(3, out, out) + bn(out)                  # 3x3 on the CReLU output
        total += conv(5, inplanes, out) + bn(out)             # lower (projection) branch 5x5
        inplanes = out
    total += conv(3, 32, 1, bias=True)
    return total


@pytest.fixture(scope="module")
def paper_net() -> FCRN:
    p = load_params("params.yaml", ["profile=paper"])
    assert p.model.width == 1.0 and list(p.model.blocks) == [3, 4, 6, 3]
    with torch.device("meta"):  # shapes and counts only: no memory, no initialisation cost
        return model_from_config(p.model, len(channels_of(p.data.features)))


def test_paper_parameter_count_matches_table3(paper_net: FCRN) -> None:
    n = count_parameters(paper_net)
    print(f"paper FCRN parameters (F={PAPER_F}): {n:,}")
    assert paper_net.spec.in_channels == PAPER_F
    assert n == table3_parameter_count(PAPER_F)


def test_encoder_is_resnet50() -> None:
    # torchvision's resnet50 has 25,557,032 parameters, of which fc holds 2048*1000 + 1000.
    with torch.device("meta"):
        net = FCRN(FCRNSpec(3))
    enc = sum(p.numel() for name, p in net.named_parameters()
              if name.split(".")[0] in ("conv1", "bn1", "layer1", "layer2", "layer3", "layer4"))
    assert enc == 25_557_032 - 2_049_000
    names = dict(net.named_parameters())
    assert "layer1.0.downsample.0.weight" in names and "layer4.2.bn3.weight" in names


def test_paper_net_table3_shapes(paper_net: FCRN) -> None:
    x = torch.zeros(1, PAPER_F, 64, 96, device="meta")
    paper_net.eval()
    seen = {}
    hooks = [getattr(paper_net, n).register_forward_hook(
        lambda m, i, o, n=n: seen.__setitem__(n, tuple(o.shape[1:])))
        for n in ("maxpool", "layer1", "layer2", "layer3", "layer4", "up1", "up2", "up3", "up4", "up5", "final")]
    with torch.no_grad():
        y = paper_net(x)
    for h in hooks:
        h.remove()
    assert y.shape == (1, 1, 64, 96)
    assert seen == {"maxpool": (64, 16, 24), "layer1": (256, 16, 24), "layer2": (512, 8, 12),
                    "layer3": (1024, 4, 6), "layer4": (2048, 2, 3), "up1": (1024, 4, 6),
                    "up2": (512, 8, 12), "up3": (256, 16, 24), "up4": (128, 32, 48),
                    "up5": (32, 64, 96), "final": (1, 64, 96)}


@pytest.mark.parametrize("hw", [(64, 96), (94, 310), (188, 620)])
def test_output_shape_equals_input_shape(hw: tuple[int, int]) -> None:
    # Full frames at scales 0.25 and 0.5 of 1241x376 pass through pad -> net -> crop back.
    net = build_model(PAPER_F, 0.0625, [1, 1, 1, 1], True).eval()
    x = torch.randn(2, PAPER_F, *hw)
    xp, (h, w) = pad_to_stride(x)
    assert xp.shape[-2] % 32 == 0 and xp.shape[-1] % 32 == 0
    with torch.no_grad():
        y = net(xp)[:, 0, :h, :w]
    assert y.shape == (2, *hw)


def test_fast_unpool_equals_literal_unpool_and_5x5() -> None:
    torch.manual_seed(0)
    x = torch.randn(2, 3, 5, 7, dtype=torch.float64)
    w = torch.randn(4, 3, 5, 5, dtype=torch.float64)
    b = torch.randn(4, dtype=torch.float64)
    fast = fast_unpool_conv5x5(x, w, b)
    ref = unpool_conv5x5_reference(x, w, b)
    assert fast.shape == (2, 4, 10, 14)
    torch.testing.assert_close(fast, ref, rtol=0, atol=1e-12)


def test_fast_unpool_gradients_equal_the_literal_form() -> None:
    torch.manual_seed(1)
    x = torch.randn(2, 3, 4, 6, dtype=torch.float64)
    w = torch.randn(4, 3, 5, 5, dtype=torch.float64, requires_grad=True)
    g = torch.randn(2, 4, 8, 12, dtype=torch.float64)
    (fast,) = torch.autograd.grad(fast_unpool_conv5x5(x, w), w, g)
    (ref,) = torch.autograd.grad(unpool_conv5x5_reference(x, w), w, g)
    torch.testing.assert_close(fast, ref, rtol=0, atol=1e-12)


def test_phase_weights_place_every_tap_once() -> None:
    # weights 1..25: the four 3x3 phase kernels hold each tap exactly once, the other 11 are 0
    w = torch.arange(1.0, 26.0).reshape(1, 1, 5, 5)
    phases, _ = unpool_phase_weights(w)
    assert phases.shape == (4, 1, 3, 3)
    values = phases.flatten()
    assert sorted(values[values > 0].tolist()) == list(range(1, 26))
    assert int((values == 0).sum()) == 4 * 9 - 25
    # the even/even phase reads kernel rows and columns 0, 2, 4
    assert phases[0, 0].tolist() == [[1.0, 3.0, 5.0], [11.0, 13.0, 15.0], [21.0, 23.0, 25.0]]


def test_crelu_concatenates() -> None:
    x = torch.tensor([[[[-2.0, 3.0]]]])
    assert CReLU()(x).tolist() == [[[[0.0, 3.0]], [[2.0, 0.0]]]]


def test_fold_batchnorm_agrees() -> None:
    torch.manual_seed(0)
    net = build_model(4, 0.125, [1, 1, 1, 1], True)
    net.train()
    with torch.no_grad():
        net(torch.randn(4, 4, 64, 64))  # non-trivial running statistics
    net.eval()
    x = torch.randn(1, 4, 64, 96)
    with torch.no_grad():
        torch.testing.assert_close(fold_batchnorm(net)(x), net(x), rtol=1e-4, atol=1e-5)


def test_refine_head_sees_each_pixel_and_folds() -> None:
    # refine > 0 adds a full-resolution conv on [decoder output, input]; the spec round-trips
    # through model.pt's dict and BN folding still agrees.
    torch.manual_seed(0)
    net = build_model(4, 0.125, [1, 1, 1, 1], True, refine=8)
    assert FCRNSpec.from_dict(net.spec.to_dict()) == net.spec
    assert net.refine[0].in_channels == net.up5.conv2.out_channels + 4
    assert count_parameters(net) > count_parameters(build_model(4, 0.125, [1, 1, 1, 1], True))
    net.train()
    with torch.no_grad():
        net(torch.randn(4, 4, 64, 64))
    net.eval()
    x = torch.randn(1, 4, 64, 96)
    with torch.no_grad():
        torch.testing.assert_close(fold_batchnorm(net)(x), net(x), rtol=1e-4, atol=1e-5)
    with pytest.raises(ValueError, match="bad FCRN spec"):
        build_model(4, 0.125, [1, 1, 1, 1], True, refine=-1)


def test_bad_inputs() -> None:
    net = build_model(4, 0.0625, [1, 1, 1, 1], True)
    with pytest.raises(ValueError, match="multiples of 32"):
        net(torch.zeros(1, 4, 60, 96))
    with pytest.raises(ValueError, match=r"\(N, 4, H, W\)"):
        net(torch.zeros(1, 3, 64, 96))
    with pytest.raises(ValueError, match="blocks"):
        build_model(4, 1.0, [3, 4, 6], True)
