"""Materials, textures, gloss and cast shadows of the ``hard`` domain (issue 24; SPEC §6 [ours]).

The clean renders are flat-shaded Phong with one colour per face and no shadows, which is
what the step-2 networks learn from. Real scenes differ: the same kind of object comes in
other colours and prints, some surfaces are glossy, and objects cast shadows. These effects
are applied to a rendered frame *in the image*, from what the renderer knows exactly about
each pixel: which mesh it shows, which face (so the exact surface normal), and its depth
(so the exact 3D point). pybullet's TinyRenderer has no per-pixel materials and its shadow map
does not follow our cropped, K-exact projection, so this is written here.

Per scene (:func:`draw_scene_looks`, one draw per mesh of the layout, kept over its views: the
objects of a scene keep their material while the camera moves):

- **Colour** (``hue_shift_deg``, ``saturation_scale``, ``value_scale``): the shaded pixels of a
  mesh are turned in hue by ``U(-h, h)`` degrees and scaled in saturation and value, in HSV.
- **Texture** (``texture_prob``, ``texture_contrast``, ``texture_period_m``): with that
  probability a mesh gets a print anchored to its surface: the colour is scaled by ``1 + c
  (w / 3) sum_k sin(2 pi f_k . x + phi_k)``, x the pixel's point in the mesh's own frame
  (metres), three random directions f_k of random period, a random channel weight w: stripes,
  checks or blobs that move with the object.
- **Gloss** (``gloss_prob``, ``gloss_strength``, ``gloss_shininess``): with that probability
  a mesh is glossy: a Blinn-Phong highlight ``s max(0, n . h)^p`` of the light's colour is
  added, n the exact face normal, h the half vector of the light and the view ray. Where the
  highlight exceeds ``gloss_dropout_level`` the depth goes missing with ``gloss_dropout_prob``
  (a specular surface returns the projector's light away from the camera). Meshes that draw
  no gloss stay as matte as the renderer made them.

Per view (:func:`apply_looks`):

- **Cast shadows** (``shadow_strength``): a screen-space shadow test. From each pixel's 3D
  point, ``shadow_steps`` points are taken along the direction to the light up to
  ``shadow_distance_m``; the pixel is in shadow when one of them lies behind a visible surface
  by less than ``shadow_thickness_m`` (an occluder seen by the camera). Shadowed pixels are
  darkened by ``U(lo, hi)``, with a one-pixel penumbra. Surfaces hidden from the camera cast
  no shadow (the limit of any screen-space method); the renderer's own diffuse term already
  darkens surfaces that face away from the light.

Every value of 0 (``(1, 1)`` for the scales, ``(0, 0)`` for the shadow) switches its effect
off, and an effect that is off draws nothing from the generator.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from uni6d.geometry import depth_to_points
from uni6d.geometry.checks import check_rng, is_int, is_real
from uni6d.render import Light
from uni6d.synth.scene import _error, _range  # the synth configs' own checks

__all__ = [
    "AppearanceConfig",
    "MeshLook",
    "SceneLooks",
    "draw_scene_looks",
    "apply_looks",
    "cast_shadows",
]


_OWN = "AppearanceConfig"


@dataclass(frozen=True)
class AppearanceConfig:
    """The materials, prints, gloss and shadows of a domain (module docstring for the model).

    Attributes:
        hue_shift_deg: each mesh's hue turns by ``U(-h, h)`` degrees per scene, [0, 180]; 0 = off.
        saturation_scale, value_scale: (min, max) HSV scale per mesh and scene; (1, 1) = off.
        texture_prob: probability that a mesh gets a print, [0, 1]; 0 = off.
        texture_contrast: (min, max) of the print's contrast c, [0, 1].
        texture_period_m: (min, max) period of each of its three waves, metres.
        gloss_prob: probability that a mesh is glossy, [0, 1]; 0 = off.
        gloss_strength: (min, max) of the highlight's peak s, [0, 4] (1 adds the light's full
            colour at the peak).
        gloss_shininess: (min, max) Blinn-Phong exponent p, [1, 1000].
        gloss_dropout_level: highlights above this level may lose their depth, (0, 4].
        gloss_dropout_prob: their probability of losing it, [0, 1]; 0 = off.
        shadow_strength: (min, max) darkening of the cast shadows per view, [0, 1]; (0, 0) = off.
        shadow_distance_m: how far towards the light an occluder is looked for, metres.
        shadow_steps: points tested along that segment, [1, 256].
        shadow_thickness_m: an occluder is at most this thick behind its visible surface.
    """

    hue_shift_deg: float = 0.0
    saturation_scale: tuple[float, float] = (1.0, 1.0)
    value_scale: tuple[float, float] = (1.0, 1.0)
    texture_prob: float = 0.0
    texture_contrast: tuple[float, float] = (0.2, 0.6)
    texture_period_m: tuple[float, float] = (0.01, 0.05)
    gloss_prob: float = 0.0
    gloss_strength: tuple[float, float] = (0.3, 1.0)
    gloss_shininess: tuple[float, float] = (10.0, 80.0)
    gloss_dropout_level: float = 0.5
    gloss_dropout_prob: float = 0.0
    shadow_strength: tuple[float, float] = (0.0, 0.0)
    shadow_distance_m: float = 0.25
    shadow_steps: int = 24
    shadow_thickness_m: float = 0.08

    def __post_init__(self) -> None:
        if not (is_real(self.hue_shift_deg) and 0 <= self.hue_shift_deg <= 180):
            raise _error(_OWN, "hue_shift_deg", "a number in [0, 180] (degrees)", self.hue_shift_deg)
        for name in ("texture_prob", "gloss_prob", "gloss_dropout_prob"):
            value = getattr(self, name)
            if not (is_real(value) and 0 <= value <= 1):
                raise _error(_OWN, name, "a probability in [0, 1]", value)
        for name, lo, hi in (
            ("saturation_scale", 0.0, 4.0),
            ("value_scale", 0.0, 4.0),
            ("texture_contrast", 0.0, 1.0),
            ("texture_period_m", 1e-4, 10.0),
            ("gloss_strength", 0.0, 4.0),
            ("gloss_shininess", 1.0, 1000.0),
            ("shadow_strength", 0.0, 1.0),
        ):
            object.__setattr__(self, name, _range(_OWN, name, getattr(self, name), lo, hi))
        if not (is_real(self.gloss_dropout_level) and 0 < self.gloss_dropout_level <= 4):
            raise _error(_OWN, "gloss_dropout_level", "a number in (0, 4]", self.gloss_dropout_level)
        for name in ("shadow_distance_m", "shadow_thickness_m"):
            value = getattr(self, name)
            if not (is_real(value) and math.isfinite(value) and value > 0):
                raise _error(_OWN, name, "a finite number > 0 (metres)", value)
        if not (is_int(self.shadow_steps) and 1 <= self.shadow_steps <= 256):
            raise _error(_OWN, "shadow_steps", "an int in [1, 256]", self.shadow_steps)

    @property
    def active(self) -> bool:
        """Whether any effect is on (an inactive config leaves every frame as rendered)."""
        return bool(
            self.hue_shift_deg > 0
            or self.saturation_scale != (1.0, 1.0)
            or self.value_scale != (1.0, 1.0)
            or self.texture_prob > 0
            or self.gloss_prob > 0
            or self.shadow_strength[1] > 0
        )


@dataclass(frozen=True)
class MeshLook:
    """The material one mesh has in one scene (:func:`draw_scene_looks`).

    Attributes:
        hue_deg, saturation, value: the HSV change (0, 1, 1 = none).
        wave_vectors: (3, 3) rows f_k, cycles per metre in the mesh frame, or None (no print).
        wave_phases: (3,) radians. texture_weight: (3,) per-channel c w of the print.
        gloss_strength, gloss_shininess: the highlight (strength 0 = matte).
    """

    hue_deg: float = 0.0
    saturation: float = 1.0
    value: float = 1.0
    wave_vectors: np.ndarray | None = None
    wave_phases: np.ndarray | None = None
    texture_weight: np.ndarray | None = None
    gloss_strength: float = 0.0
    gloss_shininess: float = 1.0


@dataclass(frozen=True)
class SceneLooks:
    """What :func:`uni6d.synth.scene.render_view` needs to apply a scene's looks.

    Attributes:
        config: the domain's appearance. looks: per mesh id (:func:`draw_scene_looks`).
        normals_of: per mesh id, its (F, 3) model-frame face normals (:func:`uni6d.geometry.mesh_face_normals`).
    """

    config: AppearanceConfig
    looks: Mapping[int, MeshLook]
    normals_of: Mapping[int, np.ndarray]


def draw_scene_looks(
    rng: np.random.Generator, mesh_ids: Sequence[int], config: AppearanceConfig
) -> dict[int, MeshLook]:
    """One :class:`MeshLook` per distinct mesh id of a scene, drawn mesh by mesh in the order
    given; an effect that is off draws nothing."""
    check_rng(rng)
    if not isinstance(config, AppearanceConfig):
        raise TypeError(f"config must be an AppearanceConfig, got {type(config).__name__}")
    looks: dict[int, MeshLook] = {}
    for mesh_id in mesh_ids:
        if int(mesh_id) in looks:
            continue
        hue = float(rng.uniform(-config.hue_shift_deg, config.hue_shift_deg)) if config.hue_shift_deg > 0 else 0.0
        sat = float(rng.uniform(*config.saturation_scale)) if config.saturation_scale != (1.0, 1.0) else 1.0
        val = float(rng.uniform(*config.value_scale)) if config.value_scale != (1.0, 1.0) else 1.0
        waves = phases = weight = None
        if config.texture_prob > 0 and rng.random() < config.texture_prob:
            directions = rng.standard_normal((3, 3))
            directions /= np.linalg.norm(directions, axis=1, keepdims=True)
            waves = directions / rng.uniform(*config.texture_period_m, size=(3, 1))
            phases = rng.uniform(0.0, 2.0 * math.pi, size=3)
            weight = float(rng.uniform(*config.texture_contrast)) * rng.uniform(0.5, 1.0, size=3)
        strength, shininess = 0.0, 1.0
        if config.gloss_prob > 0 and rng.random() < config.gloss_prob:
            strength = float(rng.uniform(*config.gloss_strength))
            shininess = float(rng.uniform(*config.gloss_shininess))
        looks[int(mesh_id)] = MeshLook(hue, sat, val, waves, phases, weight, strength, shininess)
    return looks


def cast_shadows(
    depth_m: np.ndarray,
    K: np.ndarray,
    light_direction: Sequence[float],
    distance_m: float = 0.25,
    steps: int = 24,
    thickness_m: float = 0.08,
) -> np.ndarray:
    """(H, W) bool: the pixels whose surface a visible occluder hides from a directional light.

    Args:
        depth_m: (H, W) exact depth, metres, 0 = nothing.
        K: (3, 3) intrinsics. light_direction: (3,) direction *towards* the light, camera frame.
        distance_m, steps, thickness_m: the march (:class:`AppearanceConfig`).
    """
    z = np.asarray(depth_m, np.float64)
    valid = np.isfinite(z) & (z > 0)
    h, w = z.shape
    direction = np.asarray(light_direction, np.float64)
    direction = direction / np.linalg.norm(direction)
    points = depth_to_points(np.where(valid, z, 0.0), K)[valid]  # (N, 3)
    shadow = np.zeros(len(points), bool)
    # the first step clears the surface itself: a pixel's footprint and the z-buffer's rounding
    for k in range(1, steps + 1):
        q = points + (distance_m * k / steps) * direction
        ahead = ~shadow & (q[:, 2] > 1e-6)
        qz = np.where(ahead, q[:, 2], 1.0)
        u = np.rint(K[0, 0] * q[:, 0] / qz + K[0, 1] * q[:, 1] / qz + K[0, 2]).astype(np.int64)
        v = np.rint(K[1, 1] * q[:, 1] / qz + K[1, 2]).astype(np.int64)
        inside = ahead & (u >= 0) & (u < w) & (v >= 0) & (v < h)
        seen = np.zeros(len(points))
        seen[inside] = z[v[inside], u[inside]]
        margin = 0.002 + 0.004 * qz  # a few z-buffer and pixel-footprint steps
        blocked = inside & (seen > 0) & (seen < qz - margin) & (seen > qz - thickness_m)
        shadow |= blocked
    out = np.zeros((h, w), bool)
    out[valid] = shadow
    return out


def apply_looks(
    rgb: np.ndarray,
    depth_m: np.ndarray,
    instance: np.ndarray,
    face: np.ndarray,
    objects: Sequence[tuple[int, np.ndarray, np.ndarray]],
    looks: Mapping[int, MeshLook],
    normals_of: Mapping[int, np.ndarray],
    K: np.ndarray,
    light: Light,
    rng: np.random.Generator,
    config: AppearanceConfig,
) -> tuple[np.ndarray, np.ndarray]:
    """Apply the looks of a scene and a view's cast shadows to one rendered frame.

    Args:
        rgb: (H, W, 3) uint8 render (anything on pixels that show nothing is left alone).
        depth_m: (H, W) its exact depth, metres. instance: (H, W) int index into ``objects``
            (-1 = nothing). face: (H, W) int face index of that mesh.
        objects: the ``(mesh_id, R_m2c, t_m2c)`` rendered.
        looks: per mesh id (:func:`draw_scene_looks`); meshes without one stay as rendered.
        normals_of: per mesh id, its (F, 3) model-frame face normals (:func:`uni6d.geometry.mesh_face_normals`).
        K: (3, 3) intrinsics. light: the view's light. rng: draws the shadow's darkening and
            the gloss dropouts.
        config: the domain's appearance.

    Returns:
        The new (H, W, 3) uint8 image and an (H, W) bool map of pixels whose depth a
        highlight took (:class:`AppearanceConfig`, ``gloss_dropout_*``).
    """
    check_rng(rng)
    image = rgb.astype(np.float32)
    dropout = np.zeros(depth_m.shape, bool)
    points = depth_to_points(np.where(depth_m > 0, depth_m, 0.0), K)
    to_light = np.asarray(light.direction, np.float64)
    to_light = to_light / np.linalg.norm(to_light)
    colour = np.asarray(light.color, np.float32)
    for index, (mesh_id, R, t) in enumerate(objects):
        look = looks.get(int(mesh_id))
        if look is None:
            continue
        mask = (instance == index) & (depth_m > 0)
        if not mask.any():
            continue
        pixels = image[mask]  # (N, 3)
        if look.hue_deg or look.saturation != 1.0 or look.value != 1.0:
            hsv = cv2.cvtColor((pixels / 255.0)[None].astype(np.float32), cv2.COLOR_RGB2HSV)[0]
            hsv[:, 0] = np.mod(hsv[:, 0] + look.hue_deg, 360.0)
            hsv[:, 1] = np.clip(hsv[:, 1] * look.saturation, 0.0, 1.0)
            hsv[:, 2] = hsv[:, 2] * look.value
            pixels = cv2.cvtColor(hsv[None], cv2.COLOR_HSV2RGB)[0] * 255.0
        camera_points = points[mask]
        if look.wave_vectors is not None:
            model_points = (camera_points - np.asarray(t, np.float64)) @ np.asarray(R, np.float64)  # R^T (x - t)
            waves = np.sin(2.0 * math.pi * model_points @ look.wave_vectors.T + look.wave_phases).mean(axis=1)
            pixels = pixels * (1.0 + waves[:, None] * look.texture_weight[None, :]).astype(np.float32)
        if look.gloss_strength > 0:
            n = np.asarray(normals_of[int(mesh_id)], np.float64)[face[mask]] @ np.asarray(R, np.float64).T
            view = -camera_points / np.linalg.norm(camera_points, axis=1, keepdims=True)
            half = view + to_light
            half /= np.maximum(np.linalg.norm(half, axis=1, keepdims=True), 1e-12)
            facing = (n * view).sum(axis=1) > 0
            spec = (
                look.gloss_strength
                * np.where(facing, np.maximum((n * half).sum(axis=1), 0.0), 0.0) ** look.gloss_shininess
            )
            pixels = pixels + (255.0 * spec)[:, None].astype(np.float32) * colour[None, :]
            if config.gloss_dropout_prob > 0:
                hot = spec > config.gloss_dropout_level
                take = np.zeros(len(spec), bool)
                take[hot] = rng.random(int(hot.sum())) < config.gloss_dropout_prob
                dropout[mask] = take
        image[mask] = pixels
    lo, hi = config.shadow_strength
    if hi > 0:
        shadow = cast_shadows(
            depth_m, K, to_light, config.shadow_distance_m, config.shadow_steps, config.shadow_thickness_m
        )
        strength = float(rng.uniform(lo, hi))
        soft = cv2.GaussianBlur(shadow.astype(np.float32), (3, 3), 0.8)
        image *= (1.0 - strength * soft)[..., None]
    return np.clip(np.rint(image), 0, 255).astype(np.uint8), dropout
