"""Fresh rotation views at crop resolution, for the XYZ rotation branch ([ours], issue 23).

A small CNN on an object's centred XYZ learns rotation from ~5x10^5 fresh views (issue 23);
:class:`~uni6d.data.render_source.RenderedCropSource` makes full step-2 samples (every input
group and target, ~25 a second on 2 cores), too slow for that count. This source renders only
what :class:`~uni6d.models.pose.xyz_branch.XYZRotationBranch` reads, straight into the instance
crop: the depth of the object (and of an occluder, and of a background plane) through the crop's
own camera, at the crop's size (tens of pixels a side, not the full frame). Per view
(:meth:`RotationViewSource.view`), every draw from the ``rng`` given:

1. the object (a class drawn uniformly) and its rotation, uniform over SO(3) or, with
   ``tabletop_p``, an upright tabletop one (:func:`~uni6d.data.render_source.tabletop_rotations`;
   the synthetic scenes are piles, with few upright instances: docs/benchmarks.md);
2. its place in the dataset's camera: the model box's centre at a depth uniform in
   ``distance_m``, on the ray of a pixel that keeps the bounding sphere inside the image;
3. the instance crop of :func:`~uni6d.data.transforms.instance_crop`'s rule: the tight box of the
   projected model points grown by ``expand``, placed at random with the box whole, the short
   side resized to one of ``short_sides`` (long side <= ``max_long``); the crop's camera is
   ``AffineCrop.apply_intrinsics(K)``, so a render through it equals the full-frame render
   cropped and resized (up to resampling);
4. with ``occluder_p``, another object in front of part of it (dropped when it leaves less than
   ``min_visib_fract`` visible), and a tilted plane 5-40 cm behind it;
5. one depth render of the objects together and one of the instance alone (its full mask);
6. the sensor noise (``depth_noise``, e.g. :func:`uni6d.synth.noise.apply_depth_noise`) on the
   crop with the crop's K: the crop's pixels are 0.5-2x the sensor's, so the noise's pixel
   scale is that much off (a stated approximation);
7. the visible mask (the z-test), jittered as step 2's masks are
   (:func:`~uni6d.data.transforms.jitter_mask`), its tight box, the hole filling of the step-2
   input (``fill``), and the ``d, x, y`` channels of :func:`uni6d.geometry.build_input_stack`
   (depth / ``depth_divisor``, camera-frame X, Y through the crop's K), 0 off the mask.

Scene crops (:class:`SceneRotationViews`): the same :class:`RotationView` from an annotated
frame of a dataset (its training splits), one usable instance drawn at random and cropped as step
2's training crops are (:func:`~uni6d.data.instance_inputs.build_instance_batch` with
``train=True``: a short side of ``short_sides``, the mask jittered, the crop placed at random),
its ``d, x, y`` channels those of the pipeline's input stack. They carry what the renders lack
(the piles' occlusion, clutter and the sensor frames' noise) and are limited in number;
:class:`MixedViewSource` draws one of them in place of a render with probability ``scene_share``.

Why the source takes the noise model as an argument: ``data`` sits below ``synth`` in the
import layers; the caller passes :func:`uni6d.synth.noise.apply_depth_noise` in.

Conventions: OpenCV camera frame, metres, boxes ``(x_min, y_min, x_max, y_max)`` in the crop's
pixels with x_max exclusive (:func:`uni6d.structures.box_from_mask`).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import torch

from uni6d.data.base import PoseDataset
from uni6d.data.instance_inputs import InstanceCropConfig, build_instance_batch
from uni6d.data.pose_dataset import is_training_instance
from uni6d.data.render_source import DepthNoise, draw_rotation, open_mesh_renderer, uniform_rotations
from uni6d.data.transforms import AffineCrop, jitter_mask
from uni6d.geometry import InputSpec, fill_depth_holes, preprocess_frame, xy_map
from uni6d.geometry.checks import check_intrinsics
from uni6d.models3d import ObjectModel
from uni6d.structures import box_from_mask

__all__ = [
    "RotationViewConfig",
    "RotationView",
    "RotationViewSource",
    "SceneRotationViews",
    "MixedViewSource",
    "RotationViewSet",
    "rotation_collate",
]

_MIN_OCCLUDER_DEPTH_M = 0.15
_PROJECTED_POINTS = 256  # model points projected for the crop box


@dataclass(frozen=True)
class RotationViewConfig:
    """The draws of a rotation view (module docstring); the defaults are the ``lite`` scenes'.

    Attributes:
        tabletop_p, tilt_deg, elevation_deg: the tabletop rotations' share and ranges
            (:func:`~uni6d.data.render_source.tabletop_rotations`).
        distance_m: (min, max) depth of the model box's centre, metres.
        occluder_p, min_visib_fract: the occluder's probability and the least visible fraction.
        short_sides, max_long, expand: the instance crop (step 2's ``instance`` section).
        mask_jitter_p, mask_jitter_kernels: step 2's mask noise.
        fill: the input's hole filling (``input.fill``).
        depth_divisor: metres per unit of the ``d`` channel (``input.depth_divisor``).
    """

    tabletop_p: float = 0.5
    tilt_deg: float = 10.0
    elevation_deg: tuple[float, float] = (25.0, 80.0)
    distance_m: tuple[float, float] = (0.45, 0.85)
    occluder_p: float = 0.5
    min_visib_fract: float = 0.3
    short_sides: tuple[int, ...] = (64,)
    max_long: int = 96
    expand: float = 0.3
    mask_jitter_p: float = 0.75
    mask_jitter_kernels: tuple[int, ...] = (3, 5, 7)
    fill: str = "multiscale"
    depth_divisor: float = 2.0


@dataclass
class RotationView:
    """One rendered view (:meth:`RotationViewSource.view`).

    Attributes:
        images: (3, h, w) float32 the ``d, x, y`` channels of the crop, 0 off the (jittered) mask.
        box: (4,) float32 the tight box of the jittered mask, crop pixels.
        obj_id: the object; R_m2c: (3, 3) float64 its rotation; t_m2c: (3,) float64 metres.
        K_crop: (3, 3) float64 the crop's intrinsics.
        visib_fract: visible / full mask pixels of the instance.
    """

    images: np.ndarray
    box: np.ndarray
    obj_id: int
    R_m2c: np.ndarray
    t_m2c: np.ndarray
    K_crop: np.ndarray
    visib_fract: float


class RotationViewSource:
    """Fresh crop-resolution depth views of the objects (module docstring).

    Args:
        models: {obj_id: ObjectModel} with faces, model frame in metres.
        obj_ids: the classes drawn; occluders are drawn from them too (uniformly).
        K, width, height: the dataset's camera (the placement and the crop's scale come from it).
        cfg: the draws.
        depth_noise: the sensor model ``(depth_m, K, rng) -> depth_m``, or None for clean depth.
        obj_weights: one weight > 0 per obj_id, how often each is drawn (None: uniformly).

    The renderer opens lazily in the process that first renders (each DataLoader worker has its
    own); the source pickles without it.
    """

    def __init__(
        self,
        models: Mapping[int, ObjectModel],
        obj_ids: Sequence[int],
        K: np.ndarray,
        width: int,
        height: int,
        cfg: RotationViewConfig = RotationViewConfig(),
        depth_noise: DepthNoise | None = None,
        obj_weights: Sequence[float] | None = None,
    ) -> None:
        obj_ids = tuple(int(c) for c in obj_ids)
        if not obj_ids:
            raise ValueError("obj_ids must name at least one object")
        if obj_weights is not None:
            obj_weights = np.asarray(obj_weights, dtype=np.float64)
            if obj_weights.shape != (len(obj_ids),) or not np.all(np.isfinite(obj_weights) & (obj_weights > 0)):
                raise ValueError(
                    f"obj_weights must be {len(obj_ids)} numbers > 0, one per obj_id, got {obj_weights.tolist()}"
                )
            obj_weights = obj_weights / obj_weights.sum()
        for obj_id in obj_ids:
            model = models.get(obj_id)
            if model is None or model.faces is None:
                raise ValueError(
                    f"obj_id {obj_id} needs a model with faces to be rendered; models has {sorted(models)}"
                )
        if not isinstance(cfg, RotationViewConfig):
            raise TypeError(f"cfg must be a RotationViewConfig, got {type(cfg).__name__}")
        if depth_noise is not None and not callable(depth_noise):
            raise TypeError(
                f"depth_noise must be callable (depth_m, K, rng) -> depth_m, got {type(depth_noise).__name__}"
            )
        self.models = {c: models[c] for c in obj_ids}
        self.obj_ids = obj_ids
        self.K = check_intrinsics(K).astype(np.float64)
        self.width, self.height = int(width), int(height)
        self.cfg = cfg
        self.depth_noise = depth_noise
        self.obj_weights = obj_weights
        rng = np.random.default_rng(0)
        self._points = {
            c: m.vertices[rng.choice(len(m.vertices), min(_PROJECTED_POINTS, len(m.vertices)), replace=False)]
            for c, m in self.models.items()
        }
        self._renderer = None

    def __getstate__(self) -> dict:
        state = dict(self.__dict__)
        state["_renderer"] = None  # a pybullet client does not cross processes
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

    def _centre_ray(self, z: float, uv: np.ndarray) -> np.ndarray:
        return z * np.linalg.solve(self.K, np.array([uv[0], uv[1], 1.0]))

    def _crop(self, box: np.ndarray, rng: np.random.Generator) -> AffineCrop:
        """The instance crop of ``box`` (full-image pixels): grown by ``expand``, placed at random
        with the box whole, short side one of ``short_sides``, long side <= ``max_long``."""
        c = self.cfg
        w, h = box[2] - box[0], box[3] - box[1]
        cw, ch = w * (1.0 + c.expand), h * (1.0 + c.expand)
        x0 = box[0] - rng.uniform(0.0, cw - w)
        y0 = box[1] - rng.uniform(0.0, ch - h)
        short = c.short_sides[int(rng.integers(len(c.short_sides)))]
        scale = short / min(cw, ch)
        scale = min(scale, c.max_long / max(cw, ch))
        out = (max(int(round(cw * scale)), 1), max(int(round(ch * scale)), 1))
        return AffineCrop(box=(x0, y0, x0 + cw, y0 + ch), out_size=out)

    def view(self, rng: np.random.Generator) -> RotationView:
        """One view (module docstring)."""
        c = self.cfg
        renderer = self._render_engine()
        if self.obj_weights is None:  # (the draw of every run before obj_weights: same views)
            obj_id = self.obj_ids[int(rng.integers(len(self.obj_ids)))]
        else:
            obj_id = self.obj_ids[int(rng.choice(len(self.obj_ids), p=self.obj_weights))]
        model = self.models[obj_id]
        R = draw_rotation(rng, c.tabletop_p, c.tilt_deg, c.elevation_deg)
        z = float(rng.uniform(*c.distance_m))
        radius_px = 0.5 * model.diameter * self.K[0, 0] / z
        u = rng.uniform(radius_px, self.width - radius_px) if 2 * radius_px < self.width else 0.5 * self.width
        v = rng.uniform(radius_px, self.height - radius_px) if 2 * radius_px < self.height else 0.5 * self.height
        centre_m = model.bbox_min + 0.5 * model.bbox_size
        t = self._centre_ray(z, np.array([u, v])) - R @ centre_m
        cam = self._points[obj_id] @ R.T + t
        uv = cam[:, :2] / cam[:, 2:] * np.array([self.K[0, 0], self.K[1, 1]]) + self.K[:2, 2]
        box = np.array([uv[:, 0].min(), uv[:, 1].min(), uv[:, 0].max() + 1.0, uv[:, 1].max() + 1.0])
        crop = self._crop(box, rng)
        K_crop = crop.apply_intrinsics(self.K)
        w, h = crop.out_size

        objects = [(obj_id, R, t)]
        if rng.random() < c.occluder_p:
            other_id = self.obj_ids[int(rng.integers(len(self.obj_ids)))]
            other = self.models[other_id]
            z_o = z - 0.5 * (model.diameter + other.diameter) - rng.uniform(0.0, 0.1)
            if z_o >= _MIN_OCCLUDER_DEPTH_M:
                reach = rng.uniform(0.3, 1.0) * 0.5 * (model.diameter / z + other.diameter / z_o) * self.K[0, 0]
                angle = rng.uniform(0.0, 2.0 * math.pi)
                R_o = uniform_rotations(1, rng)[0]
                point = self._centre_ray(z_o, np.array([u, v]) + reach * np.array([math.cos(angle), math.sin(angle)]))
                objects.append((other_id, R_o, point - R_o @ (other.bbox_min + 0.5 * other.bbox_size)))
        (alone,) = renderer.render_each(K_crop, w, h, objects[:1])
        full = alone.instance >= 0
        out = renderer.render(K_crop, w, h, objects) if len(objects) > 1 else alone
        visible = out.instance == 0
        if len(objects) > 1 and visible.sum() < c.min_visib_fract * max(int(full.sum()), 1):
            out, visible = alone, full  # the occluder hid too much: the view without it
        depth = _background_plane(rng, K_crop, w, h, z + rng.uniform(0.05, 0.4))
        drawn = out.instance >= 0
        depth[drawn] = out.depth_m[drawn]
        if self.depth_noise is not None:
            depth = self.depth_noise(depth, K_crop, rng)
        mask = visible & (depth > 0)
        if mask.any():
            jittered = jitter_mask(mask, rng, p=c.mask_jitter_p, kernels=c.mask_jitter_kernels)
            mask = jittered if jittered.any() else mask
        filled = fill_depth_holes(depth, method=c.fill)
        images = np.zeros((3, h, w), np.float32)
        images[0] = filled / np.float32(c.depth_divisor)
        images[1:] = xy_map(filled, K_crop)
        images *= mask[None]
        n_full = int(full.sum())
        return RotationView(
            images=images,
            box=np.asarray(box_from_mask(mask), np.float32),
            obj_id=obj_id,
            R_m2c=R,
            t_m2c=t,
            K_crop=K_crop,
            visib_fract=min(float(visible.sum()) / n_full, 1.0) if n_full else 0.0,
        )


def _background_plane(rng: np.random.Generator, K: np.ndarray, width: int, height: int, depth_m: float) -> np.ndarray:
    """(H, W) float32 a random plane through (0, 0, ``depth_m``) tilted up to ~27 degrees."""
    u = (np.arange(width, dtype=np.float32)[None, :] - K[0, 2]) / K[0, 0]
    v = (np.arange(height, dtype=np.float32)[:, None] - K[1, 2]) / K[1, 1]
    a, b = rng.uniform(-0.5, 0.5, 2)
    return (np.float32(depth_m) / np.clip(1.0 - a * u - b * v, 0.5, None)).astype(np.float32)


class SceneRotationViews:
    """Crops of annotated scene frames as :class:`RotationView` (module docstring, "Scene crops").

    Args:
        datasets: the frames' datasets (e.g. ``train_pbr`` and ``train_real``); every frame of
            each is drawn alike.
        obj_ids: the classes; an instance of another object is never drawn.
        crop: step 2's crop settings (:func:`uni6d.data.pose_dataset.instance_crop_config`).
        fill: the depth hole completion of the step-2 input; depth_divisor: its depth channel's.
        min_visib_fract: the least visible fraction of a drawn instance (``data.min_visib_fract``;
            the instances step 2 trains on: :func:`uni6d.data.pose_dataset.is_training_instance`).

    A frame without a usable instance is passed over (another is drawn, up to 32 times).
    """

    def __init__(
        self,
        datasets: Sequence[PoseDataset],
        obj_ids: Sequence[int],
        crop: InstanceCropConfig,
        fill: str,
        depth_divisor: float,
        min_visib_fract: float = 0.0,
    ) -> None:
        self.obj_ids = tuple(int(c) for c in obj_ids)
        if not self.obj_ids:
            raise ValueError("obj_ids must name at least one object")
        self.datasets = list(datasets)
        self.frames = [(k, f) for k, ds in enumerate(self.datasets) for f in ds.frame_ids()]
        if not self.frames:
            raise ValueError("the scene crops' datasets have no frame")
        self.crop = crop
        self.spec = InputSpec(
            rgb=False, depth=True, uv=False, xy=True, nrm=False, pe=False, fill=fill, depth_divisor=depth_divisor
        )
        self.min_visib_fract = float(min_visib_fract)

    def close(self) -> None:
        """Nothing to close (the datasets read files on demand)."""

    def view(self, rng: np.random.Generator) -> RotationView:
        """One instance of a frame drawn at random, cropped as at step 2's training (class docstring)."""
        known = set(self.obj_ids)
        for _ in range(32):
            k, frame_id = self.frames[int(rng.integers(len(self.frames)))]
            frame = self.datasets[k].load_frame(frame_id)
            usable = [i for i in frame.instances if is_training_instance(i, known, self.min_visib_fract)]
            if not usable:
                continue
            inst = usable[int(rng.integers(len(usable)))]
            filled, stack = preprocess_frame(frame.rgb, frame.depth_m, frame.K, self.spec)
            one = dataclasses.replace(frame, instances=[inst], depth_m=filled)
            batch = build_instance_batch(stack, one, self.crop, rng, train=True)
            if len(batch) == 0:
                continue
            h, w = (int(v) for v in batch.valid_hw[0])
            return RotationView(
                images=batch.inputs[0, :, :h, :w].numpy().astype(np.float32),
                box=batch.boxes_crop[0].numpy().astype(np.float32),
                obj_id=int(inst.obj_id),
                R_m2c=np.asarray(inst.R_m2c, np.float64),
                t_m2c=np.asarray(inst.t_m2c, np.float64),
                K_crop=batch.K_crop[0].numpy().astype(np.float64),
                visib_fract=float(inst.visib_fract) if inst.visib_fract is not None else 1.0,
            )
        raise ValueError(f"no usable instance of {sorted(known)} in 32 frames drawn from the scene crops' datasets")


