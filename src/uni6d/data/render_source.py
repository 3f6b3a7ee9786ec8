"""Fresh step-2 training views rendered from the CAD models on the fly ([ours], issue 23).

A network learns rotation from ~10^6 fresh views (issue 23); the scenes give ~4x10^4 crops.
:class:`RenderedCropSource` makes a new annotated frame per call, in the process that asks
(each DataLoader worker opens its own renderer), and
:class:`~uni6d.data.pose_dataset.PoseTrainingSet` turns it into a
:class:`~uni6d.data.pose_dataset.PoseSample` through the very code of a scene frame (input
stack, instance crop, 28x28 targets), so ``pose_collate`` and the losses take it unchanged.
Samples are seeded by (seed, epoch, index), not by the worker id, so a run gives the same
samples whatever ``data.num_workers`` is.

One view (:meth:`RenderedCropSource.view`), every draw from the ``rng`` given:

1. the object: a class drawn uniformly; its rotation uniform over SO(3)
   (:func:`uniform_rotations`) or, with ``tabletop_p``, an upright tabletop one
   (:func:`tabletop_rotations`: model +z along the support normal, a uniform yaw, a tilt up to
   ``tilt_deg`` about a random horizontal axis, seen from a camera elevation in
   ``elevation_deg``; the support's stable faces are not searched). Upright suits objects that
   stand on a table; the synthetic scenes are piles, where only 0-15 % of the instances are
   upright (docs/benchmarks.md, "Where the scene rotations lie"), so ``lite_xyz`` draws none;
2. its place: the centre of its model box at a depth uniform in ``distance_m`` on the ray of a
   pixel drawn uniformly among those that keep its bounding sphere inside the image;
3. with ``occluder_p``, another object (uniform class and rotation) in front of part of it; an
   occluder that leaves less than ``min_visib_fract`` visible is dropped (rendered again alone);
4. the camera and background: a random training frame (its RGB, sensor depth and K), or a
   procedural one (a colour gradient across the image with pixel noise, a random tilted plane
   behind the object, the camera of the dataset's first frame);
5. the view's **window** (below): the instance's crop window and the context its inputs need;
6. one render of the objects together (:meth:`~uni6d.render.MeshRenderer.render`) under a
   random :class:`~uni6d.render.Light` (direction, colour, Phong terms; the meshes are grey, so
   the light's colour tints them), pasted over the background, and, with an occluder, one of
   the instance alone (its full mask; without one the render of the instance is that);
7. the sensor noise (``depth_noise``, e.g. :func:`uni6d.synth.noise.apply_depth_noise`) on
   the rendered pixels (scene backgrounds are sensor depth already; procedural ones get it too),
   inside the crop window of the object (its box grown by ``window_expand`` and
   ``window_margin_px``): that window has its own K (the principal point shifted by its
   corner), so the noise sees the same rays as on the full frame;
8. the targets from :func:`~uni6d.data.targets.compute_targets` of the frame's clean poses:
   mask, D*, XY*, NRM*, abc exact, from the same renderer and poses as the image (its scene
   render is the one of step 6, handed over rather than drawn again).

The window (default; ``full_frame=True`` keeps the whole background frame). A view is made, and
turned into a training sample, at the size of a window of the image, not of the image: the
instance's projected box (its model's vertices through K), grown on each side by
``ceil(window_expand * (side + window_margin_px)) + window_margin_px + 2`` px (what the crop of
the jittered mask can reach: ``expand`` of the box, the jitter's dilation, the crop's rounding)
or by ``window_context_px`` when that is more (the real surroundings that the hole filling and
the normals of the masked pixels read), clipped to the image. The frame of the view is that
window, with its own K (:func:`~uni6d.geometry.crop_intrinsics`); :class:`RenderedView` records
its ``origin`` and the ``image_size``, and the sample is built with them
(:class:`~uni6d.geometry.InputStack` windows), so UV / PE are the full image's u / W, v / H
(SPEC §2.1, "projection breakdown") and boxes, transforms and ``K_crop`` are in the image's
pixels. The renders are made at the image's camera and cut to the window (so the pixels and
depths are the full frame's bit for bit), the noise runs on the same crop window with the same
rays, and XY, normals, D*, XY*, NRM*, abc and the centroid depend only on the rays and on the
neighbourhoods the window holds. The one part that is not local is the hole filling
(:func:`~uni6d.geometry.fill_depth_holes`): its "nothing above the top-most valid pixel of a
column" rule and the bilateral filter's range table (the map's min and max) see the window, not
the image, so the filled depth can in principle differ by float rounding, or near a hole that
reaches the window's edge; the samples ``tests/data/test_render_source.py`` compares (scene
backgrounds, sensor noise on and off) are bit for bit those of the full frame. A procedural
background's pixel noise is drawn for the window's pixels only, so its views are other draws
than the full frame's (of the same distribution; its plane and gradient are the image's); a
scene background's view is the same draw either way.

Why the source takes the noise model as an argument: ``data`` sits below ``synth`` in the
import layers (README, "Layout"), and ``uni6d.synth.noise`` is the one sensor model; the caller
that may import both (tests, apps, benchmarks) passes it in.

Cost: one or two small renders a view (the renderer draws only the objects' box,
:class:`~uni6d.render.PybulletRenderer` ``crop_to_objects``), and the noise, hole filling,
input stack and targets on the window (about a fifth of the ``lite`` frame's pixels).
``benchmarks/speed/render_source_speed.py`` measures the rate.

Conventions: OpenCV camera frame, metres, real-first quaternions (``uni6d.conventions``).
"""

