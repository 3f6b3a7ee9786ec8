"""ONNX export of the networks (step 1, step 2, the Uni6D network), and onnxruntime sessions
that stand in for them behind ``PoseEstimator(..., backend="onnxruntime")``.

:class:`PoseCropGraph` is the inference path of an image-level :class:`~uni6d.models.pose.PoseNet`
written as one static graph that ``torch.onnx.export`` (the ``torch.export`` based exporter) can
trace with a dynamic number of instances: the same modules and weights, minus what only the
Python path needs:

- no input checks (they branch on tensor values; the estimator checks its inputs before);
- one box per crop, given as an ``(N, 4)`` tensor rather than a list of ``(1, 4)`` tensors;
- the FPN level of each box is chosen by a one-hot weight over the levels instead of indexing
  the boxes of each level: every level is RoI-aligned for every box and the weights keep one,
  so the graph has no data-dependent shapes (4x the RoIAlign work, which is small beside the
  backbone's);
- the RT head's class slice is a gather;
- the 6D-to-matrix Gram-Schmidt is :func:`uni6d.geometry.rotation_6d_to_matrix` without its
  degenerate-input check (a trained head does not output parallel columns).

:func:`export_pose_onnx` writes the graph (opset 18, onnxruntime CPU) and checks it against
PyTorch on random crops; :class:`OnnxPoseNet` runs it with onnxruntime behind the call that
:func:`uni6d.inference.pose.estimate_frame` makes of the PyTorch network
(:meth:`~uni6d.models.pose.protocol.PoseNetwork.estimate`).

Step 1 and the Uni6D network (:class:`DetectorGraph`, :func:`export_detector_onnx`) keep their
data-dependent NMS, so they go through the TorchScript-based exporter, one graph per image size
(a camera's is fixed); :class:`OnnxDetectorModel` exports one for each size it is given. A Uni6D
network's XYZ rotation branch reads the masks pasted into the frame, so it is a second graph
(:class:`XYZWindowGraph`) fed the masked windows between the two.
:func:`onnx_checkpoints` swaps the stand-ins into loaded checkpoints: the preprocessing, crops,
translation decoding (:meth:`~uni6d.models.pose.output.PoseOutput.translation` of the stand-ins'
outputs) and everything after stay the estimator's own code, so only the networks differ between
the backends.
"""

from __future__ import annotations

import contextlib
import warnings
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn
from torchvision.ops import roi_align

from uni6d.models.pose.output import PoseOutput

if TYPE_CHECKING:
    from uni6d.data.instance_inputs import InstanceBatch

__all__ = [
    "PoseCropGraph",
    "export_pose_onnx",
    "OnnxPoseNet",
    "DetectorGraph",
    "export_detector_onnx",
    "OnnxDetector",
    "OnnxDetectorModel",
    "XYZWindowGraph",
    "export_xyz_branch_onnx",
    "OnnxXYZBranch",
    "xyz_branch_onnx_path",
    "OnnxPoseModel",
    "export_checkpoint_onnx",
    "onnx_checkpoints",
]

OPSET = 18


class PoseCropGraph(nn.Module):
    """(N, C, S, S) crops, (N, 4) boxes and (N,) labels -> R (N, 3, 3) and t_out (N, 3)."""

    def __init__(self, net: nn.Module) -> None:
        super().__init__()
        if getattr(net, "denoising_level", "image") != "image":
            raise ValueError("only image-level step-2 networks export to ONNX (the feature-level ablation does not)")
        self.net = net.eval()

    def pool(self, pyramid: dict[str, Tensor], boxes: Tensor) -> Tensor:
        n = boxes.shape[0]  # crop i is image i of the batch
        return _pool_levels(self.net.roi_pool, pyramid, boxes, torch.arange(n, dtype=boxes.dtype, device=boxes.device))

    def forward(self, images: Tensor, boxes: Tensor, labels: Tensor) -> tuple[Tensor, Tensor]:
        net = self.net
        pyramid = net.backbone(net.normalise(images))
        features = net.denoiser(self.pool(pyramid, boxes))
        head = net.rt_head
        out = _class_slice(head.predictor(head.fcs(head.convs(features))), labels, head.num_classes)
        rot6d = out[:, :6]
        branch = getattr(net, "xyz_branch", None)
        if branch is not None:  # model.rotation: xyz_branch, the rotation from the crops' XYZ
            flat = branch.rot(branch.fc(branch.convs(branch.geometry(images, boxes))))
            rot6d = _class_slice(flat, labels, branch.num_classes)
        return _gram_schmidt(rot6d), out[:, 6:]


