"""Frames -> step-2 training samples: instance inputs, 28x28 targets and GT poses (SPEC §2.3, §2.4).

Training sample of frame ``index`` (:meth:`PoseTrainingSet.prepare`):

1. the frame's instances: known objects (``class_ids``) with a visible mask and
   ``visib_fract >= cfg.data.min_visib_fract``;
2. the re-projected targets of EVERY annotated instance (the visible masks of
   ``visib_mode="render"`` come from the z-test among all of them, so an occluder must not be
   dropped before), from the on-disk :class:`~uni6d.data.targets.TargetCache` (one pybullet
   render per frame on a miss, then a file read);
3. frame-level augmentation (train): background replacement of synthetic frames
   (``cfg.aug.background_dir``; frames a :class:`~uni6d.data.compose.MixedDataset` marks real
   keep theirs), synthetic depth holes and photometric noise (``depth_holes_p``,
   ``photometric_p``);
4. depth hole completion (``cfg.input.fill``) and the full-resolution input stack of every
   switched-on group (:func:`~uni6d.geometry.build_input_stack`);
5. the instance inputs (:func:`~uni6d.data.build_instance_batch`): at image level
   (``model.denoising_level == "image"``, Uni6Dv2) the random crop expanding the box by
   ``expand`` and keeping the object whole, the short side drawn from ``short_sides``, the mask
   dilated / eroded (p = ``mask_jitter_p``) and applied to every group; at feature level and for
   the Uni6D baseline the full image with the instances' boxes (the mask then masks the RoI
   features, at feature level only);
6. the 28x28 (2 x ``roi_size``) targets inside each instance box
   (:func:`~uni6d.data.build_target_batch`; abc normalised by the model's box, SPEC §2.3).

Randomness: every draw of item ``index`` comes from ``np.random.default_rng((seed, epoch,
index))`` (as :class:`~uni6d.data.seg_dataset.SegTrainingSet`), so a sample depends on (seed,
epoch, index) only; call :meth:`PoseTrainingSet.set_epoch` before each epoch (the engine does).

Rendered crops (``cfg.render.share`` > 0, train time only): item ``index`` is, with
probability ``share`` (a draw of its own generator ``(seed, epoch, index, 1)``, so the sample's
draws above are those of a scene item), a fresh single-instance frame of
:class:`~uni6d.data.render_source.RenderedCropSource` instead of frame ``index``, seeded by
``(seed, epoch, index)`` like any item; it goes through steps 4-6 above (its background is its
own, so step 3 is skipped) and gives the same :class:`PoseSample` (``frame_id``
``"render/<epoch>/<index>"``, B = 1). With ``share = 0`` no draw is made: the samples are
those of before. The epoch's length stays the number of frames. At image level with the mask
applied, the view and steps 4-6 are made at the size of the instance's window of the image
(:mod:`uni6d.data.render_source`, "The window": UV / PE, boxes and ``K_crop`` stay the full
image's), with the context that the hole filling (``cfg.input.fill``), the normals and the mask
jitter of the masked pixels read; the full-image paths and the box-only crop
(``instance.apply_mask = false``, whose crop shows every pixel) render the whole frame.

The renderers (the target cache's, the render source's) are opened lazily in the process that
first needs them (each DataLoader worker has its own pybullet clients).
"""

from __future__ import annotations

import dataclasses
import re
from collections.abc import Container, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from uni6d.config.pose import PoseConfig
from uni6d.data.base import PoseDataset
from uni6d.data.compose import MixedDataset
from uni6d.data.instance_inputs import (
    LINEMOD_UNMASKED_GROUPS,
    InstanceBatch,
    InstanceCropConfig,
    build_instance_batch,
    build_target_batch,
    concat_instance_batches,
)
from uni6d.data.render_source import DepthNoise, RenderedCropSource
from uni6d.data.seg_dataset import SeededTrainingSet
from uni6d.data.targets import InstanceTargets, TargetCache
from uni6d.geometry import build_input_stack, fill_depth_holes
from uni6d.structures import RGBDFrame

__all__ = [
    "LINEMOD_DATASETS",
    "open_target_cache",
    "instance_crop_config",
    "is_training_instance",
    "target_groups",
    "PoseSample",
    "PoseBatch",
    "PoseTrainingSet",
    "pose_collate",
]

