"""Frames -> step-1 (Mask R-CNN) inputs and training samples (SPEC §2.1, §2.2, §2.4).

The detector input is C channels, channels-first float32, in natural units (the model
normalises them, :mod:`uni6d.models.segmentation.maskrcnn`), in ``InputSpec.channels`` order:

| group | ch | value |
|---|---|---|
| rgb | 3 | uint8 / 255, in [0, 1] |
| depth | 1 | hole-completed depth (``cfg.input.fill``), metres / ``cfg.input.depth_divisor`` |
| uv | 2 | plain UV of the ORIGINAL full image (u / W, v / H), carried through every crop / resize |

Only these groups exist for step 1 (RGB-D is the paper's detector input; RGB-D+UV its Table-7
ablation).

Training sample of frame ``index`` (:meth:`SegTrainingSet.prepare`), all at the frame's full
resolution until the one geometric warp:

1. background replacement (synthetic frames only, when ``cfg.aug.background_dir`` is set; frames
   a :class:`~uni6d.data.compose.MixedDataset` marks real keep theirs), depth holes
   (``depth_holes_p``), photometric noise (``photometric_p``);
2. depth hole completion, and the UV map of the full image;
3. random crop keeping every object (``crop_p``), then the multi-scale resize (short side from
   ``short_sides``, long side <= ``max_long``; empty ``short_sides`` = no resize), applied to
   rgb (linear), depth (nearest), masks (nearest) and the UV map (linear, like the rgb) as one
   deterministic transform;
4. targets: instances of unknown objects, with ``visib_fract < cfg.data.min_visib_fract``, or
   with an empty mask after the crop are dropped; ``boxes`` are the masks' tight boxes.

Randomness: every draw of item ``index`` comes from ``np.random.default_rng((seed, epoch,
index))``, so a sample depends on (seed, epoch, index) only, not on worker processes, order or
earlier items. Call :meth:`SegTrainingSet.set_epoch` before each epoch (non-persistent DataLoader
workers copy the dataset, epoch included, when an epoch's iteration starts).

Background folder: ``*.png`` / ``*.jpg`` / ``*.jpeg`` colour images (any size); an optional
depth for ``NAME.png`` is ``NAME_depth.png``, 16-bit millimetres (without one the frame's own
depth is kept behind the objects).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import Dataset

from uni6d.config.common import InputConfig
from uni6d.config.seg import SegConfig
from uni6d.data.base import PoseDataset
from uni6d.data.compose import MixedDataset
from uni6d.data.image_io import read_depth_m, read_rgb
from uni6d.data.subset import select_frames
from uni6d.data.transforms import (
    AffineCrop,
    Compose,
    GeometricTransform,
    photometric_noise,
    random_crop_keep_all,
    random_depth_holes,
    random_multiscale,
    replace_background,
)
from uni6d.geometry import InputSpec, fill_depth_holes, uv_map
from uni6d.structures import RGBDFrame, box_from_mask

__all__ = [
    "SEG_GROUPS",
    "BACKGROUND_DEPTH_SUFFIX",
    "SegSample",
    "SeededTrainingSet",
    "SegTrainingSet",
    "seg_input_spec",
    "stack_seg_input",
    "warped_uv_map",
    "frame_to_input",
    "collate_fn",
    "list_backgrounds",
]

SEG_GROUPS = ("rgb", "depth", "uv")
BACKGROUND_DEPTH_SUFFIX = "_depth.png"
_IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")


def seg_input_spec(cfg: SegConfig | InputConfig) -> InputSpec:
    """The :class:`~uni6d.geometry.InputSpec` of a step-1 config, checked to use rgb / depth / uv only."""
    input_cfg = cfg.input if isinstance(cfg, SegConfig) else cfg
    if not isinstance(input_cfg, InputConfig):
        raise TypeError(f"cfg must be a SegConfig or an InputConfig, got {type(cfg).__name__}")
    spec = input_cfg.spec()
    extra = [g for g in ("xy", "nrm", "pe") if getattr(spec, g)]
    if extra:
        raise ValueError(
            f"cfg.input: the step-1 detector takes only {SEG_GROUPS} channels (SPEC §2.2), but "
            f"{', '.join(extra)} {'is' if len(extra) == 1 else 'are'} switched on"
        )
    return spec


def stack_seg_input(rgb: np.ndarray, depth_m: np.ndarray, uv: np.ndarray | None, spec: InputSpec) -> torch.Tensor:
    """Stack the step-1 channels of one image (no hole completion, no normalisation).

    Args:
        rgb: (H, W, 3) uint8.
        depth_m: (H, W) float32 metres (already hole-completed), 0 = missing.
        uv: (2, H, W) float32 plain UV of the original image, warped like the image; needed
            when ``spec.uv``.
        spec: which groups (rgb / depth / uv only) and ``depth_divisor``.

    Returns:
        (C, H, W) float32 tensor, ``C = len(spec.channels)``.
    """
    h, w = depth_m.shape
    if rgb.shape != (h, w, 3) or rgb.dtype != np.uint8:
        raise ValueError(f"rgb must be ({h}, {w}, 3) uint8 like the depth map, got {rgb.shape} {rgb.dtype}")
    parts = []
    if spec.rgb:
        parts.append(torch.from_numpy(np.ascontiguousarray(rgb.transpose(2, 0, 1))).float().div_(255.0))
    if spec.depth:
        parts.append(torch.from_numpy(depth_m.astype(np.float32, copy=True))[None].div_(float(spec.depth_divisor)))
    if spec.uv:
        if uv is None or uv.shape != (2, h, w):
            got = None if uv is None else uv.shape
            raise ValueError(f"uv must be a (2, {h}, {w}) map when the uv group is on, got {got}")
        parts.append(torch.from_numpy(np.ascontiguousarray(uv, dtype=np.float32)))
    return torch.cat(parts, 0)


def warped_uv_map(transform: GeometricTransform, image_size: tuple[int, int]) -> np.ndarray:
    """The plain UV of the ORIGINAL image as seen through ``transform`` (SPEC §2.1).

    Output pixel p' = (u', v') shows original pixel ``A^-1 p'``, so its UV is
    ``((u' - t_x) / s_x / W, (v' - t_y) / s_y / H)``: what warping the full-resolution
    :func:`~uni6d.geometry.uv_map` with ``transform`` gives, evaluated in closed form (exact, and
    without the bilinear blend with the zero border along the edges of an upscale). Sources
    between the outermost pixel centres and the image border are clamped to those centres;
    pixels the warp leaves without content (0 in the image) are 0.

    Args:
        transform: the geometric transform (axis-aligned scale and shift) of the frame.
        image_size: (W, H) of the original image.

    Returns:
        (2, H', W') float32, channel 0 = u / W, channel 1 = v / H; ``(W', H') = transform.out_size``.
    """
    width, height = image_size
    out_w, out_h = transform.out_size
    A = transform.matrix
    if (out_w, out_h) == (width, height) and np.allclose(A, np.eye(3)):
        return uv_map(height, width)
    u = np.clip((np.arange(out_w) - A[0, 2]) / A[0, 0], 0, width - 1) / width
    v = np.clip((np.arange(out_h) - A[1, 2]) / A[1, 1], 0, height - 1) / height
    out = np.empty((2, out_h, out_w), np.float32)
    out[0] = u[None, :]
    out[1] = v[:, None]
    content = transform.apply_image(np.ones((height, width), np.uint8), "nearest") > 0
    out[:, ~content] = 0
    return out


def frame_to_input(
    frame: RGBDFrame, cfg: SegConfig | InputConfig, filled_depth_m: np.ndarray | None = None
) -> torch.Tensor:
    """The detector input of a full, un-augmented frame (inference): hole completion
    (``cfg.input.fill``), then the channels of the module docstring.

    Args:
        frame: the frame at its native resolution.
        cfg: a step-1 config (or its input section).
        filled_depth_m: ``frame.depth_m`` already hole-completed with ``cfg``'s method (the
            pipeline completes it once for both steps); None = complete it here.

    Returns:
        (C, H, W) float32 tensor for :meth:`~uni6d.models.RGBDMaskRCNN.detect`.
    """
    if not isinstance(frame, RGBDFrame):
        raise TypeError(f"frame must be an RGBDFrame, got {type(frame).__name__}")
    spec = seg_input_spec(cfg)
    fill = (cfg.input if isinstance(cfg, SegConfig) else cfg).fill
    if filled_depth_m is not None:
        depth = filled_depth_m
    else:
        depth = fill_depth_holes(frame.depth_m, method=fill) if spec.depth else frame.depth_m
    uv = uv_map(frame.height, frame.width) if spec.uv else None
    return stack_seg_input(frame.rgb, depth, uv, spec)


@dataclass(frozen=True)
class SegSample:
    """One prepared training sample.

    Attributes:
        image: (C, H', W') float32 detector input.
        target: ``boxes`` (N, 4) float32 xyxy px, ``labels`` (N,) int64 in 1..K, ``masks``
            (N, H', W') uint8, ``obj_ids`` (N,) int64 (dataset ids of the labels).
        transform: the geometric transform from the original frame to the sample
            (output pixels = ``transform.matrix`` @ original pixels).
        frame: the augmented frame (rgb, filled depth, ``K' = A K``, all instances).
    """

    image: torch.Tensor
    target: dict[str, torch.Tensor]
    transform: GeometricTransform
    frame: RGBDFrame


class SeededTrainingSet(Dataset):
    """What the step-1 and step-2 training sets share: the frame ids, the per-(seed, epoch, index)
    random generator and the frame-level augmentations (background replacement of synthetic
    frames, depth holes, photometric noise; ``cfg.aug``).

    Subclasses call :meth:`_setup` in ``__init__`` and implement ``__getitem__``.
    """

    def _setup(self, dataset: PoseDataset, cfg, seed: int | None) -> None:
        self.dataset = dataset
        self.seed = int(cfg.train.seed if seed is None else seed)
        self.epoch = 0
        ids = select_frames(dataset.frame_ids(), cfg.data.max_frames or None, "first")
        if not ids:
            raise ValueError(f"dataset {dataset!r} has no frames")
        self._ids = ids
        self._aug = cfg.aug
        self.backgrounds = list_backgrounds(cfg.aug.background_dir) if cfg.aug.background_dir else []

    def __len__(self) -> int:
        return len(self._ids)

    def set_epoch(self, epoch: int) -> None:
        """Select the epoch's augmentations (the rng of item i is seeded by (seed, epoch, i))."""
        if isinstance(epoch, bool) or not isinstance(epoch, int) or epoch < 0:
            raise ValueError(f"epoch must be an int >= 0, got {epoch!r}")
        self.epoch = epoch

    def rng(self, index: int) -> np.random.Generator:
        """The generator of item ``index`` in the current epoch."""
        return np.random.default_rng((self.seed, self.epoch, int(index)))

    def _check_index(self, index) -> str:
        if isinstance(index, bool) or not isinstance(index, (int, np.integer)) or not 0 <= index < len(self._ids):
            raise IndexError(f"index must be an int in [0, {len(self._ids)}), got {index!r}")
        return self._ids[index]

    def augment_frame(self, frame_id: str, frame: RGBDFrame, rng: np.random.Generator) -> RGBDFrame:
        """Background replacement (synthetic frames only: those a :class:`MixedDataset` marks
        real keep theirs), depth holes (``depth_holes_p``), photometric noise (``photometric_p``)."""
        aug = self._aug
        real = isinstance(self.dataset, MixedDataset) and self.dataset.is_real(frame_id)
        if self.backgrounds and not real:
            rgb_path, depth_path = self.backgrounds[int(rng.integers(len(self.backgrounds)))]
            background_depth = None if depth_path is None else read_depth_m(depth_path, 1e-3)
            frame = replace_background(frame, read_rgb(rgb_path), rng, background_depth_m=background_depth)
        if rng.random() < aug.depth_holes_p:
            frame = dataclasses.replace(frame, depth_m=random_depth_holes(frame.depth_m, rng))
        if rng.random() < aug.photometric_p:
            frame = dataclasses.replace(frame, rgb=photometric_noise(frame.rgb, rng))
        return frame


class SegTrainingSet(SeededTrainingSet):
    """Step-1 training samples of a :class:`PoseDataset` (or a :class:`MixedDataset`).

    Args:
        dataset: the frames (every instance needs ``mask_visib``).
        cfg: the step-1 config (``input``, ``aug``, ``data.min_visib_fract``, ``data.max_frames``).
        class_ids: obj_ids of labels 1..K in order (label = position + 1); default
            ``cfg.data.obj_ids``, or the dataset's ``info.obj_ids`` when that is empty.
            Instances of other objects are dropped (they become background).
        train: augment (True) or return the frames as they are (False).
        seed: the augmentation seed (default ``cfg.train.seed``).

    ``ds[i]`` is ``(image (C, H, W) float32, target dict)``; see :meth:`prepare`.
    """

    def __init__(
        self,
        dataset: PoseDataset,
        cfg: SegConfig,
        class_ids: Sequence[int] | None = None,
        *,
        train: bool = True,
        seed: int | None = None,
    ) -> None:
        if not isinstance(dataset, PoseDataset):
            raise TypeError(f"dataset must be a PoseDataset, got {type(dataset).__name__}")
        if not isinstance(cfg, SegConfig):
            raise TypeError(f"cfg must be a SegConfig, got {type(cfg).__name__}")
        self.spec = seg_input_spec(cfg)
        self.cfg = cfg
        self.dataset = dataset
        if class_ids is None:
            class_ids = cfg.data.obj_ids or dataset.info.obj_ids
        class_ids = tuple(int(c) for c in class_ids)
        if not class_ids or len(set(class_ids)) != len(class_ids):
            raise ValueError(f"class_ids must be non-empty and unique, got {class_ids}")
        self.class_ids = class_ids
        self._label_of = {obj_id: k + 1 for k, obj_id in enumerate(class_ids)}
        self.train = bool(train)
        self._setup(dataset, cfg, seed)

    def __getitem__(self, index: int) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        sample = self.prepare(index)
        return sample.image, sample.target

    def prepare(self, index: int) -> SegSample:
        """The sample of frame ``index`` with its transform and augmented frame (module docstring)."""
        frame_id = self._check_index(index)
        frame = self.dataset.load_frame(frame_id)
        for inst in frame.instances:
            if inst.mask_visib is None:
                raise ValueError(
                    f"frame {frame.frame_id or frame_id}: instance of obj_id {inst.obj_id} has no mask_visib; "
                    "step-1 training needs visible masks"
                )
        rng = self.rng(index)
        if self.train:
            frame = self.augment_frame(frame_id, frame, rng)
        if self.spec.depth:
            frame = dataclasses.replace(frame, depth_m=fill_depth_holes(frame.depth_m, method=self.cfg.input.fill))
        transform = self._draw_transform(frame, rng)
        uv = warped_uv_map(transform, (frame.width, frame.height)) if self.spec.uv else None
        if not _is_identity(transform, frame):
            frame = transform.apply_frame(frame)
        image = stack_seg_input(frame.rgb, frame.depth_m, uv, self.spec)
        return SegSample(image=image, target=self._target(frame), transform=transform, frame=frame)

    def _draw_transform(self, frame: RGBDFrame, rng: np.random.Generator) -> GeometricTransform:
        identity = AffineCrop.identity((frame.width, frame.height))
        if not self.train:
            return identity
        aug = self.cfg.aug
        crop = random_crop_keep_all(frame, rng, p=aug.crop_p)
        if not aug.short_sides:
            return crop
        cropped = frame if _is_identity(crop, frame) else crop.apply_frame(frame)
        resize = random_multiscale(cropped, rng, short_sides=aug.short_sides, max_long=aug.max_long)
        return Compose((crop, resize))

    def _target(self, frame: RGBDFrame) -> dict[str, torch.Tensor]:
        h, w = frame.height, frame.width
        min_visib = self.cfg.data.min_visib_fract
        masks, labels, obj_ids = [], [], []
        for inst in frame.instances:
            if inst.obj_id not in self._label_of:
                continue
            if inst.visib_fract is not None and inst.visib_fract < min_visib:
                continue
            if not inst.mask_visib.any():
                continue
            masks.append(inst.mask_visib)
            labels.append(self._label_of[inst.obj_id])
            obj_ids.append(inst.obj_id)
        boxes = np.stack([box_from_mask(m) for m in masks]) if masks else np.zeros((0, 4))
        stacked = np.stack(masks).astype(np.uint8) if masks else np.zeros((0, h, w), np.uint8)
        return {
            "boxes": torch.from_numpy(boxes.astype(np.float32)),
            "labels": torch.tensor(labels, dtype=torch.int64),
            "masks": torch.from_numpy(stacked),
            "obj_ids": torch.tensor(obj_ids, dtype=torch.int64),
        }


def collate_fn(
    batch: Sequence[tuple[torch.Tensor, dict[str, torch.Tensor]]],
) -> tuple[list[torch.Tensor], list[dict[str, torch.Tensor]]]:
    """DataLoader ``collate_fn``: images differ in size, so they stay a list.

    Returns:
        (B images (C, H_i, W_i), B target dicts).
    """
    return [image for image, _ in batch], [target for _, target in batch]


def _is_identity(transform: GeometricTransform, frame: RGBDFrame) -> bool:
    return transform.out_size == (frame.width, frame.height) and np.allclose(transform.matrix, np.eye(3))


def list_backgrounds(folder: str) -> list[tuple[Path, Path | None]]:
    """(rgb path, depth path or None) of every background image of ``folder``, sorted."""
    root = Path(folder)
    if not root.is_dir():
        raise ValueError(f"cfg.aug.background_dir {folder!r} is not a folder")
    images = sorted(
        p
        for p in root.iterdir()
        if p.suffix.lower() in _IMAGE_SUFFIXES and not p.name.endswith(BACKGROUND_DEPTH_SUFFIX)
    )
    if not images:
        raise ValueError(f"cfg.aug.background_dir {folder!r} holds no .png / .jpg background images")
    out = []
    for p in images:
        depth = p.with_name(p.stem + BACKGROUND_DEPTH_SUFFIX)
        out.append((p, depth if depth.is_file() else None))
    return out
