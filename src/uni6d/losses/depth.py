"""L_depth (Uni6Dv2 Eq. 4): ``|d - d*| + |x - x*| + |y - y*| + |nx - nx*| + |ny - ny*| + |nz - nz*|``,
the auxiliary reconstruction head's maps against the noiseless re-projected targets, over the
visible pixels (normals only where the target has one).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch

from uni6d.geometry.checks import check_choice, check_shape, check_tensor
from uni6d.losses.common import (
    REDUCTIONS,
    _as_weight,
    _check_maps,
    _compute_dtype,
    _masked_l1_per_channel,
    _no_autocast,
    _reduce,
)

__all__ = ["depth_loss", "normals_valid"]


def normals_valid(normals: torch.Tensor) -> torch.Tensor:
    """Where a normal map holds a normal: not all three components 0 (the targets' 'invalid').

    Args:
        normals: (B, 3, h, w) unit normals, camera frame, 0 where invalid.

    Returns:
        (B, 3, h, w) bool, the same for the three channels — a ``valid`` block for
        :func:`depth_loss`.
    """
    check_tensor(normals, "normals")
    check_shape(normals, (None, 3, None, None), "normals")
    return (normals != 0).any(dim=1, keepdim=True).expand_as(normals)


def depth_loss(
    pred: torch.Tensor,
    target: torch.Tensor,
    mask: torch.Tensor,
    channel_weights: Sequence[float] | torch.Tensor | None = None,
    valid: torch.Tensor | None = None,
    reduction: str = "mean",
) -> torch.Tensor:
    """Depth denoising loss L_depth (Uni6Dv2 Eq. 4): L1 of the auxiliary reconstruction targets.

    The K channels are any subset of (D, X, Y, nx, ny, nz), in the head's order. Per item:
    ``sum_k w_k * (mean of |p_k - p*_k| over the pixels in mask and valid_k)``; a channel with no
    such pixel contributes 0. With every pixel valid and unit weights this is the mean over
    the masked pixels of the channel sum, i.e. Eq. 4, normalised like :func:`abc_loss`.

    Args:
        pred: (B, K, h, w) predicted maps (depth and X, Y in metres or the head's scaling;
            normals unitless).
        target: (B, K, h, w) the re-projected targets, same channels and scaling.
        mask: (B, h, w) or (B, 1, h, w) visible pixels (bool, integer or float weights).
        channel_weights: None (all 1) or K non-negative weights.
        valid: None (all valid) or (B, K, h, w) / (B, 1, h, w) bool per-channel validity, e.g.
            ``normals_valid`` for the normal channels (a 0 normal target is invalid) and True
            for the others.
        reduction: "mean" over the items with a non-empty mask, "sum", or "none" ((B,)).

    Returns:
        A scalar, or (B,) for ``reduction="none"``.
    """
    _check_maps(pred, target, "pred", "target", None)
    check_choice(reduction, "reduction", REDUCTIONS)
    B, K, h, w = pred.shape
    if K == 0:
        raise ValueError("pred must have at least one channel (K >= 1)")
    weight = _as_weight(mask, "mask", B, None, (h, w))
    dtype = _compute_dtype(pred, target)
    if channel_weights is None:
        cw = None
    else:
        if isinstance(channel_weights, torch.Tensor):
            cw = channel_weights.to(dtype=dtype, device=pred.device)
        elif isinstance(channel_weights, Sequence) and not isinstance(channel_weights, str):
            if any(isinstance(v, bool) or not isinstance(v, (int, float)) or not v >= 0 for v in channel_weights):
                raise ValueError(f"channel_weights must be non-negative numbers, got {list(channel_weights)}")
            cw = torch.tensor([float(v) for v in channel_weights], dtype=dtype, device=pred.device)
        else:
            raise TypeError(
                f"channel_weights must be None, a sequence or a tensor, got {type(channel_weights).__name__}"
            )
        if tuple(cw.shape) != (K,):
            raise ValueError(f"channel_weights must hold one weight per channel ({K}), got shape {tuple(cw.shape)}")
    if valid is not None:
        valid = _as_weight(valid, "valid", B, K, (h, w))
        if valid.is_floating_point():
            raise TypeError(f"valid must be a bool (or integer) tensor, got {valid.dtype}")
    with _no_autocast(pred.device):
        if valid is None:
            full = weight
        elif weight.is_floating_point():
            full = weight * valid.to(weight.dtype)
        else:
            full = weight & valid
        mean, _ = _masked_l1_per_channel(pred.to(dtype), target.to(dtype), full)
        per_item = mean.sum(dim=1) if cw is None else mean @ cw
        nonempty = (weight.to(dtype).sum(dim=(1, 2, 3)) > 0).sum()
        return _reduce(per_item, reduction, nonempty)
