"""The Uni6D baseline (SPEC §2.6): one network on the full image, detector and pose heads together.

Uni6D (the paper's predecessor) has no step 1 / step 2 split: the full, uncropped and unmasked
image with ALL input groups (RGB, D, UV, XY, NRM, PE) goes through one ResNet + FPN; the Mask
R-CNN heads and the RT and abc heads all read that pyramid, the pose heads through RoIAlign over
the instance boxes. There is no crop, no mask and no depth denoising module, which is what
Uni6Dv2's two noise-elimination steps add. :class:`Uni6DNet` is composed of an already-built
:class:`~uni6d.models.segmentation.RGBDMaskRCNN` (its transform, backbone, RPN and RoI heads)
plus the pose parts of step 2 (:class:`MultiLevelRoIAlign`, :class:`RTHead`, :class:`AbcHead`);
:func:`uni6d.models.build_uni6d_model` builds it from a detector and a pose config::

    x, targets, P = detector.features(images, targets)   # normalise all C channels, resize / pad;
                                                         # ResNet + FPN over ALL C channels, once
    detections, losses = detector.heads(x, P, targets)   # Mask R-CNN: RPN, box, class and mask heads
    f = roi_pool(P, boxes)                               # RoIAlign 14x14 on P2..P5 (no denoiser)
    rot6d, t_out = rt_head(f, labels)                    # class-specific 6D rotation + translation
    abc = abc_head(f, labels)                            # model-frame (a, b, c) at 28x28 (training loss)

Which boxes the pose heads read
    Training (:meth:`Uni6DNet.losses`): the ground-truth instance boxes and labels [ours]. The
    Uni6D paper trains the pose heads on the RoIAlign features of the instance boxes; using the
    GT boxes gives every instance exactly one pose RoI, independent of the proposal sampling, so
    the pose losses are per instance like Uni6Dv2's. Inference (:meth:`Uni6DNet.detect`): the
    detected boxes and labels, pooled from the same pyramid as the detections (one backbone
    pass). :meth:`Uni6DNet.pose_of_boxes` pools given boxes (e.g. oracle GT boxes at test time,
    the "based on GT" rows).

Coordinates
    Boxes are ``(x_min, y_min, x_max, y_max)`` in the input's pixels, pixel i spanning
    [i, i + 1) (``roi_align(aligned=True)``, as :class:`PoseNet`). With ``min_size = 0`` the
    transform keeps the native resolution and the pyramid is in input pixels; with a resize,
    boxes are mapped to the transformed size before pooling and detections are mapped back.

Rotation [ours, issue 23]
    With ``xyz_branch`` (``model.rotation: xyz_branch``) the rotation comes from the XYZ rotation
    branch, as in Uni6Dv2's step 2, the RT head keeping the translation. Uni6D has no crops: the
    branch reads each instance's masked ``d, x, y`` of the whole frame over its box
    (:meth:`~uni6d.models.pose.xyz_branch.XYZRotationBranch.forward_frames`), with the GT masks in
    training, the detector's own masks (probability > 0.5) at inference, and given masks for
    given boxes (:meth:`Uni6DNet.pose_of_boxes`).

Translation
    ``t_out`` is metres, camera frame: t itself (``"absolute"``, Uni6D's) or its residual to the
    centroid of the instance's masked valid XYZ (``"centroid_residual"`` [ours]; the caller
    computes the centroid, :func:`uni6d.models.pose.output.masked_centroid`).

The step-2 protocol (:mod:`uni6d.models.pose.protocol`)
    :meth:`Uni6DNet.training_outputs` gives the poses of a batch's GT instances and, as the
    network's own losses, the Mask R-CNN losses; :meth:`Uni6DNet.estimate` poses a frame's own
    detections (no instances given) or given boxes (an oracle).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping, Sequence
from typing import TYPE_CHECKING, Any

import torch
from torch import Tensor, nn
from torchvision.models.detection.transform import resize_boxes

from uni6d.models.pose.heads import AbcHead, RTHead
from uni6d.models.pose.network import (
    MultiLevelRoIAlign,
    check_boxes_and_labels,
    check_extra_state,
    check_pose_parts,
)
from uni6d.models.pose.output import PoseOutput
from uni6d.models.pose.xyz_branch import XYZ_CHANNELS, XYZRotationBranch
from uni6d.models.segmentation.maskrcnn import RGBDMaskRCNN, require_mode

if TYPE_CHECKING:
    from uni6d.data.instance_inputs import InstanceBatch
    from uni6d.data.pose_dataset import PoseBatch

__all__ = ["Uni6DNet"]


def _in_channels(head: nn.Module) -> int:
    """The input width of a head: that of its first (transposed) convolution."""
    conv = next(m for m in head.modules() if isinstance(m, (nn.Conv2d, nn.ConvTranspose2d)))
    return int(conv.in_channels)


class Uni6DNet(nn.Module):
    """The Uni6D baseline from built parts (SPEC §2.6; the module docstring shows the data flow).

    Args:
        detector: the Mask R-CNN over all C input channels (:class:`RGBDMaskRCNN`); its backbone
            is shared by the pose heads.
        roi_pool: the aligned RoIAlign over the FPN levels the pose heads read (P2..P5).
        rt_head: the class-specific rotation + translation head (:class:`RTHead`).
        abc_head: the abc head, or None.
        translation_mode: what ``rt_head``'s translation means (``TRANSLATION_MODES``).
        xyz_branch: [ours] the rotation from each instance's masked XYZ
            (:class:`~uni6d.models.pose.xyz_branch.XYZRotationBranch`, built over this network's
            input channels); it replaces the RT head's rotation. None: the RT head's.

    Use :meth:`losses` to train (``model.train()``), :meth:`detect` to infer (``model.eval()``)
    and :meth:`pose_of_boxes` for poses of given boxes (either mode).
    """

    def __init__(
        self,
        detector: RGBDMaskRCNN,
        roi_pool: MultiLevelRoIAlign,
        rt_head: RTHead,
        abc_head: AbcHead | None,
        translation_mode: str = "absolute",
        xyz_branch: XYZRotationBranch | None = None,
    ) -> None:
        super().__init__()
        for name, value, cls in (
            ("detector", detector, RGBDMaskRCNN),
            ("roi_pool", roi_pool, MultiLevelRoIAlign),
            ("rt_head", rt_head, RTHead),
        ):
            if not isinstance(value, cls):
                raise TypeError(f"{name} must be a {cls.__name__}, got {type(value).__name__}")
        if abc_head is not None and not isinstance(abc_head, AbcHead):
            raise TypeError(f"abc_head must be an AbcHead or None, got {type(abc_head).__name__}")
        k = detector.num_classes
        heads = (("rt_head", rt_head),) + ((("abc_head", abc_head),) if abc_head is not None else ())
        for name, head in heads:
            if head.num_classes != k:
                raise ValueError(f"{name} has {head.num_classes} classes, the detector {k}: they must be equal")
        width = getattr(detector.backbone, "out_channels", None)
        for name, head in heads:
            if width is not None and _in_channels(head) != width:
                raise ValueError(
                    f"{name} takes {_in_channels(head)}-channel RoI features, the detector's FPN gives {width}"
                )
        check_pose_parts(roi_pool, rt_head, translation_mode)
        if xyz_branch is not None:
            if not isinstance(xyz_branch, XYZRotationBranch):
                raise TypeError(f"xyz_branch must be an XYZRotationBranch or None, got {type(xyz_branch).__name__}")
            if xyz_branch.num_classes != k:
                raise ValueError(f"xyz_branch has {xyz_branch.num_classes} classes, the detector {k}")
            reads = tuple(detector.channels[i] for i in xyz_branch.input_index if i < len(detector.channels))
            if reads != XYZ_CHANNELS:
                raise ValueError(
                    f"xyz_branch must read the channels {XYZ_CHANNELS} of this network's input, reads {reads}"
                )
        self.detector = detector
        self.roi_pool = roi_pool
        self.rt_head = rt_head
        self.abc_head = abc_head
        self._translation_mode = translation_mode
        self.xyz_branch = xyz_branch

    # ---------------------------------------------------------------- properties
    @property
    def rotation_source(self) -> str:
        """``"rt_head"`` or ``"xyz_branch"`` (``model.rotation``)."""
        return "rt_head" if self.xyz_branch is None else "xyz_branch"

    @property
    def channels(self) -> tuple[str, ...]:
        """The C input channel names (``InputSpec.channels`` order)."""
        return self.detector.channels

    @property
    def in_channels(self) -> int:
        """C, the input width."""
        return self.detector.in_channels

    @property
    def num_classes(self) -> int:
        """K object classes; labels are 1..K (0 = background)."""
        return self.detector.num_classes

    @property
    def translation_mode(self) -> str:
        """What ``PoseOutput.t_out`` is (``TRANSLATION_MODES``)."""
        return self._translation_mode

    @property
    def aux_channels(self) -> tuple[str, ...]:
        """Always ``()``: Uni6D has no auxiliary reconstruction head."""
        return ()

    # ---------------------------------------------------------------- training
    def losses(self, images: list[Tensor], targets: list[dict[str, Tensor]]) -> tuple[dict[str, Tensor], PoseOutput]:
        """The Mask R-CNN losses and the poses of the ground-truth instances (training mode only).

        One transform and one backbone pass; the RPN and RoI heads give the standard Mask R-CNN
        losses, the pose heads read the RoIAlign features of the GT boxes (module docstring).

        Args:
            images: B tensors (C, H_i, W_i) float, natural units, channels in ``self.channels``.
            targets: B dicts: ``boxes`` (N_i, 4) float px xyxy (``aligned=True`` convention),
                ``labels`` (N_i,) int64 in 1..K, ``masks`` (N_i, H_i, W_i) uint8; N_i = 0 allowed.

        Returns:
            ``(detector_losses, pose)``: the scalar losses of ``LOSS_KEYS`` (their sum is the
            detector's part of the training loss) and a :class:`PoseOutput` of the R = sum N_i
            GT instances, image 0's first, each image's in its order (``pose.abc`` is None
            without an abc head); the pose losses (``uni6d.losses``) are computed by the caller.
        """
        require_mode(self, True, "Uni6DNet.losses", "model.detect(...) / model.pose_of_boxes(...)")
        det = self.detector
        # the branch reads the frames as given; the detector resizes boxes and masks with the image
        rot6d = self._branch_rot6d(images, targets)
        image_list, targets, pyramid = det.features(images, targets, require_targets=True)
        _, detector_losses = det.heads(image_list, pyramid, targets)
        labels = torch.cat([t["labels"] for t in targets])
        return detector_losses, self._pose_heads(pyramid, [t["boxes"] for t in targets], labels, rot6d=rot6d)

    def forward(self, images: list[Tensor], targets: list[dict[str, Tensor]]) -> tuple[dict[str, Tensor], PoseOutput]:
        """Same as :meth:`losses`; ``forward`` exists so ``DistributedDataParallel(model)(images,
        targets)`` trains. Inference goes through :meth:`detect` / :meth:`pose_of_boxes`."""
        return self.losses(images, targets)

    # ---------------------------------------------------------------- poses of given boxes
    def pose_of_boxes(
        self,
        images: list[Tensor],
        boxes: Sequence[Tensor],
        labels: Tensor,
        with_aux: bool = True,
        masks: Sequence[Tensor] | None = None,
    ) -> PoseOutput:
        """Poses of given boxes (e.g. oracle GT boxes at test time), either mode, no detector heads.

        Args:
            images: B tensors (C, H_i, W_i) float, natural units.
            boxes: B tensors (k_i, 4) float, xyxy in each input's own pixels (``aligned=True``).
            labels: (sum k_i,) int64 classes in 1..K, in the order of the boxes.
            with_aux: run the abc head (a training loss; inference passes False).
            masks: B tensors (k_i, H_i, W_i), the instance masks: needed with ``xyz_branch``
                (ignored without it).

        Returns:
            A :class:`PoseOutput` of R = sum k_i RoIs, image 0's first. Gradients flow in
            training mode (wrap in ``torch.no_grad()`` for inference).
        """
        det = self.detector
        det.check_images(images)  # before the boxes, whose check counts the images
        check_boxes_and_labels(boxes, labels, len(images), self.num_classes)
        rot6d = None
        if self.xyz_branch is not None:
            if masks is None or len(masks) != len(images):
                raise ValueError("pose_of_boxes: a network with model.rotation xyz_branch needs masks, one per image")
            for i, (m, b, img) in enumerate(zip(masks, boxes, images)):
                if not isinstance(m, Tensor) or tuple(m.shape) != (len(b), *img.shape[-2:]):
                    got = tuple(m.shape) if isinstance(m, Tensor) else type(m).__name__
                    raise ValueError(f"masks[{i}] must be ({len(b)}, {img.shape[-2]}, {img.shape[-1]}), got {got}")
            rot6d = self.xyz_branch.forward_frames(images, boxes, masks, labels)
        image_list, _, pyramid = det.features(images)
        scaled = [
            b.to(image_list.tensors.dtype)
            if size == tuple(img.shape[-2:])
            else resize_boxes(b.to(image_list.tensors.dtype), list(img.shape[-2:]), list(size))
            for b, img, size in zip(boxes, images, image_list.image_sizes)
        ]
        return self._pose_heads(pyramid, scaled, labels, with_aux, rot6d=rot6d)

    # ---------------------------------------------------------------- inference
    @torch.no_grad()
    def detect(self, images: list[Tensor]) -> list[dict[str, Tensor]]:
        """Detections with their poses, per image (eval mode only; no autograd graph).

        One backbone pass: the pose heads pool the detected boxes from the pyramid the detector
        heads read, in the transformed image's coordinates (before the boxes are mapped back).

        Args:
            images: B tensors (C, H_i, W_i) float, natural units.

        Returns:
            B dicts in each input's own pixels, sorted by score: ``boxes`` (N, 4) float xyxy px,
            ``labels`` (N,) int64 in 1..K, ``scores`` (N,) in [0, 1], ``masks`` (N, H_i, W_i)
            float mask probabilities (as :meth:`RGBDMaskRCNN.detect`), and per detection
            ``rot6d`` (N, 6), ``R`` (N, 3, 3) model-to-camera, ``t_out`` (N, 3) metres, camera
            frame (``translation_mode``).
        """
        require_mode(self, False, "Uni6DNet.detect")
        return [
            {"boxes": p.boxes, "labels": p.labels, "scores": p.scores, "masks": p.masks}
            | {"rot6d": p.rot6d, "R": p.R, "t_out": p.t_out}
            for p in self._detect(images)
        ]

    # ---------------------------------------------------------------- the step-2 protocol
    def training_outputs(
        self, batch: PoseBatch, forward: Callable[..., tuple[dict[str, Tensor], PoseOutput]] | None = None
    ) -> tuple[PoseOutput, dict[str, Tensor]]:
        """The poses of a training batch's GT instances and the Mask R-CNN losses
        (:class:`~uni6d.models.pose.protocol.PoseNetwork`).

        Args:
            batch: collated full-image training samples (:func:`uni6d.data.pose_collate`): per
                frame its input stack, instance boxes and masks (any number, 0 included).
            forward: what runs :meth:`forward`: this network (default) or the DDP wrapper
                around it, through which the gradients synchronise.

        Returns:
            ``(pose, detector_losses)``: a :class:`PoseOutput` of the batch's instances (see
            :meth:`losses`) and the scalar Mask R-CNN losses of ``LOSS_KEYS``.
        """
        run = self if forward is None else forward
        per_frame = torch.bincount(batch.frame_index, minlength=len(batch.images)).tolist()
        labels = torch.split(batch.labels, per_frame)
        targets = [{"boxes": b, "labels": lab, "masks": m} for b, lab, m in zip(batch.boxes, labels, batch.masks_full)]
        detector_losses, pose = run(batch.images, targets)
        return pose, detector_losses

    @torch.no_grad()
    def estimate(self, image: Tensor, instances: InstanceBatch | None, labels: Tensor | None) -> PoseOutput:
        """The poses of one frame's instances: its own detections, or given boxes (eval mode).

        Args:
            image: (C, H, W) float the frame's full input stack, natural units (moved to this
                network's device).
            instances: None (detect the instances, one backbone pass), or the frame's given
                instances (:func:`uni6d.data.build_instance_batch`, full image): their boxes
                are pooled from the pyramid (an oracle, e.g. the GT boxes).
            labels: (B,) int64 classes 1..K of ``instances`` (None without them).

        Returns:
            A :class:`PoseOutput` (raw ``t_out``; no abc maps) of the given instances, or of the
            detections with their ``labels``, ``scores``, ``boxes`` and ``masks`` in the frame's
            pixels.
        """
        image = image.to(self.detector.transform.image_mean.device)
        if instances is None:
            require_mode(self, False, "Uni6DNet.estimate")
            (pose,) = self._detect([image])
            return pose
        return self.pose_of_boxes([image], [instances.boxes_crop], labels, with_aux=False, masks=[instances.masks_crop])

    # ---------------------------------------------------------------- parts
    def _detect(self, images: list[Tensor]) -> list[PoseOutput]:
        """Per image the poses of its detections, which they carry (in the input's pixels)."""
        det = self.detector
        image_list, _, pyramid = det.features(images)
        detections, _ = det.heads(image_list, pyramid)
        # pool before postprocess: its boxes are still in the transformed (pyramid) coordinates
        labels = torch.cat([d["labels"] for d in detections])
        pose = self._pose_heads(pyramid, [d["boxes"] for d in detections], labels, with_aux=False)
        found = det.postprocess(detections, image_list, images)
        if self.xyz_branch is not None:  # on the frames as given, with the masks the detector found
            masks = [d["masks"].reshape(len(d["boxes"]), *img.shape[-2:]) for d, img in zip(found, images)]
            rot6d = self.xyz_branch.forward_frames(images, [d["boxes"] for d in found], masks, labels)
            pose = PoseOutput.from_heads(rot6d, pose.t_out, self.translation_mode, pose.features)
        per_image = pose.split([int(d["boxes"].shape[0]) for d in detections])
        return [
            dataclasses.replace(p, labels=d["labels"], scores=d["scores"], boxes=d["boxes"], masks=d["masks"])
            for p, d in zip(per_image, found)
        ]

    def _branch_rot6d(self, images: list[Tensor], targets: list[dict[str, Tensor]]) -> Tensor | None:
        """The branch's rotations of the targets' instances (None without a branch)."""
        if self.xyz_branch is None:
            return None
        labels = torch.cat([t["labels"] for t in targets])
        return self.xyz_branch.forward_frames(
            images, [t["boxes"] for t in targets], [t["masks"] for t in targets], labels
        )

    def _pose_heads(
        self,
        pyramid: Mapping[str, Tensor],
        boxes: Sequence[Tensor],
        labels: Tensor,
        with_aux: bool = True,
        rot6d: Tensor | None = None,
    ) -> PoseOutput:
        """RoIAlign over ``boxes`` (pyramid coordinates) -> RT and (``with_aux``) abc heads; a
        given ``rot6d`` (the branch's) replaces the RT head's rotation."""
        features = self.roi_pool(pyramid, boxes)
        rt_rot6d, t_out = self.rt_head(features, labels)
        rot6d = rt_rot6d if rot6d is None else rot6d
        abc = None if self.abc_head is None or not with_aux else self.abc_head(features, labels)
        return PoseOutput.from_heads(rot6d, t_out, self.translation_mode, features, abc=abc)

    # ---------------------------------------------------------------- state
    def get_extra_state(self) -> dict[str, Any]:
        """Saved in the state dict: input channels, K and the translation mode (the
        normalisation constants are buffers of ``detector.transform``)."""
        return {
            "channels": list(self.channels),
            "num_classes": self.num_classes,
            "translation_mode": self.translation_mode,
            "rotation_source": self.rotation_source,
        }

    def set_extra_state(self, state: Any) -> None:
        check_extra_state(
            "Uni6DNet",
            state,
            self.get_extra_state(),
            ("channels", "num_classes", "translation_mode", "rotation_source"),
        )
