"""The Uni6D baseline (SPEC §2.6): one network on the full image, detector and pose heads together.

Uni6D (the paper's predecessor) has no step 1 / step 2 split: the full, uncropped and unmasked
image with ALL input groups (RGB, D, UV, XY, NRM, PE) goes through one ResNet + FPN; the Mask
R-CNN heads and the RT and abc heads all read that pyramid, the pose heads through RoIAlign over
the instance boxes. There is no crop, no mask and no depth denoising module, which is what
Uni6Dv2's two noise-elimination steps add. :class:`Uni6DNet` is composed of an already-built
:class:`~uni6d.models.segmentation.RGBDMaskRCNN` (its transform, backbone, RPN and RoI heads)
plus the pose parts of step 2 (:class:`MultiLevelRoIAlign`, :class:`RTHead`, :class:`AbcHead`);
:func:`uni6d.models.build_uni6d_model` builds it from a detector and a pose config::

    x, targets = detector.transform(images, targets)   # normalise all C channels, resize / pad
    P = detector.backbone(x)                           # ResNet + FPN over ALL C channels, once
    proposals = detector.rpn(x, P, targets)            # Mask R-CNN: RPN ...
    detections = detector.roi_heads(P, proposals)      # ... box, class and mask heads
    f = roi_pool(P, boxes)                             # RoIAlign 14x14 on P2..P5 (no denoiser)
    rot6d, t_out = rt_head(f, labels)                  # class-specific 6D rotation + translation
    abc = abc_head(f, labels)                          # model-frame (a, b, c) at 28x28 (training loss)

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

Translation
    ``t_out`` is metres, camera frame: t itself (``"absolute"``, Uni6D's) or its residual to the
    centroid of the instance's masked valid XYZ (``"centroid_residual"`` [ours]; the caller
    computes the centroid, :func:`uni6d.losses.masked_centroid`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import torch
from torch import Tensor, nn
from torchvision.models.detection.transform import resize_boxes

from uni6d.models.pose.network import MultiLevelRoIAlign, check_boxes_and_labels, check_extra_state
from uni6d.models.pose.output import TRANSLATION_MODES, PoseOutput

from ..segmentation.maskrcnn import RGBDMaskRCNN
from .heads import AbcHead, RTHead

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
        if rt_head.roi_size != roi_pool.output_size:
            raise ValueError(
                f"rt_head expects {rt_head.roi_size}x{rt_head.roi_size} RoIs, roi_pool gives "
                f"{roi_pool.output_size}x{roi_pool.output_size}"
            )
        if translation_mode not in TRANSLATION_MODES:
            raise ValueError(f"translation_mode must be one of {TRANSLATION_MODES}, got {translation_mode!r}")
        self.detector = detector
        self.roi_pool = roi_pool
        self.rt_head = rt_head
        self.abc_head = abc_head
        self._translation_mode = translation_mode

    # ---------------------------------------------------------------- properties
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
        if not self.training:
            raise RuntimeError(
                "Uni6DNet.losses needs training mode (the RPN and RoI heads sample proposals only there): call "
                "model.train() first, or model.detect(...) / model.pose_of_boxes(...) for inference"
            )
        det = self.detector
        det._check_images(images)  # the detector's own input checks (same inputs, same messages)
        if not isinstance(targets, (list, tuple)) or len(targets) != len(images):
            got = len(targets) if isinstance(targets, (list, tuple)) else type(targets).__name__
            raise ValueError(f"targets must be a list of {len(images)} dicts (one per image), got {got}")
        targets = [det._check_target(t, img, i) for i, (img, t) in enumerate(zip(images, targets))]
        image_list, targets = det.transform(list(images), targets)  # boxes and masks resized with the image
        pyramid = det.backbone(image_list.tensors)
        proposals, rpn_losses = det.rpn(image_list, pyramid, targets)
        _, head_losses = det.roi_heads(pyramid, proposals, image_list.image_sizes, targets)
        labels = torch.cat([t["labels"] for t in targets])
        pose = self._pose_heads(pyramid, [t["boxes"] for t in targets], labels)
        return {**rpn_losses, **head_losses}, pose

    def forward(self, images: list[Tensor], targets: list[dict[str, Tensor]]) -> tuple[dict[str, Tensor], PoseOutput]:
        """Same as :meth:`losses`; ``forward`` exists so ``DistributedDataParallel(model)(images,
        targets)`` trains. Inference goes through :meth:`detect` / :meth:`pose_of_boxes`."""
        return self.losses(images, targets)

    # ---------------------------------------------------------------- poses of given boxes
    def pose_of_boxes(
        self, images: list[Tensor], boxes: Sequence[Tensor], labels: Tensor, with_aux: bool = True
    ) -> PoseOutput:
        """Poses of given boxes (e.g. oracle GT boxes at test time), either mode, no detector heads.

        Args:
            images: B tensors (C, H_i, W_i) float, natural units.
            boxes: B tensors (k_i, 4) float, xyxy in each input's own pixels (``aligned=True``).
            labels: (sum k_i,) int64 classes in 1..K, in the order of the boxes.
            with_aux: run the abc head (a training loss; inference passes False).

        Returns:
            A :class:`PoseOutput` of R = sum k_i RoIs, image 0's first. Gradients flow in
            training mode (wrap in ``torch.no_grad()`` for inference).
        """
        det = self.detector
        det._check_images(images)
        check_boxes_and_labels(boxes, labels, len(images), self.num_classes)
        image_list, _ = det.transform(list(images))
        pyramid = det.backbone(image_list.tensors)
        scaled = [
            b.to(image_list.tensors.dtype)
            if size == tuple(img.shape[-2:])
            else resize_boxes(b.to(image_list.tensors.dtype), list(img.shape[-2:]), list(size))
            for b, img, size in zip(boxes, images, image_list.image_sizes)
        ]
        return self._pose_heads(pyramid, scaled, labels, with_aux)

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
        if self.training:
            raise RuntimeError("Uni6DNet.detect needs eval mode: call model.eval() first")
        det = self.detector
        det._check_images(images)
        original_sizes = [(int(img.shape[-2]), int(img.shape[-1])) for img in images]
        image_list, _ = det.transform(list(images))
        pyramid = det.backbone(image_list.tensors)
        proposals, _ = det.rpn(image_list, pyramid)
        detections, _ = det.roi_heads(pyramid, proposals, image_list.image_sizes)
        # pool before postprocess: its boxes are still in the transformed (pyramid) coordinates
        labels = torch.cat([d["labels"] for d in detections])
        pose = self._pose_heads(pyramid, [d["boxes"] for d in detections], labels, with_aux=False)
        out = det.transform.postprocess(detections, image_list.image_sizes, original_sizes)
        counts = [int(d["boxes"].shape[0]) for d in detections]
        for d, rot6d, R, t_out in zip(out, pose.rot6d.split(counts), pose.R.split(counts), pose.t_out.split(counts)):
            d.update(rot6d=rot6d, R=R, t_out=t_out)
        return out

    # ---------------------------------------------------------------- parts
    def _pose_heads(
        self, pyramid: Mapping[str, Tensor], boxes: Sequence[Tensor], labels: Tensor, with_aux: bool = True
    ) -> PoseOutput:
        """RoIAlign over ``boxes`` (pyramid coordinates) -> RT and (``with_aux``) abc heads."""
        features = self.roi_pool(pyramid, boxes)
        rot6d, t_out = self.rt_head(features, labels)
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
        }

    def set_extra_state(self, state: Any) -> None:
        check_extra_state("Uni6DNet", state, self.get_extra_state(), ("channels", "num_classes", "translation_mode"))