def _pool_levels(rp: nn.Module, pyramid: dict[str, Tensor], boxes: Tensor, image_index: Tensor) -> Tensor:
    """A :class:`~uni6d.models.pose.MultiLevelRoIAlign` as a static graph: every level pooled
    for every box, the box's own level kept by a one-hot weight (no data-dependent shapes)."""
    maps = [pyramid[name] for name in rp.featmap_names]
    rois = torch.cat([image_index.to(boxes.dtype)[:, None], boxes], 1)
    s = rp.output_size
    if len(maps) == 1:
        return roi_align(maps[0], rois, (s, s), 1.0 / rp.strides[0], rp.sampling_ratio, aligned=True)
    levels = rp.map_levels([boxes])  # (N,) int64 in 0..L-1
    out = boxes.new_zeros(())
    for level, (fmap, stride) in enumerate(zip(maps, rp.strides)):
        pooled = roi_align(fmap, rois, (s, s), 1.0 / stride, rp.sampling_ratio, aligned=True)
        out = out + pooled * (levels == level).to(pooled.dtype)[:, None, None, None]
    return out


def _class_slice(out: Tensor, labels: Tensor, num_classes: int) -> Tensor:
    """(N, K * m) class-major head outputs -> (N, m) of each row's label (1..K), as a gather.

    K and m are Python ints (the head's widths) and N is ``-1``: with N from the traced shape,
    the TorchScript exporter writes ``Reshape(0, K, -1)``, which onnxruntime refuses on a frame
    with no detection (0 elements leave ``-1`` undetermined)."""
    m = int(out.shape[1]) // num_classes
    out = out.reshape(-1, num_classes, m)
    return torch.gather(out, 1, (labels - 1).reshape(-1, 1, 1).expand(-1, 1, m))[:, 0]


def _gram_schmidt(d6: Tensor) -> Tensor:
    """:func:`uni6d.geometry.rotation_6d_to_matrix`, the same formula, no value check."""
    a1, a2 = d6[:, :3], d6[:, 3:]
    b1 = a1 / torch.linalg.vector_norm(a1, dim=-1, keepdim=True)
    u2 = a2 - (b1 * a2).sum(-1, keepdim=True) * b1
    b2 = u2 / torch.linalg.vector_norm(u2, dim=-1, keepdim=True)
    b3 = torch.linalg.cross(b1, b2, dim=-1)
    return torch.stack([b1, b2, b3], dim=-1)


def _write_instance_graph(
    graph: nn.Module,
    args: tuple[Tensor, Tensor, Tensor],
    path: str | Path,
    images: str,
    outputs: list[str],
    min_side: int,
) -> Path:
    """Write a graph of ``(images, boxes, labels)`` per instance to ``path`` with the
    ``torch.export``-based exporter: the instance count dynamic (1-1024) and the images' height
    and width too (``min_side``-2048 px); ``images`` names the first input."""
    from uni6d.files import atomic_write

    n = torch.export.Dim("n", min=1, max=1024)
    height, width = torch.export.Dim("h", min=min_side, max=2048), torch.export.Dim("w", min=min_side, max=2048)
    with torch.no_grad(), warnings.catch_warnings():
        # the three inputs share the instance axis "n" on purpose; torch says it names it once
        warnings.filterwarnings("ignore", message=r".*axis name: n will not be used", category=UserWarning)
        program = torch.onnx.export(
            graph,
            args,
            dynamo=True,
            opset_version=OPSET,
            input_names=[images, "boxes", "labels"],
            output_names=outputs,
            dynamic_shapes={images: {0: n, 2: height, 3: width}, "boxes": {0: n}, "labels": {0: n}},
        )
    path = Path(path)
    with atomic_write(path, "wb") as f:
        f.write(program.model_proto.SerializeToString())
    return path


def _instance_feeds(images: str, values: np.ndarray, boxes: np.ndarray, labels: np.ndarray) -> dict[str, np.ndarray]:
    """The onnxruntime inputs of a :func:`_write_instance_graph` graph."""
    return {
        images: np.ascontiguousarray(values, np.float32),
        "boxes": np.ascontiguousarray(boxes, np.float32),
        "labels": np.ascontiguousarray(labels, np.int64),
    }