LINEMOD_DATASETS = ("lm", "lmo", "linemod")
"""Dataset names whose cat, eggbox and glue keep PE unmasked (the paper's LineMOD supplement)."""

_UNSAFE = re.compile(r"[^A-Za-z0-9._-]")

# how far (px) the value of one pixel reaches back into the raw depth, per hole-filling method
# (uni6d.geometry.depth_completion, its kernels in order): multiscale = bin dilations 3 + closing
# 4 + median 2 + 9x9 fill 4 + six 5x5 fills 12 + median 2 + bilateral 2; fast = diamond 2 +
# closing 4 + 7x7 fill 3 + median 2 + bilateral 2
_FILL_REACH_PX = {"multiscale": 29, "fast": 13, "none": 0}


def _fill_reach_px(method: str) -> int:
    if method not in _FILL_REACH_PX:  # a new filling method: give its reach here
        raise ValueError(f"input.fill {method!r} has no known reach for the rendered views' window; {_FILL_REACH_PX}")
    return _FILL_REACH_PX[method]


# the depth normals read offset_px = 5 neighbours (6 on the far side), then a 3x3 median
_NORMALS_REACH_PX = 7


def open_target_cache(
    dataset: PoseDataset, root: str | Path = "", visib_mode: str = "render", normals: str = "depth"
) -> TargetCache:
    """The :class:`TargetCache` of one dataset split: keyed ``<name>-<split>`` (made a plain name),
    in ``root`` or, when it is empty, ``<dataset root>/targets_cache``."""
    key = _UNSAFE.sub("_", f"{dataset.info.name}-{dataset.split}")
    folder = Path(root) if root else Path(getattr(dataset, "root", ".")) / "targets_cache"
    return TargetCache(folder, key, visib_mode=visib_mode, normals=normals)


def is_training_instance(inst, known: Container[int], min_visib_fract: float) -> bool:
    """Whether step 2 trains on a GT instance: a known object (``known``: its obj_ids) with a
    visible mask and ``visib_fract >= min_visib_fract`` (an unknown fraction passes)."""
    if inst.obj_id not in known or inst.mask_visib is None or not inst.mask_visib.any():
        return False
    return inst.visib_fract is None or inst.visib_fract >= min_visib_fract


def instance_crop_config(cfg: PoseConfig, dataset_name: str = "") -> InstanceCropConfig:
    """The :class:`InstanceCropConfig` of a step-2 config.

    Image-level crops for Uni6Dv2 at ``denoising_level == "image"``; the full image (no crop, no
    resize, no input mask) at feature level and for the Uni6D baseline (``cfg.full_image``). The
    Uni6D baseline has no step 1 whose mask errors the jitter would imitate
    (``cfg.needs_detections`` is False), so it trains on the GT masks as they are.
    LineMOD datasets (:data:`LINEMOD_DATASETS`) keep PE unmasked for cat, eggbox and glue.
    """
    i = cfg.instance
    return InstanceCropConfig(
        short_sides=i.short_sides,
        test_short_side=i.test_short_side,
        max_long=i.max_long,
        expand=i.expand,
        apply_mask=i.apply_mask,
        crop=not cfg.full_image,
        unmasked_groups_by_obj=LINEMOD_UNMASKED_GROUPS if dataset_name in LINEMOD_DATASETS else {},
        # the jitter imitates step 1's mask errors: a network without step 1 trains on the GT masks
        mask_jitter_p=i.mask_jitter_p if cfg.needs_detections else 0.0,
        mask_jitter_kernels=i.mask_jitter_kernels,
    )


def target_groups(cfg: PoseConfig) -> tuple[str, ...]:
    """The target groups a config's losses need (``build_target_batch`` names)."""
    return tuple(cfg.aux_targets) + (("abc",) if cfg.model.abc else ())


@dataclass
class PoseSample:
    """One frame's step-2 training instances.

    Attributes:
        frame_id: the frame's id in the training dataset.
        batch: the instance inputs (image level: crops; full-image paths: per instance an
            identity "crop" whose ``inputs`` hold only the first channel, see ``image``).
        image: (C, H, W) float32 the full-resolution input stack (full-image paths), else None.
        labels: (B,) int64 classes 1..K.
        R_gt: (B, 3, 3) float32, t_gt: (B, 3) float32 metres, model -> camera.
        targets: ``build_target_batch`` output: ``"mask"`` (B, s, s) bool and each target group.
        masks_full: (B, H, W) uint8 the instances' (jittered) visible masks at full resolution
            (full-image paths: feature masking and the Uni6D detector's targets), else None.
    """

    frame_id: str
    batch: InstanceBatch
    image: torch.Tensor | None
    labels: torch.Tensor
    R_gt: torch.Tensor
    t_gt: torch.Tensor
    targets: dict[str, torch.Tensor]
    masks_full: torch.Tensor | None


