"""The paper's training loss (section "Loss Function", after GA-Net).

    L = coarse_weight * l(d_coarse - d_gt) + refine_weight * l(d_refine - d_gt),

with l the smooth L1 of beta 1 (0.5 x^2 for |x| < 1, |x| - 0.5 otherwise) averaged over the
supervised pixels, and refine_weight 1.25. The supervised pixels are exactly the scored ones
(:func:`dicc.evaluation.metrics.scored_mask`): the sample's ``valid`` mask, ground truth in
(0, max_disp). The paper excludes disparities beyond the range; 0 means "no ground truth" in
sparse data; and invalid pixels never contribute, not even through NaN or inf values in the
ground truth there (they are selected away, not multiplied by zero). So a training log's EPE
and ``dicc eval`` count the same pixels.

Models without refinement (``dicc-norefine``, ``ssd``) return the same tensor as ``disp`` and
``disp_coarse``; for them, and for models that return no ``disp_coarse``, the loss is the
single term coarse_weight * l(disp - d_gt), so it is not silently scaled by 2.25.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from dicc.evaluation.metrics import scored_mask


def supervised_mask(gt: torch.Tensor, valid: torch.Tensor, max_disp: float | None) -> torch.Tensor:
    """(B, H, W) bool: pixels the loss supervises, the scored ones (valid, 0 < gt < max_disp)."""
    return scored_mask(gt, valid, max_disp)


def smooth_l1(pred: torch.Tensor, gt: torch.Tensor, mask: torch.Tensor, beta: float = 1.0):
    """Mean smooth L1 over `mask` (pred, gt, mask of one shape), in float32; 0 if mask is empty.

    The empty case keeps the graph (pred.sum() * 0) so that every process of a distributed run
    still takes part in the gradient reduction.
    """
    if not bool(mask.any()):
        return pred.float().sum() * 0.0
    return F.smooth_l1_loss(pred.float()[mask], gt.float()[mask], beta=beta)


def _same_tensor(a: torch.Tensor, b: torch.Tensor) -> bool:
    # Storage identity, not value equality: a refine net whose residual starts at exactly zero
    # must still get its own loss term.
    return a is b or (
        a.data_ptr() == b.data_ptr() and a.shape == b.shape and a.stride() == b.stride()
    )


def has_refinement(outputs: dict[str, torch.Tensor]) -> bool:
    """True when the model's ``disp`` is a refinement distinct from ``disp_coarse``."""
    coarse = outputs.get("disp_coarse")
    return coarse is not None and not _same_tensor(outputs["disp"], coarse)


def disparity_loss(
    outputs: dict[str, torch.Tensor],
    gt: torch.Tensor,
    valid: torch.Tensor,
    max_disp: float | None = None,
    coarse_weight: float = 1.0,
    refine_weight: float = 1.25,
    beta: float = 1.0,
) -> tuple[torch.Tensor, dict[str, float]]:
    """The total loss (scalar, float32) and its parts for logging.

    `outputs` holds ``disp`` and optionally ``disp_coarse``, (B, H, W) pixels at full
    resolution; `gt` (B, H, W) pixels; `valid` (B, H, W) bool. The parts dict has
    ``loss``, ``loss_coarse``, ``loss_refine`` (absent without refinement) and ``valid_px``.
    """
    mask = supervised_mask(gt, valid, max_disp)
    parts: dict[str, float] = {"valid_px": float(mask.sum())}
    if has_refinement(outputs):
        coarse = smooth_l1(outputs["disp_coarse"], gt, mask, beta)
        refine = smooth_l1(outputs["disp"], gt, mask, beta)
        total = coarse_weight * coarse + refine_weight * refine
        parts["loss_coarse"] = float(coarse.detach())
        parts["loss_refine"] = float(refine.detach())
    else:
        coarse = smooth_l1(outputs["disp"], gt, mask, beta)
        total = coarse_weight * coarse
        parts["loss_coarse"] = float(coarse.detach())
    parts["loss"] = float(total.detach())
    return total, parts


def masked_epe(pred: torch.Tensor, gt: torch.Tensor, mask: torch.Tensor) -> float:
    """Mean absolute error over `mask`, in pixels (NaN when the mask is empty)."""
    if not bool(mask.any()):
        return float("nan")
    return float((pred.detach().float()[mask] - gt.float()[mask]).abs().mean())