def export_pose_onnx(net: nn.Module, path: str | Path, crop_side: int, check: bool = True) -> Path:
    """Write the image-level step-2 network ``net`` to ``path`` (ONNX, dynamic instance count).

    Args:
        crop_side: the side of the test crops (``instance.test_short_side``) used to trace; the
            graph takes any crop size from 32 to 2048 px and any instance count up to 1024.
        check: run the file with onnxruntime on 3 random crops and compare with PyTorch
            (raises ``RuntimeError`` beyond 1e-3 in R or 1e-4 m in t).
    """
    graph = PoseCropGraph(net).eval()
    n_classes = net.rt_head.num_classes
    g = torch.Generator().manual_seed(0)
    images = torch.rand((3, net.in_channels, crop_side, crop_side), generator=g)
    margin = crop_side * 0.1
    boxes = torch.tensor([[margin, margin, crop_side - margin, crop_side - margin]]).repeat(3, 1)
    labels = (torch.arange(3) % n_classes + 1).to(torch.int64)
    path = _write_instance_graph(graph, (images, boxes, labels), path, "images", ["R", "t_out"], min_side=32)
    if check:
        with torch.no_grad():
            R_ref, t_ref = graph(images, boxes, labels)
        R, t = OnnxPoseNet(path).run(images.numpy(), boxes.numpy(), labels.numpy())
        dR, dt = float(np.abs(R - R_ref.numpy()).max()), float(np.abs(t - t_ref.numpy()).max())
        if dR > 1e-3 or dt > 1e-4:
            raise RuntimeError(f"the ONNX graph {path} differs from PyTorch: max |dR| {dR:.2e}, max |dt| {dt:.2e} m")
    return path


