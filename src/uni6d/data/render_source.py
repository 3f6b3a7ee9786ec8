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
   (:func:`uniform_rotations`) or, with ``tabletop_p``, from the scenes' tabletop distribution
   (:func:`tabletop_rotations`: upright, model +z along the support normal, a uniform yaw, a
   tilt up to ``tilt_deg`` about a random horizontal axis, seen from a camera elevation in
   ``elevation_deg``; the support's stable faces are not searched, upright is the pose the
   scene generator drops most objects into);
2. its place: the centre of its model box at a depth uniform in ``distance_m`` on the ray of a
   pixel drawn uniformly among those that keep its bounding sphere inside the image;
3. with ``occluder_p``, another object (uniform class and rotation) in front of part of it; an
   occluder that leaves less than ``min_visib_fract`` visible is dropped (rendered again alone);
4. the camera and background: a random training frame (its RGB, sensor depth and K), or a
   procedural one (a colour gradient with pixel noise, a random tilted plane behind the
   object, the camera of the dataset's first frame);
5. one render of the objects together (:meth:`~uni6d.render.MeshRenderer.render`) under a
   random :class:`~uni6d.render.Light` (direction, colour, Phong terms; the meshes are grey, so
   the light's colour tints them), pasted over the background, and one of the instance alone
   (its full mask);
6. the sensor noise (``depth_noise``, e.g. :func:`uni6d.synth.noise.apply_depth_noise`) on
   the rendered pixels (scene backgrounds are sensor depth already; procedural ones get it too),
   inside the window of the object's crop: the window has its own K (the principal point
   shifted by its corner), so the noise sees the same rays as on the full frame;
7. the targets from :func:`~uni6d.data.targets.compute_targets` of the frame's clean poses:
   mask, D*, XY*, NRM*, abc exact, from the same renderer and poses as the image.

Why the source takes the noise model as an argument: ``data`` sits below ``synth`` in the
import layers (README, "Layout"), and ``uni6d.synth.noise`` is the one sensor model; the caller
that may import both (tests, apps, benchmarks) passes it in.

Cost: the renderer draws only the objects' window (:class:`~uni6d.render.PybulletRenderer`,
``crop_to_objects``: three small renders a view) and the noise runs on the crop's window; the
frame is still the background's full size, because the UV / PE inputs and the target code are
defined on the full image, so hole filling, the input stack and the target normals run on all
of it. ``benchmarks/speed/render_source_speed.py`` measures the rate.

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
from uni6d.geometry import crop_intrinsics, quaternion_to_matrix
from uni6d.models3d import ObjectModel
from uni6d.render import Light
from uni6d.structures import Instance, RGBDFrame

__all__ = [
    "DepthNoise",
    "uniform_rotations",
    "tabletop_rotations",
    "RenderedView",
    "RenderedCropSource",
]

DepthNoise = Callable[[np.ndarray, np.ndarray, np.random.Generator], np.ndarray]
"""``(depth_m (H, W) float32, K (3, 3), rng) -> noisy depth_m (H, W) float32``, 0 = missing."""

# an occluder nearer than this to the camera would fill the view (metres)
_MIN_OCCLUDER_DEPTH_M = 0.15

# background frames kept per process: a frame read decodes every instance mask too (~10 ms),
# and the memo only saves reads (its content is the file's, so samples do not depend on it)
_BACKGROUND_MEMO = 64


