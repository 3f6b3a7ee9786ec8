"""Depth fit [ours, not the paper's]: a training-free rotation from the mask, the depth and the CAD model.

``PoseEstimator(..., refine="fit")`` / ``uni6d evaluate --refine fit``. It is post-processing
after the network (Uni6Dv2 itself has none), never a default, and its results are labelled
as their own rows (``uni6dv2 + depth fit``).

What it optimises, for one instance (:func:`fit_pose_depth`):

1. **Coarse search over SO(3).** A deterministic, near-uniform grid of rotations: a
   super-Fibonacci spiral (Alexa, CVPR 2022), 4608 rotations by default (the size of the Hopf
   grid of Yershova et al. 2010 at level 2); nearest neighbours 9-11 deg apart, any rotation
   within 13 deg of the grid (median 7.5). A fixed grid, rather than
   :func:`uni6d.geometry.random_rotations`, makes the fit deterministic and leaves no holes.
   For each grid rotation ``R`` the translation floats: it is re-centred so that the observed
   centroid matches the centroid of the model surface the camera would see from that rotation,
   ``t = c_obs - R c_vis(R)``, kept within ``max_shift_m`` of the network's translation.
   ``c_vis`` comes from a point z-buffer per view direction (one point per image cell, as
   pixels sample a surface; a mug's inside and far side stay out).
2. **The score** (lower is better), the same at every stage:

   - *surface*: the observed points (camera frame, moved into the model frame) should lie on
     the model surface: the mean truncated squared distance ``min(d, tau)^2 / tau^2``, ``d``
     read from a distance field of the model (a voxel grid in the model frame, built once per
     object from 20k surface samples with a KD-tree);
   - *free space*: no model point may sit in front of the observed depth. Each posed model
     point is projected into the raw depth image; one nearer than the depth at its pixel by
     more than ``free_space_tolerance_m`` would hide what the sensor saw, and is penalised by
     ``min(excess, tau) / tau``. Missing depth (0) and pixels outside the image say nothing;
     an occluder in front says nothing either. This term is what tells apart rotations that put
     a similar visible side on the points but poke through the observed surface elsewhere (the
     prototype of issue 23: median rotation error 120 deg without it on the duck, 18 with it).

3. **Candidates.** The best ``rescore`` grid rotations and the network's own pose take three
   point-to-plane steps on 100 observed points (``prerefine_iterations``: a grid rotation ~7 deg
   from the truth can otherwise score worse than an exactly aligned wrong one, such as a mug
   turned end over end about its handle) and are scored again with more points; equivalents
   under the object's listed symmetries
   (:meth:`uni6d.models3d.ObjectModel.symmetry_transformations`) are collapsed (non-maximum
   suppression in the symmetry-aware angle), and the best ``icp_candidates`` distinct ones are
   refined together by point-to-plane Gauss-Newton steps whose correspondences are looked up
   in the voxel grid (the nearest surface point of each voxel, stored with the field). The best
   by the score is then refined by the point-to-plane ICP of :mod:`uni6d.refine`
   (:func:`~uni6d.refine.refine_pose_icp`) and kept if it scores no worse. A symmetric object
   comes back as one of its valid equivalents.

Cost (``benchmarks/speed/depth_fit_speed.py``, ``OMP_NUM_THREADS=1``, an idle core of a 2-core
AMD EPYC with AVX2 only, 2026-12-22): a median of 27.9 ms per instance over duck, mug, bunny,
brick, wedge and ring (p90 34.6 ms; 20.4 ms without the three pre-refining steps) on 320x240
``lite``-like instances (700-2000 masked pixels); the issue-23 budget is 30 ms. The per-object
set-up (distance field with nearest-point indices, grid, pre-rotated model points, ~6 MB of
float32 for a 10 cm object) is built once and cached (:class:`FitModel`, ~1 s).

Accuracy measured on exact ray casts of the default objects at uniform random rotations, 0.5-0.8
m, with the sensor noise of :mod:`uni6d.synth.noise`, a GT mask and a translation ~1 cm off
(20 instances each): median rotation error 0.5-0.8 deg for duck, mug, bunny and wedge, 90-100 %
under 5 deg. On the ``lite`` test splits with GT masks and step-1 masks: docs/benchmarks.md
("Depth fit"), where the mug falls short of issue 23's goal: with its handle hidden, or a few
pixels of it in the mask, its turn about its axis is not in the depth
(``benchmarks/study/mug_handle.py``).

Failure modes: heavy occlusion (the observed points cover a small, often ambiguous part of the
object, and the re-centred translation is biased towards the visible part); bad masks (points of
the background or of a neighbour pull the fit away; mixed pixels at depth edges add outliers,
which the truncation only bounds); sides that depth cannot tell apart: a mug whose handle is
hidden, or a shape symmetry that the listed symmetries do not include because colour breaks it
(the can's ends: the fit sees shape, not colour, and picks either end); details smaller than
the field's voxel (``voxel_m``). With a point-cloud model the distance field still works, but
the ICP steps skip their normal-facing test.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from uni6d.geometry.rotations import project_to_so3
from uni6d.models3d import ObjectModel
from uni6d.refine import IcpConfig, ModelSurface, refine_pose_icp

__all__ = ["DepthFitConfig", "DepthFitResult", "FitModel", "so3_grid", "fit_pose_depth"]

# The two irrational steps of the super-Fibonacci spiral (Alexa 2022): sqrt(2) and the real root of x^4 = x + 4.
_PSI = 1.533751168755204288118041
_PHI = math.sqrt(2.0)


@dataclass(frozen=True)
class DepthFitConfig:
    """Settings of the depth fit (defaults for 5-15 cm objects at 0.4-1.3 m, 320x240 px).

    Attributes:
        grid_size: rotations of the coarse grid (>= 4608 recommended).
        coarse_points: observed points and model points each, subsampled, for the coarse grid.
        rescore: grid rotations scored again with ``rescore_points``.
        rescore_points: observed and model points of the rescoring and final scores.
        icp_candidates: distinct (modulo symmetry) candidates refined together.
        batch_iterations: point-to-plane steps of the candidates, all at once.
        prerefine_iterations: point-to-plane steps of every rescored rotation (and the
            network's pose) before the rescoring, on ``prerefine_points`` observed points: a grid
            rotation ~7 deg from the truth, with its re-centred translation, can score worse than
            an exactly aligned wrong one (a mug turned end over end about its handle), and a few
            steps bring it into its basin first. 0 = none (the fit of 2026-12-21).
        prerefine_points: observed points of those steps.
        nms_deg: candidates nearer than this (symmetry-aware angle) count as one.
        voxel_m: voxel edge of the distance field.
        truncation_m: ``tau``, the distance beyond which a point costs the same.
        free_space_tolerance_m: how far a model point may sit in front of the depth unpenalised.
        free_space_weight: weight of the free-space term against the surface term.
        max_shift_m: the grid's re-centred translations stay this close to the network's.
        icp: the final ICP (:func:`uni6d.refine.refine_pose_icp`) of the best candidate; its
            ``huber_m`` and ``max_points`` serve the batched steps too.
    """

    grid_size: int = 4608
    coarse_points: int = 64
    rescore: int = 48
    rescore_points: int = 400
    icp_candidates: int = 6
    batch_iterations: int = 8
    prerefine_iterations: int = 3
    prerefine_points: int = 100
    nms_deg: float = 25.0
    voxel_m: float = 0.0025
    truncation_m: float = 0.01
    free_space_tolerance_m: float = 0.008
    free_space_weight: float = 1.0
    max_shift_m: float = 0.05
    icp: IcpConfig = field(
        default_factory=lambda: IcpConfig(iterations=10, max_points=250, max_distance_m=0.02, tolerance=1e-4)
    )

    def __post_init__(self) -> None:
        for name in (
            "grid_size",
            "coarse_points",
            "rescore",
            "rescore_points",
            "icp_candidates",
            "batch_iterations",
            "prerefine_points",
        ):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"DepthFitConfig.{name} must be an int >= 1, got {value!r}")
        value = self.prerefine_iterations
        if isinstance(value, bool) or not isinstance(value, int) or value < 0:
            raise ValueError(f"DepthFitConfig.prerefine_iterations must be an int >= 0, got {value!r}")
        for name in ("nms_deg", "voxel_m", "truncation_m", "free_space_tolerance_m", "max_shift_m"):
            if not getattr(self, name) > 0:
                raise ValueError(f"DepthFitConfig.{name} must be > 0, got {getattr(self, name)!r}")
        if not self.free_space_weight >= 0:
            raise ValueError(f"DepthFitConfig.free_space_weight must be >= 0, got {self.free_space_weight!r}")
        if not isinstance(self.icp, IcpConfig):
            raise TypeError(f"DepthFitConfig.icp must be an IcpConfig, got {type(self.icp).__name__}")


@dataclass(frozen=True)
class DepthFitResult:
    """The fitted pose and how the fit went.

    Attributes:
        R: (3, 3) rotation, model to camera. t: (3,) metres, camera frame.
        score: its score (lower is better; 0 = every point on the surface, nothing in front).
        accepted: False when there were too few observed points and the input pose was kept.
    """

    R: np.ndarray
    t: np.ndarray
    score: float
    accepted: bool


def so3_grid(n: int) -> np.ndarray:
    """A deterministic near-uniform grid of ``n`` rotations (super-Fibonacci spiral, Alexa 2022).

    Returns:
        (n, 3, 3) float64 rotation matrices.
    """
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ValueError(f"n must be an int >= 1, got {n!r}")
    s = np.arange(n, dtype=np.float64) + 0.5
    r = np.sqrt(s / n)
    big_r = np.sqrt(1.0 - s / n)
    alpha = 2.0 * np.pi * s / _PHI
    beta = 2.0 * np.pi * s / _PSI
    x, y, z, w = r * np.sin(alpha), r * np.cos(alpha), big_r * np.sin(beta), big_r * np.cos(beta)
    return np.stack(
        [
            1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
            2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
            2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
        ],
        -1,
    ).reshape(n, 3, 3)  # fmt: skip


class FitModel:
    """What the fit precomputes once per object (model frame, metres, float32 where large).

    Attributes:
        surface: the :class:`~uni6d.refine.ModelSurface` the ICP uses.
        grid: (N, 3, 3) the coarse rotations.
        c_vis: (N, 3) the centroid of the surface seen from each grid rotation.
        posed: (N, 3, S) float32 ``R_n m_s`` of ``coarse_points`` model points.
        field: (X, Y, Z) float32 distance (m) of each voxel centre to the surface, capped at tau.
        nearest: (X*Y*Z,) int32 index of its nearest dense surface point (-1: none within tau).
        sym_R: (S', 3, 3) the symmetry rotations (identity first) for collapsing candidates.
    """

    def __init__(self, model: ObjectModel, cfg: DepthFitConfig = DepthFitConfig(), seed: int = 0) -> None:
        from scipy.spatial import cKDTree

        if not isinstance(model, ObjectModel):
            raise TypeError(f"model must be a uni6d.models3d.ObjectModel, got {type(model).__name__}")
        self.cfg = cfg
        self.surface = ModelSurface(model, n_points=3000, seed=seed)
        dense = ModelSurface(model, n_points=20000, seed=seed + 1) if model.faces is not None else self.surface
        rng = np.random.default_rng(seed)
        tau = cfg.truncation_m
        lo = dense.points.min(0) - tau - 2 * cfg.voxel_m
        hi = dense.points.max(0) + tau + 2 * cfg.voxel_m
        shape = np.ceil((hi - lo) / cfg.voxel_m).astype(int) + 1
        axes = [lo[i] + cfg.voxel_m * np.arange(shape[i]) for i in range(3)]
        centres = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
        dist, nearest = cKDTree(dense.points).query(centres, distance_upper_bound=tau)
        grid_field = np.minimum(dist, tau).reshape(*shape).astype(np.float32)
        # the nearest dense surface point of each voxel (-1: none within tau): the batched ICP's
        # correspondences are one lookup, where a KD-tree query per candidate would cost more
        self.nearest = np.where(np.isfinite(dist), nearest, -1).astype(np.int32)
        self.dense_points = dense.points.astype(np.float32)
        self.dense_normals = dense.normals.astype(np.float32)
        self.oriented = dense.oriented
        # the outer layer costs tau, so out-of-range points clipped onto it cost tau
        grid_field[[0, -1]] = tau
        grid_field[:, [0, -1]] = tau
        grid_field[:, :, [0, -1]] = tau
        self.field = grid_field
        self.origin = lo
        self.shape = shape
        self.grid = so3_grid(cfg.grid_size)

        pts = self.surface.points
        # what is seen depends on the view direction only (the model-frame ray, row 2 of R), not on
        # the roll about it: the centroids of 1500 view directions serve the grid's 4608
        # rotations (nearest direction, ~5 deg apart), a quarter of the set-up time
        views = _view_rotations(1500)
        c_views = _visible_centroids(views, pts[:1500], cell_m=max(model.diameter / 20.0, 1e-4))
        _, nearest_view = cKDTree(views[:, 2, :]).query(self.grid[:, 2, :])
        self.c_vis = c_views[nearest_view]
        self.model_points_coarse = self.surface.points[rng.choice(len(pts), min(cfg.coarse_points, len(pts)), False)]
        self.model_points_fine = self.surface.points[rng.choice(len(pts), min(cfg.rescore_points, len(pts)), False)]
        # x_cam = R_n m + t_n: the rotated coarse model points, (N, 3, S) so every axis is a slab
        self.posed = np.einsum("nij,sj->nis", self.grid, self.model_points_coarse).astype(np.float32)
        # q = R_n^T p: one GEMM of (3N, 3) by (3, M), already in voxel units
        self.grid_t_vox = (self.grid.transpose(0, 2, 1).reshape(-1, 3) / cfg.voxel_m).astype(np.float32)
        if model.symmetries_discrete or model.symmetries_continuous:
            sym_R, _ = model.symmetry_transformations(max_sym_disc_step=0.05)
        else:
            sym_R = np.eye(3)[None]
        self.sym_R = sym_R

    # ------------------------------------------------------------------ scoring
    def _surface_cost_vox(self, g: np.ndarray) -> np.ndarray:
        """(B, 3, M) model-frame points in voxel units (+0.5) -> (B,) mean truncated squared distance / tau^2."""
        tau = self.cfg.truncation_m
        for i in range(3):  # clipped onto the outer layer, which costs tau
            np.clip(g[:, i], 0, self.shape[i] - 1, out=g[:, i])
        idx = g.astype(np.int32)
        flat = (idx[:, 0] * self.shape[1] + idx[:, 1]) * self.shape[2] + idx[:, 2]
        d = self.field.ravel()[flat]
        return (d * d).mean(-1) / (tau * tau)

    def surface_cost(self, q: np.ndarray) -> np.ndarray:
        """(B, 3, M) model-frame points, metres -> (B,) mean truncated squared distance / tau^2."""
        g = (q - self.origin[:, None]) / self.cfg.voxel_m + 0.5
        return self._surface_cost_vox(g.astype(np.float32))

    def free_space_cost(self, x: np.ndarray, depth_m: np.ndarray, K: np.ndarray) -> np.ndarray:
        """(B, 3, S) camera-frame model points -> (B,) mean of the truncated excess / tau.

        ``depth_m`` is the raw depth with a border of one missing pixel (``_padded``), so a point
        projected outside the image is clipped onto "no information"."""
        tau = self.cfg.truncation_m
        h, w = depth_m.shape
        z = np.maximum(x[:, 2], 1e-6)
        u = x[:, 0] * np.float32(K[0, 0]) / z + np.float32(K[0, 2] + 1.5)
        v = x[:, 1] * np.float32(K[1, 1]) / z + np.float32(K[1, 2] + 1.5)
        np.clip(u, 0, w - 1, out=u)
        np.clip(v, 0, h - 1, out=v)
        d = depth_m.ravel()[v.astype(np.int32) * w + u.astype(np.int32)]
        excess = d - z - np.float32(self.cfg.free_space_tolerance_m)
        excess[d <= 0] = 0.0
        return np.clip(excess, 0.0, tau).mean(-1) / tau

    def score(self, R: np.ndarray, t: np.ndarray, obs: np.ndarray, depth_m: np.ndarray, K: np.ndarray) -> np.ndarray:
        """Scores of poses R (B, 3, 3), t (B, 3) on observed points (M, 3): (B,) lower is better.

        ``depth_m``: the padded raw depth (:func:`_padded`)."""
        q = np.matmul(R.transpose(0, 2, 1), (obs[None] - t[:, None]).transpose(0, 2, 1))  # R^T (p - t)
        x = (np.matmul(R, self.model_points_fine.T) + t[:, :, None]).astype(np.float32)
        return self.surface_cost(q) + self.cfg.free_space_weight * self.free_space_cost(x, depth_m, K)

    def symmetric_angle_deg(self, R_a: np.ndarray, R_b: np.ndarray) -> np.ndarray:
        """(A, 3, 3), (B, 3, 3) -> (A, B) the least angle between R_a and any R_b R_s, degrees."""
        Rb_s = np.einsum("bij,sjk->bsik", R_b, self.sym_R)  # (B, S, 3, 3)
        tr = np.einsum("aij,bsij->abs", R_a, Rb_s)  # trace(R_a^T R_b R_s)
        cos = np.clip((tr.max(-1) - 1.0) / 2.0, -1.0, 1.0)
        return np.degrees(np.arccos(cos))


def _padded(depth_m: np.ndarray) -> np.ndarray:
    """The depth with a one-pixel border of 0 (missing) and offset pixel centres by one (float32)."""
    return np.pad(np.asarray(depth_m, np.float32), 1)


def _view_rotations(n: int) -> np.ndarray:
    """(n, 3, 3) rotations whose rows 2 (the view ray in the model frame) are a Fibonacci sphere."""
    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    phi = np.pi * (1.0 + 5.0**0.5) * i
    r = np.sqrt(1.0 - z * z)
    v = np.stack([r * np.cos(phi), r * np.sin(phi), z], 1)
    helper = np.where(np.abs(v[:, :1]) < 0.9, np.array([[1.0, 0.0, 0.0]]), np.array([[0.0, 1.0, 0.0]]))
    a = np.cross(v, helper)
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    return np.stack([a, np.cross(v, a), v], 1)  # rows: a, v x a, v (right-handed)


def _visible_centroids(grid: np.ndarray, points: np.ndarray, cell_m: float, chunk: int = 256) -> np.ndarray:
    """(N, 3) centroid of the model points seen from each rotation (model frame).

    A point z-buffer: each rotated point falls into a square cell of the image plane (an
    orthographic view, fine for an object a few centimetres across at half a metre), and the
    nearest point of each cell is seen. One point per cell is how pixels sample the surface, and
    the z-buffer keeps a mug's inside and far side out of the centroid.
    """
    out = np.empty((len(grid), 3))
    for a in range(0, len(grid), chunk):
        R = grid[a : a + chunk]
        x = np.einsum("nij,sj->nsi", R, points)  # (n, S, 3) camera-frame directions
        cu = np.floor(x[..., 0] / cell_m).astype(np.int64)
        cv = np.floor(x[..., 1] / cell_m).astype(np.int64)
        cu -= cu.min()
        cv -= cv.min()
        span = int(max(cu.max(), cv.max())) + 1
        key = (np.arange(len(R))[:, None] * span + cv) * span + cu  # (n, S) one cell of one view
        order = np.lexsort((x[..., 2].ravel(), key.ravel()))
        k = key.ravel()[order]
        first = order[np.r_[True, k[1:] != k[:-1]]]  # the nearest point of each cell
        view = first // len(points)
        seen = points[first % len(points)]
        counts = np.bincount(view, minlength=len(R))
        sums = np.stack([np.bincount(view, seen[:, i], minlength=len(R)) for i in range(3)], 1)
        out[a : a + chunk] = sums / np.maximum(counts, 1)[:, None]
    return out


def _refine_batch(
    model: FitModel, R: np.ndarray, t: np.ndarray, p: np.ndarray, iterations: int, huber_m: float
) -> tuple[np.ndarray, np.ndarray]:
    """Point-to-plane Gauss-Newton of C poses at once, correspondences looked up in the voxel grid.

    The same linearised step as :func:`uni6d.refine.refine_pose_icp` (Huber weights, back faces
    dropped) for (C, 3, 3), (C, 3) poses on (M, 3) observed points, vectorised over the
    candidates; the winner is then refined by that ICP itself. Returns the refined R (each
    projected back onto SO(3)) and t.
    """
    R, t = R.copy(), t.copy()
    rays = (p / np.linalg.norm(p, axis=1, keepdims=True))[None]
    for _ in range(iterations):
        q = np.matmul(p[None] - t[:, None], R)  # (C, M, 3) model frame: rows of R^T (p - t)
        g = (q - model.origin) / model.cfg.voxel_m + 0.5
        np.clip(g, 0, model.shape - 1, out=g)
        idx = g.astype(np.int64)
        j = model.nearest[(idx[..., 0] * model.shape[1] + idx[..., 1]) * model.shape[2] + idx[..., 2]]
        ok = j >= 0
        m, n = model.dense_points[np.maximum(j, 0)], model.dense_normals[np.maximum(j, 0)]
        if model.oriented:  # the sensor sees front faces only
            ok &= (np.matmul(n, R.transpose(0, 2, 1)) * rays).sum(-1) < 0
        r = ((q - m) * n).sum(-1)
        w = np.where(np.abs(r) <= huber_m, 1.0, huber_m / np.maximum(np.abs(r), 1e-12)) * ok
        J = np.concatenate([np.cross(q, n), n], -1)  # (C, M, 6) d r / d (omega, delta)
        Jw = J * w[..., None]
        A = np.matmul(Jw.transpose(0, 2, 1), J) + 1e-6 * np.eye(6)
        b = -np.matmul(Jw.transpose(0, 2, 1), r[..., None])
        x = np.linalg.solve(A, b)[..., 0]
        R = np.matmul(R, _rodrigues_batch(x[:, :3]).transpose(0, 2, 1))  # R' = R Rd^T (refine_pose_icp)
        t = t - np.matmul(R, x[:, 3:, None])[..., 0]  # t' = t - R' delta
    return np.stack([project_to_so3(r) for r in R]), t


def _rodrigues_batch(w: np.ndarray) -> np.ndarray:
    """(C, 3) axis-angle -> (C, 3, 3) rotations (numpy; the small steps of one Gauss-Newton update)."""
    theta = np.linalg.norm(w, axis=1)
    k = w / np.maximum(theta, 1e-12)[:, None]
    Kx = np.zeros((len(w), 3, 3))
    Kx[:, 0, 1], Kx[:, 0, 2], Kx[:, 1, 2] = -k[:, 2], k[:, 1], -k[:, 0]
    Kx -= Kx.transpose(0, 2, 1)
    s, c = np.sin(theta)[:, None, None], np.cos(theta)[:, None, None]
    return np.eye(3) + s * Kx + (1 - c) * (Kx @ Kx)


def _subsample(points: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    return points if len(points) <= n else points[rng.choice(len(points), n, replace=False)]


def fit_pose_depth(
    observed: np.ndarray,
    depth_m: np.ndarray,
    K: np.ndarray,
    R_init: np.ndarray,
    t_init: np.ndarray,
    model: FitModel,
    seed: int = 0,
) -> DepthFitResult:
    """Fit the object's pose to its observed depth points (module docstring).

    Args:
        observed: (M, 3) camera-frame points of the instance's mask, metres
            (:func:`uni6d.refine.observed_points` of the raw depth).
        depth_m: (H, W) the frame's raw depth, metres, 0 = missing (for the free-space term).
        K: (3, 3) intrinsics, pixels.
        R_init, t_init: the network's pose (3, 3) and (3,) metres; its translation anchors the
            search, and the pose itself is one of the ICP candidates.
        model: the object's :class:`FitModel`.
        seed: for the point subsamples.

    Returns:
        :class:`DepthFitResult`; with fewer observed points than the ICP's ``min_inliers`` the
        input pose comes back, ``accepted`` False.
    """
    cfg = model.cfg
    R0 = np.asarray(R_init, np.float64).reshape(3, 3)
    t0 = np.asarray(t_init, np.float64).reshape(3)
    p = np.asarray(observed, np.float64).reshape(-1, 3)
    depth = _padded(depth_m)
    K = np.asarray(K, np.float64)
    if len(p) < cfg.icp.min_inliers:
        return DepthFitResult(R0.copy(), t0.copy(), float("nan"), False)
    rng = np.random.default_rng(seed)
    c_obs = p.mean(0)
    fine = _subsample(p, cfg.rescore_points, rng)

    # 1. the grid, translations re-centred: t_n = c_obs - R_n c_vis_n, kept near the network's
    coarse = _subsample(p, cfg.coarse_points, rng) - c_obs
    t_grid = c_obs - np.einsum("nij,nj->ni", model.grid, model.c_vis)
    shift = t_grid - t0
    norm = np.linalg.norm(shift, axis=1, keepdims=True)
    t_grid = t0 + shift * np.minimum(1.0, cfg.max_shift_m / np.maximum(norm, 1e-12))
    # model frame, voxel units: q = R^T (p - c_obs) + R^T (c_obs - t), one GEMM for every rotation
    n = len(model.grid)
    q = (model.grid_t_vox @ coarse.T.astype(np.float32)).reshape(n, 3, len(coarse))
    offset = np.einsum("nji,nj->ni", model.grid, c_obs - t_grid)
    q += ((offset - model.origin) / cfg.voxel_m + 0.5).astype(np.float32)[:, :, None]
    x = model.posed + t_grid.astype(np.float32)[:, :, None]
    scores = model._surface_cost_vox(q) + cfg.free_space_weight * model.free_space_cost(x, depth, K)

    # 2. the best rotations again with more points, with the network's own pose among them, each
    #    first brought into its basin by a few point-to-plane steps (prerefine_iterations); then
    #    the distinct candidates modulo symmetry
    top = np.argsort(scores)[: cfg.rescore]
    pool_R = np.concatenate([model.grid[top], R0[None]])
    pool_t = np.concatenate([t_grid[top], t0[None]])
    if cfg.prerefine_iterations:
        few = _subsample(p, cfg.prerefine_points, rng)
        pool_R, pool_t = _refine_batch(model, pool_R, pool_t, few, cfg.prerefine_iterations, cfg.icp.huber_m)
    order = np.argsort(model.score(pool_R, pool_t, fine, depth, K), kind="stable")

    ordered = pool_R[order]
    near = model.symmetric_angle_deg(ordered, ordered) < cfg.nms_deg  # (P, P), once
    chosen: list[int] = []
    for k in range(len(order)):
        if not near[k, chosen].any():  # not an equivalent (modulo symmetry) of one already chosen
            chosen.append(k)
            if len(chosen) == cfg.icp_candidates:
                break
    chosen = [int(order[k]) for k in chosen]

    # 3. all candidates refined at once (voxel-lookup point-to-plane steps), the best by the same
    #    score refined by the ICP of uni6d.refine and kept if it scores no worse
    icp_points = _subsample(p, cfg.icp.max_points, rng)
    R_c, t_c = _refine_batch(model, pool_R[chosen], pool_t[chosen], icp_points, cfg.batch_iterations, cfg.icp.huber_m)
    batch_scores = model.score(R_c, t_c, fine, depth, K)
    k = int(np.argmin(batch_scores))
    res = refine_pose_icp(R_c[k], t_c[k], p, model.surface, cfg.icp, seed=seed)
    final = float(model.score(res.R[None], res.t[None], fine, depth, K)[0])
    best_R, best_t, best_score = (
        (res.R, res.t, final) if final <= batch_scores[k] else (R_c[k], t_c[k], float(batch_scores[k]))
    )
    return DepthFitResult(np.asarray(best_R), np.asarray(best_t), best_score, True)