class OnnxPoseNet:
    """An exported step-2 network run with onnxruntime (CPU)."""

    def __init__(self, path: str | Path, threads: int = 0) -> None:
        self.path = Path(path)
        self.session = _session(self.path, threads)

    def run(self, images: np.ndarray, boxes: np.ndarray, labels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N, C, S, S) float32 crops, (N, 4) boxes, (N,) int64 labels 1..K -> R (N, 3, 3), t_out (N, 3)."""
        R, t = self.session.run(["R", "t_out"], _instance_feeds("images", images, boxes, labels))
        return R, t


class XYZWindowGraph(nn.Module):
    """The XYZ rotation branch of a Uni6D network on its frame windows: (N, 3, h, w) masked
    ``d, x, y`` windows, (N, 4) boxes in them and (N,) labels -> R (N, 3, 3).

    The Uni6D network reads its rotation from the masks it detects, pasted into the frame, which
    the detector graph leaves to the caller (:class:`OnnxDetectorModel` pastes them as
    ``RGBDTransform.postprocess`` does). So the branch is a graph of its own, fed the windows of
    :meth:`~uni6d.models.pose.xyz_branch.XYZRotationBranch.frame_windows`: the same modules and
    weights as :meth:`~uni6d.models.pose.xyz_branch.XYZRotationBranch.forward_frames`, with the
    class slice a gather and the Gram-Schmidt without its value check (as :class:`PoseCropGraph`).
    """

    def __init__(self, branch: nn.Module) -> None:
        super().__init__()
        self.branch = branch.eval()

    def forward(self, dxy: Tensor, boxes: Tensor, labels: Tensor) -> Tensor:
        b = self.branch
        flat = b.rot(b.fc(b.convs(b.geometry_dxy(dxy, boxes))))
        return _gram_schmidt(_class_slice(flat, labels, b.num_classes))


def export_xyz_branch_onnx(branch: nn.Module, path: str | Path, check: bool = True) -> Path:
    """Write :class:`XYZWindowGraph` of ``branch`` to ``path`` (ONNX, dynamic window count and
    size, 16-2048 px). ``check``: run it with onnxruntime on 3 random windows and compare with
    PyTorch (raises ``RuntimeError`` beyond 1e-3 in R)."""
    graph = XYZWindowGraph(branch).eval()
    g = torch.Generator().manual_seed(0)
    depth = 0.5 + 0.3 * torch.rand((3, 1, 40, 48), generator=g)
    dxy = torch.cat([depth / branch.depth_divisor, 0.1 * torch.randn((3, 2, 40, 48), generator=g)], 1)
    dxy[:, :, :4] = 0.0  # off the mask
    boxes = torch.tensor([[6.0, 6.0, 42.0, 36.0]]).repeat(3, 1)
    labels = (torch.arange(3) % branch.num_classes + 1).to(torch.int64)
    path = _write_instance_graph(graph, (dxy, boxes, labels), path, "dxy", ["R"], min_side=16)
    if check:
        with torch.no_grad():
            ref = graph(dxy, boxes, labels).numpy()
        got = OnnxXYZBranch(path).run(dxy.numpy(), boxes.numpy(), labels.numpy())
        d = float(np.abs(got - ref).max())
        if d > 1e-3:
            raise RuntimeError(f"the ONNX graph {path} differs from PyTorch: max |dR| {d:.2e}")
    return path


class OnnxXYZBranch:
    """An exported :class:`XYZWindowGraph` run with onnxruntime (CPU)."""

    def __init__(self, path: str | Path, threads: int = 0) -> None:
        self.path = Path(path)
        self.session = _session(self.path, threads)

    def run(self, dxy: np.ndarray, boxes: np.ndarray, labels: np.ndarray) -> np.ndarray:
        """(N, 3, h, w) float32 windows, (N, 4) boxes, (N,) int64 labels 1..K -> R (N, 3, 3)."""
        return self.session.run(["R"], _instance_feeds("dxy", dxy, boxes, labels))[0]


def xyz_branch_onnx_path(path: str | Path) -> Path:
    """Where ``uni6d export --format onnx`` writes the XYZ branch of a Uni6D network exported to
    ``path``: beside it, ``NAME_xyz_branch.onnx``."""
    path = Path(path)
    return path.with_name(f"{path.stem}_xyz_branch.onnx")


# --------------------------------------------------------------------------------------------
# step 1 (RGB-D Mask R-CNN) and the Uni6D network: one image of a fixed size
# --------------------------------------------------------------------------------------------
class DetectorGraph(nn.Module):
    """(1, C, H, W) image -> ``boxes`` (N, 4), ``labels`` (N,), ``scores`` (N,), ``mask_probs``
    (N, 1, 28, 28): :meth:`~uni6d.models.segmentation.RGBDMaskRCNN.detect` up to the paste of
    the masks, for one image at its native size (the detector's ``min_size`` must be 0).

    For a :class:`~uni6d.models.pose.Uni6DNet` (``pose_heads=True``) also ``R`` (N, 3, 3) and
    ``t_out`` (N, 3), the pose heads on the detected boxes (:meth:`Uni6DNet.detect`). With an XYZ
    rotation branch (``model.rotation: xyz_branch``) this ``R`` is the RT head's, and the branch's
    rotation comes from :class:`XYZWindowGraph` on the pasted masks (:class:`OnnxDetectorModel`).

    The proposal and detection NMS stay data-dependent (ONNX ``NonMaxSuppression``), so the
    legacy TorchScript-based exporter writes it (the ``torch.export`` one cannot trace
    torchvision's ``batched_nms``); its trace fixes H and W, so :func:`export_detector_onnx`
    writes one graph per image size. Normalisation and the zero padding to a multiple of the
    FPN stride are written here with ``F.pad`` (the transform's in-place batch copy would be
    traced as a constant).
    """

    def __init__(self, net: nn.Module) -> None:
        super().__init__()
        self.pose_heads = hasattr(net, "detector")
        self.net = net.eval()
        self.detector = net.detector if self.pose_heads else net
        if self.detector.transform.min_size != 0:
            raise ValueError("only native-resolution detectors (model.min_size: 0) export to ONNX")

    def forward(self, image: Tensor) -> tuple[Tensor, ...]:
        from torchvision.models.detection.image_list import ImageList

        det = self.detector
        t = det.transform
        h, w = int(image.shape[-2]), int(image.shape[-1])
        x = (image - t.image_mean[None, :, None, None]) / t.image_std[None, :, None, None]
        d = t.size_divisible
        x = F.pad(x, (0, -(-w // d) * d - w, 0, -(-h // d) * d - h))
        images = ImageList(x, [(h, w)])
        pyramid = det.backbone(x)
        out = det.heads(images, pyramid)[0][0]
        boxes, labels = out["boxes"], out["labels"]
        if not self.pose_heads:
            return boxes, labels, out["scores"], out["masks"]
        net = self.net
        features = _pool_levels(net.roi_pool, pyramid, boxes, torch.zeros_like(labels))
        head = net.rt_head
        pose = _class_slice(head.predictor(head.fcs(head.convs(features))), labels, head.num_classes)
        return boxes, labels, out["scores"], out["masks"], _gram_schmidt(pose[:, :6]), pose[:, 6:]


DETECTOR_OUTPUTS = ("boxes", "labels", "scores", "mask_probs")
POSE_OUTPUTS = ("R", "t_out")


@contextlib.contextmanager
def _plain_state_dict(model: nn.Module):
    """Hide the modules' ``get_extra_state`` (plain dicts the TorchScript exporter cannot take
    in its state-dict walk) while exporting; restored afterwards."""
    classes = {type(m) for m in model.modules() if type(m).get_extra_state is not nn.Module.get_extra_state}
    saved = {cls: cls.__dict__["get_extra_state"] for cls in classes if "get_extra_state" in cls.__dict__}
    try:
        for cls in saved:
            cls.get_extra_state = nn.Module.get_extra_state
        yield
    finally:
        for cls, fn in saved.items():
            cls.get_extra_state = fn


def export_detector_onnx(net: nn.Module, path: str | Path, height: int, width: int, check: bool = True) -> Path:
    """Write step 1 (an ``RGBDMaskRCNN``) or the Uni6D network to ``path`` for (H, W) images.

    The graph (:class:`DetectorGraph`, opset :data:`OPSET`) takes one ``(1, C, H, W)`` float32
    image in natural units and returns a dynamic number of detections, the NMS thresholds,
    score threshold and detection cap of the model inside. ``check`` runs it with
    onnxruntime on a random image and compares with PyTorch (``RuntimeError`` beyond 1e-3 px
    / 1e-4 in score, mask probability, R or t).
    """
    from uni6d.files import atomic_write

    graph = DetectorGraph(net).eval()
    channels = graph.detector.in_channels
    names = DETECTOR_OUTPUTS + (POSE_OUTPUTS if graph.pose_heads else ())
    image = torch.rand((1, channels, int(height), int(width)), generator=torch.Generator().manual_seed(0))
    path = Path(path)
    with atomic_write(path, "wb") as f, torch.no_grad(), _plain_state_dict(net), warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the tracer's notes on torchvision's shape arithmetic
        torch.onnx.export(
            graph, (image,), f, dynamo=False, opset_version=OPSET, input_names=["image"], output_names=list(names)
        )
    if check:
        with torch.no_grad():
            ref = [r.numpy() for r in graph(image)]
        got = OnnxDetector(path).run(image.numpy())
        for name, a, b in zip(names, ref, got):
            if a.shape != b.shape:
                raise RuntimeError(f"the ONNX graph {path} differs from PyTorch: {name} {b.shape} vs {a.shape}")
            if a.size and name != "labels" and float(np.abs(a - b).max()) > 1e-3:
                raise RuntimeError(
                    f"the ONNX graph {path} differs from PyTorch: max |d {name}| {float(np.abs(a - b).max()):.2e}"
                )
    return path


class OnnxDetector:
    """An exported step-1 or Uni6D graph (:func:`export_detector_onnx`) run with onnxruntime."""

    def __init__(self, path: str | Path, threads: int = 0) -> None:
        self.path = Path(path)
        self.session = _session(self.path, threads)
        self.outputs = [o.name for o in self.session.get_outputs()]
        shape = self.session.get_inputs()[0].shape
        self.image_size = (int(shape[2]), int(shape[3]))

    def run(self, image: np.ndarray) -> list[np.ndarray]:
        """(1, C, H, W) float32 -> the graph's outputs (:class:`DetectorGraph`), in order."""
        if tuple(image.shape[-2:]) != self.image_size:
            raise ValueError(
                f"{self.path} takes {self.image_size[0]}x{self.image_size[1]} images, "
                f"got {image.shape[-2]}x{image.shape[-1]} (export one for that size)"
            )
        return self.session.run(self.outputs, {"image": np.ascontiguousarray(image, np.float32)})


def _session(path: Path, threads: int):
    import onnxruntime as ort

    options = ort.SessionOptions()
    if threads > 0:
        options.intra_op_num_threads = threads
    return ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])


