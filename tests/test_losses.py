"""BerHu on valid pixels: hand-computed values, masked pixels, detached threshold, empty masks."""

from __future__ import annotations

import pytest
import torch

from meshedup.learn.losses import berhu


def test_berhu_hand_computed_with_mask() -> None:
    pred = torch.tensor([[0.1, -0.5], [1.0, 2.0]], requires_grad=True)
    target = torch.zeros(2, 2)
    mask = torch.tensor([[1, 1], [1, 0]], dtype=torch.bool)  # the 2.0 is masked out
    loss = berhu(pred, target, mask, 0.2)
    # valid x = 0.1, -0.5, 1.0; c = 0.2 * 1.0 = 0.2 (the masked 2.0 would have made it 0.4)
    # B = 0.1, (0.25 + 0.04) / 0.4 = 0.725, (1 + 0.04) / 0.4 = 2.6
    assert loss.item() == pytest.approx((0.1 + 0.725 + 2.6) / 3, rel=1e-6)
    loss.backward()
    # c held constant: dB/dx = sign(x) below c, x / c above; mean over 3 valid pixels.
    expected = torch.tensor([[1.0, -0.5 / 0.2], [1.0 / 0.2, 0.0]]) / 3
    torch.testing.assert_close(pred.grad, expected, rtol=1e-6, atol=1e-7)


def test_berhu_with_target_and_4d() -> None:
    pred = torch.tensor([3.0, 1.0]).reshape(1, 1, 1, 2)
    target = torch.tensor([1.0, 1.5]).reshape(1, 1, 1, 2)
    mask = torch.ones(1, 1, 1, 2)
    # x = 2, -0.5; c = 0.2 * 2 = 0.4; B = (4 + 0.16) / 0.8 = 5.2, (0.25 + 0.16) / 0.8 = 0.5125
    assert berhu(pred, target, mask).item() == pytest.approx((5.2 + 0.5125) / 2, rel=1e-6)


def test_berhu_all_invalid_is_zero_with_gradient() -> None:
    pred = torch.randn(2, 3, 4, requires_grad=True)
    loss = berhu(pred, torch.zeros(2, 3, 4), torch.zeros(2, 3, 4, dtype=torch.bool))
    assert loss.item() == 0.0
    loss.backward()
    assert torch.equal(pred.grad, torch.zeros_like(pred))


def test_berhu_zero_error_is_finite() -> None:
    pred = torch.ones(3, requires_grad=True)
    loss = berhu(pred, torch.ones(3), torch.ones(3, dtype=torch.bool))
    loss.backward()
    assert loss.item() == 0.0 and torch.isfinite(pred.grad).all()


def test_berhu_bad_input() -> None:
    with pytest.raises(ValueError, match="shapes differ"):
        berhu(torch.zeros(2, 3), torch.zeros(2, 3), torch.ones(3, 2))
    with pytest.raises(ValueError, match="c_fraction"):
        berhu(torch.zeros(2), torch.zeros(2), torch.ones(2), 0.0)