class MixedViewSource:
    """Rendered views, each replaced with probability ``scene_share`` by a scene crop (a draw of
    the view's own ``rng``, made only when the share is above 0 and the epoch has reached
    ``from_epoch``, so a share of 0, or an earlier epoch, gives the renders of
    :class:`RotationViewSource` alone, view for view). :class:`RotationViewSet` passes its epoch
    on through :meth:`set_epoch`."""

    def __init__(
        self, renders: RotationViewSource, scenes: SceneRotationViews, scene_share: float, from_epoch: int = 0
    ) -> None:
        if not 0.0 <= float(scene_share) <= 1.0:
            raise ValueError(f"scene_share must be in [0, 1], got {scene_share}")
        if isinstance(from_epoch, bool) or not isinstance(from_epoch, int) or from_epoch < 0:
            raise ValueError(f"from_epoch must be an int >= 0, got {from_epoch!r}")
        missing = [c for c in scenes.obj_ids if c not in renders.obj_ids]
        if missing:
            raise ValueError(f"the scene crops' obj_ids {missing} are not among the renders' {list(renders.obj_ids)}")
        self.renders, self.scenes, self.scene_share = renders, scenes, float(scene_share)
        self.obj_ids = renders.obj_ids
        self.from_epoch = from_epoch
        self.epoch = 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def close(self) -> None:
        self.renders.close()
        self.scenes.close()

    def view(self, rng: np.random.Generator) -> RotationView:
        if self.scene_share > 0.0 and self.epoch >= self.from_epoch and rng.random() < self.scene_share:
            return self.scenes.view(rng)
        return self.renders.view(rng)


