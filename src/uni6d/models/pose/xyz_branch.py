"""The XYZ rotation branch [ours, issue 23]: rotation from the crop's own geometry.

The paper's RT head reads the rotation off the RoI features of the whole input stack. On CPU
budgets that head gives one rotation per class (docs/benchmarks.md, "Do the step-2 networks use
their input?"), while a small CNN on the object's centred camera-frame points learns rotation
from fresh views (issue 23: ~5x10^5 views, under an hour on 2 cores). This module is that CNN,
as a part of the step-2 network (``model.rotation: xyz_branch``): the RT head keeps the
translation, the branch gives the rotation.

Its input is built from the channels the network already receives, inside the forward pass, so
training and inference share it exactly (:meth:`XYZRotationBranch.geometry`):

1. camera-frame X, Y (the ``x``, ``y`` channels, metres) and Z (``d`` x ``depth_divisor``) of
   the instance crop, whose pixels outside the instance mask are 0 (image-level crops);
2. the mask ``Z > 0``, the masked centroid of the points, and the points minus it, divided by
   ``scale_m`` (the size of the objects: the values then lie in about [-1, 1]); with
   ``depth_band_m`` > 0, the points whose depth lies farther than that from the centroid's are
   dropped and the centroid taken again, twice (a step-1 mask that bleeds onto the table or the
   object behind; means, not a median, so that the ONNX export keeps working);
3. ``roi_align`` of ``(Xc, Yc, Zc, mask)`` over the instance box (``boxes``, expanded by
   ``box_expand`` about its centre) to ``size x size``: the crop's size, padding and placement
   drop out.

Then ``len(channels)`` stages of ``conv3x3 stride 2 -> GroupNorm -> ReLU`` (size / 2^n), a flatten
(the layout matters: a rotation is where the points are), one FC layer with ReLU and a linear
layer to 6 numbers per class (the 6D rotation of Zhou et al. 2019, the RT head's encoding); the
label picks its 6. The rotation is the egocentric model -> camera rotation: the centred points are
in the camera frame, so their shape shows it directly.

Why by hand: no library ships a rotation regressor over masked XYZ crops; the parts are torch's.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import Tensor, nn
from torchvision.ops import roi_align

from uni6d.geometry.checks import check_int
from uni6d.models.backbones import group_norm

__all__ = ["XYZ_CHANNELS", "XYZRotationBranch"]

XYZ_CHANNELS = ("d", "x", "y")
"""The input channels the branch reads (depth / divisor, camera-frame X, Y in metres)."""


class XYZRotationBranch(nn.Module):
    """Class-specific 6D rotation from the centred, masked XYZ of instance crops (module docstring).

    Args:
        num_classes: K; labels are 1..K.
        input_channels: the channel names of the images it is given (``InputSpec.channels``);
            must contain ``d``, ``x`` and ``y``.
        depth_divisor: metres per unit of the ``d`` channel (``input.depth_divisor``).
        size: the side of the pooled geometry image (64).
        channels: the widths of the stride-2 conv stages; ``size`` must be divisible by
            ``2 ** len(channels)``.
        fc_channels: the width of the FC layer.
        scale_m: metres that map to 1.0 in the centred points (about an object's size).
        box_expand: the pooled box is the instance box grown by this fraction of its side.
        depth_band_m: drop the points farther in depth than this from the instance's centroid
            (metres; 0 = keep every masked point, as the views train it).
    """

    def __init__(
        self,
        num_classes: int,
        input_channels: Sequence[str],
        depth_divisor: float,
        *,
        size: int = 64,
        channels: Sequence[int] = (32, 64, 128, 256),
        fc_channels: int = 256,
        scale_m: float = 0.1,
        box_expand: float = 0.15,
        depth_band_m: float = 0.0,
    ) -> None:
        super().__init__()
        check_int(num_classes, "num_classes", 1)
        check_int(size, "size", 4)
        check_int(fc_channels, "fc_channels", 1)
        channels = tuple(int(c) for c in channels)
        if not channels or any(c < 1 for c in channels):
            raise ValueError(f"channels must be one or more widths >= 1, got {channels}")
        if size % (2 ** len(channels)):
            raise ValueError(f"size must be divisible by 2 ** len(channels) = {2 ** len(channels)}, got {size}")
        input_channels = tuple(input_channels)
        missing = [c for c in XYZ_CHANNELS if c not in input_channels]
        if missing:
            raise ValueError(
                f"the XYZ rotation branch reads the input channels {XYZ_CHANNELS}; the input has no {missing} "
                f"(channels {input_channels}): switch on input.depth and input.xy"
            )
        if not depth_divisor > 0 or not scale_m > 0 or not box_expand >= 0 or not depth_band_m >= 0:
            raise ValueError(
                "depth_divisor and scale_m must be > 0, box_expand and depth_band_m >= 0, got "
                f"{depth_divisor}, {scale_m}, {box_expand}, {depth_band_m}"
            )
        self.num_classes = int(num_classes)
        self.size = int(size)
        self.depth_divisor = float(depth_divisor)
        self.scale_m = float(scale_m)
        self.box_expand = float(box_expand)
        self.depth_band_m = float(depth_band_m)
        self.input_index = tuple(input_channels.index(c) for c in XYZ_CHANNELS)
        layers: list[nn.Module] = []
        width = 4
        for c in channels:
            layers += [nn.Conv2d(width, c, 3, stride=2, padding=1, bias=False), group_norm(c), nn.ReLU(inplace=True)]
            width = c
        self.convs = nn.Sequential(*layers)
        side = size // 2 ** len(channels)
        self.fc = nn.Sequential(nn.Flatten(), nn.Linear(width * side * side, fc_channels), nn.ReLU(inplace=True))
        self.rot = nn.Linear(fc_channels, 6 * self.num_classes)

    def geometry(self, images: Tensor, boxes: Tensor) -> Tensor:
        """(N, 4, size, size) float32: centred X, Y, Z / ``scale_m`` (0 off the mask) and the mask.

        Args:
            images: (N, C, H, W) natural units (``InstanceBatch.inputs``), masked instance crops.
            boxes: (N, 4) float, one instance box per image, its pixels (``aligned=True`` convention).
        """
        d_i, x_i, y_i = self.input_index
        return self.geometry_dxy(images[:, [d_i, x_i, y_i]], boxes)

    def geometry_dxy(self, dxy: Tensor, boxes: Tensor) -> Tensor:
        """:meth:`geometry` of images that hold only the ``d``, ``x``, ``y`` channels, in that order."""
        dxy = dxy.float()
        z = dxy[:, 0] * self.depth_divisor
        mask = (z > 0).float()
        points = torch.stack([dxy[:, 1], dxy[:, 2], z], 1) * mask[:, None]
        xyz = points
        centroid = xyz.sum((2, 3)) / mask.sum((1, 2)).clamp_min(1.0)[:, None]
        if self.depth_band_m > 0:
            valid = mask
            for _ in range(2):  # each pass from all the points: one that a far centroid dropped comes back
                near = ((z - centroid[:, 2, None, None]).abs() <= self.depth_band_m).float()
                mask = valid * near
                xyz = points * near[:, None]
                centroid = xyz.sum((2, 3)) / mask.sum((1, 2)).clamp_min(1.0)[:, None]
        centred = (xyz - centroid[:, :, None, None]) * mask[:, None] / self.scale_m
        grown = _grow(boxes.float(), self.box_expand)
        # the image index of each box as a cumulative sum, not arange(len): the ONNX export keeps N dynamic
        index = torch.cumsum(torch.ones_like(grown[:, :1]), 0) - 1.0
        rois = torch.cat([index, grown], 1)
        stack = torch.cat([centred, mask[:, None]], 1)
        return roi_align(stack, rois, (self.size, self.size), spatial_scale=1.0, sampling_ratio=2, aligned=True)

    def forward(self, images: Tensor, boxes: Tensor, labels: Tensor) -> Tensor:
        """(N, 6) the 6D rotation of each image's instance (the class of its label).

        Args:
            images: (N, C, H, W) natural units, masked instance crops, channels as ``input_channels``.
            boxes: (N, 4) float, the instance box of each image, its pixels.
            labels: (N,) int64 in 1..K.
        """
        return self.from_geometry(self.geometry(images, boxes), labels)

    def forward_frames(
        self, images: Sequence[Tensor], boxes: Sequence[Tensor], masks: Sequence[Tensor], labels: Tensor
    ) -> Tensor:
        """(R, 6) the 6D rotation of instances of whole frames, each given by a box and a mask
        (the Uni6D baseline, which has no crops): the same as :meth:`forward` on masked crops.

        Each instance's window (its box grown by ``box_expand``, in whole pixels, inside the
        image) is cut out of the frame's ``d, x, y`` and masked, the windows are padded to one
        size with zeros (off the mask, which changes nothing) and the box moved into its window.

        Args:
            images: B tensors (C, H_i, W_i) natural units, channels as ``input_channels``.
            boxes: B tensors (n_i, 4) float xyxy in each image's pixels.
            masks: B tensors (n_i, H_i, W_i), the instance masks (bool, 0/1, or probabilities:
                a pixel is the instance's where the value is > 0.5).
            labels: (sum n_i,) int64 in 1..K, in the order of the boxes.
        """
        if not sum(len(b) for b in boxes):
            return self.rot.weight.new_zeros((0, 6))
        return self.from_geometry(self.geometry_dxy(*self.frame_windows(images, boxes, masks)), labels)

    def frame_windows(
        self, images: Sequence[Tensor], boxes: Sequence[Tensor], masks: Sequence[Tensor]
    ) -> tuple[Tensor, Tensor]:
        """The masked ``d, x, y`` windows of :meth:`forward_frames` (its arguments, at least one
        box): (R, 3, h, w) zero padded to the largest window, and (R, 4) each box in its window.
        :meth:`geometry_dxy` takes them (and the ONNX graph of the branch,
        :class:`uni6d.inference.onnx.XYZWindowGraph`)."""
        index = list(self.input_index)
        crops, shifted = [], []
        for image, frame_boxes, frame_masks in zip(images, boxes, masks):
            height, width = image.shape[-2:]
            dxy = image[index].float()
            for box, mask in zip(frame_boxes.float(), frame_masks):
                g = _grow(box[None], self.box_expand)[0].tolist()
                x0, y0 = min(max(int(math.floor(g[0])), 0), width - 1), min(max(int(math.floor(g[1])), 0), height - 1)
                x1, y1 = max(min(int(math.ceil(g[2])), width), x0 + 1), max(min(int(math.ceil(g[3])), height), y0 + 1)
                inside = (mask[y0:y1, x0:x1].float() > 0.5).to(dxy.dtype)
                crops.append(dxy[:, y0:y1, x0:x1] * inside)
                shifted.append(box - box.new_tensor([x0, y0, x0, y0]))
        h, w = max(c.shape[1] for c in crops), max(c.shape[2] for c in crops)
        stack = crops[0].new_zeros((len(crops), 3, h, w))
        for i, c in enumerate(crops):
            stack[i, :, : c.shape[1], : c.shape[2]] = c
        return stack, torch.stack(shifted)

    def from_geometry(self, geometry: Tensor, labels: Tensor) -> Tensor:
        """(N, 6) from the pooled :meth:`geometry` (the pre-training runs on it directly)."""
        out = self.rot(self.fc(self.convs(geometry.to(self.rot.weight.dtype))))
        out = out.reshape(len(out), self.num_classes, 6)
        return out[torch.arange(len(out), device=out.device), labels - 1]

    def extra_repr(self) -> str:
        return (
            f"num_classes={self.num_classes}, size={self.size}, depth_divisor={self.depth_divisor}, "
            f"scale_m={self.scale_m}, box_expand={self.box_expand}, depth_band_m={self.depth_band_m}"
        )


def _grow(boxes: Tensor, fraction: float) -> Tensor:
    """(N, 4) boxes grown by ``fraction`` of their side about their centres."""
    centre = 0.5 * (boxes[:, :2] + boxes[:, 2:])
    half = 0.5 * (boxes[:, 2:] - boxes[:, :2]) * (1.0 + fraction)
    return torch.cat([centre - half, centre + half], 1)