# --------------------------------------------------------------------------------------------
# stand-ins for the PyTorch networks behind PoseEstimator(backend="onnxruntime")
# --------------------------------------------------------------------------------------------
class _StandIn:
    """What the estimator calls on a network besides inference (device, mode): nothing to do."""

    def to(self, *args, **kwargs):
        return self

    def eval(self):
        return self


class OnnxDetectorModel(_StandIn):
    """Stands in for an ``RGBDMaskRCNN`` (or a ``Uni6DNet``) in ``detect``: the PyTorch network
    is exported once per image size into ``folder`` (:func:`export_detector_onnx`) and run with
    onnxruntime; the masks are pasted into the image as ``RGBDTransform.postprocess`` does."""

    def __init__(self, net: nn.Module, folder: str | Path, name: str, threads: int = 0) -> None:
        self.net, self.folder, self.name, self.threads = net.eval(), Path(folder), name, threads
        self.translation_mode = getattr(net, "translation_mode", None)
        self.sessions: dict[tuple[int, int], OnnxDetector] = {}
        self.branch: OnnxXYZBranch | None = None
        if getattr(net, "xyz_branch", None) is not None:  # a Uni6D network's rotation from its masks
            path = xyz_branch_onnx_path(self.folder / f"{name}.onnx")
            if not path.is_file():
                export_xyz_branch_onnx(net.xyz_branch, path)
            self.branch = OnnxXYZBranch(path, threads)

    def session(self, height: int, width: int) -> OnnxDetector:
        key = (int(height), int(width))
        if key not in self.sessions:
            path = self.folder / f"{self.name}_{key[0]}x{key[1]}.onnx"
            if not path.is_file():
                export_detector_onnx(self.net, path, *key)
            self.sessions[key] = OnnxDetector(path, self.threads)
        return self.sessions[key]

    def detect(self, images: list[Tensor]) -> list[dict[str, Tensor]]:
        from torchvision.models.detection.roi_heads import paste_masks_in_image

        out = []
        for image in images:
            h, w = image.shape[-2:]
            got = [torch.from_numpy(a) for a in self.session(h, w).run(image[None].float().cpu().numpy())]
            d = dict(zip(DETECTOR_OUTPUTS + POSE_OUTPUTS, got))
            d["masks"] = paste_masks_in_image(d.pop("mask_probs"), d["boxes"], (int(h), int(w)))[:, 0]
            out.append(d)
        return out

    def estimate(self, image: Tensor, instances: InstanceBatch | None, labels: Tensor | None) -> PoseOutput:
        """The Uni6D network's :meth:`~uni6d.models.pose.uni6d_net.Uni6DNet.estimate` on its own
        detections (given ones are refused: the graph has no path for them)."""
        if instances is not None:
            raise ValueError(
                "the onnxruntime backend runs the Uni6D network on its own detections; "
                "given detections (e.g. the GT oracle) need backend='torch'"
            )
        (d,) = self.detect([image])
        detected = {k: d[k] for k in ("labels", "scores", "boxes", "masks")}
        R = d["R"]
        if self.branch is not None and len(d["boxes"]):  # the branch's rotation, on the masks found
            dxy, boxes = self.net.xyz_branch.frame_windows([image.float()], [d["boxes"]], [d["masks"]])
            R = torch.from_numpy(self.branch.run(dxy.numpy(), boxes.numpy(), d["labels"].numpy()))
        return PoseOutput.from_rotation(R, d["t_out"], self.translation_mode, **detected)


