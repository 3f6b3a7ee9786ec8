"""L_rt (Uni6Dv2 Eq. 2): the point-matching rotation + translation loss,
``1/m sum_x ||(R x + T) - (R* x + T*)||`` (L2 per point, not squared), with the symmetry
handling of SPEC §2.4 [ours]: the nearest of the GT pose's symmetric equivalents
``(R* R_s, R* t_s + T*)`` (BOP symmetry transformations, model frame), or ADD-S-style nearest
points for a symmetric object that lists none.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Union

import numpy as np
import torch

from uni6d.geometry.checks import check_choice, check_shape, check_tensor
from uni6d.losses.common import _MAX_CHUNK_ELEMENTS, REDUCTIONS, _compute_dtype, _no_autocast, _reduce

__all__ = ["rt_loss", "pad_symmetries", "closest_symmetric_gt"]


SymmetrySet = Union[torch.Tensor, np.ndarray, Sequence, None]


def _point_distances(points: torch.Tensor, R_a, t_a, R_b, t_b) -> torch.Tensor:
    """||(R_a x + t_a) - (R_b x + t_b)|| per point; points (B, N, 3), R (B, *, 3, 3), t (B, *, 3).

    Returns (B, *, N). Written as ``(R_a - R_b) x + (t_a - t_b)``: one matmul, and no
    cancellation between two camera-frame points ~1 m from the origin.
    """
    dR = R_a - R_b
    dt = t_a - t_b
    if dR.ndim == 4:  # (B, S, 3, 3)
        diff = points[:, None] @ dR.transpose(-1, -2) + dt[..., None, :]
    else:
        diff = points @ dR.transpose(-1, -2) + dt[:, None, :]
    return torch.linalg.vector_norm(diff, dim=-1)


def _as_sym_tensor(x, name: str, dtype: torch.dtype, device: torch.device) -> torch.Tensor:
    if isinstance(x, np.ndarray):
        x = torch.as_tensor(x)
    if not isinstance(x, torch.Tensor):
        raise TypeError(f"{name} must be a torch.Tensor or np.ndarray, got {type(x).__name__}")
    if not (x.is_floating_point() or x.dtype in (torch.int32, torch.int64)):
        raise TypeError(f"{name} must be a floating tensor, got {x.dtype}")
    return x.to(dtype=dtype, device=device)


def pad_symmetries(
    sym_R: Sequence,
    sym_t: Sequence | None = None,
    *,
    dtype: torch.dtype = torch.float32,
    device: torch.device | str | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Stack per-item symmetry sets of different sizes, padding with the identity.

    Padding with the identity is exact for :func:`rt_loss`: the identity maps every object
    onto itself, so it is always a valid symmetry and an extra copy of it cannot lower the
    minimum below the true closest symmetric equivalent (BOP sets list it first anyway).

    Args:
        sym_R: length-B sequence; entry b is an (S_b, 3, 3) tensor/array of model-frame
            symmetry rotations, or None (no symmetry: identity only).
        sym_t: None (all translations 0) or a length-B sequence of (S_b, 3) tensors/arrays,
            metres, model frame, or None entries (zeros).
        dtype, device: of the result.

    Returns:
        R: (B, S, 3, 3), t: (B, S, 3) metres, ``S = max(1, max_b S_b)``; rows past S_b are
        the identity ``(I, 0)``.
    """
    if isinstance(sym_R, (torch.Tensor, np.ndarray)) or not isinstance(sym_R, Sequence):
        raise TypeError(f"sym_R must be a list of per-item (S_b, 3, 3) sets or None, got {type(sym_R).__name__}")
    if sym_t is not None and (
        isinstance(sym_t, (torch.Tensor, np.ndarray)) or not isinstance(sym_t, Sequence) or len(sym_t) != len(sym_R)
    ):
        raise ValueError(
            f"sym_t must be None or a list as long as sym_R ({len(sym_R)} items), got "
            f"{type(sym_t).__name__}{'' if not isinstance(sym_t, Sequence) else f' of length {len(sym_t)}'}"
        )
    device = torch.device("cpu") if device is None else torch.device(device)
    items = []
    for b, R_b in enumerate(sym_R):
        t_b = None if sym_t is None else sym_t[b]
        if R_b is None:
            if t_b is not None:
                raise ValueError(f"sym_t[{b}] is given but sym_R[{b}] is None")
            R_b = torch.eye(3, dtype=dtype, device=device)[None]
            items.append((R_b, torch.zeros(1, 3, dtype=dtype, device=device)))
            continue
        R_b = _as_sym_tensor(R_b, f"sym_R[{b}]", dtype, device)
        if R_b.ndim != 3 or R_b.shape[1:] != (3, 3) or R_b.shape[0] == 0:
            raise ValueError(f"sym_R[{b}] must have shape (S_b, 3, 3) with S_b >= 1, got {tuple(R_b.shape)}")
        if t_b is None:
            t_b = torch.zeros(R_b.shape[0], 3, dtype=dtype, device=device)
        else:
            t_b = _as_sym_tensor(t_b, f"sym_t[{b}]", dtype, device)
            if tuple(t_b.shape) != (R_b.shape[0], 3):
                raise ValueError(f"sym_t[{b}] must have shape ({R_b.shape[0]}, 3) in metres, got {tuple(t_b.shape)}")
        items.append((R_b, t_b))
    S = max([1] + [R.shape[0] for R, _ in items])
    R_out = torch.eye(3, dtype=dtype, device=device).repeat(len(items), S, 1, 1)
    t_out = torch.zeros(len(items), S, 3, dtype=dtype, device=device)
    for b, (R_b, t_b) in enumerate(items):
        R_out[b, : R_b.shape[0]] = R_b
        t_out[b, : t_b.shape[0]] = t_b
    return R_out, t_out


