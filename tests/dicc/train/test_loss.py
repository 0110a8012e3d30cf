"""The paper's loss: smooth L1 on coarse and refined disparity, masked by `valid`."""

from __future__ import annotations

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from dicc.train.loss import disparity_loss, has_refinement, smooth_l1, supervised_mask


def _paper_l(x: float) -> float:
    return 0.5 * x * x if abs(x) < 1 else abs(x) - 0.5


def test_smooth_l1_is_the_papers_formula():
    pred = torch.tensor([[0.0, 0.5, 3.0, -2.0]])
    gt = torch.zeros(1, 4)
    mask = torch.ones(1, 4, dtype=torch.bool)
    expected = sum(_paper_l(x) for x in (0.0, 0.5, 3.0, -2.0)) / 4
    assert smooth_l1(pred, gt, mask).item() == pytest.approx(expected)


def test_total_weights_coarse_once_and_refined_by_1_25():
    gt = torch.full((1, 2, 2), 5.0)
    valid = torch.ones(1, 2, 2, dtype=torch.bool)
    coarse, refine = gt + 2.0, gt + 0.5  # l = 1.5 and 0.125
    total, parts = disparity_loss({"disp_coarse": coarse, "disp": refine}, gt, valid)
    assert total.item() == pytest.approx(1.5 + 1.25 * 0.125)
    assert parts["loss_coarse"] == pytest.approx(1.5)
    assert parts["loss_refine"] == pytest.approx(0.125)
    assert parts["valid_px"] == 4


def test_invalid_pixels_get_no_gradient_even_with_nan_truth():
    gt = torch.rand(2, 6, 8) * 10
    valid = torch.rand(2, 6, 8) > 0.4
    gt[~valid] = float("nan")  # garbage where invalid must not leak into the loss
    gt[0, 0, 0], valid[0, 0, 0] = float("inf"), True  # a "valid" inf is excluded too
    coarse = torch.rand(2, 6, 8, requires_grad=True)
    refine = torch.rand(2, 6, 8, requires_grad=True)
    total, _ = disparity_loss({"disp_coarse": coarse, "disp": refine}, gt, valid)
    total.backward()
    supervised = valid & torch.isfinite(gt)
    for grad in (coarse.grad, refine.grad):
        assert torch.isfinite(grad).all()
        assert (grad[~supervised] == 0).all()
        assert (grad[supervised] != 0).all()  # the supervised ones do learn


def test_negative_control_all_valid_means_every_pixel_learns():
    gt = torch.rand(1, 4, 4) * 10
    pred = torch.rand(1, 4, 4, requires_grad=True)
    total, _ = disparity_loss({"disp": pred}, gt, torch.ones(1, 4, 4, dtype=torch.bool))
    total.backward()
    assert (pred.grad != 0).all()


def test_truth_beyond_max_disp_is_excluded():
    gt = torch.tensor([[[10.0, 200.0]]])
    valid = torch.ones(1, 1, 2, dtype=torch.bool)
    assert supervised_mask(gt, valid, 192).tolist() == [[[True, False]]]
    pred = torch.zeros(1, 1, 2, requires_grad=True)
    total, _ = disparity_loss({"disp": pred}, gt, valid, max_disp=192)
    assert total.item() == pytest.approx(9.5)


def test_model_without_refinement_has_one_term():
    gt = torch.full((1, 2, 2), 3.0)
    valid = torch.ones(1, 2, 2, dtype=torch.bool)
    disp = gt + 2.0
    total, parts = disparity_loss({"disp_coarse": disp, "disp": disp}, gt, valid)
    assert not has_refinement({"disp_coarse": disp, "disp": disp})
    assert total.item() == pytest.approx(1.5)
    assert "loss_refine" not in parts
    # A refine net whose residual is exactly zero is still a refinement with its own term.
    same_values = disp.clone()
    total, parts = disparity_loss({"disp_coarse": disp, "disp": same_values}, gt, valid)
    assert total.item() == pytest.approx(1.5 * 2.25)


def test_empty_mask_gives_zero_loss_and_zero_gradient():
    pred = torch.rand(1, 3, 3, requires_grad=True)
    total, parts = disparity_loss({"disp": pred}, torch.rand(1, 3, 3),
                                  torch.zeros(1, 3, 3, dtype=torch.bool))
    total.backward()
    assert total.item() == 0 and parts["valid_px"] == 0
    assert (pred.grad == 0).all()


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**31 - 1), st.floats(-1e4, 1e4, allow_nan=False))
def test_prediction_at_invalid_pixels_never_changes_the_loss(seed, junk):
    generator = torch.Generator().manual_seed(seed)
    gt = torch.rand(1, 5, 5, generator=generator) * 20
    valid = torch.rand(1, 5, 5, generator=generator) > 0.5
    pred = torch.rand(1, 5, 5, generator=generator) * 20
    changed = torch.where(valid, pred, torch.full_like(pred, junk))
    a, _ = disparity_loss({"disp": pred}, gt, valid)
    b, _ = disparity_loss({"disp": changed}, gt, valid)
    assert a.item() == b.item()
    if valid.any():
        # Control: a prediction far off at the valid pixels does change the loss (errors
        # there are below 20 px, so 50 px off is a strictly larger penalty everywhere).
        moved = torch.where(valid, gt + 50.0, pred)
        c, _ = disparity_loss({"disp": moved}, gt, valid)
        assert c.item() != a.item()
