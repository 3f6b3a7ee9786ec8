"""L_abc (Uni6Dv2 Eq. 3): ``|a - a*| + |b - b*| + |c - c*|`` over an instance's visible pixels,
the abc head's model-frame coordinates against their re-projected targets.
"""

from __future__ import annotations

import torch

from uni6d.geometry.checks import check_choice
from uni6d.losses.common import (
    REDUCTIONS,
    _as_weight,
    _check_maps,
    _compute_dtype,
    _masked_l1_per_channel,
    _no_autocast,
    _reduce,
)

__all__ = ["abc_loss"]


def abc_loss(pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor, reduction: str = "mean") -> torch.Tensor:
    """abc regression loss L_abc (Uni6Dv2 Eq. 3) over the visible pixels.

    Per item: ``mean over masked pixels of |a - a*| + |b - b*| + |c - c*|`` (sum over the three
    channels). The values are compared as given; their normalisation by the model's bounding
    box happens upstream [ours]. A float mask is a per-pixel weight (weighted mean).

    Args:
        pred: (B, 3, h, w) predicted model-frame (a, b, c).
        target: (B, 3, h, w) the re-projected (a*, b*, c*), same normalisation.
        mask: (B, h, w) or (B, 1, h, w) visible pixels: bool, integer (nonzero = visible) or
            float weights >= 0.
        reduction: "mean" over the items with a non-empty mask (an empty item contributes 0
            and is not counted; 0 when none is non-empty), "sum", or "none" ((B,), 0 for an
            empty item).

    Returns:
        A scalar, or (B,) for ``reduction="none"``; units of the inputs.
    """
    _check_maps(pred, target, "pred", "target", 3)
    check_choice(reduction, "reduction", REDUCTIONS)
    B, _, h, w = pred.shape
    weight = _as_weight(mask, "mask", B, None, (h, w))
    dtype = _compute_dtype(pred, target)
    with _no_autocast(pred.device):
        mean, pixels = _masked_l1_per_channel(pred.to(dtype), target.to(dtype), weight)
        return _reduce(mean.sum(dim=1), reduction, (pixels[:, 0] > 0).sum())
