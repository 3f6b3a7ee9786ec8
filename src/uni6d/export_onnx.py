"""ONNX export of the step-2 pose network, and an onnxruntime session that stands in for it.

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
:func:`uni6d.engine.pose_task.estimate_frame` makes of the PyTorch network.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from torch import Tensor, nn
from torchvision.ops import roi_align

__all__ = ["PoseCropGraph", "export_pose_onnx", "OnnxPoseNet"]

OPSET = 18


class PoseCropGraph(nn.Module):
    """(N, C, S, S) crops, (N, 4) boxes and (N,) labels -> R (N, 3, 3) and t_out (N, 3)."""

    def __init__(self, net: nn.Module) -> None:
        super().__init__()
        if getattr(net, "denoising_level", "image") != "image":
            raise ValueError("only image-level step-2 networks export to ONNX (the feature-level ablation does not)")
        self.net = net.eval()

    def pool(self, pyramid: dict[str, Tensor], boxes: Tensor) -> Tensor:
        rp = self.net.roi_pool
        maps = [pyramid[name] for name in rp.featmap_names]
        rois = torch.cat([torch.arange(boxes.shape[0], dtype=boxes.dtype, device=boxes.device)[:, None], boxes], 1)
        s = rp.output_size
        if len(maps) == 1:
            return roi_align(maps[0], rois, (s, s), 1.0 / rp.strides[0], rp.sampling_ratio, aligned=True)
        levels = rp.map_levels([boxes])  # (N,) int64 in 0..L-1
        out = boxes.new_zeros(())
        for level, (fmap, stride) in enumerate(zip(maps, rp.strides)):
            pooled = roi_align(fmap, rois, (s, s), 1.0 / stride, rp.sampling_ratio, aligned=True)
            out = out + pooled * (levels == level).to(pooled.dtype)[:, None, None, None]
        return out

    def forward(self, images: Tensor, boxes: Tensor, labels: Tensor) -> tuple[Tensor, Tensor]:
        net = self.net
        pyramid = net.backbone(net.normalise(images))
        features = net.denoiser(self.pool(pyramid, boxes))
        head = net.rt_head
        out = head.predictor(head.fcs(head.convs(features)))
        out = out.reshape(out.shape[0], head.num_classes, 9)
        index = (labels - 1).reshape(-1, 1, 1).expand(-1, 1, 9)
        out = torch.gather(out, 1, index)[:, 0]
        return _gram_schmidt(out[:, :6]), out[:, 6:]


def _gram_schmidt(d6: Tensor) -> Tensor:
    """:func:`uni6d.geometry.rotation_6d_to_matrix`, the same formula, no value check."""
    a1, a2 = d6[:, :3], d6[:, 3:]
    b1 = a1 / torch.linalg.vector_norm(a1, dim=-1, keepdim=True)
    u2 = a2 - (b1 * a2).sum(-1, keepdim=True) * b1
    b2 = u2 / torch.linalg.vector_norm(u2, dim=-1, keepdim=True)
    b3 = torch.linalg.cross(b1, b2, dim=-1)
    return torch.stack([b1, b2, b3], dim=-1)


def export_pose_onnx(net: nn.Module, path: str | Path, crop_side: int, check: bool = True) -> Path:
    """Write the image-level step-2 network ``net`` to ``path`` (ONNX, dynamic instance count).

    Args:
        crop_side: the side of the test crops (``instance.test_short_side``) used to trace; the
            graph takes any crop size from 32 to 2048 px and any instance count up to 1024.
        check: run the file with onnxruntime on 3 random crops and compare with PyTorch
            (raises ``RuntimeError`` beyond 1e-3 in R or 1e-4 m in t).
    """
    from uni6d.files import atomic_write

    graph = PoseCropGraph(net).eval()
    n_classes = net.rt_head.num_classes
    g = torch.Generator().manual_seed(0)
    images = torch.rand((3, net.in_channels, crop_side, crop_side), generator=g)
    margin = crop_side * 0.1
    boxes = torch.tensor([[margin, margin, crop_side - margin, crop_side - margin]]).repeat(3, 1)
    labels = (torch.arange(3) % n_classes + 1).to(torch.int64)
    path = Path(path)
    batch = torch.export.Dim("n", min=1, max=1024)
    height, width = torch.export.Dim("h", min=32, max=2048), torch.export.Dim("w", min=32, max=2048)
    with torch.no_grad():
        program = torch.onnx.export(
            graph, (images, boxes, labels), dynamo=True, opset_version=OPSET,
            input_names=["images", "boxes", "labels"], output_names=["R", "t_out"],
            dynamic_shapes={"images": {0: batch, 2: height, 3: width}, "boxes": {0: batch}, "labels": {0: batch}},
        )  # fmt: skip
    with atomic_write(path, "wb") as f:
        f.write(program.model_proto.SerializeToString())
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
        import onnxruntime as ort

        options = ort.SessionOptions()
        if threads > 0:
            options.intra_op_num_threads = threads
        self.path = Path(path)
        self.session = ort.InferenceSession(str(self.path), options, providers=["CPUExecutionProvider"])

    def run(self, images: np.ndarray, boxes: np.ndarray, labels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N, C, S, S) float32 crops, (N, 4) boxes, (N,) int64 labels 1..K -> R (N, 3, 3), t_out (N, 3)."""
        feeds = {"images": np.ascontiguousarray(images, np.float32), "boxes": np.ascontiguousarray(boxes, np.float32),
                 "labels": np.ascontiguousarray(labels, np.int64)}  # fmt: skip
        R, t = self.session.run(["R", "t_out"], feeds)
        return R, t