@dataclass
class PoseBatch:
    """Several frames' samples joined (:func:`pose_collate`).

    Attributes:
        batch: the joined instance inputs (image level: the network's images; zero padded).
        images: full-image paths: one (C, H_i, W_i) stack per frame; else empty.
        boxes: full-image paths: per frame the (k_i, 4) instance boxes in its pixels; image
            level: per instance its (1, 4) crop box.
        masks_full: full-image paths: per frame (k_i, H_i, W_i) uint8 masks; else empty.
        labels, R_gt, t_gt, targets: concatenated over the frames, instance order = boxes order.
        frame_index: (B,) int64 which frame of the batch each instance comes from.
        frame_ids: the frames' ids.
    """

    batch: InstanceBatch
    images: list[torch.Tensor]
    boxes: list[torch.Tensor]
    masks_full: list[torch.Tensor]
    labels: torch.Tensor
    R_gt: torch.Tensor
    t_gt: torch.Tensor
    targets: dict[str, torch.Tensor]
    frame_index: torch.Tensor
    frame_ids: list[str]

    def __len__(self) -> int:
        return int(self.labels.shape[0])

    def to(self, device: torch.device | str) -> "PoseBatch":
        """A copy with every tensor on ``device``."""
        return PoseBatch(
            batch=self.batch.to(device),
            images=[x.to(device) for x in self.images],
            boxes=[x.to(device) for x in self.boxes],
            masks_full=[x.to(device) for x in self.masks_full],
            labels=self.labels.to(device),
            R_gt=self.R_gt.to(device),
            t_gt=self.t_gt.to(device),
            targets={k: v.to(device) for k, v in self.targets.items()},
            frame_index=self.frame_index.to(device),
            frame_ids=list(self.frame_ids),
        )


