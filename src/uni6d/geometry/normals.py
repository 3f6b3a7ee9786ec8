"""Surface normals of a depth map: the LINEMOD-style 8-neighbour gradient fit (SPEC §2.5).

This is the normal map FFB6D feeds its network, ``normalSpeed.depth_normal(depth_mm_uint16,
fx, fy, 5, 2000, 20, False)`` (hfutcgncas/normalSpeed ``depthNormals``), re-implemented here
as vectorised numpy and reproducing the reference bit for bit (MANIFEST §4).

For each pixel p with depth d < ``max_depth`` the fit looks at the 8 pixels at offsets
(i, j) in {-r, 0, r}^2 \\ {(0, 0)} (r = ``offset_px``; i along columns, j along rows). A
neighbour whose depth difference delta = d(p + (i, j)) - d satisfies |delta| <
``neighbour_threshold`` enters the least-squares plane delta ~ gx i + gy j::

    A = sum [i*i, i*j; i*j, j*j],   b = sum [i*delta, j*delta]    (integers, int64 in C)
    det = A00 A11 - A01^2,  ddx = A11 b0 - A01 b1,  ddy = A00 b1 - A01 b0
    n = (fx * ddx, fy * ddy, -det * d) / |.|                       (float32)

so n is proportional to (fx dZ/du, fy dZ/dv, -Z), pointing towards the camera (n_z <= 0; the
reference's ``point_into_surface=False``), in the OpenCV camera frame. The exact normal of
the back-projected surface is (fx Z_u, fy Z_v, -(Z + (u - cx) Z_u + (v - cy) Z_v)); the fit
drops the perspective term, which is why only fx, fy are used and ``K``'s cx, cy are not.
The two agree at the principal point and on fronto-parallel surfaces; elsewhere the fit
misjudges the slant of strongly slanted surfaces (about 5 deg for a 45 deg plane 100 px from
the principal point at fx = 572). On top, the whole-mm depth makes per-pixel directions jitter by
~1-2 deg on slanted surfaces. Both are the reference's behaviour, kept on purpose.

Pixels with d >= ``max_depth``, a degenerate fit (|n| = 0) and the border that the offsets
do not reach (r px at the top and left, r + 1 px at the bottom and right, as in the reference
loop) are 0. Then each channel gets a 3x3 median (``cv2.medianBlur``, replicated border), as
the reference does. The median is per channel, so its output is not exactly unit length (in
the reference maps the 99th percentile of ||n| - 1| is 0.007-0.06 and the worst pixels are
off by up to 0.87); ``median=False`` gives unit vectors.

Note two reference quirks, kept on purpose for bit-exactness: a hole (d = 0) is a valid
centre whose normal is 0 unless a neighbour lies below the threshold in mm (then it is
(nx, ny, 0)); and a fit with det = 0 but a non-zero gradient gives (nx, ny, 0).

The exact normals of a mesh's faces (:func:`mesh_face_normals`) are here too: what the
renderer shades with, the NRM* targets of ``normals='mesh'`` and the hard domain's gloss use.
"""

from __future__ import annotations

import cv2
import numpy as np

from uni6d.geometry.checks import check_depth_m, check_intrinsics, is_int, is_real

__all__ = ["depth_normals", "depth_normals_mm", "depth_m_to_mm", "mesh_face_normals"]

# Metres -> whole mm truncates like FFB6D's ``(depth / 10).astype(np.uint16)``, but after
# adding this much (mm) so that a float32 metre value meant as a whole number of mm (e.g.
# float32(1234 / 1000) = 1.23399997) is not truncated to the mm below. It is far above the
# float32 rounding of depths <= 20 m (< 2.5e-3 mm) and far below the 0.1 mm quantisation of
# the sensors we read (YCB-V, BOP), so it never moves a real 0.1 mm step across a mm.
_MM_TRUNCATION_SLACK = 0.01

_UINT16_MAX = 65535

# Rows of the fit processed at once: keeps the ~20 temporaries of a strip in the L2 cache,
# which halves the time of a 480x640 frame against whole-image temporaries.
_STRIP_ROWS = 48


