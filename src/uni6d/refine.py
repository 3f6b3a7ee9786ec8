"""Optional depth refinement: point-to-plane ICP of the object model on the masked depth points.

The method itself has no post-processing (SPEC: Uni6Dv2 regresses the pose directly); this is an
opt-in step after it (``PoseEstimator(..., refine="icp")``, ``uni6d evaluate --refine icp``) that
users of this field often ask for, with its gain and cost measured in docs/benchmarks.md.

Why our own implementation and not Open3D's: the problem is small (a few hundred to a few
thousand points per instance, ~10 Gauss-Newton steps of a 6x6 system), scipy's ``cKDTree``
(already a dependency) gives the correspondences, and Open3D would add a ~100 MB binary
dependency for one function. What is written here is the textbook algorithm (Chen & Medioni
1992; linearised point-to-plane, Low 2004) with the robust details a depth sensor needs:

- the observed points (camera frame) move into the model frame, so the KD-tree of the model is
  built once per object and reused for every frame;
- correspondences beyond ``max_distance_m`` are dropped, and so are model points whose normal
  faces away from the camera (the sensor sees only front faces; with a mesh the normals are
  oriented outwards);
- Huber weights (``huber_m``) on the point-to-plane residuals;
- a refinement that ends with too few inliers, or that moves the pose by more than
  ``max_shift_m``, is rejected and the input pose is kept (``IcpResult.accepted``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from uni6d.geometry.rotations import project_to_so3

__all__ = ["REFINEMENTS", "IcpConfig", "IcpResult", "ModelSurface", "refine_pose_icp", "observed_points"]

REFINEMENTS = ("none", "icp", "fit")
"""The post-processing choices of :class:`uni6d.PoseEstimator` and ``--refine``: none (the
method), point-to-plane ICP from the network's pose (here), or the depth fit [ours]
(:mod:`uni6d.inference.depth_fit`). Light to import: the CLI reads it to build its flags."""


@dataclass(frozen=True)
class IcpConfig:
    """Point-to-plane ICP settings (defaults for table-top objects at 0.3-1.5 m)."""

    iterations: int = 20
    max_distance_m: float = 0.02
    huber_m: float = 0.005
    max_points: int = 1500
    min_inliers: int = 30
    max_shift_m: float = 0.05
    tolerance: float = 1e-6

    def __post_init__(self) -> None:
        for name in ("max_distance_m", "huber_m", "max_shift_m", "tolerance"):
            if not getattr(self, name) > 0:
                raise ValueError(f"IcpConfig.{name} must be > 0, got {getattr(self, name)!r}")
        for name in ("iterations", "max_points", "min_inliers"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"IcpConfig.{name} must be an int >= 1, got {value!r}")


@dataclass(frozen=True)
class IcpResult:
    """The refined pose and how the refinement went."""

    R: np.ndarray
    t: np.ndarray
    accepted: bool
    iterations: int
    inliers: int
    rmse_m: float


class ModelSurface:
    """Surface points with normals of one object model and their KD-tree (model frame, metres).

    A mesh is sampled uniformly by area (seeded) and takes its face normals, oriented outwards;
    a point-cloud model takes PCA normals of 16 neighbours, whose sign is unknown (the
    facing test is then skipped).
    """

    def __init__(self, model, n_points: int = 3000, seed: int = 0) -> None:
        from scipy.spatial import cKDTree

        if model.faces is not None and len(model.faces):
            import trimesh

            mesh = trimesh.Trimesh(np.asarray(model.vertices), np.asarray(model.faces), process=False)
            points, faces = trimesh.sample.sample_surface(mesh, n_points, seed=seed)
            self.points = np.asarray(points, np.float64)
            self.normals = np.asarray(mesh.face_normals[faces], np.float64)
            self.oriented = True
        else:
            self.points = np.asarray(model.points, np.float64)
            self.normals = _pca_normals(self.points)
            self.oriented = False
        self.tree = cKDTree(self.points)


def _pca_normals(points: np.ndarray, k: int = 16) -> np.ndarray:
    from scipy.spatial import cKDTree

    _, idx = cKDTree(points).query(points, k=min(k, len(points)))
    nbrs = points[idx] - points[idx].mean(1, keepdims=True)
    _, _, vt = np.linalg.svd(nbrs, full_matrices=False)
    return vt[:, -1]


def observed_points(depth_m: np.ndarray, mask: np.ndarray, K: np.ndarray) -> np.ndarray:
    """(M, 3) camera-frame points of the mask's pixels with valid depth (metres)."""
    v, u = np.nonzero(np.asarray(mask, bool) & (np.asarray(depth_m) > 0))
    z = np.asarray(depth_m, np.float64)[v, u]
    K = np.asarray(K, np.float64)
    x = (u - K[0, 2]) * z / K[0, 0]
    y = (v - K[1, 2]) * z / K[1, 1]
    return np.stack([x, y, z], 1)