class PoseTrainingSet(SeededTrainingSet):
    """Step-2 training samples of a :class:`PoseDataset` (or a :class:`MixedDataset`).

    Args:
        dataset: the frames (every used instance needs ``mask_visib``; models with faces).
        cfg: the step-2 config.
        class_ids: obj_ids of labels 1..K in order; default ``cfg.data.obj_ids``, or the
            dataset's ``info.obj_ids`` when that is empty.
        train: augment (True) or build the test-time inputs from GT boxes and masks (False).
        seed: the augmentation seed (default ``cfg.train.seed``).
        cache_root: folder of the target caches (default ``cfg.loss.target_cache``, or each
            source dataset's ``<root>/targets_cache``; :func:`open_target_cache`).
        depth_noise: the sensor depth model of the rendered crops (``cfg.render``; needed when
            ``share`` > 0 with ``sensor_noise``), e.g. ``functools.partial(
            uni6d.synth.noise.apply_depth_noise, config=SensorNoiseConfig())``.

    ``ds[i]`` is a :class:`PoseSample` (module docstring); frames without a usable instance
    give B = 0 (the loss then contributes 0).
    """

    def __init__(
        self,
        dataset: PoseDataset,
        cfg: PoseConfig,
        class_ids: Sequence[int] | None = None,
        *,
        train: bool = True,
        seed: int | None = None,
        cache_root: str | Path | None = None,
        depth_noise: DepthNoise | None = None,
    ) -> None:
        if not isinstance(dataset, PoseDataset):
            raise TypeError(f"dataset must be a PoseDataset, got {type(dataset).__name__}")
        if not isinstance(cfg, PoseConfig):
            raise TypeError(f"cfg must be a PoseConfig, got {type(cfg).__name__}")
        self.cfg = cfg
        self.spec = cfg.input.spec()
        if class_ids is None:
            class_ids = cfg.data.obj_ids or dataset.info.obj_ids
        class_ids = tuple(int(c) for c in class_ids)
        if not class_ids or len(set(class_ids)) != len(class_ids):
            raise ValueError(f"class_ids must be non-empty and unique, got {class_ids}")
        self.class_ids = class_ids
        self._label_of = {obj_id: k + 1 for k, obj_id in enumerate(class_ids)}
        self.models = dataset.models()
        missing = [c for c in class_ids if c not in self.models]
        if missing:
            raise ValueError(f"dataset {dataset!r} has no models for obj_ids {missing} (has {sorted(self.models)})")
        self.train = bool(train)
        self._setup(dataset, cfg, seed)
        self.crop_cfg = instance_crop_config(cfg, dataset.info.name)
        self.full_image = not self.crop_cfg.crop
        self.groups = target_groups(cfg)
        self.out_size = 2 * cfg.model.roi_size
        self.cache_root = str(cfg.loss.target_cache if cache_root is None else cache_root)
        self._caches: dict[int, TargetCache] = {}  # id(source dataset) -> its cache
        self._renderer = None
        self.render_share = float(cfg.render.share) if self.train else 0.0
        self.render_source = None
        if self.render_share > 0:
            jitter = max(cfg.instance.mask_jitter_kernels, default=0)
            self.render_source = RenderedCropSource(
                self.models,
                class_ids,
                cfg.render,
                dataset,
                background_ids=self._ids,
                depth_noise=depth_noise,
                normals=cfg.loss.normals,
                window_expand=cfg.instance.expand,
                window_margin_px=jitter,
                # the masked pixels (the jittered mask) read the filled depth and its normals
                # around them, and the bilinear rgb one pixel more
                window_context_px=_fill_reach_px(cfg.input.fill) + _NORMALS_REACH_PX + jitter // 2 + 1,
                # the full image and the unmasked box crop show every pixel of the frame / crop
                full_frame=self.full_image or not self.crop_cfg.apply_mask,
            )

    # ---------------------------------------------------------------- dataset protocol
    def __getitem__(self, index: int) -> PoseSample:
        return self.prepare(index)

    def __getstate__(self) -> dict:
        state = dict(self.__dict__)
        state["_renderer"] = None  # a pybullet client does not cross processes
        return state

    def close(self) -> None:
        """Close the renderer (it reopens on the next miss)."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        if self.render_source is not None:
            self.render_source.close()

    # ---------------------------------------------------------------- the sample
    def label_of(self, obj_id: int) -> int:
        """The class label 1..K of ``obj_id``."""
        return self._label_of[int(obj_id)]

    def is_rendered(self, index: int) -> bool:
        """Whether item ``index`` of this epoch is a rendered crop (module docstring)."""
        if self.render_share <= 0:
            return False
        return bool(np.random.default_rng((self.seed, self.epoch, int(index), 1)).random() < self.render_share)

    def prepare(self, index: int) -> PoseSample:
        """The sample of item ``index``: frame ``index``, or a rendered crop (module docstring)."""
        frame_id = self._check_index(index)
        if self.is_rendered(index):
            return self._rendered(index)
        frame = self.dataset.load_frame(frame_id)
        keep = [k for k, inst in enumerate(frame.instances) if self._usable(inst)]
        all_targets = self._targets(frame_id, frame) if keep else []
        rng = self.rng(index)
        frame = dataclasses.replace(frame, instances=[frame.instances[k] for k in keep])
        if self.train:
            frame = self.augment_frame(frame_id, frame, rng)
        return self._sample(frame_id, frame, [all_targets[k] for k in keep], rng)

    def _rendered(self, index: int) -> PoseSample:
        rng = self.rng(index)
        frame_id = f"render/{self.epoch}/{int(index)}"
        view = self.render_source.view(rng, frame_id)
        window = {"origin": view.origin, "image_size": view.image_size}
        if not view.frame.instances[0].mask_visib.any():  # nothing of it in view: B = 0, like an empty frame
            return self._sample(frame_id, dataclasses.replace(view.frame, instances=[]), [], rng, **window)
        return self._sample(frame_id, view.frame, [view.targets], rng, **window)

    def _sample(
        self,
        frame_id: str,
        frame: RGBDFrame,
        instance_targets: list[InstanceTargets],
        rng,
        origin: tuple[int, int] = (0, 0),
        image_size: tuple[int, int] | None = None,
    ) -> PoseSample:
        """Steps 4-6 of the module docstring: ``frame`` holds the kept instances, ``instance_targets`` theirs.

        ``frame`` (and its targets) may be the window at ``origin`` of an ``image_size`` (W, H)
        image (a rendered view's): the stack and the batch are then that image's (UV / PE, boxes).
        """
        filled = fill_depth_holes(frame.depth_m, method=self.cfg.input.fill)  # also what the centroids read
        frame = dataclasses.replace(frame, depth_m=filled)
        stack = build_input_stack(frame.rgb, filled, frame.K, self.spec, origin=origin, image_size=image_size)
        # full-image paths: the network reads `image`; the batch only carries boxes, masks and
        # transforms, so it is built from the first channel alone (no per-instance image copies)
        source = (
            dataclasses.replace(stack, data=stack.data[:1], channels=stack.channels[:1]) if self.full_image else stack
        )
        batch = build_instance_batch(source, frame, self.crop_cfg, rng if self.train else None, self.train)
        targets = build_target_batch(
            instance_targets,
            batch,
            out_size=self.out_size,
            groups=self.groups,
            models=self.models,
            origin=None if image_size is None else origin,
        )
        instances = [frame.instances[int(i)] for i in batch.indices]
        n = len(instances)
        return PoseSample(
            frame_id=frame_id,
            batch=batch,
            image=torch.from_numpy(stack.data) if self.full_image else None,
            labels=torch.tensor([self._label_of[inst.obj_id] for inst in instances], dtype=torch.int64),
            R_gt=torch.as_tensor(np.array([inst.R_m2c for inst in instances], np.float32).reshape(n, 3, 3)),
            t_gt=torch.as_tensor(np.array([inst.t_m2c for inst in instances], np.float32).reshape(n, 3)),
            targets=targets,
            masks_full=batch.masks_crop.to(torch.uint8) if self.full_image else None,
        )

    def _usable(self, inst) -> bool:
        return is_training_instance(inst, self._label_of, self.cfg.data.min_visib_fract)

    def _targets(self, frame_id: str, frame: RGBDFrame):
        """Targets of every annotated instance of ``frame`` (the cache is keyed by source dataset)."""
        source, source_id = (
            self.dataset.source_of(frame_id) if isinstance(self.dataset, MixedDataset) else (self.dataset, frame_id)
        )
        cache = self._caches.get(id(source))
        if cache is None:
            cache = self._caches[id(source)] = open_target_cache(
                source, self.cache_root, self.cfg.loss.visib_mode, self.cfg.loss.normals
            )
        if self._renderer is None:
            from uni6d.render import PybulletRenderer

            self._renderer = PybulletRenderer()
        known = [inst for inst in frame.instances if inst.obj_id in self.models]
        if len(known) != len(frame.instances):
            unknown = sorted({inst.obj_id for inst in frame.instances} - set(self.models))
            raise ValueError(f"frame {frame_id}: instances of obj_ids {unknown} have no model in {source!r}")
        return cache.get_or_compute(dataclasses.replace(frame, frame_id=source_id), self.models, self._renderer)


def pose_collate(samples: Sequence[PoseSample]) -> PoseBatch:
    """DataLoader ``collate_fn`` of :class:`PoseTrainingSet` samples (any B_i, including 0)."""
    samples = list(samples)
    if not samples or not all(isinstance(s, PoseSample) for s in samples):
        raise TypeError("pose_collate takes a non-empty sequence of PoseSample")
    full_image = samples[0].image is not None
    batch = concat_instance_batches([s.batch for s in samples])
    if full_image:
        images = [s.image for s in samples]
        boxes = [s.batch.boxes_crop for s in samples]
        masks_full = [s.masks_full for s in samples]
    else:
        images, masks_full = [], []
        boxes = [batch.boxes_crop[i : i + 1] for i in range(len(batch))]
    keys = samples[0].targets.keys()
    return PoseBatch(
        batch=batch,
        images=images,
        boxes=boxes,
        masks_full=masks_full,
        labels=torch.cat([s.labels for s in samples]),
        R_gt=torch.cat([s.R_gt for s in samples]),
        t_gt=torch.cat([s.t_gt for s in samples]),
        targets={k: torch.cat([s.targets[k] for s in samples]) for k in keys},
        frame_index=torch.cat([torch.full((len(s.labels),), i, dtype=torch.int64) for i, s in enumerate(samples)]),
        frame_ids=[s.frame_id for s in samples],
    )