from __future__ import annotations

import math
from collections import OrderedDict
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from uni6d.config.pose import RenderSourceConfig
from uni6d.data.base import PoseDataset
from uni6d.data.targets import InstanceTargets, compute_targets
from uni6d.geometry import quaternion_to_matrix
from uni6d.models3d import ObjectModel
from uni6d.render import Light, RenderOutput
from uni6d.structures import Instance, RGBDFrame

__all__ = [
    "DepthNoise",
    "uniform_rotations",
    "tabletop_rotations",
    "draw_rotation",
    "open_mesh_renderer",
    "RenderedView",
    "RenderedCropSource",
    "WINDOW_CONTEXT_PX",
]

DepthNoise = Callable[[np.ndarray, np.ndarray, np.random.Generator], np.ndarray]
"""``(depth_m (H, W) float32, K (3, 3), rng) -> noisy depth_m (H, W) float32``, 0 = missing."""

# an occluder nearer than this to the camera would fill the view (metres)
_MIN_OCCLUDER_DEPTH_M = 0.15

# background frames kept per process: a frame read decodes every instance mask too (~10 ms),
# and the memo only saves reads (its content is the file's, so samples do not depend on it)
_BACKGROUND_MEMO = 64

# the window's default context around the object's box, px: what the inputs of the pixels of a
# jittered mask read through the multiscale hole filling (29 px: dilations 3 + closing 4 +
# median 2 + 9x9 fill 4 + six 5x5 fills 12 + median 2 + bilateral 2), the depth normals (7 px:
# offset 5, 6 on the far side, + median 1), the mask jitter (3 px, kernel 7) and the bilinear rgb
WINDOW_CONTEXT_PX = 29 + 7 + 3 + 1

# a vertex nearer than this to the camera plane makes the window the whole image (metres)
_WINDOW_NEAR_M = 1e-3


@dataclass
class RenderedView:
    """One rendered training frame (:meth:`RenderedCropSource.view`).

    Attributes:
        frame: the noisy RGB-D frame with ONE instance, the rendered object: GT pose,
            ``mask_visib`` (the z-test against the occluder), ``mask_full`` (rendered alone) and
            ``visib_fract``. It is the view's window of the image (module docstring), with the
            window's own K, or the whole background frame (``full_frame``).
        targets: that instance's exact :class:`~uni6d.data.targets.InstanceTargets`, the
            frame's size.
        objects: what was rendered, ``(obj_id, R_m2c, t_m2c)``: the instance, then the occluder.
        clean_depth_m: (h, w) float32 the composed depth before the sensor noise, metres.
        origin: (x0, y0) the image pixel of the frame's pixel (0, 0); (0, 0) for a full frame.
        image_size: (W, H) of the image the frame is a window of (the background's size).
    """

    frame: RGBDFrame
    targets: InstanceTargets
    objects: list[tuple[int, np.ndarray, np.ndarray]]
    clean_depth_m: np.ndarray
    origin: tuple[int, int] = (0, 0)
    image_size: tuple[int, int] | None = None

    def __post_init__(self) -> None:
        if self.image_size is None:
            self.image_size = (self.frame.width, self.frame.height)