def depth_normals(
    depth_m: np.ndarray,
    K: np.ndarray,
    offset_px: int = 5,
    max_depth_m: float = 2.0,
    neighbour_threshold_m: float = 0.02,
    median: bool = True,
) -> np.ndarray:
    """Surface normals of a metric depth map (FFB6D / normalSpeed fit, SPEC §2.5).

    The depth is truncated to whole millimetres as :func:`depth_m_to_mm` does (FFB6D's
    ``.astype(np.uint16)``) and the thresholds are rounded to whole mm, because the reference
    works on integer mm; the result is then that of :func:`depth_normals_mm`.

    Args:
        depth_m: (H, W) float depth in metres, 0 = missing (NaN/inf are treated as missing).
        K: (3, 3) intrinsics in pixels; only fx = K[0, 0] and fy = K[1, 1] are used, as in
            the reference (its fit drops the perspective term; see the module docstring).
        offset_px: r, the distance in pixels of the 8 neighbours (FFB6D: 5), 1 to 1024.
        max_depth_m: pixels at or beyond this depth get no normal (FFB6D: 2 m).
        neighbour_threshold_m: neighbours whose depth differs from the centre by this much or
            more are left out of the fit (FFB6D: 20 mm).
        median: apply the reference's 3x3 median per channel.

    Returns:
        (H, W, 3) float32 normals in the OpenCV camera frame (x right, y down, z forward),
        pointing towards the camera (n_z <= 0), 0 where invalid; unit length except where the
        per-channel median mixed directions (module docstring).
    """
    depth_m = check_depth_m(depth_m, "depth_m")
    K = check_intrinsics(K, "K")
    fx, fy = _positive_float32(K[0, 0], "K[0, 0]"), _positive_float32(K[1, 1], "K[1, 1]")
    r = _offset(offset_px)
    max_depth = _metres_to_whole_mm(max_depth_m, "max_depth_m")
    threshold = _metres_to_whole_mm(neighbour_threshold_m, "neighbour_threshold_m")
    cap, threshold, dtype = _clip_and_dtype(max_depth, threshold)
    depth = _truncate_to_mm(depth_m, cap, dtype)
    return _normals(depth, fx, fy, r, max_depth, threshold, median)


def depth_normals_mm(
    depth_mm: np.ndarray,
    fx: float,
    fy: float,
    offset_px: int = 5,
    max_depth_mm: int = 2000,
    neighbour_threshold_mm: int = 20,
    median: bool = True,
) -> np.ndarray:
    """Surface normals of a uint16 millimetre depth map, as ``normalSpeed.depth_normal``.

    Bit-exact with ``normalSpeed.depth_normal(depth_mm, fx, fy, offset_px, max_depth_mm,
    neighbour_threshold_mm, False)``, for inputs at the file boundary (LineMOD png) and for
    comparing with the reference.

    Args:
        depth_mm: (H, W) uint16 depth in millimetres, 0 = missing.
        fx, fy: focal lengths in pixels (used in float32, as the reference's C++ float).
        offset_px: r, the distance in pixels of the 8 neighbours, 1 to 1024.
        max_depth_mm: pixels with depth >= this (mm) get no normal.
        neighbour_threshold_mm: neighbours with |depth difference| >= this (mm) are left out.
        median: apply the reference's 3x3 median per channel.

    Returns:
        (H, W, 3) float32 normals, OpenCV camera frame, n_z <= 0, 0 where invalid (unit
        length except where the per-channel median mixed directions).
    """
    if not isinstance(depth_mm, np.ndarray):
        raise TypeError(f"depth_mm must be a numpy array (H, W) uint16 mm, got {type(depth_mm).__name__}")
    if depth_mm.ndim != 2:
        raise ValueError(f"depth_mm must have shape (H, W), got {depth_mm.shape}")
    if depth_mm.dtype != np.uint16:
        raise TypeError(
            f"depth_mm must be uint16 millimetres, got {depth_mm.dtype} — use depth_normals for float metres"
        )
    fx32, fy32 = _positive_float32(fx, "fx"), _positive_float32(fy, "fy")
    r = _offset(offset_px)
    max_depth = _positive_int(max_depth_mm, "max_depth_mm")
    threshold = _positive_int(neighbour_threshold_mm, "neighbour_threshold_mm")
    cap, threshold, dtype = _clip_and_dtype(max_depth, threshold)
    depth = np.minimum(depth_mm, cap).astype(dtype)
    return _normals(depth, fx32, fy32, r, max_depth, threshold, median)


def depth_m_to_mm(depth_m: np.ndarray) -> np.ndarray:
    """Metric depth -> whole millimetres, truncated like FFB6D's ``.astype(np.uint16)``.

    ``floor(depth_m * 1000 + 0.01)``: the 0.01 mm slack only absorbs float32 rounding, so
    ``(depth_mm / 1000).astype(float32)`` maps back to ``depth_mm`` exactly, and YCB-V raw
    depth (0.1 mm units) gives ``raw // 10`` exactly, the FFB6D value.

    Args:
        depth_m: (H, W) float depth in metres, 0 = missing; NaN/inf -> 0 (missing).

    Returns:
        (H, W) uint16 depth in millimetres (what :func:`depth_normals` feeds the fit).
    """
    return _truncate_to_mm(check_depth_m(depth_m, "depth_m"), _UINT16_MAX, np.uint16)