def _batched_symmetries(sym_R, sym_t, B: int, dtype, device) -> tuple[torch.Tensor, torch.Tensor] | None:
    """-> (R (B, S, 3, 3), t (B, S, 3)) or None for 'identity only'."""
    if sym_R is None:
        if sym_t is not None:
            raise ValueError("sym_t is given but sym_R is None; pass both or neither")
        return None
    if isinstance(sym_R, (list, tuple)):
        if len(sym_R) != B:
            raise ValueError(f"sym_R as a list must have one entry per batch item ({B}), got {len(sym_R)}")
        return pad_symmetries(sym_R, sym_t, dtype=dtype, device=device)
    R_s = _as_sym_tensor(sym_R, "sym_R", dtype, device)
    if R_s.ndim not in (3, 4):
        raise ValueError(f"sym_R must have shape (S, 3, 3) or ({B}, S, 3, 3), got {tuple(R_s.shape)}")
    shared = R_s.ndim == 3
    if shared:
        check_shape(R_s, (None, 3, 3), "sym_R")
        R_s = R_s.expand(B, -1, -1, -1)
    else:
        check_shape(R_s, (B, None, 3, 3), "sym_R")
    if R_s.shape[1] == 0:
        raise ValueError("sym_R must list at least one transformation (S >= 1); pass None for 'no symmetry'")
    S = R_s.shape[1]
    if sym_t is None:
        t_s = torch.zeros(B, S, 3, dtype=dtype, device=device)
    else:
        t_s = _as_sym_tensor(sym_t, "sym_t", dtype, device)
        if shared:
            check_shape(t_s, (S, 3), "sym_t", " metres (one t per sym_R entry)")
            t_s = t_s.expand(B, -1, -1)
        else:
            check_shape(t_s, (B, S, 3), "sym_t", " metres (one t per sym_R entry)")
    return R_s, t_s


def _symmetry_lengths(R_s: torch.Tensor, t_s: torch.Tensor) -> torch.Tensor:
    """Per item, how many leading entries of an identity-padded symmetry set hold all its poses.

    That is up to its last entry that is not ``(I, 0)``, plus one identity where there is room:
    the poses past it only repeat the identity (:func:`pad_symmetries`), so searching the first
    ``lengths[b]`` entries finds the same minimum as searching all ``S``. Returns (B,) int64.
    """
    S = R_s.shape[1]
    eye = torch.eye(3, dtype=R_s.dtype, device=R_s.device)
    is_identity = (R_s == eye).flatten(2).all(-1) & (t_s == 0).all(-1)  # (B, S)
    index = torch.arange(S, device=R_s.device).expand_as(is_identity)
    last = torch.where(is_identity, torch.full_like(index, -1), index).max(dim=1).values
    return torch.clamp(last + 2, max=S)


