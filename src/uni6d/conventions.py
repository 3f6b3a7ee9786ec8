"""The one set of conventions used everywhere in uni6d (SPEC §1).

Units
    Metres inside the package: depth, translations, model points, diameters, thresholds.
    Millimetres exist only at file boundaries (BOP JSON/PLY, LineMOD gt.yml, results CSV),
    and are converted once, by the reader or writer, with the constants below.
    Angles are radians in code, degrees only in reports (names end in ``_deg``).

Camera
    OpenCV pinhole: +x right, +y down, +z forward. ``K`` is 3x3 in pixels::

        K = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]
        u = fx * X / Z + cx,   v = fy * Y / Z + cy

    Pixel ``(u, v)`` = (column, row). The centre of pixel (u, v) projects at the integer
    coordinates (u, v) (BOP convention), so an image of width W covers u in [-0.5, W - 0.5].
    Scaling an image by ``s`` maps u -> (u + 0.5) * s - 0.5, i.e. fx' = s fx, cx' = s (cx + 0.5) - 0.5.

Pose
    Model to camera, column vectors: ``x_cam = R_m2c @ x_model + t_m2c``. A flattened R is
    row-major. Quaternions are real-first ``(w, x, y, z)``. Rotation regression uses the
    continuous 6D representation (Zhou et al. 2019): the first two *columns* of R, Gram-Schmidt
    orthonormalised back to a matrix.

Boxes
    ``(x_min, y_min, x_max, y_max)`` in pixels, float, with ``x_max`` = last column + 1, so a
    box covering pixel columns 10..19 is (10, y, 20, y') and equals the tight box of its mask.
    BOP's and LineMOD's ``[x, y, w, h]`` store w = last - first column, so they convert to
    ``(x, y, x + w + 1, y + h + 1)`` (``structures.box_from_bop_xywh``); COCO's w is a pixel
    count (``x + w``).

Images and maps
    RGB: (H, W, 3) uint8. Depth: (H, W) float32 metres, 0 = missing; a frame's unit is judged
    from the median of its valid pixels (in [0.05, 20] m, else a wrong depth scale) and pixels
    beyond 20 m are missing (:mod:`uni6d.geometry.depth_units`). Masks: (H, W) bool.
    Network inputs: (C, H, W) float32, channels first.

Shape letters in docstrings
    ``*`` any leading batch dims, ``N`` points, ``B`` batch, ``H, W`` image rows and columns,
    ``C`` channels, ``S`` symmetry transformations.
"""

from __future__ import annotations

__all__ = ["MM_PER_M", "M_PER_MM", "mm_to_m", "m_to_mm"]

MM_PER_M: float = 1000.0
M_PER_MM: float = 1e-3


def mm_to_m(value):
    """Millimetres -> metres (scalars or arrays)."""
    return value * M_PER_MM


def m_to_mm(value):
    """Metres -> millimetres (scalars or arrays)."""
    return value * MM_PER_M