def _rodrigues(w: np.ndarray) -> np.ndarray:
    theta = float(np.linalg.norm(w))
    if theta < 1e-12:
        return np.eye(3)
    k = w / theta
    Kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(theta) * Kx + (1 - np.cos(theta)) * Kx @ Kx


def refine_pose_icp(
    R: np.ndarray,
    t: np.ndarray,
    observed: np.ndarray,
    surface: ModelSurface,
    cfg: IcpConfig = IcpConfig(),
    seed: int = 0,
) -> IcpResult:
    """Refine ``x_cam = R @ x_model + t`` so the model surface fits the observed points.

    Args:
        R, t: the initial pose (3, 3) and (3,) metres.
        observed: (M, 3) camera-frame points of the instance (:func:`observed_points`).
        surface: the object's :class:`ModelSurface`.
        seed: for the subsample of ``cfg.max_points`` observed points.
    """
    R0, t0 = np.asarray(R, np.float64), np.asarray(t, np.float64)
    p = np.asarray(observed, np.float64).reshape(-1, 3)
    if len(p) > cfg.max_points:
        p = p[np.random.default_rng(seed).choice(len(p), cfg.max_points, replace=False)]
    keep = IcpResult(R0.copy(), t0.copy(), False, 0, 0, float("nan"))
    if len(p) < cfg.min_inliers:
        return keep
    Rc, tc = R0.copy(), t0.copy()
    rays = p / np.linalg.norm(p, axis=1, keepdims=True)
    inliers, rmse, it = 0, float("nan"), 0
    for it in range(1, cfg.iterations + 1):
        q = (p - tc) @ Rc  # model frame: R^T (p - t), row-wise
        dist, j = surface.tree.query(q, distance_upper_bound=cfg.max_distance_m)
        ok = np.isfinite(dist)
        if surface.oriented:
            ok &= np.einsum("ij,ij->i", surface.normals[np.minimum(j, len(surface.points) - 1)] @ Rc.T, rays) < 0
        inliers = int(ok.sum())
        if inliers < cfg.min_inliers:
            return keep
        qi, m, n = q[ok], surface.points[j[ok]], surface.normals[j[ok]]
        r = np.einsum("ij,ij->i", qi - m, n)
        rmse = float(np.sqrt(np.mean(r**2)))
        w = np.where(np.abs(r) <= cfg.huber_m, 1.0, cfg.huber_m / np.maximum(np.abs(r), 1e-12))
        J = np.concatenate([np.cross(qi, n), n], 1)  # d r / d (omega, delta)
        A = (J * w[:, None]).T @ J
        b = -(J * w[:, None]).T @ r
        try:
            x = np.linalg.solve(A + 1e-9 * np.eye(6), b)
        except np.linalg.LinAlgError:
            return keep
        Rd = _rodrigues(x[:3])
        # q' = Rd q + delta = R'^T (p - t')  =>  R' = R Rd^T, t' = t - R' delta
        Rc = Rc @ Rd.T
        tc = tc - Rc @ x[3:]
        if np.linalg.norm(x[:3]) < cfg.tolerance and np.linalg.norm(x[3:]) < cfg.tolerance:
            break
    Rc = project_to_so3(Rc)  # re-orthonormalise the accumulated product
    if np.linalg.norm(tc - t0) > cfg.max_shift_m:
        return IcpResult(R0.copy(), t0.copy(), False, it, inliers, rmse)
    return IcpResult(Rc, tc, True, it, inliers, rmse)