class RotationViewSet(torch.utils.data.Dataset):
    """A map-style set of ``length`` fresh views per epoch: item i of epoch e is rendered from
    ``default_rng((seed, e, i))``, so a run gives the same views whatever the worker count.

    Args:
        source: the view source.
        class_ids: obj_ids of labels 1..K in order.
        length: views per epoch.
        seed: the views' seed.
        fixed: the same views every epoch (a held-out set).
    """

    def __init__(
        self, source: RotationViewSource, class_ids: Sequence[int], length: int, seed: int = 0, *, fixed: bool = False
    ) -> None:
        if isinstance(length, bool) or not isinstance(length, int) or length < 1:
            raise ValueError(f"length must be an int >= 1, got {length!r}")
        self.source = source
        self.class_ids = tuple(int(c) for c in class_ids)
        self._label_of = {c: k + 1 for k, c in enumerate(self.class_ids)}
        missing = [c for c in source.obj_ids if c not in self._label_of]
        if missing:
            raise ValueError(f"class_ids {self.class_ids} lack the source's obj_ids {missing}")
        self.length = length
        self.seed = int(seed)
        self.fixed = bool(fixed)
        self.epoch = 0

    def __len__(self) -> int:
        return self.length

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)
        if hasattr(self.source, "set_epoch"):  # e.g. MixedViewSource's from_epoch
            self.source.set_epoch(self.epoch)

    def __getitem__(self, index: int) -> dict:
        if not 0 <= int(index) < self.length:
            raise IndexError(f"index {index} out of range for {self.length} views")
        rng = np.random.default_rng((self.seed, 0 if self.fixed else self.epoch, int(index)))
        v = self.source.view(rng)
        return {
            "images": torch.from_numpy(v.images),
            "box": torch.from_numpy(v.box),
            "label": self._label_of[v.obj_id],
            "R": torch.as_tensor(v.R_m2c, dtype=torch.float32),
            "t": torch.as_tensor(v.t_m2c, dtype=torch.float32),
        }


def rotation_collate(samples: Sequence[dict]) -> dict:
    """Stack views of different crop sizes: images zero padded right / bottom (boxes unchanged)."""
    h = max(s["images"].shape[1] for s in samples)
    w = max(s["images"].shape[2] for s in samples)
    images = torch.zeros((len(samples), 3, h, w))
    for i, s in enumerate(samples):
        images[i, :, : s["images"].shape[1], : s["images"].shape[2]] = s["images"]
    return {
        "images": images,
        "boxes": torch.stack([s["box"] for s in samples]),
        "labels": torch.tensor([s["label"] for s in samples], dtype=torch.int64),
        "R": torch.stack([s["R"] for s in samples]),
        "t": torch.stack([s["t"] for s in samples]),
    }
