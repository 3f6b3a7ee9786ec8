"""Per-instance 6D pose errors (numpy, float64, metres).

The point-based errors take their arguments in one order,
``(points, R_est, t_est, R_gt, t_gt, ...)``; the pose-only ones keep est before GT and drop
what they do not use: ``rotation_error_deg(R_est, R_gt)``, ``translation_error(t_est, t_gt)``,
``rotation_error_sym_deg(R_est, R_gt, syms)``.
Pose convention of :mod:`uni6d.conventions`: ``x_cam = R @ x_model + t``.

Shapes
    points: (N, 3) model points, metres, model frame (shared by the whole batch).
    R_est, R_gt: (3, 3) or (B, 3, 3) model-to-camera rotations.
    t_est, t_gt: (3,) or (B, 3) model-to-camera translations, metres, camera frame.

Return type
    One pose (R (3, 3), t (3,)) -> a Python ``float``.
    A batch (R (B, 3, 3), t (B, 3)) -> an ``np.ndarray`` (B,) float64.
    The four pose arguments must be all single or all batched with the same B.

Definitions follow bop_toolkit ``pose_error.py`` (the reference values in
``shared/reference/metrics.npz`` come from it); rotations are not checked for
orthonormality, as there.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
from scipy.spatial import cKDTree

from uni6d.geometry.checks import as_float64_array as _as_float_array
from uni6d.geometry.checks import check_finite, check_intrinsics, check_point_set
from uni6d.geometry.rotations import geodesic_angle, project_to_so3

__all__ = [
    "add",
    "add_s",
    "add_or_add_s",
    "rotation_error_deg",
    "rotation_error_sym_deg",
    "translation_error",
    "mssd",
    "mspd",
    "proj",
    "stack_symmetries",
    "rotation_spread",
]

# mssd/mspd evaluate all symmetries of one pose at once; this caps the (S, N, 3)
# temporaries at ~24 MB even for a 630-transform continuous symmetry and 3000 points.
_MAX_CHUNK_ELEMENTS = 1 << 20


# ----------------------------------------------------------------------------- checks


_POSE_HINT = " — record a missed detection as an infinite error (PoseEvaluator.add_miss), not a NaN pose"


def _check_poses(R_est, t_est, R_gt, t_gt):
    """Returns (R_est (B,3,3), t_est (B,3), R_gt, t_gt, batched)."""
    R_est = _as_float_array(R_est, "R_est")
    R_gt = _as_float_array(R_gt, "R_gt")
    t_est = _as_float_array(t_est, "t_est")
    t_gt = _as_float_array(t_gt, "t_gt")
    for name, R in (("R_est", R_est), ("R_gt", R_gt)):
        if R.ndim not in (2, 3) or R.shape[-2:] != (3, 3):
            raise ValueError(f"{name} must have shape (3, 3) or (B, 3, 3), got {R.shape}")
    for name, t in (("t_est", t_est), ("t_gt", t_gt)):
        if t.ndim not in (1, 2) or t.shape[-1] != 3:
            hint = " — pass t.reshape(3)" if t.shape == (3, 1) else ""
            raise ValueError(f"{name} must have shape (3,) or (B, 3) in metres, got {t.shape}{hint}")
    batched = R_est.ndim == 3
    if (R_gt.ndim == 3) != batched or (t_est.ndim == 2) != batched or (t_gt.ndim == 2) != batched:
        raise ValueError(
            "R_est, t_est, R_gt, t_gt must be all single poses ((3, 3), (3,)) or all batched "
            f"((B, 3, 3), (B, 3)), got R_est {R_est.shape}, t_est {t_est.shape}, "
            f"R_gt {R_gt.shape}, t_gt {t_gt.shape}"
        )
    if batched:
        sizes = {R_est.shape[0], t_est.shape[0], R_gt.shape[0], t_gt.shape[0]}
        if len(sizes) != 1:
            raise ValueError(
                "batch sizes differ: R_est {}, t_est {}, R_gt {}, t_gt {}".format(
                    R_est.shape[0], t_est.shape[0], R_gt.shape[0], t_gt.shape[0]
                )
            )
    else:
        R_est, R_gt, t_est, t_gt = R_est[None], R_gt[None], t_est[None], t_gt[None]
    for name, arr in (("R_est", R_est), ("t_est", t_est), ("R_gt", R_gt), ("t_gt", t_gt)):
        check_finite(arr, name, _POSE_HINT)
    return R_est, t_est, R_gt, t_gt, batched


def _check_K(K, batch: int, batched: bool) -> np.ndarray:
    """Returns K as (B, 3, 3) float64."""
    K_arr = _as_float_array(K, "K")
    check_finite(K_arr, "K")
    if K_arr.shape == (3, 3):
        return np.broadcast_to(check_intrinsics(K_arr, "K"), (batch, 3, 3))
    if batched and K_arr.shape == (batch, 3, 3):
        return np.stack([check_intrinsics(k, f"K[{i}]") for i, k in enumerate(K_arr)])
    expected = f"(3, 3) or ({batch}, 3, 3)" if batched else "(3, 3)"
    raise ValueError(f"K must have shape {expected} (pixels), got {K_arr.shape}")


def stack_symmetries(syms) -> tuple[np.ndarray, np.ndarray]:
    """Symmetry transformations as stacked arrays.

    Args:
        syms: ``None`` (no symmetry: identity only); a pair ``(R (S, 3, 3), t (S, 3))``;
            a mapping ``{"R": (S, 3, 3), "t": (S, 3)}``; or a sequence of mappings
            ``{"R": (3, 3), "t": (3,) or (3, 1)}`` as bop_toolkit's
            ``get_symmetry_transformations`` returns (but in **metres**, not mm).
            Each transform maps the model onto itself: ``x -> R_s @ x + t_s`` (model frame).

    Returns:
        ``(R_syms (S, 3, 3), t_syms (S, 3))`` float64, t in metres.
    """
    if syms is None:
        return np.eye(3)[None], np.zeros((1, 3))
    if isinstance(syms, Mapping):
        R_s, t_s = syms.get("R"), syms.get("t")
        if R_s is None or t_s is None:
            raise ValueError(f"syms as a mapping needs keys 'R' and 't', got {sorted(syms)}")
    elif isinstance(syms, Sequence) and len(syms) > 0 and all(isinstance(s, Mapping) for s in syms):
        try:
            R_s = np.stack([_as_float_array(s["R"], f"syms[{i}]['R']") for i, s in enumerate(syms)])
            t_s = np.stack([_as_float_array(s["t"], f"syms[{i}]['t']").reshape(-1) for i, s in enumerate(syms)])
        except KeyError as exc:
            raise ValueError(f"every entry of syms needs keys 'R' and 't', missing {exc}") from exc
        except ValueError as exc:
            raise ValueError(f"syms entries must be R (3, 3) and t (3,) or (3, 1): {exc}") from exc
    elif isinstance(syms, (tuple, list)) and len(syms) == 2:
        R_s, t_s = syms
    else:
        raise TypeError(
            "syms must be None, (R (S, 3, 3), t (S, 3)), {'R': ..., 't': ...} or a list of "
            f"{{'R', 't'}} dicts, got {type(syms).__name__}"
        )
    R_s = _as_float_array(R_s, "syms R")
    t_s = _as_float_array(t_s, "syms t")
    if R_s.ndim != 3 or R_s.shape[1:] != (3, 3) or R_s.shape[0] == 0:
        raise ValueError(f"syms R must have shape (S, 3, 3) with S >= 1, got {R_s.shape}")
    if t_s.shape != (R_s.shape[0], 3):
        raise ValueError(f"syms t must have shape ({R_s.shape[0]}, 3) in metres, got {t_s.shape}")
    check_finite(R_s, "syms R")
    check_finite(t_s, "syms t")
    return R_s, t_s


# ----------------------------------------------------------------------------- helpers
def _transform(points: np.ndarray, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """points (N, 3), R (..., 3, 3), t (..., 3) -> (..., N, 3)."""
    return points @ np.swapaxes(R, -1, -2) + t[..., None, :]


def _project(x_cam: np.ndarray, K: np.ndarray) -> np.ndarray:
    """x_cam (..., N, 3) metres, K (..., 3, 3) -> (..., N, 2) pixels (u, v).

    Points at Z <= 0 are not rejected (as in bop_toolkit); they give inf/huge errors.
    """
    uvw = x_cam @ np.swapaxes(K, -1, -2)
    with np.errstate(divide="ignore", invalid="ignore"):
        return uvw[..., :2] / uvw[..., 2:3]


def _finish(values: np.ndarray, batched: bool):
    values = np.asarray(values, dtype=np.float64)
    return values if batched else float(values[0])


def _min_over_symmetries(err_fn, R_gt, t_gt, R_s, t_s, n_points: int) -> float:
    """min over s of err_fn(R_gt R_s, R_gt t_s + t_gt), in chunks of symmetries."""
    # The GT pose composed with a model self-transform is an equally correct GT pose.
    R_gt_sym = R_gt @ R_s  # (S, 3, 3)
    t_gt_sym = t_s @ R_gt.T + t_gt  # (S, 3)
    chunk = max(1, _MAX_CHUNK_ELEMENTS // (3 * n_points))
    best = np.inf
    for start in range(0, R_s.shape[0], chunk):
        sl = slice(start, start + chunk)
        best = min(best, float(np.min(err_fn(R_gt_sym[sl], t_gt_sym[sl]))))
    return best


# ----------------------------------------------------------------------------- metrics
def add(points, R_est, t_est, R_gt, t_gt):
    """ADD: mean distance between the model points in the two poses (Hinterstoisser 2012).

    ``ADD = mean_i || (R_est p_i + t_est) - (R_gt p_i + t_gt) ||``.

    Args:
        points: (N, 3) model points, metres, model frame.
        R_est, R_gt: (3, 3) or (B, 3, 3) rotations (model to camera).
        t_est, t_gt: (3,) or (B, 3) translations, metres, camera frame.

    Returns:
        Metres: a float for one pose, an ndarray (B,) for a batch.
    """
    pts = check_point_set(points, "points")
    R_est, t_est, R_gt, t_gt, batched = _check_poses(R_est, t_est, R_gt, t_gt)
    diff = _transform(pts, R_est, t_est) - _transform(pts, R_gt, t_gt)
    return _finish(np.linalg.norm(diff, axis=-1).mean(axis=-1), batched)


def add_s(points, R_est, t_est, R_gt, t_gt):
    """ADD-S: mean closest-point distance, for symmetric objects (Xiang et al. 2018, PoseCNN).

    For every model point in the **GT** pose, the distance to the nearest model point in
    the **estimated** pose (exact nearest neighbour, scipy cKDTree), averaged:
    ``ADD-S = mean_i min_j || (R_gt p_i + t_gt) - (R_est p_j + t_est) ||``.
    This is bop_toolkit's ``adi``; the direction matters (the other one differs).

    Args:
        points: (N, 3) model points, metres, model frame.
        R_est, R_gt: (3, 3) or (B, 3, 3) rotations.
        t_est, t_gt: (3,) or (B, 3) translations, metres.

    Returns:
        Metres: a float for one pose, an ndarray (B,) for a batch.
    """
    pts = check_point_set(points, "points")
    R_est, t_est, R_gt, t_gt, batched = _check_poses(R_est, t_est, R_gt, t_gt)
    pts_est = _transform(pts, R_est, t_est)
    pts_gt = _transform(pts, R_gt, t_gt)
    out = np.empty(pts_est.shape[0])
    for b in range(pts_est.shape[0]):
        dist, _ = cKDTree(pts_est[b]).query(pts_gt[b], k=1)
        out[b] = dist.mean()
    return _finish(out, batched)


def add_or_add_s(points, R_est, t_est, R_gt, t_gt, symmetric: bool):
    """ADD(S): ADD-S for an object the protocol lists as symmetric, ADD otherwise.

    Args:
        points, R_est, t_est, R_gt, t_gt: as in :func:`add`.
        symmetric: whether the protocol's symmetric list contains the object (SPEC §3).

    Returns:
        Metres: a float for one pose, an ndarray (B,) for a batch.
    """
    if not isinstance(symmetric, (bool, np.bool_)):
        raise TypeError(f"symmetric must be a bool, got {type(symmetric).__name__}")
    fn = add_s if symmetric else add
    return fn(points, R_est, t_est, R_gt, t_gt)


def _check_rotation_pair(R_est, R_gt):
    R_est = _as_float_array(R_est, "R_est")
    R_gt = _as_float_array(R_gt, "R_gt")
    for name, R in (("R_est", R_est), ("R_gt", R_gt)):
        if R.ndim not in (2, 3) or R.shape[-2:] != (3, 3):
            raise ValueError(f"{name} must have shape (3, 3) or (B, 3, 3), got {R.shape}")
    if R_est.shape != R_gt.shape:
        raise ValueError(f"R_est and R_gt must have the same shape, got {R_est.shape} and {R_gt.shape}")
    check_finite(R_est, "R_est", _POSE_HINT)
    check_finite(R_gt, "R_gt", _POSE_HINT)
    return R_est, R_gt


def rotation_error_deg(R_est, R_gt):
    """Rotation error in degrees (bop_toolkit ``re``; Hodaň et al. 2020, BOP).

    ``re = arccos((tr(R_est^T R_gt) - 1) / 2)``, the cosine clipped to [-1, 1]. acos is
    ill-conditioned near 0 and 180 deg, so an exact match can give ~1e-6 deg.
    Takes only the rotations (est first, then GT, as everywhere).

    Args:
        R_est, R_gt: (3, 3) or (B, 3, 3) rotations (model to camera).

    Returns:
        Degrees in [0, 180]: a float for one pose, an ndarray (B,) for a batch.
    """
    R_est, R_gt = _check_rotation_pair(R_est, R_gt)
    # tr(R_est^T R_gt) is the element-wise product summed.
    cos = 0.5 * (np.einsum("...ij,...ij->...", R_est, R_gt) - 1.0)
    deg = np.rad2deg(np.arccos(np.clip(cos, -1.0, 1.0)))
    return np.asarray(deg, dtype=np.float64) if R_est.ndim == 3 else float(deg)


def rotation_error_sym_deg(R_est, R_gt, syms):
    """Symmetry-aware rotation error in degrees: the least :func:`rotation_error_deg` from
    ``R_est`` to any equally correct GT rotation ``R_gt @ R_s``.

    ``re_sym = min_s arccos((tr(R_est^T R_gt R_s) - 1) / 2)`` over the rotations ``R_s`` of the
    object's symmetry transformations (``x_cam = R_gt (R_s x + t_s) + t_gt`` is the GT pose
    again; ``t_s`` does not enter a rotation error). A continuous symmetry must be given
    discretised (BOP: 315 steps, :func:`uni6d.models3d.symmetry_transformations`), so the result
    can exceed the exact least angle by up to half a step (0.57 deg). ``R_gt`` itself always
    counts as an equivalent (BOP sets hold the identity; ``models3d`` puts it first), so the
    result never exceeds :func:`rotation_error_deg` and equals it for identity-only ``syms``.

    Args:
        R_est, R_gt: (3, 3) or (B, 3, 3) rotations (model to camera).
        syms: symmetry transforms, see :func:`stack_symmetries` (only their R is read);
            ``None`` = identity only.

    Returns:
        Degrees in [0, 180]: a float for one pose, an ndarray (B,) for a batch.
    """
    R_est, R_gt = _check_rotation_pair(R_est, R_gt)
    R_s, _ = stack_symmetries(syms)
    batched = R_est.ndim == 3
    if not batched:
        R_est, R_gt = R_est[None], R_gt[None]
    n_syms = R_s.shape[0]
    out = np.empty(R_est.shape[0])
    chunk = max(1, _MAX_CHUNK_ELEMENTS // (9 * n_syms))  # caps the (b, S, 3, 3) temporaries
    for start in range(0, R_est.shape[0], chunk):
        sl = slice(start, start + chunk)
        equivalents = (R_gt[sl, None] @ R_s[None]).reshape(-1, 3, 3)  # (b S, 3, 3)
        # the plain error of every pair, computed as rotation_error_deg computes it
        angles = rotation_error_deg(np.repeat(R_est[sl], n_syms, axis=0), equivalents)
        out[sl] = angles.reshape(-1, n_syms).min(axis=1)
    out = np.minimum(out, rotation_error_deg(R_est, R_gt))  # the GT itself, exactly as the plain error
    return out if batched else float(out[0])


def translation_error(t_est, t_gt):
    """Translation error ``|| t_est - t_gt ||`` (bop_toolkit ``te``).

    Takes only the translations (est first, then GT, as everywhere).

    Args:
        t_est, t_gt: (3,) or (B, 3) translations, metres, camera frame.

    Returns:
        Metres: a float for one pose, an ndarray (B,) for a batch.
    """
    t_est = _as_float_array(t_est, "t_est")
    t_gt = _as_float_array(t_gt, "t_gt")
    for name, t in (("t_est", t_est), ("t_gt", t_gt)):
        if t.ndim not in (1, 2) or t.shape[-1] != 3:
            hint = " — pass t.reshape(3)" if t.shape == (3, 1) else ""
            raise ValueError(f"{name} must have shape (3,) or (B, 3) in metres, got {t.shape}{hint}")
    if t_est.shape != t_gt.shape:
        raise ValueError(f"t_est and t_gt must have the same shape, got {t_est.shape} and {t_gt.shape}")
    check_finite(t_est, "t_est", _POSE_HINT)
    check_finite(t_gt, "t_gt", _POSE_HINT)
    err = np.linalg.norm(t_est - t_gt, axis=-1)
    return np.asarray(err, dtype=np.float64) if t_est.ndim == 2 else float(err)


def mssd(points, R_est, t_est, R_gt, t_gt, syms=None):
    """MSSD: maximum symmetry-aware surface distance (Hodaň et al. 2020, BOP).

    ``MSSD = min_s max_i || (R_est p_i + t_est) - (R_gt (R_s p_i + t_s) + t_gt) ||``
    over the symmetry transformations s of the object (bop_toolkit ``mssd``). A
    continuous symmetry must be given discretised (BOP: ceil(pi / 0.01) = 315 steps).

    Args:
        points: (N, 3) model points, metres, model frame.
        R_est, R_gt: (3, 3) or (B, 3, 3) rotations.
        t_est, t_gt: (3,) or (B, 3) translations, metres.
        syms: symmetry transforms, see :func:`stack_symmetries` (t in metres);
            ``None`` = identity only, then MSSD is the maximum point distance.

    Returns:
        Metres: a float for one pose, an ndarray (B,) for a batch.
    """
    pts = check_point_set(points, "points")
    R_est, t_est, R_gt, t_gt, batched = _check_poses(R_est, t_est, R_gt, t_gt)
    R_s, t_s = stack_symmetries(syms)
    out = np.empty(R_est.shape[0])
    for b in range(R_est.shape[0]):
        pts_est = _transform(pts, R_est[b], t_est[b])

        def err(R_sym, t_sym, pts_est=pts_est):
            return np.linalg.norm(pts_est - _transform(pts, R_sym, t_sym), axis=-1).max(axis=-1)

        out[b] = _min_over_symmetries(err, R_gt[b], t_gt[b], R_s, t_s, pts.shape[0])
    return _finish(out, batched)


def mspd(points, R_est, t_est, R_gt, t_gt, K, syms=None):
    """MSPD: maximum symmetry-aware projection distance (Hodaň et al. 2020, BOP).

    ``MSPD = min_s max_i || pi(K, R_est p_i + t_est) - pi(K, R_gt (R_s p_i + t_s) + t_gt) ||``
    with ``pi`` the pinhole projection to pixels (bop_toolkit ``mspd``).

    Args:
        points: (N, 3) model points, metres, model frame.
        R_est, R_gt: (3, 3) or (B, 3, 3) rotations.
        t_est, t_gt: (3,) or (B, 3) translations, metres.
        K: (3, 3) or, for a batch, (B, 3, 3) intrinsics in pixels.
        syms: symmetry transforms, see :func:`stack_symmetries`; ``None`` = identity only.

    Returns:
        Pixels: a float for one pose, an ndarray (B,) for a batch.
    """
    pts = check_point_set(points, "points")
    R_est, t_est, R_gt, t_gt, batched = _check_poses(R_est, t_est, R_gt, t_gt)
    Ks = _check_K(K, R_est.shape[0], batched)
    R_s, t_s = stack_symmetries(syms)
    out = np.empty(R_est.shape[0])
    for b in range(R_est.shape[0]):
        uv_est = _project(_transform(pts, R_est[b], t_est[b]), Ks[b])

        def err(R_sym, t_sym, uv_est=uv_est, Kb=Ks[b]):
            uv_gt = _project(_transform(pts, R_sym, t_sym), Kb)
            return np.linalg.norm(uv_est - uv_gt, axis=-1).max(axis=-1)

        out[b] = _min_over_symmetries(err, R_gt[b], t_gt[b], R_s, t_s, pts.shape[0])
    return _finish(out, batched)


def proj(points, R_est, t_est, R_gt, t_gt, K):
    """Mean 2D projection distance in pixels (bop_toolkit ``proj``; Brachmann et al. 2016).

    ``proj = mean_i || pi(K, R_est p_i + t_est) - pi(K, R_gt p_i + t_gt) ||``.

    Args:
        points: (N, 3) model points, metres, model frame.
        R_est, R_gt: (3, 3) or (B, 3, 3) rotations.
        t_est, t_gt: (3,) or (B, 3) translations, metres.
        K: (3, 3) or, for a batch, (B, 3, 3) intrinsics in pixels.

    Returns:
        Pixels: a float for one pose, an ndarray (B,) for a batch.
    """
    pts = check_point_set(points, "points")
    R_est, t_est, R_gt, t_gt, batched = _check_poses(R_est, t_est, R_gt, t_gt)
    Ks = _check_K(K, R_est.shape[0], batched)
    uv_est = _project(_transform(pts, R_est, t_est), Ks)
    uv_gt = _project(_transform(pts, R_gt, t_gt), Ks)
    return _finish(np.linalg.norm(uv_est - uv_gt, axis=-1).mean(axis=-1), batched)


def rotation_spread(rotations: dict[int, list]) -> dict[int, float]:
    """Per object, the median angle (degrees) of its rotations from their chordal mean (the
    rotation nearest to their arithmetic mean, by SVD).

    Tells whether a network's rotation depends on its input: 0 when every instance of a class
    gets the same rotation (a collapsed RT head), the test set's own spread (``gt_rotations``)
    when the rotations are right.
    """
    spread = {}
    for obj_id, Rs in sorted(rotations.items()):
        Rs = np.asarray(Rs, float).reshape(-1, 3, 3)
        mean = project_to_so3(Rs.mean(0))
        spread[int(obj_id)] = float(np.degrees(np.median(geodesic_angle(np.broadcast_to(mean, Rs.shape), Rs))))
    return spread
