"""What the step-2 losses share: the compute dtype (at least float32, autocast off), the
reductions, the chunk size of the no-grad searches and the checks of per-pixel maps and weights.
"""

from __future__ import annotations

import torch

from uni6d.geometry.checks import check_shape, check_tensor

REDUCTIONS = ("mean", "sum", "none")


# Caps the temporaries of the (no-grad) searches over symmetries and nearest points:
# B * chunk * N * 3 elements per step (~32 MB in float64).
_MAX_CHUNK_ELEMENTS = 1 << 22


def _compute_dtype(*tensors: torch.Tensor) -> torch.dtype:
    dtype = tensors[0].dtype
    for t in tensors[1:]:
        dtype = torch.promote_types(dtype, t.dtype)
    return torch.promote_types(dtype, torch.float32)


def _no_autocast(device: torch.device):
    return torch.autocast(device_type=device.type, enabled=False)


def _reduce(per_item: torch.Tensor, reduction: str, count: torch.Tensor | None = None) -> torch.Tensor:
    """(B,) -> per ``reduction``; ``count`` replaces B as the mean's denominator."""
    if reduction == "none":
        return per_item
    total = per_item.sum()  # 0 for B = 0, still attached to the graph
    if reduction == "sum":
        return total
    if count is None:
        return total / max(per_item.shape[0], 1)
    return total / count.clamp_min(1).to(total.dtype)


def _as_weight(x: torch.Tensor, name: str, B: int, K: int | None, hw: tuple[int, int]) -> torch.Tensor:
    """bool / integer (nonzero = in) / float (a weight) -> float weights (B, 1 or K, h, w)."""
    if not isinstance(x, torch.Tensor):
        raise TypeError(f"{name} must be a torch.Tensor, got {type(x).__name__}")
    if x.is_complex():
        raise TypeError(f"{name} must be a bool, integer or float tensor, got {x.dtype}")
    if x.ndim == 3:
        x = x[:, None]
    allowed = (1,) if K is None else (1, K)
    if x.ndim != 4 or x.shape[0] != B or x.shape[1] not in allowed or tuple(x.shape[2:]) != hw:
        chans = "1" if K is None else f"1 or {K}"
        raise ValueError(
            f"{name} must have shape ({B}, {hw[0]}, {hw[1]}) or ({B}, {chans}, {hw[0]}, {hw[1]}), got {tuple(x.shape)}"
        )
    return x if x.is_floating_point() else (x != 0)


def _masked_l1_per_channel(pred, target, weight):
    """Per item and channel, the weighted mean of |pred - target| over the weighted pixels.

    Returns ``(mean (B, K), pixels (B, K))`` with ``pixels`` the weight sums; a channel with
    no weight gives 0. The difference is selected before ``abs``, so non-finite predictions
    outside the weight give neither a NaN loss nor a NaN gradient.
    """
    if weight.dtype == torch.bool:
        inside = weight
        weight = weight.to(pred.dtype)
    else:
        weight = weight.to(pred.dtype)
        inside = weight != 0
    diff = torch.where(inside, pred - target, torch.zeros((), dtype=pred.dtype, device=pred.device))
    num = (diff.abs() * weight).sum(dim=(-2, -1))  # (B, K)
    den = weight.expand_as(diff).sum(dim=(-2, -1))  # (B, K)
    tiny = torch.finfo(pred.dtype).tiny
    mean = torch.where(den > 0, num / den.clamp_min(tiny), torch.zeros_like(num))
    return mean, den


def _check_maps(pred, target, name_pred: str, name_target: str, channels: int | None):
    check_tensor(pred, name_pred)
    check_tensor(target, name_target)
    if channels is None:
        check_shape(pred, (None, None, None, None), name_pred)
    else:
        check_shape(pred, (None, channels, None, None), name_pred)
    if pred.shape != target.shape:
        raise ValueError(
            f"{name_target} must have the shape of {name_pred} {tuple(pred.shape)}, got {tuple(target.shape)}"
        )