class OnnxPoseModel(_StandIn):
    """Stands in for an image-level crop :class:`~uni6d.models.pose.PoseNet` in the estimator's
    call :meth:`~uni6d.models.pose.PoseNet.estimate`: the exported graph (:func:`export_pose_onnx`)
    run with onnxruntime on the instances' crops."""

    def __init__(self, net: nn.Module, path: str | Path, crop_side: int, threads: int = 0) -> None:
        path = Path(path)
        if not path.is_file():
            export_pose_onnx(net, path, crop_side)
        self.session = OnnxPoseNet(path, threads)
        self.translation_mode = net.translation_mode

    def estimate(self, image: Tensor, instances: InstanceBatch, labels: Tensor) -> PoseOutput:
        """(R, raw t) of the crops ``instances.inputs`` with one box each (``image`` unread)."""
        boxes = instances.boxes_crop.float().cpu().numpy()
        R, t = self.session.run(instances.inputs.float().cpu().numpy(), boxes, labels.cpu().numpy())
        return PoseOutput.from_rotation(torch.from_numpy(R), torch.from_numpy(t), self.translation_mode)


def export_checkpoint_onnx(
    checkpoint: str | Path, out: str | Path, size: tuple[int, int] | None = None
) -> tuple[list[Path], str]:
    """``uni6d export --format onnx``: the network of a step-1, step-2 or Uni6D checkpoint as
    ONNX, with the checkpoint's task, resolved config and class obj_ids in the model's metadata
    (``uni6d.task``, ``uni6d.config``, ``uni6d.class_ids``). Returns (paths, task): the graph,
    and for a Uni6D network with an XYZ rotation branch the branch's graph beside it
    (:func:`xyz_branch_onnx_path`, task ``uni6d_xyz_branch``; :class:`XYZWindowGraph`).

    Args:
        size: (H, W) of the images a step-1 or Uni6D graph takes (required for those).
    """
    import json

    from uni6d.config import to_dict
    from uni6d.engine.checkpoint import load_checkpoint
    from uni6d.inference.pose import load_pose_checkpoint
    from uni6d.inference.seg import load_seg_checkpoint

    task = (load_checkpoint(checkpoint).get("extra_state") or {}).get("task")
    written: list[Path] = []
    if task == "seg":
        loaded = load_seg_checkpoint(checkpoint)
    elif task == "pose":
        loaded = load_pose_checkpoint(checkpoint)
        task = "pose" if loaded.needs_detections else "uni6d"  # the Uni6D network is a detector graph
    else:
        raise ValueError(f"{checkpoint} is not a uni6d step-1 or step-2 checkpoint (task {task!r})")
    if task in ("seg", "uni6d"):
        if not size:
            raise ValueError(
                f"{checkpoint} is a {'step-1' if task == 'seg' else 'Uni6D'} checkpoint: its graph takes "
                "images of one size, give it with --size H W (e.g. --size 480 640)"
            )
        path = export_detector_onnx(loaded.model, out, *size)
        if getattr(loaded.model, "xyz_branch", None) is not None:
            written.append(export_xyz_branch_onnx(loaded.model.xyz_branch, xyz_branch_onnx_path(path)))
    else:
        if not loaded.crop_cfg.crop:
            raise ValueError(
                f"{checkpoint}: only the crop-based Uni6Dv2 step 2 exports to ONNX (this one reads full images)"
            )
        path = export_pose_onnx(loaded.model, out, crop_side=loaded.cfg.instance.test_short_side)
    metadata = {
        "uni6d.task": task,
        "uni6d.config": json.dumps(to_dict(loaded.cfg)),
        "uni6d.class_ids": json.dumps([int(c) for c in loaded.class_ids]),
    }
    _set_metadata(path, metadata)
    for extra in written:
        _set_metadata(extra, {**metadata, "uni6d.task": "uni6d_xyz_branch"})
    return [path, *written], task


