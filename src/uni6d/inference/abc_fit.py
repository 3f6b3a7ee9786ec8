"""abc fit [ours, not the paper's]: the pose from the abc map, a weighted rigid fit inside RANSAC.

``PoseEstimator(..., rotation_from="abc")`` / ``uni6d evaluate --rotation-from abc``. It is
post-processing after the network (Uni6Dv2 reads its pose from the RT head and trains the abc
head as an auxiliary task only), never a default, and its results are labelled as their own rows
(``uni6dv2 + abc fit``).

What it fits, for one instance:

1. **Correspondences, one per map cell** (:func:`abc_cell_points`, :func:`decode_abc`). The abc
   head predicts, for each cell of its (2s x 2s) map over the instance box (the box in the
   original image, ``FramePoses.boxes`` = ``InstanceBatch.boxes_image``), the model-frame
   coordinates of the visible surface normalised by the model box,
   ``(a, b, c) = (m - bbox_min) / bbox_size`` (:func:`uni6d.data.build_target_batch` with its
   ``models``). Cell ``(i, j)`` is the bin ``(i, j)`` of ``roi_align(aligned=True)`` over that
   box; its training target is the visible-mask-weighted mean of ``R^T (xyz - t)`` over the bin.
   The observed point of the cell is the same mean of the back-projected raw depth, over the
   detection mask's pixels with depth (the same ``roi_align``), so on an exact frame the two
   are related by the pose exactly: ``mean(xyz) = R mean(m) + t`` (the mean is linear). Cells
   covered less than half (``min_cover``, the targets' threshold) are left out; the coverage
   (the mask's mean over the cell) is the cell's weight.
2. **RANSAC.** ``iterations`` minimal sets of 3 cells (a triangle smaller than
   ``(min_triangle * diameter)^2`` is skipped: it leaves the rotation about its line free), a
   rigid Kabsch fit of each (no scale: the model is metric), scored by the truncated squared
   residual ``sum w min(r^2, tau^2)`` (MSAC) with ``tau = inlier_threshold * diameter``.
3. **Weighted refit.** The weighted Kabsch / Umeyama (no scale) fit on the best hypothesis'
   inliers, repeated with the inliers of each refit (``refits`` times, or until they stop
   changing).

Symmetric objects get nothing special: the fit recovers the pose the map encodes. (The abc
target of a symmetric object is that of its annotated pose, :func:`uni6d.losses.abc_loss` has no
symmetry handling, so a head can learn it only where appearance tells the equivalents apart.)

When it keeps the network's pose (:class:`AbcFitResult` ``accepted`` False, ``reason`` says
why): fewer than ``min_cells`` cells with depth, no minimal set that spans a triangle, or fewer
than ``min_inliers`` inliers, or less than ``min_inlier_fraction`` of the cells, after the
refit (a map that agrees with the depth on a few cells only is not trusted), or inliers whose
spread in the model frame differs from their observed spread by more than ``max_scale`` (a
collapsed head: a map shrunk towards the box centre, whose central cells fit any rotation).

What :class:`uni6d.PoseEstimator` takes from an accepted fit: its rotation, with the network's
translation (``rotation_from`` says what it replaces). The fit's translation follows the centroid
of the map, which an imperfect head shifts: on the ``lite`` test frames the published head's
accepted fits put t 32-36 mm off where the network's translation was 2-7 mm off (on an exact map
both are right). :class:`AbcFitResult` holds the fitted ``t`` for callers who want it.

Cost (``benchmarks/speed/abc_fit_speed.py``, one core of an AMD EPYC shared with other jobs,
``OMP_NUM_THREADS=1``, 2026-12-21): a median of 2.3 ms of CPU time per instance (~500 cells of
a 28x28 map, 256 hypotheses, 35 % of the cells random), of which the cell points are ~0.3 ms;
all hypotheses are scored by one (256, 16) x (16, cells) product. On exact maps the rotation
error is below 0.1 deg, with 35 % random cells median 0.04-0.07 deg.

Why written here: no well-kept library does a weighted, RANSAC-robust rigid (rotation +
translation, no scale) fit of 3D-3D correspondences. OpenCV's ``cv2.estimateAffine3D`` with
RANSAC estimates a 12-parameter affine transform, not a rigid one (its other overload,
Umeyama with an optional scale, has neither weights nor RANSAC: checked in OpenCV 5.1); scipy's
``Rotation.align_vectors`` is a weighted rotation of already centred vectors without RANSAC, and
scipy has no RANSAC; scikit-image (not a dependency) has a generic ``ransac`` without per-point
weights. The fit
itself is a few lines: the weighted Kabsch rotation is the nearest rotation to the weighted
cross-covariance (:func:`uni6d.geometry.rotations.project_to_so3`), batched over the hypotheses.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from uni6d.geometry.rotations import project_to_so3
from uni6d.models3d import ObjectModel

__all__ = [
    "ROTATION_SOURCES",
    "AbcFitConfig",
    "AbcFitResult",
    "abc_cell_points",
    "decode_abc",
    "kabsch_weighted",
    "fit_pose_correspondences",
    "fit_pose_abc",
]

ROTATION_SOURCES = ("rt", "abc")
"""Where :class:`uni6d.PoseEstimator` and ``--rotation-from`` take the pose from: the RT head
(the method), or this module's fit of the abc map to the depth [ours]."""