def _truncate_to_mm(depth_m: np.ndarray, cap: int, dtype) -> np.ndarray:
    """(H, W) float32 metres (>= 0, checked) -> whole mm, clipped to ``cap``, as ``dtype``."""
    finite = np.isfinite(depth_m)
    if not finite.all():
        depth_m = np.where(finite, depth_m, np.float32(0.0))  # NaN/inf = missing
    mm = depth_m * np.float32(1000.0)
    mm += np.float32(_MM_TRUNCATION_SLACK)
    np.minimum(mm, np.float32(cap), out=mm)
    return mm.astype(dtype)  # truncation toward 0 = floor, as mm >= 0


def _clip_and_dtype(max_depth: int, threshold: int) -> tuple[int, int, type]:
    """The depth clip (mm), the effective threshold and the integer type of the fit.

    A depth at or above max_depth + threshold acts exactly like max_depth + threshold: as a
    centre it is invalid, as a neighbour of a valid centre (d < max_depth) it differs by more
    than the threshold. Clipping there lets the FFB6D setting run in int16 (twice as fast as
    int32); the bounds below keep every intermediate of the fit inside int16 (|delta| <= cap,
    |b| <= 6 threshold, |ddx|, |ddy| <= 48 threshold). A threshold above 65536 admits every
    uint16 difference, like 65536 itself, so it is capped there to bound |ddx| below 2^24.
    """
    threshold = min(threshold, _UINT16_MAX + 1)
    cap = min(max_depth + threshold, _UINT16_MAX)
    small = cap + threshold < 2**15 and 48 * threshold < 2**15
    return cap, threshold, (np.int16 if small else np.int64)


def _normals(
    depth: np.ndarray,
    fx: np.float32,
    fy: np.float32,
    r: int,
    max_depth: int,
    threshold: int,
    median: bool,
) -> np.ndarray:
    """The fit over row strips, then the optional median: (H, W) int mm -> (H, W, 3) float32."""
    H, W = depth.shape
    planes = np.zeros((3, H, W), np.float32)
    # Interior rows [r, H - r - 1) of the reference loop; a strip of output rows [y, y1) needs
    # depth rows [y - r, y1 + r], and the fit of that sub-image yields exactly those rows.
    for y in range(r, H - r - 1, _STRIP_ROWS):
        y1 = min(y + _STRIP_ROWS, H - r - 1)
        _fit_strip(depth[y - r : y1 + r + 1], fx, fy, r, max_depth, threshold, planes[:, y:y1])
    if median:
        # The reference's 3x3 median per channel (replicated border); it keeps the zero border.
        planes = [cv2.medianBlur(plane, 3) for plane in planes]
    return cv2.merge(list(planes))