def uniform_rotations(n: int, rng: np.random.Generator) -> np.ndarray:
    """(n, 3, 3) float64 rotations uniform (Haar) over SO(3): normalised 4D Gaussian quaternions."""
    q = rng.standard_normal((n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return np.asarray(quaternion_to_matrix(q), np.float64)


def _axis_angle(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """(n, 3, 3) Rodrigues rotations of unit ``axis`` (n, 3) by ``angle`` (n,) radians."""
    x, y, z = axis[:, 0], axis[:, 1], axis[:, 2]
    c, s = np.cos(angle), np.sin(angle)
    C = 1.0 - c
    return np.stack(
        [
            np.stack([c + x * x * C, x * y * C - z * s, x * z * C + y * s], -1),
            np.stack([y * x * C + z * s, c + y * y * C, y * z * C - x * s], -1),
            np.stack([z * x * C - y * s, z * y * C + x * s, c + z * z * C], -1),
        ],
        1,
    )


def tabletop_rotations(
    n: int, rng: np.random.Generator, tilt_rad: float, elevation_rad: tuple[float, float]
) -> np.ndarray:
    """(n, 3, 3) float64 model -> camera rotations of an object resting upright on a table.

    The model's +z is the support normal, tilted by an angle uniform in [0, ``tilt_rad``] about a
    random horizontal axis, turned by a uniform yaw about the normal; the camera looks at it
    from an elevation uniform in ``elevation_rad`` above the support plane, with the image's
    rows pointing down the plane's slope (no camera roll), as the scenes' cameras do.
    """
    yaw = rng.uniform(0.0, 2.0 * math.pi, n)
    R_yaw = _axis_angle(np.tile([0.0, 0.0, 1.0], (n, 1)), yaw)
    phi = rng.uniform(0.0, 2.0 * math.pi, n)
    R_tilt = _axis_angle(np.stack([np.cos(phi), np.sin(phi), np.zeros(n)], 1), rng.uniform(0.0, tilt_rad, n))
    e = rng.uniform(elevation_rad[0], elevation_rad[1], n)
    # camera axes in table coordinates (the eye on the -x side, at elevation e): forward f looks
    # down at the object, y_cam is the world's "down" made orthogonal to f, x_cam = y_cam x f
    f = np.stack([np.cos(e), np.zeros(n), -np.sin(e)], 1)
    y = np.stack([-np.sin(e), np.zeros(n), -np.cos(e)], 1)
    x = np.cross(y, f)
    R_c_t = np.stack([x, y, f], 1)  # rows: camera axes -> table to camera
    return R_c_t @ R_yaw @ R_tilt


def draw_rotation(
    rng: np.random.Generator, tabletop_p: float, tilt_deg: float, elevation_deg: Sequence[float]
) -> np.ndarray:
    """(3, 3) float64 one rotation: with probability ``tabletop_p`` a tabletop one
    (:func:`tabletop_rotations`, tilt up to ``tilt_deg``, elevation in ``elevation_deg`` degrees),
    else uniform over SO(3)."""
    if rng.random() < tabletop_p:
        elevation = (math.radians(elevation_deg[0]), math.radians(elevation_deg[1]))
        return tabletop_rotations(1, rng, math.radians(tilt_deg), elevation)[0]
    return uniform_rotations(1, rng)[0]


def open_mesh_renderer(models: Mapping[int, ObjectModel]):
    """A :class:`~uni6d.render.PybulletRenderer` holding the meshes of ``models`` (opened in the
    process that renders: a pybullet client does not cross processes)."""
    from uni6d.render import PybulletRenderer

    renderer = PybulletRenderer()
    for obj_id, model in models.items():
        renderer.add_mesh(obj_id, model.vertices, model.faces)
    return renderer


def _random_light(rng: np.random.Generator) -> Light:
    d = rng.standard_normal(3)
    d[2] = -abs(d[2]) - 0.2  # towards the camera's side: the light reaches the visible surfaces
    return Light(
        direction=tuple(float(v) for v in d),
        color=tuple(float(v) for v in rng.uniform(0.4, 1.0, 3)),
        ambient=float(rng.uniform(0.3, 0.7)),
        diffuse=float(rng.uniform(0.2, 0.6)),
        specular=float(rng.uniform(0.0, 0.2)),
    )


def _procedural_background(
    rng: np.random.Generator,
    K: np.ndarray,
    width: int,
    height: int,
    depth_m: float,
    origin: tuple[int, int] = (0, 0),
    image_size: tuple[int, int] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """(h, w, 3) uint8 colour gradient with pixel noise; (h, w) float32 tilted plane at ~``depth_m``.

    The (h, w) = (``height``, ``width``) window at ``origin`` of an ``image_size`` (W, H) image
    with intrinsics ``K`` (default: the whole image): the plane and the gradient are the image's
    at these pixels (the same values); the pixel noise is drawn for the window's pixels only.
    """
    x0, y0 = origin
    full_w, full_h = (width, height) if image_size is None else image_size
    u = (np.arange(x0, x0 + width, dtype=np.float32)[None, :] - K[0, 2]) / K[0, 0]
    v = (np.arange(y0, y0 + height, dtype=np.float32)[:, None] - K[1, 2]) / K[1, 1]
    a, b = rng.uniform(-0.5, 0.5, 2)
    # the plane n.X = d through (0, 0, depth_m): along a ray (u, v, 1) its Z is d / (1 - a u - b v)
    depth = np.float32(depth_m) / np.clip(1.0 - a * u - b * v, 0.5, None)
    angle = rng.uniform(0.0, 2.0 * math.pi)
    ramp_u, ramp_v = np.linspace(0, 1, full_w), np.linspace(0, 1, full_h)
    cos, sin = np.cos(angle), np.sin(angle)
    ramp = cos * ramp_u[None, x0 : x0 + width] + sin * ramp_v[y0 : y0 + height, None]
    # normalised over the whole image: a linear ramp has its extremes at the image's corners
    # (in float as well: each rounded term is monotonic in its coordinate)
    corners = cos * ramp_u[[0, -1, 0, -1]] + sin * ramp_v[[0, 0, -1, -1]]
    lo, hi = corners.min(), corners.max()
    ramp = (ramp - lo) / max(float(hi - lo), 1e-6)
    c0, c1 = rng.uniform(0, 255, (2, 3))
    rgb = c0 + (c1 - c0) * ramp[..., None] + rng.normal(0.0, 8.0, (height, width, 3))
    return np.clip(rgb, 0, 255).astype(np.uint8), depth.astype(np.float32)


def _window_intrinsics(K: np.ndarray, origin: tuple[int, int]) -> np.ndarray:
    """(3, 3) float64 K of the window at ``origin = (x0, y0)`` of an image with pinhole ``K``.

    :func:`~uni6d.geometry.crop_intrinsics` (``cx - x0``, ``cy - y0``; the same values, bit for
    bit, as its last row is (0, 0, 1)) without its tensor round trip, which costs more than a
    small window's noise.
    """
    out = np.array(K, dtype=np.float64)
    out[0, 2] -= origin[0]
    out[1, 2] -= origin[1]
    return out


class _ViewRenderer:
    """The renderer as the view's window sees it: renders at the IMAGE's camera, crops the window.

    A call with the window's K and size renders with the image's K and size (the renderer draws
    only the objects' box either way, :class:`~uni6d.render.PybulletRenderer`
    ``crop_to_objects``) and returns the window of the output, so the pixels and depths are the
    full frame's bit for bit (a render at the window's own K and size would round the depth of
    an object cut by the window differently). A call that asks for no colour and no face ids
    with the objects of the last call gets that call's output: depth and instance ids do not
    depend on the light, so :func:`~uni6d.data.targets.compute_targets` reuses the view's scene
    render instead of drawing it again. Anything else goes to the renderer as it is.
    """

    def __init__(self, renderer, K_image: np.ndarray, image_size: tuple[int, int], window) -> None:
        self._renderer = renderer
        self._K_image = K_image
        self._image_size = image_size
        x0, y0, x1, y1 = window
        self._window = (slice(y0, y1), slice(x0, x1))
        self._K = _window_intrinsics(K_image, (x0, y0))
        self._size = (x1 - x0, y1 - y0)
        self._last: tuple[list, RenderOutput] | None = None

    def has_mesh(self, mesh_id: int) -> bool:
        return self._renderer.has_mesh(mesh_id)

    def add_mesh(self, *args, **kwargs):
        return self._renderer.add_mesh(*args, **kwargs)

    def render_each(self, K, width, height, objects):
        return [self.render(K, width, height, [obj]) for obj in objects]

    def render(self, K, width, height, objects, rgb: bool = False, face_ids: bool = False, light=None) -> RenderOutput:
        if (int(width), int(height)) != self._size or not np.array_equal(np.asarray(K, np.float64), self._K):
            return self._renderer.render(K, width, height, objects, rgb=rgb, face_ids=face_ids, light=light)
        if not rgb and not face_ids and self._last is not None and _same_objects(self._last[0], objects):
            out = self._last[1]
            return RenderOutput(depth_m=out.depth_m, instance=out.instance)
        full = self._renderer.render(self._K_image, *self._image_size, objects, rgb=rgb, face_ids=face_ids, light=light)
        win = self._window
        out = RenderOutput(
            depth_m=np.ascontiguousarray(full.depth_m[win]),
            instance=np.ascontiguousarray(full.instance[win]),
            rgb=None if full.rgb is None else np.ascontiguousarray(full.rgb[win]),
            face=None if full.face is None else np.ascontiguousarray(full.face[win]),
        )
        self.remember(objects, out)
        return out

    def remember(self, objects, output: RenderOutput) -> None:
        """Answer the next colourless render of ``objects`` with ``output`` (a window's)."""
        self._last = (list(objects), output)


def _same_objects(a, b) -> bool:
    """Whether two render object lists ``(mesh_id, R, t)`` are the same, value for value."""
    return len(a) == len(b) and all(
        int(x[0]) == int(y[0]) and np.array_equal(x[1], y[1]) and np.array_equal(x[2], y[2]) for x, y in zip(a, b)
    )


class RenderedCropSource:
    """New annotated single-instance frames rendered from the CAD models (module docstring).

    Args:
        models: {obj_id: ObjectModel} with faces, model frame in metres.
        obj_ids: the classes to draw from (uniformly); occluders are drawn from them too.
        cfg: the render settings (``share`` is the caller's business).
        backgrounds: the frames whose RGB-D and camera ``background="scene"`` pastes the object
            over; with ``"procedural"``, only its first frame's K and size are read.
        background_ids: the frame ids of ``backgrounds`` to draw from (default: all).
        depth_noise: the sensor depth model (needed when ``cfg.sensor_noise``).
        normals: NRM* from the noiseless depth (``"depth"``) or the mesh (``cfg.loss.normals``).
        window_expand: the crop window's margin, a fraction of the object's box side (the
            instance crop's ``expand``); the view's window holds it (module docstring).
        window_margin_px: and these pixels more (the mask jitter's largest kernel).
        window_context_px: the least margin of the window around the object's box, px: the
            surroundings that the inputs of the object's pixels read (hole filling, normals,
            mask jitter; :data:`WINDOW_CONTEXT_PX` for the multiscale filling).
        full_frame: make the view on the whole background frame instead of the window (the
            full-image training paths need it; slower).

    The renderer opens lazily in the process that first renders (a pybullet client does not
    cross processes, so each DataLoader worker has its own); the source pickles without it.
    """

    def __init__(
        self,
        models: Mapping[int, ObjectModel],
        obj_ids: Sequence[int],
        cfg: RenderSourceConfig,
        backgrounds: PoseDataset,
        *,
        background_ids: Sequence[str] | None = None,
        depth_noise: DepthNoise | None = None,
        normals: str = "depth",
        window_expand: float = 0.3,
        window_margin_px: int = 8,
        window_context_px: int = WINDOW_CONTEXT_PX,
        full_frame: bool = False,
    ) -> None:
        if not isinstance(cfg, RenderSourceConfig):
            raise TypeError(f"cfg must be a RenderSourceConfig, got {type(cfg).__name__}")
        if not isinstance(backgrounds, PoseDataset):
            raise TypeError(f"backgrounds must be a PoseDataset, got {type(backgrounds).__name__}")
        obj_ids = tuple(int(c) for c in obj_ids)
        if not obj_ids:
            raise ValueError("obj_ids must name at least one object")
        for obj_id in obj_ids:
            model = models.get(obj_id)
            if model is None or model.faces is None:
                raise ValueError(
                    f"obj_id {obj_id} needs a model with faces to be rendered; models has {sorted(models)}"
                )
        if cfg.sensor_noise and depth_noise is None:
            raise ValueError(
                "render.sensor_noise needs depth_noise, the sensor model "
                "(e.g. functools.partial(uni6d.synth.noise.apply_depth_noise, config=SensorNoiseConfig())); "
                "or set render.sensor_noise=false"
            )
        if depth_noise is not None and not callable(depth_noise):
            raise TypeError(
                f"depth_noise must be callable (depth_m, K, rng) -> depth_m, got {type(depth_noise).__name__}"
            )
        self.models = {c: models[c] for c in obj_ids}
        self.obj_ids = obj_ids
        self.cfg = cfg
        self.backgrounds = backgrounds
        self.background_ids = list(backgrounds.frame_ids() if background_ids is None else background_ids)
        if not self.background_ids:
            raise ValueError("backgrounds has no frames")
        self.depth_noise = depth_noise if cfg.sensor_noise else None
        self.normals = normals
        self.window_expand = float(window_expand)
        self.window_margin_px = int(window_margin_px)
        self.window_context_px = int(window_context_px)
        for name, value in (("window_margin_px", self.window_margin_px), ("window_context_px", self.window_context_px)):
            if value < 0:
                raise ValueError(f"{name} must be >= 0 pixels, got {value}")
        if not (math.isfinite(self.window_expand) and self.window_expand >= 0):
            raise ValueError(f"window_expand must be a finite number >= 0, got {window_expand!r}")
        self.full_frame = bool(full_frame)
        self._camera: tuple[np.ndarray, int, int] | None = None
        self._memo: OrderedDict[str, tuple[np.ndarray, np.ndarray, np.ndarray]] = OrderedDict()
        self._renderer = None

    # ---------------------------------------------------------------- process-local state
    def __getstate__(self) -> dict:
        state = dict(self.__dict__)
        state["_renderer"] = None  # a pybullet client does not cross processes
        state["_memo"] = OrderedDict()
        return state

    def close(self) -> None:
        """Close the renderer (it reopens on the next view)."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def _render_engine(self):
        if self._renderer is None:
            self._renderer = open_mesh_renderer(self.models)
        return self._renderer

    # ---------------------------------------------------------------- draws
    def rotation(self, rng: np.random.Generator) -> np.ndarray:
        """(3, 3) float64 one rotation: tabletop with ``tabletop_p``, else uniform."""
        c = self.cfg
        return draw_rotation(rng, c.tabletop_p, c.tilt_deg, c.elevation_deg)

    def _scene_frame(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(rgb, depth_m, K) of a random training frame (the memo's arrays: copy what you change)."""
        frame_id = self.background_ids[int(rng.integers(len(self.background_ids)))]
        if frame_id not in self._memo:
            frame = self.backgrounds.load_frame(frame_id)
            self._memo[frame_id] = (frame.rgb, frame.depth_m.astype(np.float32), np.asarray(frame.K, np.float64))
            if len(self._memo) > _BACKGROUND_MEMO:
                self._memo.popitem(last=False)
        return self._memo[frame_id]

    def _procedural_camera(self) -> tuple[np.ndarray, int, int]:
        """(K, width, height) of the procedural backgrounds: the dataset's first frame's."""
        if self._camera is None:
            first = self.backgrounds.load_frame(self.background_ids[0])
            self._camera = (np.asarray(first.K, np.float64), first.width, first.height)
        return self._camera

    def view_window(
        self, model: ObjectModel, R: np.ndarray, t: np.ndarray, K: np.ndarray, width: int, height: int
    ) -> tuple[int, int, int, int]:
        """The view's window ``(x0, y0, x1, y1)`` (exclusive ends) of a ``width`` x ``height`` image
        for ``model`` at ``(R, t)`` seen with ``K`` (module docstring)."""
        pts = model.vertices @ np.asarray(R, np.float64).T + np.asarray(t, np.float64)
        if pts[:, 2].min() <= _WINDOW_NEAR_M:
            return (0, 0, width, height)  # reaches behind the camera: the projection bounds nothing
        u = (K[0, 0] * pts[:, 0] + K[0, 1] * pts[:, 1]) / pts[:, 2] + K[0, 2]
        v = K[1, 1] * pts[:, 1] / pts[:, 2] + K[1, 2]
        # a pixel is covered when its centre lies in the projection: columns ceil(min) .. floor(max)
        box = (math.floor(u.min()), math.floor(v.min()), math.floor(u.max()) + 1, math.floor(v.max()) + 1)
        m = self.window_margin_px
        pad = [
            max(math.ceil(self.window_expand * (side + m)) + m + 2, self.window_context_px)
            for side in (box[2] - box[0], box[3] - box[1])
        ]
        x0, y0 = max(box[0] - pad[0], 0), max(box[1] - pad[1], 0)
        x1, y1 = min(box[2] + pad[0], width), min(box[3] + pad[1], height)
        if x1 <= x0 or y1 <= y0:
            return (0, 0, width, height)  # out of view: the whole (empty) image
        return (int(x0), int(y0), int(x1), int(y1))

    def _placement(
        self,
        model: ObjectModel,
        R: np.ndarray,
        z: float,
        K: np.ndarray,
        width: int,
        height: int,
        rng: np.random.Generator,
    ) -> np.ndarray:
        """t (3,) m putting the model box's centre at depth ``z`` on a random ray that keeps the
        bounding sphere inside the image (centred when it cannot)."""
        radius_px = 0.5 * model.diameter * K[0, 0] / z
        u = rng.uniform(radius_px, width - radius_px) if 2 * radius_px < width else 0.5 * width
        v = rng.uniform(radius_px, height - radius_px) if 2 * radius_px < height else 0.5 * height
        point = z * np.linalg.solve(K, np.array([u, v, 1.0]))
        return point - R @ (model.bbox_min + 0.5 * model.bbox_size)

    # ---------------------------------------------------------------- the view
    def view(self, rng: np.random.Generator, frame_id: str = "render") -> RenderedView:
        """One rendered frame and its instance's exact targets (module docstring)."""
        c = self.cfg
        renderer = self._render_engine()
        obj_id = self.obj_ids[int(rng.integers(len(self.obj_ids)))]
        model = self.models[obj_id]
        R = self.rotation(rng)
        z = float(rng.uniform(*c.distance_m))
        scene_rgb = scene_depth = None
        if c.background == "scene":
            scene_rgb, scene_depth, K = self._scene_frame(rng)
            height, width = scene_depth.shape
        else:
            K, width, height = self._procedural_camera()
            if self.full_frame:  # drawn here, as it always was for the full frame
                scene_rgb, scene_depth = _procedural_background(rng, K, width, height, z + rng.uniform(0.05, 0.4))
        t = self._placement(model, R, z, K, width, height, rng)
        objects = [(obj_id, R, t)]
        if rng.random() < c.occluder_p:
            occluder = self._occluder(model, R, t, z, K, rng)
            if occluder is not None:
                objects.append(occluder)
        light = _random_light(rng)

        x0, y0, x1, y1 = (0, 0, width, height) if self.full_frame else self.view_window(model, R, t, K, width, height)
        w, h = x1 - x0, y1 - y0
        if scene_rgb is None:  # a procedural background of the window
            rgb, depth = _procedural_background(
                rng, K, w, h, z + rng.uniform(0.05, 0.4), origin=(x0, y0), image_size=(width, height)
            )
        else:
            rgb, depth = scene_rgb[y0:y1, x0:x1].copy(), scene_depth[y0:y1, x0:x1].copy()
        K_view = K if self.full_frame else _window_intrinsics(K, (x0, y0))

        camera = _ViewRenderer(renderer, K, (width, height), (x0, y0, x1, y1))
        # the instance alone gives its full mask; without an occluder that render is the view
        alone = camera.render(K_view, w, h, objects[:1], rgb=True, light=light)
        full = alone.instance >= 0
        out = alone
        if len(objects) > 1:
            out = camera.render(K_view, w, h, objects, rgb=True, light=light)
            if (out.instance == 0).sum() < c.min_visib_fract * max(int(full.sum()), 1):
                objects, out = objects[:1], alone  # the occluder hid too much: the view without it
        drawn = out.instance >= 0
        rgb[drawn] = out.rgb[drawn]
        depth[drawn] = out.depth_m[drawn]
        clean = depth
        if self.depth_noise is not None:
            depth = self._noisy(depth, drawn, full, K_view, rng)

        # the occluder's targets are not kept, so its visible pixels stand in for its full mask
        # (compute_targets would otherwise render it alone once more)
        masks_full = [full] + [out.instance == k for k in range(1, len(objects))]
        annotated = [
            Instance(obj_id=o, R_m2c=np.asarray(r, np.float64), t_m2c=np.asarray(tt, np.float64), mask_full=m, gt_id=k)
            for k, ((o, r, tt), m) in enumerate(zip(objects, masks_full))
        ]
        scene = RGBDFrame(rgb=rgb, depth_m=clean, K=K_view, instances=annotated, frame_id=frame_id)
        camera.remember(objects, out)  # the scene of the view (the instance alone when it went back to that)
        targets = compute_targets(scene, self.models, camera, visib_mode="render", normals=self.normals)[0]
        n_full = int(full.sum())
        inst = Instance(
            obj_id=obj_id,
            R_m2c=annotated[0].R_m2c,
            t_m2c=annotated[0].t_m2c,
            mask_visib=targets.mask_visib,
            mask_full=full,
            visib_fract=min(float(targets.mask_visib.sum()) / n_full, 1.0) if n_full else 0.0,
            gt_id=0,
        )
        frame = RGBDFrame(rgb=rgb, depth_m=depth, K=K_view, instances=[inst], frame_id=frame_id)
        return RenderedView(
            frame=frame,
            targets=targets,
            objects=objects,
            clean_depth_m=clean,
            origin=(x0, y0),
            image_size=(width, height),
        )

    def _occluder(self, model, R, t, z, K, rng) -> tuple[int, np.ndarray, np.ndarray] | None:
        """Another object in front of part of the instance: its centre's ray passes at a random
        fraction (0.3-1) of the two bounding radii from the instance's, in a random direction."""
        other_id = self.obj_ids[int(rng.integers(len(self.obj_ids)))]
        other = self.models[other_id]
        R_o = uniform_rotations(1, rng)[0]
        z_o = z - 0.5 * (model.diameter + other.diameter) - rng.uniform(0.0, 0.1)
        if z_o < _MIN_OCCLUDER_DEPTH_M:
            return None
        centre = R @ (model.bbox_min + 0.5 * model.bbox_size) + t
        uv = K @ centre
        uv = uv[:2] / uv[2]
        reach_px = rng.uniform(0.3, 1.0) * 0.5 * (model.diameter / z + other.diameter / z_o) * K[0, 0]
        angle = rng.uniform(0.0, 2.0 * math.pi)
        u, v = uv + reach_px * np.array([math.cos(angle), math.sin(angle)])
        point = z_o * np.linalg.solve(K, np.array([u, v, 1.0]))
        return other_id, R_o, point - R_o @ (other.bbox_min + 0.5 * other.bbox_size)

    def _noisy(self, depth: np.ndarray, drawn: np.ndarray, full: np.ndarray, K, rng) -> np.ndarray:
        """The sensor model on the crop window of the instance (its full mask's box grown by
        ``window_expand`` and ``window_margin_px``; the view's window holds it): rendered pixels
        take the noisy depth (a scene background is sensor depth already); the rest of the
        frame is kept. ``K`` is the frame's (a view window's own), so the noise sees the
        image's rays and the window's noise is the full frame's."""
        rows, cols = np.flatnonzero(full.any(axis=1)), np.flatnonzero(full.any(axis=0))
        if rows.size == 0:
            return depth
        height, width = depth.shape
        pad_x = int(math.ceil(self.window_expand * (cols[-1] + 1 - cols[0]))) + self.window_margin_px
        pad_y = int(math.ceil(self.window_expand * (rows[-1] + 1 - rows[0]))) + self.window_margin_px
        x0, x1 = max(int(cols[0]) - pad_x, 0), min(int(cols[-1]) + 1 + pad_x, width)
        y0, y1 = max(int(rows[0]) - pad_y, 0), min(int(rows[-1]) + 1 + pad_y, height)
        window = depth[y0:y1, x0:x1]
        noisy = self.depth_noise(window, _window_intrinsics(K, (x0, y0)), rng)
        keep = drawn[y0:y1, x0:x1] if self.cfg.background == "scene" else np.ones_like(window, bool)
        out = depth.copy()
        out[y0:y1, x0:x1] = np.where(keep, noisy, window)
        return out