# pixels of depth and mask read around the box (the bilinear samples reach half a pixel beyond it)
_WINDOW_MARGIN = 2


@dataclass(frozen=True)
class AbcFitConfig:
    """Settings of the abc fit (defaults for 5-30 cm objects, 28x28 maps).

    Attributes:
        iterations: RANSAC hypotheses (minimal sets of 3 cells), all scored at once.
        inlier_threshold: ``tau``, the inlier distance as a fraction of the object's diameter.
        refits: weighted refits on the inliers after RANSAC (stops early when they settle).
        min_cells: fewer cells with depth than this keep the network's pose.
        min_inliers: fewer inliers than this after the refit keep the network's pose.
        min_inlier_fraction: so does a smaller fraction of the cells as inliers.
        min_cover: the fraction of a cell the mask's pixels with depth must cover (0.5: the
            abc targets' threshold).
        min_triangle: minimal sets whose model triangle's area is below
            ``(min_triangle * diameter)^2`` are skipped (near-collinear: rotation undefined).
        max_scale: the inliers' spread about their centroid, observed over model, must lie
            within ``[1 / max_scale, max_scale]`` (a rigid map keeps it at 1; a head that
            collapsed towards the box centre gives a shrunk map whose central cells still
            look like inliers).
    """

    iterations: int = 256
    inlier_threshold: float = 0.1
    refits: int = 3
    min_cells: int = 10
    min_inliers: int = 8
    min_inlier_fraction: float = 0.2
    min_cover: float = 0.5
    min_triangle: float = 0.05
    max_scale: float = 1.5

    def __post_init__(self) -> None:
        for name, low in (("iterations", 1), ("refits", 0), ("min_cells", 3), ("min_inliers", 3)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                raise ValueError(f"AbcFitConfig.{name} must be an int >= {low}, got {value!r}")
        if not self.inlier_threshold > 0:
            raise ValueError(
                f"AbcFitConfig.inlier_threshold must be > 0 (a fraction of the diameter), got {self.inlier_threshold!r}"
            )
        for name in ("min_inlier_fraction", "min_cover"):
            if not 0.0 < getattr(self, name) <= 1.0:
                raise ValueError(f"AbcFitConfig.{name} must lie in (0, 1], got {getattr(self, name)!r}")
        if not self.min_triangle >= 0:
            raise ValueError(f"AbcFitConfig.min_triangle must be >= 0, got {self.min_triangle!r}")
        if not self.max_scale >= 1:
            raise ValueError(f"AbcFitConfig.max_scale must be >= 1, got {self.max_scale!r}")


@dataclass(frozen=True)
class AbcFitResult:
    """The fitted pose and how the fit went.

    Attributes:
        R: (3, 3) rotation, model to camera. t: (3,) metres, camera frame (the input pose when
            not accepted).
        accepted: False when the fit kept the input pose (``reason`` says why).
        cells: correspondences with weight > 0 (cells with depth).
        inliers: cells within ``tau`` of the final pose (0 when not accepted before RANSAC).
        rmse_m: RMS residual of the inliers, metres (NaN when not accepted).
        reason: "" when accepted, else ``"too few cells"``, ``"degenerate cells"``,
            ``"too few inliers"`` or ``"inconsistent scale"``.
    """

    R: np.ndarray
    t: np.ndarray
    accepted: bool
    cells: int
    inliers: int
    rmse_m: float
    reason: str = ""


def _as_points(x, name: str) -> np.ndarray:
    a = np.asarray(x, np.float64)
    if a.ndim != 2 or a.shape[1] != 3:
        raise ValueError(f"{name} must be an (M, 3) array of points in metres, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be finite (metres), got NaN or inf")
    return a


def kabsch_weighted(
    model_points: np.ndarray, observed: np.ndarray, weights: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """The rigid transform (no scale) that best maps model points onto observed points.

    Minimises ``sum_i w_i |R m_i + t - p_i|^2`` (Kabsch 1976; Umeyama 1991 without the scale):
    ``R`` is the rotation nearest to the weighted cross-covariance ``sum w (p - p_bar)(m - m_bar)^T``
    (a proper rotation, never a reflection), ``t = p_bar - R m_bar``. Batched over ``*``.

    Args:
        model_points: (*, N, 3) model frame, metres.
        observed: (*, N, 3) camera frame, metres.
        weights: (*, N) >= 0, or None (all 1); each batch item needs a positive sum.

    Returns:
        ``(R, t)``: (*, 3, 3) and (*, 3) float64.
    """
    m = np.asarray(model_points, np.float64)
    p = np.asarray(observed, np.float64)
    if m.shape != p.shape or m.ndim < 2 or m.shape[-1] != 3:
        raise ValueError(f"model_points and observed must both be (*, N, 3), got {m.shape} and {p.shape}")
    w = np.ones(m.shape[:-1]) if weights is None else np.asarray(weights, np.float64)
    if w.shape != m.shape[:-1]:
        raise ValueError(f"weights must be {m.shape[:-1]} (one per point), got {w.shape}")
    if np.any(w < 0) or np.any(w.sum(-1) <= 0):
        raise ValueError("weights must be >= 0 with a positive sum")
    w = w / w.sum(-1, keepdims=True)
    m_bar = np.einsum("...n,...ni->...i", w, m)
    p_bar = np.einsum("...n,...ni->...i", w, p)
    cov = np.einsum("...n,...ni,...nj->...ij", w, p - p_bar[..., None, :], m - m_bar[..., None, :])
    R = project_to_so3(cov)
    t = p_bar - np.einsum("...ij,...j->...i", R, m_bar)
    return R, t


def decode_abc(abc: np.ndarray, model: ObjectModel) -> np.ndarray:
    """Model-frame points (metres) of a normalised abc map: ``m = abc * bbox_size + bbox_min``.

    Args:
        abc: (3, h, w) the abc head's map of one instance, in the targets' normalisation
            (``(m - bbox_min) / bbox_size``, :func:`uni6d.data.build_target_batch`).
        model: the object's model (its box).

    Returns:
        (h, w, 3) float64 model frame, metres.
    """
    a = np.asarray(abc, np.float64)
    if a.ndim != 3 or a.shape[0] != 3:
        raise ValueError(f"abc must be a (3, h, w) map, got shape {a.shape}")
    if not isinstance(model, ObjectModel):
        raise TypeError(f"model must be a uni6d.models3d.ObjectModel, got {type(model).__name__}")
    return a.transpose(1, 2, 0) * np.asarray(model.bbox_size) + np.asarray(model.bbox_min)


def abc_cell_points(
    depth_m: np.ndarray, mask: np.ndarray, K: np.ndarray, box: np.ndarray, size: int = 28, min_cover: float = 0.5
) -> tuple[np.ndarray, np.ndarray]:
    """The observed camera-frame point of each cell of a (size x size) map over ``box``.

    Each cell is the bin of ``roi_align(aligned=True, sampling_ratio=-1)`` over ``box``, the
    sampling of the abc targets (:func:`uni6d.data.build_target_batch`): its point is the
    coverage-weighted mean of the back-projected pixels of ``mask`` with depth > 0, its weight
    that coverage (the mean over the bin of mask and valid depth), 0 below ``min_cover``.

    Args:
        depth_m: (H, W) raw depth, metres, 0 = missing.
        mask: (H, W) bool instance mask (a float mask counts as a probability per pixel).
        K: (3, 3) intrinsics, pixels.
        box: (4,) the map's box in image pixels, ``(x_min, y_min, x_max, y_max)``, pixel i
            spanning [i, i + 1) (``FramePoses.boxes``).
        size: the map's side (2s: 28).
        min_cover: the coverage below which a cell gets weight 0.

    Returns:
        ``(points, weights)``: (size, size, 3) float64 camera frame, metres (0 where the weight
        is 0), and (size, size) float64 in {0} and [min_cover, 1].
    """
    import torch
    from torchvision.ops import roi_align

    depth = np.asarray(depth_m)
    if depth.ndim != 2:
        raise ValueError(f"depth_m must be an (H, W) array, got shape {depth.shape}")
    m = np.asarray(mask)
    if m.shape != depth.shape:
        raise ValueError(f"mask must be {depth.shape} (the depth's size), got {m.shape}")
    box = np.asarray(box, np.float64).reshape(-1)
    if box.shape != (4,) or not np.all(np.isfinite(box)) or box[2] <= box[0] or box[3] <= box[1]:
        raise ValueError(
            f"box must be (x_min, y_min, x_max, y_max) pixels with x_max > x_min, y_max > y_min, got {box}"
        )
    if isinstance(size, bool) or not isinstance(size, (int, np.integer)) or size < 1:
        raise ValueError(f"size must be an int >= 1, got {size!r}")
    K = np.asarray(K, np.float64)
    if K.shape != (3, 3):
        raise ValueError(f"K must be a (3, 3) intrinsics matrix, got shape {K.shape}")
    height, width = depth.shape
    x0 = int(np.clip(math.floor(box[0]) - _WINDOW_MARGIN, 0, width))
    y0 = int(np.clip(math.floor(box[1]) - _WINDOW_MARGIN, 0, height))
    x1 = int(np.clip(math.ceil(box[2]) + _WINDOW_MARGIN, 0, width))
    y1 = int(np.clip(math.ceil(box[3]) + _WINDOW_MARGIN, 0, height))
    size = int(size)
    if x1 <= x0 or y1 <= y0:  # the box lies outside the image: nothing observed
        return np.zeros((size, size, 3)), np.zeros((size, size))
    z = depth[y0:y1, x0:x1].astype(np.float64)
    w = np.where(z > 0, m[y0:y1, x0:x1].astype(np.float64), 0.0)
    u, v = np.meshgrid(np.arange(x0, x1, dtype=np.float64), np.arange(y0, y1, dtype=np.float64))
    x = (u - K[0, 2]) * z / K[0, 0]
    y = (v - K[1, 2]) * z / K[1, 1]
    image = torch.from_numpy(np.stack([w, w * x, w * y, w * z]))[None]
    roi = torch.tensor([[0.0, box[0] - x0, box[1] - y0, box[2] - x0, box[3] - y0]], dtype=torch.float64)
    pooled = roi_align(image, roi, (size, size), spatial_scale=1.0, sampling_ratio=-1, aligned=True)[0].numpy()
    cover = pooled[0]
    keep = cover >= min_cover
    points = np.where(keep[..., None], pooled[1:].transpose(1, 2, 0) / np.maximum(cover, 1e-12)[..., None], 0.0)
    return points, np.where(keep, cover, 0.0)


def _squared_residuals(R: np.ndarray, t: np.ndarray, m: np.ndarray, p: np.ndarray) -> np.ndarray:
    """(H, 3, 3), (H, 3) poses and (n, 3) pairs -> (H, n) ``|R m + t - p|^2``, as one GEMM.

    ``|R m + t - p|^2 = |m|^2 + |p|^2 + |t|^2 - 2 p^T R m + 2 t^T R m - 2 t^T p``: the terms that
    mix a pose with a pair are linear in ``vec(p m^T)``, ``m`` and ``p``, so all hypotheses are
    scored by one (H, 16) x (16, n) product (3x faster than forming every residual vector).
    """
    H, n = len(R), len(m)
    pair = np.concatenate([(p[:, :, None] * m[:, None, :]).reshape(n, 9), m, p, np.ones((n, 1))], 1)
    pose = np.concatenate(
        [-2.0 * R.reshape(H, 9), 2.0 * np.einsum("hji,hj->hi", R, t), -2.0 * t, (t * t).sum(1, keepdims=True)], 1
    )
    return np.maximum(pose @ pair.T + ((m * m).sum(1) + (p * p).sum(1)), 0.0)


def fit_pose_correspondences(
    model_points: np.ndarray,
    observed: np.ndarray,
    weights: np.ndarray | None,
    diameter_m: float,
    R_init: np.ndarray,
    t_init: np.ndarray,
    cfg: AbcFitConfig = AbcFitConfig(),
    seed: int = 0,
) -> AbcFitResult:
    """RANSAC over minimal sets of 3, then weighted refits on the inliers (module docstring).

    Args:
        model_points: (M, 3) model frame, metres (the decoded abc of each cell).
        observed: (M, 3) camera frame, metres (the cells' observed points).
        weights: (M,) >= 0 (0 = not a correspondence), or None (all 1).
        diameter_m: the object's diameter (the inlier threshold is ``cfg.inlier_threshold`` of it).
        R_init, t_init: the pose kept when the fit is not accepted: (3, 3) and (3,) metres.
        cfg: the settings.
        seed: for the minimal sets.

    Returns:
        :class:`AbcFitResult`.
    """
    m = _as_points(model_points, "model_points")
    p = _as_points(observed, "observed")
    if len(m) != len(p):
        raise ValueError(f"model_points and observed must pair up, got {len(m)} and {len(p)} points")
    w = np.ones(len(m)) if weights is None else np.asarray(weights, np.float64).reshape(-1)
    if w.shape != (len(m),) or not np.all(np.isfinite(w)) or np.any(w < 0):
        raise ValueError(f"weights must be ({len(m)},) finite and >= 0, got shape {w.shape}")
    diameter = float(diameter_m)
    if not (math.isfinite(diameter) and diameter > 0):
        raise ValueError(f"diameter_m must be a length > 0 in metres, got {diameter_m!r}")
    if not isinstance(cfg, AbcFitConfig):
        raise TypeError(f"cfg must be an AbcFitConfig, got {type(cfg).__name__}")
    R0 = np.asarray(R_init, np.float64)
    t0 = np.asarray(t_init, np.float64)
    if R0.shape != (3, 3) or t0.shape != (3,):
        raise ValueError(f"R_init must be (3, 3) and t_init (3,), got {R0.shape} and {t0.shape}")

    used = w > 0
    m, p, w = m[used], p[used], w[used]
    n = len(m)

    def keep(reason: str, inliers: int = 0) -> AbcFitResult:
        return AbcFitResult(R0.copy(), t0.copy(), False, n, inliers, float("nan"), reason)

    if n < cfg.min_cells:
        return keep("too few cells")
    tau = cfg.inlier_threshold * diameter
    rng = np.random.default_rng(seed)
    # minimal sets: 3 distinct cells each (rows with a repeat are dropped, ~3/n of them)
    idx = rng.integers(0, n, size=(cfg.iterations, 3))
    idx = idx[(idx[:, 0] != idx[:, 1]) & (idx[:, 0] != idx[:, 2]) & (idx[:, 1] != idx[:, 2])]
    tri = m[idx]  # (H, 3, 3)
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    idx = idx[area >= (cfg.min_triangle * diameter) ** 2]
    if len(idx) == 0:
        return keep("degenerate cells")
    R_h, t_h = kabsch_weighted(m[idx], p[idx])  # (H, 3, 3), (H, 3)
    resid2 = _squared_residuals(R_h, t_h, m, p)  # (H, n)
    cost = (np.minimum(resid2, tau * tau) * w).sum(1)
    best = int(np.argmin(cost))
    R, t = R_h[best], t_h[best]
    inl = resid2[best] <= tau * tau
    for _ in range(cfg.refits):
        if inl.sum() < 3:
            break
        R, t = kabsch_weighted(m[inl], p[inl], w[inl])
        new = ((m @ R.T + t - p) ** 2).sum(-1) <= tau * tau
        if np.array_equal(new, inl):
            break
        inl = new
    count = int(inl.sum())
    if count < max(cfg.min_inliers, math.ceil(cfg.min_inlier_fraction * n)):
        return keep("too few inliers", count)
    wi = w[inl] / w[inl].sum()
    spread_m = np.sqrt(wi @ ((m[inl] - wi @ m[inl]) ** 2).sum(-1))
    spread_p = np.sqrt(wi @ ((p[inl] - wi @ p[inl]) ** 2).sum(-1))
    if not spread_m * cfg.max_scale >= spread_p >= spread_m / cfg.max_scale:
        return keep("inconsistent scale", count)
    r2 = ((m[inl] @ R.T + t - p[inl]) ** 2).sum(-1)
    return AbcFitResult(R, t, True, n, count, float(np.sqrt(r2.mean())))


def fit_pose_abc(
    abc: np.ndarray,
    box: np.ndarray,
    depth_m: np.ndarray,
    mask: np.ndarray,
    K: np.ndarray,
    model: ObjectModel,
    R_init: np.ndarray,
    t_init: np.ndarray,
    cfg: AbcFitConfig = AbcFitConfig(),
    seed: int = 0,
) -> AbcFitResult:
    """The pose of one instance from its abc map and its depth (module docstring).

    Args:
        abc: (3, h, w) the abc head's map of the instance (normalised by the model box).
        box: (4,) the map's box in image pixels (``FramePoses.boxes``; pixel i spans [i, i + 1)).
        depth_m: (H, W) the frame's raw depth, metres, 0 = missing.
        mask: (H, W) bool the instance's detection mask.
        K: (3, 3) intrinsics, pixels.
        model: the object's model (box to decode the map, diameter for the threshold).
        R_init, t_init: the network's pose, kept when the fit is not accepted.
        cfg: the settings.
        seed: for the minimal sets.

    Returns:
        :class:`AbcFitResult`.
    """
    model_points = decode_abc(abc, model)
    h, w = model_points.shape[:2]
    if h != w:
        raise ValueError(f"abc must be a square (3, s, s) map, got {np.shape(abc)}")
    observed, weights = abc_cell_points(depth_m, mask, K, box, size=h, min_cover=cfg.min_cover)
    return fit_pose_correspondences(
        model_points.reshape(-1, 3),
        observed.reshape(-1, 3),
        weights.reshape(-1),
        model.diameter,
        R_init,
        t_init,
        cfg,
        seed,
    )