def _argmin_symmetry(points, R_pred, t_pred, R_gt, t_gt, R_s, t_s) -> torch.Tensor:
    """Index of the symmetry whose GT equivalent has the smallest L_rt, per item, (B,)."""
    B, N = points.shape[:2]
    S = R_s.shape[1]
    chunk = max(1, _MAX_CHUNK_ELEMENTS // max(1, 3 * B * N))
    errs = []
    for start in range(0, S, chunk):
        R_c, t_c = R_s[:, start : start + chunk], t_s[:, start : start + chunk]
        R_eq = R_gt[:, None] @ R_c
        t_eq = (R_gt[:, None] @ t_c[..., None]).squeeze(-1) + t_gt[:, None]
        errs.append(_point_distances(points, R_pred[:, None], t_pred[:, None], R_eq, t_eq).mean(-1))
    return torch.cat(errs, dim=1).argmin(dim=1)


def _closest_symmetric_gt(points, R_pred, t_pred, R_gt, t_gt, R_s, t_s):
    """The GT equivalent ``(R* R_s, R* t_s + T*)`` with the smallest L_rt, per item.

    The search runs without autograd in chunks of symmetries; the chosen pose is then rebuilt
    with autograd, so the gradient is that of the minimum (it flows through the argmin only)
    while the memory stays O(B N) instead of O(B S N).

    On the CPU, where reading values costs no device sync, the items are searched in groups of
    the same set length (:func:`_symmetry_lengths`): a batch padded to a 630-rotation ring
    otherwise searches 630 poses for an object with one (20 RoIs of the study's objects, 500
    points, one core: 347 ms against 85 ms, ``benchmarks/speed/rt_loss_speed.py``). The minimum is the
    same either way.
    """
    B = points.shape[0]
    with torch.no_grad():
        if points.device.type != "cpu" or R_s.shape[1] <= 2:
            best = _argmin_symmetry(points, R_pred, t_pred, R_gt, t_gt, R_s, t_s)
        else:
            lengths = _symmetry_lengths(R_s, t_s)
            best = torch.zeros(B, dtype=torch.long)
            for length in torch.unique(lengths).tolist():
                items = torch.nonzero(lengths == length).squeeze(1)
                if length > 1:
                    best[items] = _argmin_symmetry(
                        points[items],
                        R_pred[items],
                        t_pred[items],
                        R_gt[items],
                        t_gt[items],
                        R_s[items, :length],
                        t_s[items, :length],
                    )
    rows = torch.arange(B, device=points.device)
    R_sel, t_sel = R_s[rows, best], t_s[rows, best]
    return R_gt @ R_sel, (R_gt @ t_sel[..., None]).squeeze(-1) + t_gt


def _in_compute_dtype(points, R_pred, t_pred, R_gt, t_gt, sym_R, sym_t):
    """The inputs of L_rt in its compute dtype (call under ``_no_autocast``): points (B, N, 3),
    the four pose tensors, and the batched symmetries (``_batched_symmetries``; None = identity)."""
    B = R_pred.shape[0]
    dtype = _compute_dtype(points, R_pred, t_pred, R_gt, t_gt)
    pts = points.to(dtype)
    pts = pts.expand(B, -1, -1) if pts.ndim == 2 else pts
    R_pred, t_pred, R_gt, t_gt = (x.to(dtype) for x in (R_pred, t_pred, R_gt, t_gt))
    return pts, R_pred, t_pred, R_gt, t_gt, _batched_symmetries(sym_R, sym_t, B, dtype, R_pred.device)


def closest_symmetric_gt(
    points: torch.Tensor,
    R_pred: torch.Tensor,
    t_pred: torch.Tensor,
    R_gt: torch.Tensor,
    t_gt: torch.Tensor,
    sym_R: SymmetrySet = None,
    sym_t: SymmetrySet = None,
    *,
    per_item_sets: bool = True,
) -> tuple[torch.Tensor, torch.Tensor]:
    """The GT pose that :func:`rt_loss` compares a prediction with: of the symmetric equivalents
    ``(R* R_s, R* t_s + T*)`` of each item's GT pose, the one nearest to its prediction.

    Args:
        points, R_pred, t_pred, R_gt, t_gt, sym_R, sym_t: as for :func:`rt_loss` (batched, B items).
        per_item_sets: True (what L_rt does on the CPU) searches each item's own set only;
            False searches every padded row (the GPU's way; the minimum is the same, the cost is
            not: ``benchmarks/speed/rt_loss_speed.py``).

    Returns:
        (R (B, 3, 3), t (B, 3)) in the dtype L_rt computes in; the gradient flows to the GT side
        only through the chosen equivalent. Without symmetries (None, or one identity), the GT.
    """
    B = R_pred.shape[0]
    device = R_pred.device
    with _no_autocast(device):
        pts, R_pred, t_pred, R_gt, t_gt, syms = _in_compute_dtype(points, R_pred, t_pred, R_gt, t_gt, sym_R, sym_t)
        if syms is None:
            return R_gt, t_gt
        R_s, t_s = syms
        if per_item_sets:
            return _closest_symmetric_gt(pts, R_pred, t_pred, R_gt, t_gt, R_s, t_s)
        with torch.no_grad():
            best = _argmin_symmetry(pts, R_pred, t_pred, R_gt, t_gt, R_s, t_s)
        rows = torch.arange(B, device=device)
        R_sel, t_sel = R_s[rows, best], t_s[rows, best]
        return R_gt @ R_sel, (R_gt @ t_sel[..., None]).squeeze(-1) + t_gt


def _nearest_point_distances(points, R_pred, t_pred, R_gt, t_gt) -> torch.Tensor:
    """For every model point in the GT pose, the distance to the nearest predicted point, (B, N).

    The nearest neighbours are found without autograd (``torch.cdist``, exact Euclidean mode,
    in chunks of GT points); the distances to them are recomputed with autograd.
    """
    B, N = points.shape[:2]
    pts_pred = points @ R_pred.transpose(-1, -2) + t_pred[:, None]
    pts_gt = points @ R_gt.transpose(-1, -2) + t_gt[:, None]
    chunk = max(1, _MAX_CHUNK_ELEMENTS // max(1, 3 * B * N))
    with torch.no_grad():
        # Centred on the GT translation: cdist then works on object-sized coordinates.
        a = (pts_gt - t_gt[:, None]).detach()
        b = (pts_pred - t_gt[:, None]).detach()
        nearest = torch.cat(
            [
                torch.cdist(a[:, s : s + chunk], b, compute_mode="donot_use_mm_for_euclid_dist").argmin(-1)
                for s in range(0, N, chunk)
            ],
            dim=1,
        )  # (B, N) index into the predicted points
    matched = torch.gather(pts_pred, 1, nearest[..., None].expand(-1, -1, 3))
    return torch.linalg.vector_norm(pts_gt - matched, dim=-1)


def rt_loss(
    points: torch.Tensor,
    R_pred: torch.Tensor,
    t_pred: torch.Tensor,
    R_gt: torch.Tensor,
    t_gt: torch.Tensor,
    sym_R: SymmetrySet = None,
    sym_t: SymmetrySet = None,
    use_nearest: bool | torch.Tensor = False,
    reduction: str = "mean",
) -> torch.Tensor:
    """Point-matching pose loss L_rt (Uni6Dv2 Eq. 2), symmetry-aware (SPEC §2.4).

    Per item, with the model points ``x`` (m of them):

    - default (``use_nearest`` False): ``L_rt = min_s 1/m sum_x ||(R x + T) - (R*_s x + T*_s)||``
      over the GT equivalents ``R*_s = R* R_s, T*_s = R* t_s + T*`` of the listed symmetries
      (the closest symmetric equivalent; no symmetries = identity only = the paper's Eq. 2).
      The gradient flows through the chosen equivalent (the minimum is differentiable almost
      everywhere).
    - ``use_nearest`` True (a symmetric object that lists no transformations), ADD-S style:
      ``L_rt = 1/m sum_x min_y ||(R* x + T*) - (R y + T)||``, i.e. for every model point in the
      **GT** pose the distance to the nearest **predicted** point — the direction of
      :func:`uni6d.metrics.add_s` (``add_s(points, R_pred, t_pred, R_gt, t_gt)``), so the loss is
      exactly the metric. The item's symmetry set is then ignored. Costs O(m^2) per item
      (``torch.cdist`` in chunks).

    Args:
        points: (N, 3) model points shared by the batch, or (B, N, 3) per item; metres, model frame.
        R_pred, R_gt: (B, 3, 3) model-to-camera rotations (need not be orthonormal).
        t_pred, t_gt: (B, 3) translations, metres, camera frame.
        sym_R: the symmetry rotations (model frame): None (identity only); (S, 3, 3) shared by
            the batch; (B, S, 3, 3) per item (pad a shorter set with the identity, see
            :func:`pad_symmetries` — exact, no mask needed); or a length-B list of
            (S_b, 3, 3) tensors/arrays or None entries (padded here).
        sym_t: the matching translations, metres, model frame: None (zeros), (S, 3),
            (B, S, 3), or a list like ``sym_R``.
        use_nearest: a bool for the batch or a (B,) bool tensor per item.
        reduction: "mean" over items (0 for B = 0), "sum" or "none" ((B,)).

    Returns:
        Metres: a scalar, or (B,) for ``reduction="none"``.
    """
    for name, x in (("points", points), ("R_pred", R_pred), ("t_pred", t_pred), ("R_gt", R_gt), ("t_gt", t_gt)):
        check_tensor(x, name)
    check_shape(R_pred, (None, 3, 3), "R_pred")
    B = R_pred.shape[0]
    check_shape(R_gt, (B, 3, 3), "R_gt")
    check_shape(t_pred, (B, 3), "t_pred", " metres")
    check_shape(t_gt, (B, 3), "t_gt", " metres")
    if points.ndim == 2:
        check_shape(points, (None, 3), "points", " metres")
    else:
        check_shape(points, (B, None, 3), "points", " metres")
    if points.shape[-2] == 0:
        raise ValueError("points must hold at least one model point, got N = 0")
    check_choice(reduction, "reduction", REDUCTIONS)
    if isinstance(use_nearest, torch.Tensor):
        if use_nearest.dtype != torch.bool:
            raise TypeError(f"use_nearest must be a bool or a bool tensor, got a {use_nearest.dtype} tensor")
        check_shape(use_nearest, (B,), "use_nearest")
    elif not isinstance(use_nearest, (bool, np.bool_)):
        raise TypeError(f"use_nearest must be a bool or a (B,) bool tensor, got {type(use_nearest).__name__}")

    device = R_pred.device
    with _no_autocast(device):
        pts, R_pred, t_pred, R_gt, t_gt, syms = _in_compute_dtype(points, R_pred, t_pred, R_gt, t_gt, sym_R, sym_t)

        # Which branches are needed: static for a bool; for a CPU flag tensor, reading it
        # costs no device sync; a device flag tensor computes both and selects.
        if isinstance(use_nearest, torch.Tensor):
            if use_nearest.device.type == "cpu":
                need_nearest, need_matching = bool(use_nearest.any()), not bool(use_nearest.all())
            else:
                need_nearest = need_matching = True
        else:
            need_nearest, need_matching = bool(use_nearest), not bool(use_nearest)

        per_item = None
        if need_matching:
            R_ref, t_ref = R_gt, t_gt
            if syms is not None and syms[0].shape[1] > 1:
                R_ref, t_ref = _closest_symmetric_gt(pts, R_pred, t_pred, R_gt, t_gt, *syms)
            elif syms is not None:  # one transformation: use it as given
                R_ref = R_gt @ syms[0][:, 0]
                t_ref = (R_gt @ syms[1][:, 0, :, None]).squeeze(-1) + t_gt
            per_item = _point_distances(pts, R_pred, t_pred, R_ref, t_ref).mean(-1)
        if need_nearest:
            nearest = _nearest_point_distances(pts, R_pred, t_pred, R_gt, t_gt).mean(-1)
            if per_item is None:
                per_item = nearest
            else:
                per_item = torch.where(use_nearest.to(device), nearest, per_item)
        return _reduce(per_item, reduction)