def _fit_strip(
    depth: np.ndarray,
    fx: np.float32,
    fy: np.float32,
    r: int,
    max_depth: int,
    threshold: int,
    out: np.ndarray,
) -> None:
    """The 8-neighbour fit of the interior rows [r, h - r - 1) of a (h, W) strip of int mm.

    Writes unit normals (0 where invalid) into ``out``, (3, h - 2r - 1, W) float32 planes;
    the r columns on the left and r + 1 on the right are left as they are (0).
    """
    h, W = depth.shape
    if h < 2 * r + 2 or W < 2 * r + 2:
        return  # no pixel has all 8 neighbours inside (the reference loop is empty)
    rows, cols = slice(r, h - r - 1), slice(r, W - r - 1)

    # The 8 neighbours are 4 opposite pairs (+o, -o). The difference towards p + o is
    # e_o(p) = d(p + o) - d(p); towards p - o it is -e_o(p - o). So 4 difference maps serve all
    # 8 neighbours. For a pair, f = |e| < threshold enters A as f(+o) + f(-o) times the (i, j)
    # terms, and f*delta enters b as g(p) + g(p - o) (the signs of delta and (i, j) cancel).
    def pair_sums(oy: int, ox: int) -> tuple[np.ndarray, np.ndarray]:
        x0, x1 = max(0, -ox), W - max(0, ox)  # the columns x where x + ox is inside
        e = depth[oy:, x0 + ox : x1 + ox] - depth[: h - oy, x0:x1]  # e[y, x - x0] = e_o(y, x)
        f = np.abs(e) < threshold
        g = e * f
        here = (rows, slice(cols.start - x0, cols.stop - x0))
        back = (slice(r - oy, h - r - 1 - oy), slice(cols.start - ox - x0, cols.stop - ox - x0))
        return f[here].view(np.int8) + f[back].view(np.int8), g[here] + g[back]

    f_dr, g_dr = pair_sums(r, r)  # (i, j) = +-(r, r): i*i, j*j, i*j all +r^2
    f_r, g_r = pair_sums(0, r)  # +-(r, 0): i*i only
    f_d, g_d = pair_sums(r, 0)  # +-(0, r): j*j only
    f_dl, g_dl = pair_sums(r, -r)  # +-(-r, r): i*j = -r^2, and i*delta flips sign

    # A = r^2 [a0, a1; a1, a3] and b = r [b0, b1] in small integers; the powers of r go back
    # in below, so the products equal the reference's int64 values exactly.
    wide = depth.dtype
    a0 = (f_dr + f_r + f_dl).astype(wide)
    a3 = (f_dr + f_d + f_dl).astype(wide)
    a1 = (f_dr - f_dl).astype(wide)
    b0 = g_dr + g_r - g_dl
    b1 = g_dr + g_d + g_dl
    centre = depth[rows, cols]
    valid_centre = centre < max_depth
    # det, ddx, ddy zeroed at centres beyond max_depth: their normal is then 0 like a
    # degenerate fit's, so one test (|n| > 0) decides validity.
    det = (a0 * a3 - a1 * a1) * valid_centre
    ddx = (a3 * b0 - a1 * b1) * valid_centre
    ddy = (a0 * b1 - a1 * b0) * valid_centre

    # The C code rounds the int64 r^3 ddx to float, then multiplies by the float fx (same for
    # y), and rounds the int64 -det * d once to float. Here |ddx| <= 48 * 65536 < 2^24 and
    # r^3 < 2^24 (r <= 255) are exact in float32, and a float32 product is the correctly
    # rounded exact product: the same single rounding. Larger r goes through float64, which
    # holds r^3 ddx exactly. -det * d (|.| <= 36 r^4 cap) is exact in int32 when it fits,
    # else in int64 (r <= 1024); its cast to float32 is the C's one rounding.
    if r**3 < 2**24:
        nx = ddx.astype(np.float32) * np.float32(r**3)
        ny = ddy.astype(np.float32) * np.float32(r**3)
    else:
        nx = (ddx.astype(np.float64) * r**3).astype(np.float32)
        ny = (ddy.astype(np.float64) * r**3).astype(np.float32)
    nx *= fx
    ny *= fy
    nz_int = det.astype(np.int32 if 36 * r**4 * (max_depth + threshold) < 2**31 else np.int64)
    nz_int *= centre
    nz_int *= -(r**4)
    nz = nz_int.astype(np.float32)

    # float32, in the reference's order: (nx*nx + ny*ny) + nz*nz, sqrtf, 1/|n|, products.
    norm = nx * nx
    norm += ny * ny
    norm += nz * nz
    np.sqrt(norm, out=norm)
    inv = np.divide(np.float32(1.0), norm, out=np.zeros_like(norm), where=norm > 0)
    np.multiply(nx, inv, out=out[0][:, cols])
    np.multiply(ny, inv, out=out[1][:, cols])
    np.multiply(nz, inv, out=out[2][:, cols])


def _metres_to_whole_mm(value: float, name: str) -> int:
    # The reference's thresholds are integer mm, so a metre threshold is rounded to the mm.
    if not is_real(value) or not value > 0:
        raise ValueError(f"{name} must be a positive number of metres, got {value!r}")
    if value > 20.0:
        raise ValueError(f"{name} looks like millimetres, not metres ({value:g}); divide by 1000")
    mm = int(round(float(value) * 1000.0))
    if mm < 1:
        raise ValueError(f"{name} must be at least 1 mm (the fit is in whole mm), got {value:g} m")
    return mm


def _offset(offset_px: int) -> int:
    # Above 1024 px the reference's int64 -det * d could overflow (36 r^4 * 65535 > 2^63).
    r = _positive_int(offset_px, "offset_px")
    if r > 1024:
        raise ValueError(f"offset_px must be at most 1024 pixels, got {r}")
    return r


def _positive_int(value: int, name: str) -> int:
    if not is_int(value):
        raise TypeError(f"{name} must be an integer, got {type(value).__name__} {value!r}")
    if value <= 0:
        raise ValueError(f"{name} must be a positive integer, got {value}")
    return int(value)


def _positive_float32(value: float, name: str) -> np.float32:
    if not (is_real(value) and np.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be a positive focal length in pixels, got {value!r}")
    return np.float32(value)


def mesh_face_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(F, 3) float64 unit outward normals of counter-clockwise faces, model frame (0 for
    degenerate faces)."""
    tri = np.asarray(vertices, np.float64)[np.asarray(faces, np.int64)]
    normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    length = np.linalg.norm(normals, axis=1, keepdims=True)
    return np.divide(normals, length, out=np.zeros_like(normals), where=length > 0)