def _set_metadata(path: Path, metadata: dict[str, str]) -> None:
    import onnx

    from uni6d.files import atomic_write

    model = onnx.load(str(path))
    for key, value in metadata.items():
        entry = model.metadata_props.add()
        entry.key, entry.value = key, value
    with atomic_write(path, "wb") as f:
        f.write(model.SerializeToString())


def onnx_checkpoints(pose, seg=None, folder: str | Path | None = None, threads: int = 0):
    """``(pose, seg)`` loaded checkpoints with their networks replaced by onnxruntime stand-ins
    (:class:`OnnxPoseModel`, :class:`OnnxDetectorModel`); the graphs are written to ``folder``.

    Raises:
        ValueError: a network that has no ONNX path (a full-image or feature-level Uni6Dv2
            step 2, or a resizing detector).
    """
    import dataclasses

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    if not pose.needs_detections:  # the Uni6D network detects: a detector graph with pose outputs
        DetectorGraph(pose.model)  # raises early for a resizing detector
        pose = dataclasses.replace(pose, model=OnnxDetectorModel(pose.model, folder, "uni6d", threads))
    else:
        if not pose.crop_cfg.crop:
            raise ValueError("only the crop-based Uni6Dv2 step 2 exports to ONNX (this one reads full images)")
        side = pose.cfg.instance.test_short_side
        model = OnnxPoseModel(PoseCropGraph(pose.model).net, folder / "pose.onnx", side, threads)
        pose = dataclasses.replace(pose, model=model)
    if seg is not None:
        DetectorGraph(seg.model)
        seg = dataclasses.replace(seg, model=OnnxDetectorModel(seg.model, folder, "seg", threads))
    return pose, seg
