"""Analytic RGB-D scenes with exact depth, normals and masks (ray-cast in closed form).

A support plane carrying spheres and upright cylinders ("cans"), seen by a pinhole camera.
Every pixel's ray is intersected with each primitive in closed form, so depth, surface normal
and instance label are exact: the ground truth for testing hole completion and normals, and a
dependency-free scene for the demo and the preprocessing benchmark. (The physically simulated,
mesh-based generator of SPEC §6 lives beside this module; this one exists because it is exact.)

Conventions: OpenCV camera frame, metres, pixel centres at integer (u, v).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["Sphere", "Cylinder", "AnalyticScene", "RenderedScene", "render_scene", "default_scene", "punch_holes"]


@dataclass(frozen=True)
class Sphere:
    """A sphere: ``centre`` (3,) m camera frame, ``radius`` m, ``rgb`` albedo in [0, 1]."""

    centre: tuple[float, float, float]
    radius: float
    rgb: tuple[float, float, float] = (0.8, 0.2, 0.2)


@dataclass(frozen=True)
class Cylinder:
    """A closed-top cylinder standing on ``base`` (3,) m along the unit ``axis`` (3,), camera frame."""

    base: tuple[float, float, float]
    axis: tuple[float, float, float]
    radius: float
    height: float
    rgb: tuple[float, float, float] = (0.2, 0.4, 0.8)

    def pose(self) -> tuple[np.ndarray, np.ndarray]:
        """Model-to-camera pose of the cylinder whose model frame has z along the axis and the
        origin at mid-height (the frame of ``trimesh.creation.cylinder``): (R (3,3), t (3,) m)."""
        z = np.asarray(self.axis, float) / np.linalg.norm(self.axis)
        helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        x = np.cross(helper, z)
        x /= np.linalg.norm(x)
        y = np.cross(z, x)
        R = np.stack([x, y, z], axis=1)
        t = np.asarray(self.base, float) + z * self.height / 2
        return R, t


@dataclass(frozen=True)
class AnalyticScene:
    """Camera, support plane and objects. Label 0 is the plane, i >= 1 the i-th object."""

    K: np.ndarray
    height: int
    width: int
    plane_point: tuple[float, float, float]
    plane_normal: tuple[float, float, float]
    objects: tuple = field(default_factory=tuple)
    light_dir: tuple[float, float, float] = (0.3, 0.6, 1.0)  # direction light travels


@dataclass(frozen=True)
class RenderedScene:
    """Exact render: rgb (H,W,3) uint8, depth_m (H,W) float32 (0 = no surface), normals (H,W,3)
    float32 unit, camera frame, towards the camera (0 where no surface), labels (H,W) int
    (-1 = no surface, 0 = plane, i = objects[i-1])."""

    rgb: np.ndarray
    depth_m: np.ndarray
    normals: np.ndarray
    labels: np.ndarray
    K: np.ndarray


def _smallest_positive_root(a, b, c):
    """Smallest root > 0 of a s^2 + b s + c = 0 per ray, inf where none (a > 0)."""
    disc = b * b - 4 * a * c
    ok = disc >= 0
    sq = np.sqrt(np.where(ok, disc, 0.0))
    s1 = (-b - sq) / (2 * a)
    s2 = (-b + sq) / (2 * a)
    s = np.where(s1 > 1e-9, s1, np.where(s2 > 1e-9, s2, np.inf))
    return np.where(ok, s, np.inf)


def render_scene(scene: AnalyticScene) -> RenderedScene:
    """Ray-cast ``scene`` exactly. Rays are d = K^-1 (u, v, 1), so the ray parameter is depth Z."""
    h, w = scene.height, scene.width
    Kinv = np.linalg.inv(scene.K)
    u, v = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
    d = np.stack([u, v, np.ones_like(u)], -1) @ Kinv.T  # (H, W, 3), d_z = 1
    best = np.full((h, w), np.inf)
    normals = np.zeros((h, w, 3))
    labels = np.full((h, w), -1, int)

    def take(s, n, label):
        closer = s < best
        best[closer] = s[closer]
        normals[closer] = n[closer]
        labels[closer] = label

    p0 = np.asarray(scene.plane_point, float)
    n_plane = np.asarray(scene.plane_normal, float) / np.linalg.norm(scene.plane_normal)
    denom = d @ n_plane
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.where(np.abs(denom) > 1e-12, (p0 @ n_plane) / denom, np.inf)
    take(np.where(s > 0, s, np.inf), np.broadcast_to(n_plane, d.shape), 0)

    for i, obj in enumerate(scene.objects, start=1):
        if isinstance(obj, Sphere):
            c = np.asarray(obj.centre, float)
            s = _smallest_positive_root((d * d).sum(-1), -2 * (d @ c), c @ c - obj.radius**2)
            p = d * np.where(np.isfinite(s), s, 0.0)[..., None]
            take(s, (p - c) / obj.radius, i)
        elif isinstance(obj, Cylinder):
            a = np.asarray(obj.axis, float) / np.linalg.norm(obj.axis)
            b = np.asarray(obj.base, float)
            d_perp = d - (d @ a)[..., None] * a
            m_perp = -b - (-b @ a) * a
            s = _smallest_positive_root(
                (d_perp * d_perp).sum(-1), 2 * (d_perp @ m_perp), m_perp @ m_perp - obj.radius**2
            )
            s_f = np.where(np.isfinite(s), s, 0.0)
            along = (d * s_f[..., None] - b) @ a
            s = np.where((along >= 0) & (along <= obj.height), s, np.inf)
            radial = d * s_f[..., None] - b - along[..., None] * a
            take(s, radial / obj.radius, i)
            top = b + obj.height * a
            with np.errstate(divide="ignore", invalid="ignore"):
                s_cap = np.where(np.abs(d @ a) > 1e-12, (top @ a) / (d @ a), np.inf)
            p_cap = d * np.where(np.isfinite(s_cap), s_cap, 0.0)[..., None]
            inside = np.linalg.norm(p_cap - top, axis=-1) <= obj.radius
            take(np.where(inside & (s_cap > 0), s_cap, np.inf), np.broadcast_to(a, d.shape), i)
        else:
            raise TypeError(f"scene.objects[{i - 1}] must be a Sphere or Cylinder, got {type(obj).__name__}")

    hit = np.isfinite(best)
    # orient normals towards the camera (the view ray has d . n < 0)
    flip = (normals * d).sum(-1) > 0
    normals[flip] *= -1
    normals[~hit] = 0

    albedo = np.zeros((h, w, 3))
    checker = ((np.floor(u / 16) + np.floor(v / 16)) % 2)[..., None]
    albedo[labels == 0] = (0.55 + 0.25 * checker[labels == 0]) * np.array([0.9, 0.85, 0.7])
    for i, obj in enumerate(scene.objects, start=1):
        albedo[labels == i] = obj.rgb
    towards_light = -np.asarray(scene.light_dir, float) / np.linalg.norm(scene.light_dir)
    shade = 0.35 + 0.65 * np.clip(normals @ towards_light, 0, 1)  # ambient + Lambert
    rgb = np.clip(albedo * shade[..., None] * 255, 0, 255).astype(np.uint8)
    depth = np.where(hit, best, 0.0).astype(np.float32)
    return RenderedScene(rgb=rgb, depth_m=depth, normals=normals.astype(np.float32), labels=labels, K=scene.K.copy())


def default_scene(height: int = 480, width: int = 640) -> AnalyticScene:
    """A tabletop seen obliquely from ~0.8 m: two spheres and two cans on a tilted plane.

    ``K`` is the YCB-Video camera 1 scaled to the requested size.
    """
    s = width / 640.0
    K = np.array(
        [
            [1066.778 * s * 0.6, 0.0, (312.9869 + 0.5) * s - 0.5],
            [0.0, 1067.487 * s * 0.6, (241.3109 + 0.5) * s - 0.5],
            [0.0, 0.0, 1.0],
        ]
    )
    up = np.array([0.0, -0.8, -0.6])  # plane normal pointing up-and-towards the camera
    up /= np.linalg.norm(up)
    p0 = np.array([0.0, 0.05, 0.85])

    def on_plane(x, depth_offset):
        # a point on the plane: move from p0 within the plane
        e1 = np.array([1.0, 0.0, 0.0])
        e2 = np.cross(up, e1)
        return p0 + x * e1 + depth_offset * e2

    objects = (
        Sphere(tuple(on_plane(-0.12, 0.02) + 0.05 * up), 0.05, (0.85, 0.25, 0.2)),
        Sphere(tuple(on_plane(0.13, -0.05) + 0.035 * up), 0.035, (0.3, 0.75, 0.3)),
        Cylinder(tuple(on_plane(0.02, 0.05)), tuple(up), 0.035, 0.10, (0.2, 0.4, 0.85)),
        Cylinder(tuple(on_plane(0.10, 0.12)), tuple(up), 0.03, 0.13, (0.8, 0.7, 0.15)),
    )
    return AnalyticScene(
        K=K, height=height, width=width, plane_point=tuple(p0), plane_normal=tuple(up), objects=objects
    )


def punch_holes(
    depth_m: np.ndarray, labels: np.ndarray, seed: int = 0, n_blobs: int = 6, speckle: float = 0.003
) -> np.ndarray:
    """Sensor-like missing depth on an exact map: elliptic blobs, dropouts at label edges, speckle.

    Args:
        depth_m: (H, W) float32 metres.
        labels: (H, W) int labels of :class:`RenderedScene` (edges between labels drop out).
        seed: RNG seed.

    Returns:
        (H, W) float32 metres with 0 at the holes (a new array).
    """
    rng = np.random.default_rng(seed)
    h, w = depth_m.shape
    out = depth_m.copy()
    v, u = np.mgrid[0:h, 0:w]
    for _ in range(n_blobs):
        cu, cv = rng.uniform(0, w), rng.uniform(0, h)
        ru, rv = rng.uniform(0.01, 0.04) * w, rng.uniform(0.01, 0.04) * h
        out[((u - cu) / ru) ** 2 + ((v - cv) / rv) ** 2 <= 1] = 0
    edge = np.zeros((h, w), bool)
    edge[:, 1:] |= labels[:, 1:] != labels[:, :-1]
    edge[1:, :] |= labels[1:, :] != labels[:-1, :]
    out[edge & (rng.random((h, w)) < 0.7)] = 0
    out[rng.random((h, w)) < speckle] = 0
    return out