@dataclass
class RenderedView:
    """One rendered training frame (:meth:`RenderedCropSource.view`).

    Attributes:
        frame: the noisy RGB-D frame (the background's size and K) with ONE instance, the
            rendered object: GT pose, ``mask_visib`` (the z-test against the occluder),
            ``mask_full`` (rendered alone) and ``visib_fract``.
        targets: that instance's exact :class:`~uni6d.data.targets.InstanceTargets`.
        objects: what was rendered, ``(obj_id, R_m2c, t_m2c)``: the instance, then the occluder.
        clean_depth_m: (H, W) float32 the composed depth before the sensor noise, metres.
    """

    frame: RGBDFrame
    targets: InstanceTargets
    objects: list[tuple[int, np.ndarray, np.ndarray]]
    clean_depth_m: np.ndarray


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
    rng: np.random.Generator, K: np.ndarray, width: int, height: int, depth_m: float
) -> tuple[np.ndarray, np.ndarray]:
    """(H, W, 3) uint8 colour gradient with pixel noise; (H, W) float32 tilted plane at ~``depth_m``."""
    u = (np.arange(width, dtype=np.float32)[None, :] - K[0, 2]) / K[0, 0]
    v = (np.arange(height, dtype=np.float32)[:, None] - K[1, 2]) / K[1, 1]
    a, b = rng.uniform(-0.5, 0.5, 2)
    # the plane n.X = d through (0, 0, depth_m): along a ray (u, v, 1) its Z is d / (1 - a u - b v)
    depth = np.float32(depth_m) / np.clip(1.0 - a * u - b * v, 0.5, None)
    angle = rng.uniform(0.0, 2.0 * math.pi)
    ramp = np.cos(angle) * np.linspace(0, 1, width)[None, :] + np.sin(angle) * np.linspace(0, 1, height)[:, None]
    ramp = (ramp - ramp.min()) / max(float(np.ptp(ramp)), 1e-6)
    c0, c1 = rng.uniform(0, 255, (2, 3))
    rgb = c0 + (c1 - c0) * ramp[..., None] + rng.normal(0.0, 8.0, (height, width, 3))
    return np.clip(rgb, 0, 255).astype(np.uint8), depth.astype(np.float32)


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
            instance crop's ``expand``); the noise runs inside it.
        window_margin_px: and these pixels more (the mask jitter's largest kernel).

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
            from uni6d.render import PybulletRenderer

            self._renderer = PybulletRenderer()
            for obj_id, model in self.models.items():
                self._renderer.add_mesh(obj_id, model.vertices, model.faces)
        return self._renderer

    # ---------------------------------------------------------------- draws
    def rotation(self, rng: np.random.Generator) -> np.ndarray:
        """(3, 3) float64 one rotation: tabletop with ``tabletop_p``, else uniform."""
        c = self.cfg
        if rng.random() < c.tabletop_p:
            elevation = (math.radians(c.elevation_deg[0]), math.radians(c.elevation_deg[1]))
            return tabletop_rotations(1, rng, math.radians(c.tilt_deg), elevation)[0]
        return uniform_rotations(1, rng)[0]

    def _background(self, rng: np.random.Generator, depth_m: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(rgb, depth_m, K) of the view's camera: a training frame's, or procedural."""
        if self.cfg.background == "scene":
            frame_id = self.background_ids[int(rng.integers(len(self.background_ids)))]
            if frame_id not in self._memo:
                frame = self.backgrounds.load_frame(frame_id)
                self._memo[frame_id] = (frame.rgb, frame.depth_m.astype(np.float32), np.asarray(frame.K, np.float64))
                if len(self._memo) > _BACKGROUND_MEMO:
                    self._memo.popitem(last=False)
            rgb, depth, K = self._memo[frame_id]
            return rgb.copy(), depth.copy(), K
        if self._camera is None:
            first = self.backgrounds.load_frame(self.background_ids[0])
            self._camera = (np.asarray(first.K, np.float64), first.width, first.height)
        K, width, height = self._camera
        rgb, depth = _procedural_background(rng, K, width, height, depth_m + rng.uniform(0.05, 0.4))
        return rgb, depth, K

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
        rgb, depth, K = self._background(rng, z)
        height, width = depth.shape
        t = self._placement(model, R, z, K, width, height, rng)
        objects = [(obj_id, R, t)]
        if rng.random() < c.occluder_p:
            occluder = self._occluder(model, R, t, z, K, rng)
            if occluder is not None:
                objects.append(occluder)
        light = _random_light(rng)

        out = renderer.render(K, width, height, objects, rgb=True, light=light)
        (alone,) = renderer.render_each(K, width, height, objects[:1])
        full = alone.instance >= 0
        if len(objects) > 1 and (out.instance == 0).sum() < c.min_visib_fract * max(int(full.sum()), 1):
            objects = objects[:1]  # the occluder hid too much: the view without it
            out = renderer.render(K, width, height, objects, rgb=True, light=light)
        drawn = out.instance >= 0
        rgb[drawn] = out.rgb[drawn]
        depth[drawn] = out.depth_m[drawn]
        clean = depth
        if self.depth_noise is not None:
            depth = self._noisy(depth, drawn, full, K, rng)

        # the occluder's targets are not kept, so its visible pixels stand in for its full mask
        # (compute_targets would otherwise render it alone once more)
        masks_full = [full] + [out.instance == k for k in range(1, len(objects))]
        annotated = [
            Instance(obj_id=o, R_m2c=np.asarray(r, np.float64), t_m2c=np.asarray(tt, np.float64), mask_full=m, gt_id=k)
            for k, ((o, r, tt), m) in enumerate(zip(objects, masks_full))
        ]
        scene = RGBDFrame(rgb=rgb, depth_m=clean, K=K, instances=annotated, frame_id=frame_id)
        targets = compute_targets(scene, self.models, renderer, visib_mode="render", normals=self.normals)[0]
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
        frame = RGBDFrame(rgb=rgb, depth_m=depth, K=K, instances=[inst], frame_id=frame_id)
        return RenderedView(frame=frame, targets=targets, objects=objects, clean_depth_m=clean)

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
        """The sensor model on the crop window of the instance: rendered pixels take the noisy
        depth (a scene background is sensor depth already); the rest of the frame is kept."""
        rows, cols = np.flatnonzero(full.any(axis=1)), np.flatnonzero(full.any(axis=0))
        if rows.size == 0:
            return depth
        height, width = depth.shape
        pad_x = int(math.ceil(self.window_expand * (cols[-1] + 1 - cols[0]))) + self.window_margin_px
        pad_y = int(math.ceil(self.window_expand * (rows[-1] + 1 - rows[0]))) + self.window_margin_px
        x0, x1 = max(int(cols[0]) - pad_x, 0), min(int(cols[-1]) + 1 + pad_x, width)
        y0, y1 = max(int(rows[0]) - pad_y, 0), min(int(rows[-1]) + 1 + pad_y, height)
        window = depth[y0:y1, x0:x1]
        noisy = self.depth_noise(window, crop_intrinsics(K, np.array([x0, y0, x1, y1], np.float64)), rng)
        keep = drawn[y0:y1, x0:x1] if self.cfg.background == "scene" else np.ones_like(window, bool)
        out = depth.copy()
        out[y0:y1, x0:x1] = np.where(keep, noisy, window)
        return out
