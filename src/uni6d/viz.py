"""Pictures a person checks at a glance: estimated poses drawn over the RGB image.

For every estimate: the object's model points projected with the estimated pose (a sparse,
colour-coded cloud: where it sits on the object shows the pose), its projected 3D bounding box,
the model-frame axes at the object's origin (x red, y green, z blue) and a label with the object
name and score. Drawing uses OpenCV (anti-aliased lines); colours are fixed per object id, so one
object has one colour across frames.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import cv2
import numpy as np

from uni6d.models3d import ObjectModel
from uni6d.structures import PoseEstimate

__all__ = ["object_colour", "draw_poses"]

# tab10, in RGB 0-255
_PALETTE = (
    (31, 119, 180),
    (255, 127, 14),
    (44, 160, 44),
    (214, 39, 40),
    (148, 103, 189),
    (140, 86, 75),
    (227, 119, 194),
    (127, 127, 127),
    (188, 189, 34),
    (23, 190, 207),
)
_BOX_EDGES = ((0, 1), (1, 3), (3, 2), (2, 0), (4, 5), (5, 7), (7, 6), (6, 4), (0, 4), (1, 5), (2, 6), (3, 7))


def object_colour(obj_id: int) -> tuple[int, int, int]:
    """The RGB colour of an object id (tab10, cycling)."""
    return _PALETTE[(int(obj_id) - 1) % len(_PALETTE)]


def _project(points: np.ndarray, R: np.ndarray, t: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N, 2) pixel coordinates and (N,) bool 'in front of the camera' of model points."""
    cam = points @ np.asarray(R).T + np.asarray(t)
    z = cam[:, 2]
    front = z > 1e-6
    uv = (cam @ np.asarray(K).T)[:, :2] / np.where(front, z, 1.0)[:, None]
    return uv, front


def _box_corners(model: ObjectModel) -> np.ndarray:
    lo, size = np.asarray(model.bbox_min), np.asarray(model.bbox_size)
    return np.array(
        [
            [lo[0] + size[0] * i, lo[1] + size[1] * j, lo[2] + size[2] * k]
            for i in (0, 1)
            for j in (0, 1)
            for k in (0, 1)
        ]
    )


def _pt(p: np.ndarray) -> tuple[int, int]:
    return int(round(float(p[0]))), int(round(float(p[1])))


def draw_poses(
    rgb: np.ndarray,
    K: np.ndarray,
    estimates: Sequence[PoseEstimate],
    models: Mapping[int, ObjectModel],
    names: Mapping[int, str] | None = None,
    max_points: int = 300,
    min_side: int = 480,
    title: str = "",
) -> np.ndarray:
    """The RGB image with every estimate drawn on it (module docstring).

    Args:
        rgb: (H, W, 3) uint8.
        K: (3, 3) intrinsics of ``rgb``.
        estimates: the poses (obj_id, R_m2c, t_m2c in metres, score).
        models: {obj_id: ObjectModel}; estimates of objects without a model are labelled only.
        names: optional {obj_id: display name}.
        max_points: model points drawn per object (evenly strided).
        min_side: smaller images are upscaled by an integer factor (at most 4) until their short
            side reaches this, so that labels and lines stay legible; 0 = never.
        title: written at the top left when given (e.g. ``"uni6dv2 + depth fit"``, so that
            post-processed poses never pass for the method's own).

    Returns:
        (s H, s W, 3) uint8, a new image (s = 1 unless upscaled).
    """
    if not isinstance(rgb, np.ndarray) or rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise ValueError(f"rgb must be an (H, W, 3) uint8 array, got {getattr(rgb, 'shape', type(rgb).__name__)}")
    K = np.asarray(K, dtype=np.float64)
    scale = min(4, -(-min_side // min(rgb.shape[:2]))) if min_side else 1
    if scale > 1:  # pixel centres at integers: u' = s u + (s - 1) / 2
        rgb = cv2.resize(rgb, (rgb.shape[1] * scale, rgb.shape[0] * scale), interpolation=cv2.INTER_LINEAR)
        S = np.array([[scale, 0, (scale - 1) / 2], [0, scale, (scale - 1) / 2], [0, 0, 1.0]])
        K = S @ K
    out = np.ascontiguousarray(rgb.copy())
    h, w = out.shape[:2]
    thick = max(1, round(min(h, w) / 320))
    names = dict(names or {})
    for est in estimates:
        colour = object_colour(est.obj_id)
        model = models.get(est.obj_id)
        label_at = None
        if model is not None:
            pts = np.asarray(model.points)
            pts = pts[:: max(1, len(pts) // max_points)]
            uv, front = _project(pts, est.R_m2c, est.t_m2c, K)
            for p in uv[front]:
                if 0 <= p[0] < w and 0 <= p[1] < h:
                    cv2.circle(out, _pt(p), thick, colour, -1, cv2.LINE_AA)
            corners, cfront = _project(_box_corners(model), est.R_m2c, est.t_m2c, K)
            if cfront.all():
                for a, b in _BOX_EDGES:
                    cv2.line(out, _pt(corners[a]), _pt(corners[b]), colour, thick, cv2.LINE_AA)
                label_at = corners[np.argmin(corners[:, 1])]
            axis = 0.5 * float(np.max(model.bbox_size))
            ends, afront = _project(
                np.array([[0, 0, 0], [axis, 0, 0], [0, axis, 0], [0, 0, axis]]), est.R_m2c, est.t_m2c, K
            )
            if afront.all():
                for k, axis_colour in zip((1, 2, 3), ((255, 0, 0), (0, 200, 0), (0, 0, 255))):
                    cv2.line(out, _pt(ends[0]), _pt(ends[k]), axis_colour, thick + 1, cv2.LINE_AA)
        if label_at is None and est.box is not None:
            label_at = np.asarray(est.box[:2], float) * scale
        if label_at is not None:
            text = f"{names.get(est.obj_id, est.obj_id)} {est.score:.2f}"
            x, y = _pt(label_at)
            y = max(y - 4, 10)
            cv2.putText(out, text, (x, y), cv2.FONT_HERSHEY_SIMPLEX, 0.4 * thick, (0, 0, 0), thick + 2, cv2.LINE_AA)
            cv2.putText(out, text, (x, y), cv2.FONT_HERSHEY_SIMPLEX, 0.4 * thick, colour, thick, cv2.LINE_AA)
    if title:
        at = (6 * thick, 16 * thick)
        cv2.putText(out, title, at, cv2.FONT_HERSHEY_SIMPLEX, 0.5 * thick, (0, 0, 0), thick + 2, cv2.LINE_AA)
        cv2.putText(out, title, at, cv2.FONT_HERSHEY_SIMPLEX, 0.5 * thick, (255, 255, 255), thick, cv2.LINE_AA)
    return out
