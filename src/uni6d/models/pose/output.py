"""What a step-2 network returns (:class:`PoseOutput`) and the translation codec that turns its
translation output into t (``TRANSLATION_MODES``, :func:`decode_translation`).

The decode is written once, here: training (``uni6d.engine.pose_task``), inference
(``uni6d.inference.pose.estimate_frame``) and the onnxruntime stand-ins (``uni6d.inference.onnx``)
all read t through :meth:`PoseOutput.translation`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor

from uni6d.config.pose import TRANSLATION_MODES  # the config type spells the choice
from uni6d.geometry.checks import check_shape, check_tensor
from uni6d.geometry.rotations import rotation_6d_to_matrix

__all__ = ["PoseOutput", "TRANSLATION_MODES", "masked_centroid", "encode_translation", "decode_translation"]


@dataclass(frozen=True)
class PoseOutput:
    """What a step-2 network predicts for R instances (in the order of the boxes, image by image).

    Attributes:
        rot6d: (R, 6) raw 6D rotation, the first two columns of R_m2c (r11, r21, r31, r12, r22, r32);
            float32 (also under autocast: the RT head's last layer runs in fp32). None from an
            exported graph, which returns ``R`` only (:meth:`from_rotation`).
        R: (R, 3, 3) model-to-camera rotation, Gram-Schmidt of ``rot6d`` (at least float32).
        t_out: (R, 3) float32 raw translation output, metres, camera frame: t_m2c itself
            (``translation_mode == "absolute"``) or t_m2c minus the crop's XYZ centroid
            (``"centroid_residual"``); decode with :meth:`translation`.
        translation_mode: how ``t_out`` is parametrised (``TRANSLATION_MODES``).
        aux: (R, K, 2s, 2s) auxiliary reconstruction (D, X, Y in metres, normals unitless), or
            None without an aux head (or at inference).
        aux_channels: the K channel names of ``aux`` (e.g. ``("d", "x", "y", "nx", "ny", "nz")``).
        abc: (R, 3, 2s, 2s) model-frame (a, b, c) of each RoI's class, or None without an abc head.
        features: (R, W, s, s) the denoised RoI features the heads read (for inspection); None
            from an exported graph.
        labels, scores, boxes, masks: the instances a network detected itself (the Uni6D
            baseline without given detections), else None: ``labels`` (R,) int64 in 1..K,
            ``scores`` (R,) in [0, 1], ``boxes`` (R, 4) float xyxy px and ``masks`` (R, H, W)
            float mask probabilities, in the input image's pixels.
    """

    rot6d: Tensor | None
    R: Tensor
    t_out: Tensor
    translation_mode: str
    aux: Tensor | None
    aux_channels: tuple[str, ...]
    abc: Tensor | None
    features: Tensor | None
    labels: Tensor | None = None
    scores: Tensor | None = None
    boxes: Tensor | None = None
    masks: Tensor | None = None

    def __len__(self) -> int:
        return int(self.R.shape[0])

    @classmethod
    def from_heads(
        cls,
        rot6d: Tensor,
        t_out: Tensor,
        translation_mode: str,
        features: Tensor,
        aux: Tensor | None = None,
        aux_channels: Sequence[str] = (),
        abc: Tensor | None = None,
    ) -> "PoseOutput":
        """The output of the heads, with ``R`` the Gram-Schmidt of ``rot6d`` in at least float32
        (a half ``rot6d`` is decoded in float32)."""
        R = rotation_6d_to_matrix(rot6d.to(torch.promote_types(rot6d.dtype, torch.float32)))
        return cls(
            rot6d=rot6d,
            R=R,
            t_out=t_out,
            translation_mode=translation_mode,
            aux=aux,
            aux_channels=tuple(aux_channels),
            abc=abc,
            features=features,
        )

    @classmethod
    def from_rotation(cls, R: Tensor, t_out: Tensor, translation_mode: str, **detected: Tensor) -> "PoseOutput":
        """The output of a graph that gives the rotation matrix itself (an exported network):
        no ``rot6d``, no features, no auxiliary maps; ``detected`` sets ``labels``, ``scores``,
        ``boxes`` and ``masks``."""
        return cls(None, R, t_out, translation_mode, None, (), None, None, **detected)

    @property
    def needs_centroids(self) -> bool:
        """Whether :meth:`translation` reads the instances' centroids (``"centroid_residual"``)."""
        return self.translation_mode == "centroid_residual"

    def translation(self, centroids: Tensor | None = None) -> Tensor:
        """(R, 3) t_m2c, metres, camera frame (:func:`decode_translation`).

        Args:
            centroids: (R, 3) metres, camera frame (``InstanceBatch.centroids``); needed for
                ``"centroid_residual"``, ignored for ``"absolute"``.
        """
        return decode_translation(self.translation_mode, self.t_out, centroids)

    def split(self, counts: Sequence[int]) -> list["PoseOutput"]:
        """One output per image: the rows split into consecutive groups of ``counts`` (image 0's first)."""
        values = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        parts = {k: v.split(list(counts)) for k, v in values.items() if isinstance(v, Tensor)}
        return [dataclasses.replace(self, **{k: v[i] for k, v in parts.items()}) for i in range(len(counts))]


def masked_centroid(xyz: torch.Tensor, mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Mean camera-frame XYZ of the masked pixels with depth > 0 (the centroid of SPEC §2.3).

    Args:
        xyz: (B, 3, h, w) camera-frame (X, Y, Z) of the crop, metres; Z = 0 where depth is missing.
        mask: (B, h, w) or (B, 1, h, w) instance mask (bool, or nonzero = in).

    Returns:
        ``(centroid, has_points)``: (B, 3) metres, camera frame, and (B,) bool. An item with
        no masked pixel of Z > 0 gets the centroid (0, 0, 0) and ``has_points`` False (no NaN);
        with a zero centroid ``centroid_residual`` degrades to ``absolute`` for that item.
    """
    check_tensor(xyz, "xyz")
    check_shape(xyz, (None, 3, None, None), "xyz", " metres")
    B, _, h, w = xyz.shape
    m = _as_mask(mask, B, (h, w))
    inside = m & (xyz[:, 2:3] > 0)  # (B, 1, h, w)
    total = torch.where(inside, xyz, torch.zeros((), dtype=xyz.dtype, device=xyz.device)).sum(dim=(-2, -1))
    count = inside.sum(dim=(1, 2, 3))
    centroid = total / count.clamp_min(1).to(xyz.dtype)[:, None]
    return centroid, count > 0


def _as_mask(mask: Any, B: int, hw: tuple[int, int]) -> torch.Tensor:
    """(B, h, w) or (B, 1, h, w) bool / integer / float (nonzero = in) -> (B, 1, h, w) bool."""
    # the wording of the losses' mask and weight checks (uni6d.losses.common), which take the same maps
    if not isinstance(mask, torch.Tensor):
        raise TypeError(f"mask must be a torch.Tensor, got {type(mask).__name__}")
    if mask.is_complex():
        raise TypeError(f"mask must be a bool, integer or float tensor, got {mask.dtype}")
    m = mask[:, None] if mask.ndim == 3 else mask
    if m.ndim != 4 or m.shape[0] != B or m.shape[1] != 1 or tuple(m.shape[2:]) != hw:
        raise ValueError(
            f"mask must have shape ({B}, {hw[0]}, {hw[1]}) or ({B}, 1, {hw[0]}, {hw[1]}), got {tuple(m.shape)}"
        )
    return m != 0


def _check_translation_args(mode: str, t: torch.Tensor, t_name: str, centroid: torch.Tensor | None) -> None:
    if mode not in TRANSLATION_MODES:
        raise ValueError(f"mode must be one of {TRANSLATION_MODES}, got {mode!r}")
    check_tensor(t, t_name)
    check_shape(t, (None, 3), t_name, " metres")
    if mode == "centroid_residual":
        if centroid is None:
            raise ValueError("mode 'centroid_residual' needs centroid (B, 3) metres — see masked_centroid")
        check_tensor(centroid, "centroid")
        check_shape(centroid, (t.shape[0], 3), "centroid", " metres")


def decode_translation(mode: str, t_out: torch.Tensor, centroid: torch.Tensor | None = None) -> torch.Tensor:
    """Camera-frame translation from the RT head's translation output (SPEC §2.3).

    ``absolute``: ``t = t_out`` (paper-faithful; ``centroid`` is ignored).
    ``centroid_residual``: ``t = centroid + t_out`` with ``centroid`` the mean of the crop's
    masked valid XYZ (:func:`masked_centroid`) [ours].

    Args:
        mode: one of ``TRANSLATION_MODES``.
        t_out: (B, 3) head output, metres, camera frame.
        centroid: (B, 3) metres, camera frame; required for ``centroid_residual``.

    Returns:
        (B, 3) translation, metres, camera frame.
    """
    _check_translation_args(mode, t_out, "t_out", centroid)
    return t_out if mode == "absolute" else centroid + t_out


def encode_translation(mode: str, t: torch.Tensor, centroid: torch.Tensor | None = None) -> torch.Tensor:
    """The RT head's regression target for a translation; the inverse of :func:`decode_translation`.

    ``absolute``: ``t``; ``centroid_residual``: ``t - centroid``.

    Args:
        mode: one of ``TRANSLATION_MODES``.
        t: (B, 3) GT translation, metres, camera frame.
        centroid: (B, 3) metres, camera frame; required for ``centroid_residual``.

    Returns:
        (B, 3) metres.
    """
    _check_translation_args(mode, t, "t", centroid)
    return t if mode == "absolute" else t - centroid
