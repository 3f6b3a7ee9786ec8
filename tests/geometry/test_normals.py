"""Tests of the depth-map normals (SPEC §2.5) against normalSpeed's outputs, a per-pixel
oracle of the published algorithm, and surfaces whose true normal is known."""

import cv2
import numpy as np
import pytest

from uni6d.geometry.normals import depth_m_to_mm, depth_normals, depth_normals_mm, mesh_face_normals

from conftest import REFERENCE, reference_path  # tests/conftest.py

NORMALS_NPZ = REFERENCE / "normals.npz"
DEPTH_FILL_NPZ = REFERENCE / "depth_fill.npz"

# LineMOD focal lengths; a small image keeps the per-pixel oracle and the analytic cases fast.
FX, FY = 572.4114, 573.57043
H, W = 120, 160
CX, CY = 79.5, 59.5
K_SMALL = np.array([[FX, 0.0, CX], [0.0, FY, CY], [0.0, 0.0, 1.0]])
R = 5  # FFB6D's offset: the fit covers rows [R, H - R - 1) and columns [R, W - R - 1)


def _K(fx: float, fy: float) -> np.ndarray:
    # cx, cy are deliberately odd: the reference never uses them.
    return np.array([[fx, 0.0, 301.7], [0.0, fy, 250.2], [0.0, 0.0, 1.0]])


def _angle_deg(n: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Angle between (..., 3) directions (neither needs to be unit)."""
    n = n / np.linalg.norm(n, axis=-1, keepdims=True)
    t = t / np.linalg.norm(t, axis=-1, keepdims=True)
    return np.degrees(np.arccos(np.clip((n * t).sum(-1), -1.0, 1.0)))


def _pixel_rays() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    u, v = np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64))
    return u, v, np.stack([(u - CX) / FX, (v - CY) / FY, np.ones_like(u)], axis=-1)


def _interior_mask(h: int, w: int, r: int = R) -> np.ndarray:
    m = np.zeros((h, w), bool)
    m[r : h - r - 1, r : w - r - 1] = True
    return m


def _oracle_mm(depth_mm, fx, fy, r, max_depth, threshold, median):
    """The published per-pixel algorithm, written plainly (slow; small images only)."""
    h, w = depth_mm.shape
    fx32, fy32 = np.float32(fx), np.float32(fy)
    out = np.zeros((h, w, 3), np.float32)
    for y in range(r, h - r - 1):
        for x in range(r, w - r - 1):
            d = int(depth_mm[y, x])
            if d >= max_depth:
                continue
            a00 = a01 = a11 = b0 = b1 = 0
            for j in (-r, 0, r):
                for i in (-r, 0, r):
                    if i == 0 and j == 0:
                        continue
                    delta = int(depth_mm[y + j, x + i]) - d
                    if abs(delta) < threshold:
                        a00, a01, a11 = a00 + i * i, a01 + i * j, a11 + j * j
                        b0, b1 = b0 + i * delta, b1 + j * delta
            det = a00 * a11 - a01 * a01
            nx = fx32 * np.float32(a11 * b0 - a01 * b1)
            ny = fy32 * np.float32(a00 * b1 - a01 * b0)
            nz = np.float32(-det * d)
            norm = np.sqrt(nx * nx + ny * ny + nz * nz)
            if norm > 0:
                inv = np.float32(1.0) / norm
                out[y, x] = (nx * inv, ny * inv, nz * inv)
    return cv2.medianBlur(out, 3) if median else out


# ---------------------------------------------------------------- reference (normalSpeed)


@pytest.mark.parametrize("key", ["00", "01", "02", "03"])
def test_matches_normalspeed_reference_both_apis(key):
    ref_npz = np.load(reference_path(NORMALS_NPZ))
    depth_mm, ref = ref_npz[f"depth_mm_{key}"], ref_npz[f"normal_{key}"]
    fx, fy = float(ref_npz[f"fx_{key}"]), float(ref_npz[f"fy_{key}"])
    from_mm = depth_normals_mm(depth_mm, fx, fy)  # the FFB6D call: 5, 2000, 20, False
    # depth_mm / 1000 in float32 is slightly below the whole mm at many pixels; the metre API
    # must still recover the same integers.
    from_m = depth_normals((depth_mm / 1000.0).astype(np.float32), _K(fx, fy))
    for out in (from_mm, from_m):
        assert out.shape == ref.shape and out.dtype == np.float32
        np.testing.assert_allclose(out, ref, rtol=0, atol=1e-6)
        np.testing.assert_array_equal(out == 0, ref == 0)
        assert (out[..., 2] <= 0).all()  # towards the camera
    np.testing.assert_array_equal(from_mm, from_m)


def test_metre_api_truncates_to_mm_like_ffb6d():
    # Reference map 01 is normalSpeed on depth_raw_05 // 10 (YCB 0.1 mm units -> mm, truncated).
    fill = np.load(reference_path(DEPTH_FILL_NPZ))
    ref_npz = np.load(reference_path(NORMALS_NPZ))
    raw, depth_m = fill["depth_raw_05"], fill["depth_m_05"]  # depth_m = raw / 10000 in float32
    # Rounding instead of truncating would move these pixels by 1 mm: the test can tell.
    assert ((raw % 10) >= 5).mean() > 0.3
    np.testing.assert_array_equal(depth_m_to_mm(depth_m), raw // 10)
    out = depth_normals(depth_m, _K(1066.778, 1067.487))
    np.testing.assert_array_equal(out, ref_npz["normal_01"])


def test_without_median_unit_length_and_median_is_per_channel():
    ref_npz = np.load(reference_path(NORMALS_NPZ))
    depth_mm = ref_npz["depth_mm_02"]
    raw = depth_normals_mm(depth_mm, FX, FY, median=False)
    nonzero = (raw != 0).any(-1)
    assert nonzero.mean() > 0.9
    np.testing.assert_allclose(np.linalg.norm(raw[nonzero], axis=-1), 1.0, atol=1e-6)
    assert (raw[..., 2] <= 0).all()
    np.testing.assert_array_equal(cv2.medianBlur(raw, 3), ref_npz["normal_02"])
    # The per-channel median of the reference is not unit length everywhere (documented).
    ref = ref_npz["normal_02"]
    ref_nonzero = (ref != 0).any(-1)
    assert np.abs(np.linalg.norm(ref[ref_nonzero], axis=-1) - 1.0).max() > 0.1


# ---------------------------------------------------------------- oracle and hand values


def _random_depth_mm(seed: int, h: int = 40, w: int = 52) -> np.ndarray:
    rng = np.random.default_rng(seed)
    v, u = np.mgrid[0:h, 0:w]
    depth = 900 + 3 * u + 2 * v + rng.integers(-12, 13, (h, w))
    depth[rng.random((h, w)) < 0.1] = 0  # holes
    depth[25:32, 30:45] = rng.integers(1985, 2040, (7, 15))  # across the 2 m cut-off
    depth[rng.random((h, w)) < 0.02] = 65535  # saturated pixels
    depth[5:12, 5:12] = rng.integers(0, 25, (7, 7))  # near-zero: holes as centres (quirk)
    # Smooth and far (40 m): valid only for a large max depth, and past int16 / int32.
    depth[h - 12 :, w - 20 :] = 40000 + 40 * u[h - 12 :, w - 20 :] + rng.integers(-5, 6, (12, 20))
    return depth.astype(np.uint16)


@pytest.mark.parametrize(
    "r, max_depth, threshold",
    [
        (5, 2000, 20),  # FFB6D: the int16 / float32 fast path
        (8, 60000, 800),  # wide path: int64 differences and int64 -det * d
        (3, 1050, 15),
        (256, 60000, 800),  # r^3 = 2^24: float64 scaling (a 514 x 520 image, 7 fitted pixels)
    ],
)
def test_matches_per_pixel_oracle(r, max_depth, threshold):
    h, w = (2 * r + 2, 2 * r + 8) if r > 100 else (40, 52)
    depth = _random_depth_mm(200 + r, h, w)
    if r > 100:  # rows 0, r, 2r hold the 8 neighbours: a smooth 40 m slope (int64 -det * d)
        for row, dz in ((0, -200), (r, 0), (2 * r, 200)):
            depth[row] = 40000 + dz + 2 * np.arange(w)
    for median in (True, False):
        want = _oracle_mm(depth, FX, FY, r, max_depth, threshold, median)
        got = depth_normals_mm(depth, FX, FY, r, max_depth, threshold, median)
        np.testing.assert_array_equal(got, want)
    # The case exercises the fit, not only zeros (the last oracle call had no median).
    assert (want[_interior_mask(h, w, r)] != 0).any(-1).mean() > 0.5


def test_integer_ramp_gives_hand_computed_normal():
    # d = 1000 + 2u + 3v mm: every neighbour is within 20 mm and the fit is exact, so
    # n = (fx * 2, fy * 3, -d) / |.| at every interior pixel.
    v, u = np.mgrid[0:H, 0:W]
    depth = (1000 + 2 * u + 3 * v).astype(np.uint16)
    d = depth.astype(np.float64)
    want = np.stack([np.full_like(d, 2 * FX), np.full_like(d, 3 * FY), -d], axis=-1)
    want /= np.linalg.norm(want, axis=-1, keepdims=True)
    inner = _interior_mask(H, W, R + 1)  # one px in: the median there sees only fitted pixels
    for median in (False, True):
        out = depth_normals_mm(depth, FX, FY, median=median)
        # The 3x3 median of a monotone function of 2du + 3dv is the centre value.
        np.testing.assert_allclose(out[inner], want[inner], rtol=0, atol=1e-6)
        assert (out[~_interior_mask(H, W)] == 0).all()
    # The same through the metre API (K's cx, cy do not matter).
    from_m = depth_normals((depth / 1000.0).astype(np.float32), _K(FX, FY))
    np.testing.assert_array_equal(from_m, depth_normals_mm(depth, FX, FY))


def test_neighbour_threshold_is_strict():
    # 4 mm per column: the 8 neighbours off the centre column differ by exactly 20 mm.
    depth = np.tile((1000 + 4 * np.arange(W)).astype(np.uint16), (H, 1))
    inner = _interior_mask(H, W, R + 1)
    # |delta| = 20 is not < 20: only the two vertical neighbours remain, the fit is degenerate.
    assert (depth_normals_mm(depth, FX, FY, neighbour_threshold_mm=20) == 0).all()
    out = depth_normals_mm(depth, FX, FY, neighbour_threshold_mm=21)
    d = depth.astype(np.float64)
    want = np.stack([np.full_like(d, 4 * FX), np.zeros_like(d), -d], axis=-1)
    want /= np.linalg.norm(want, axis=-1, keepdims=True)
    np.testing.assert_allclose(out[inner], want[inner], rtol=0, atol=1e-6)
    from_m = depth_normals(depth.astype(np.float32) / 1000, K_SMALL, neighbour_threshold_m=0.021)
    np.testing.assert_array_equal(from_m, out)


# ---------------------------------------------------------------- surfaces with a known normal


def test_fronto_parallel_plane_and_zero_border():
    out = depth_normals(np.ones((H, W), np.float32), K_SMALL)
    inner = _interior_mask(H, W, R + 1)
    np.testing.assert_array_equal(out[inner], np.broadcast_to([0.0, 0.0, -1.0], out[inner].shape))
    # The border the offsets cannot reach: 5 px top/left, 6 px bottom/right, exactly 0
    # (the 3x3 median does not bleed into it).
    assert (out[:R] == 0).all() and (out[:, :R] == 0).all()
    assert (out[H - R - 1 :] == 0).all() and (out[:, W - R - 1 :] == 0).all()
    assert (out[R, R + 1 : W - R - 2] == [0.0, 0.0, -1.0]).all()  # the first fitted row survives


@pytest.mark.parametrize("z0, a, b", [(1.5, 0.5, 0.0), (1.0, 0.0, -0.4), (1.2, 0.3, 0.3)])
def test_tilted_plane_normal(z0, a, b):
    # The plane Z = z0 + a X + b Y (camera frame, m) has the normal (a, b, -1), towards the
    # camera. Depth along the ray (x~, y~, 1): Z = z0 / (1 - a x~ - b y~).
    u, v, rays = _pixel_rays()
    depth = (z0 / (1.0 - a * rays[..., 0] - b * rays[..., 1])).astype(np.float32)
    out = depth_normals(depth, K_SMALL)
    # Near the principal point the fit's dropped perspective term is small; what is left is
    # the whole-mm jitter of the depth (< 2.5 deg per pixel, unbiased on average).
    central = (np.abs(u - CX) <= 25) & (np.abs(v - CY) <= 25)
    truth = np.array([a, b, -1.0])
    assert _angle_deg(out[central], truth).max() < 2.5
    assert _angle_deg(out[central].mean(0), truth) < 0.3
    assert (out[_interior_mask(H, W, R + 1)][..., 2] < 0).all()


def test_sphere_normal_points_from_centre_towards_camera():
    centre, radius = np.array([0.01, -0.005, 0.7]), 0.06  # ~49 px radius in the image
    _, _, rays = _pixel_rays()
    # Nearest ray-sphere hit: t^2 |q|^2 - 2 t q.C + |C|^2 - r^2 = 0, and Z = t (q_z = 1).
    qc, qq = rays @ centre, (rays**2).sum(-1)
    disc = qc**2 - qq * (centre @ centre - radius**2)
    hit = disc > 0
    t = np.where(hit, (qc - np.sqrt(np.where(hit, disc, 0.0))) / qq, 0.0)
    out = depth_normals(t.astype(np.float32), K_SMALL)
    truth = (rays * t[..., None] - centre) / radius
    # Away from the silhouette: incidence (ray vs normal) below 45 deg.
    cos_incidence = -(truth * rays).sum(-1) / np.linalg.norm(rays, axis=-1)
    facing = hit & (cos_incidence > np.cos(np.radians(45)))
    assert facing.sum() > 3000
    err = _angle_deg(out[facing], truth[facing])
    assert np.median(err) < 1.5 and err.max() < 5.0
    assert (out[..., 2] <= 0).all()
    assert (out[~hit] == 0).all()  # background is missing depth


def test_invalid_depth_gives_exact_zeros():
    depth = np.ones((H, W), np.float32)
    depth[40:60, 50:70] = 0.0  # a hole
    depth[70:100, 100:140] = 2.5  # beyond the 2 m cut-off
    depth[20:30, 100:120] = np.nan  # treated as missing
    raw = depth_normals(depth, K_SMALL, median=False)
    out = depth_normals(depth, K_SMALL)
    regions = [(40, 60, 50, 70), (70, 100, 100, 140), (20, 30, 100, 120)]
    for y0, y1, x0, x1 in regions:
        assert (raw[y0:y1, x0:x1] == 0).all()
        # The median can fill only the corner pixels of a region (5 of 9 outside it).
        assert (out[y0 + 1 : y1 - 1, x0 + 1 : x1 - 1] == 0).all()
    nan_as_zero = depth.copy()
    nan_as_zero[20:30, 100:120] = 0.0
    np.testing.assert_array_equal(out, depth_normals(nan_as_zero, K_SMALL))
    odd = np.array([[np.nan, np.inf, -np.inf, 0.0005, 1.2345]], np.float32)
    np.testing.assert_array_equal(depth_m_to_mm(odd), [[0, 0, 0, 0, 1234]])
    # Pixels next to the hole still get a normal from the neighbours on their side.
    assert (raw[50, 47] == [0.0, 0.0, -1.0]).all()


def test_max_depth_is_exclusive_after_truncation_to_mm():
    inner = _interior_mask(H, W, R + 1)
    facing = np.broadcast_to([0.0, 0.0, -1.0], (int(inner.sum()), 3))
    assert (depth_normals(np.full((H, W), 2.0, np.float32), K_SMALL) == 0).all()  # 2000 mm
    just_below = depth_normals(np.full((H, W), 1.9999, np.float32), K_SMALL)  # 1999 mm
    np.testing.assert_array_equal(just_below[inner], facing)
    np.testing.assert_array_equal(
        depth_normals(np.full((H, W), 2.0, np.float32), K_SMALL, max_depth_m=2.001)[inner], facing
    )


def test_image_smaller_than_the_offsets_is_all_zero():
    out = depth_normals(np.ones((11, 30), np.float32), K_SMALL)  # needs 2r + 2 = 12 rows
    assert out.shape == (11, 30, 3) and out.dtype == np.float32 and (out == 0).all()
    one_row = depth_normals(np.ones((12, 30), np.float32), K_SMALL, median=False)
    assert (one_row[5, 5:24] == [0, 0, -1]).all() and (one_row[6:] == 0).all()


# ---------------------------------------------------------------- errors


def test_rejects_bad_inputs():
    depth = np.ones((H, W), np.float32)
    with pytest.raises(TypeError, match="float32 metres"):
        depth_normals(np.ones((H, W), np.uint16), K_SMALL)
    with pytest.raises(ValueError, match="millimetres"):
        depth_normals(depth * 1000, K_SMALL)
    with pytest.raises(ValueError, match=r"shape \(H, W\)"):
        depth_normals(depth[..., None], K_SMALL)
    with pytest.raises(ValueError, match="3x3"):
        depth_normals(depth, K_SMALL[:2])
    with pytest.raises(ValueError, match="offset_px"):
        depth_normals(depth, K_SMALL, offset_px=0)
    with pytest.raises(ValueError, match="offset_px"):
        depth_normals(depth, K_SMALL, offset_px=-5)
    with pytest.raises(TypeError, match="offset_px"):
        depth_normals(depth, K_SMALL, offset_px=2.5)
    with pytest.raises(ValueError, match="at most 1024"):
        depth_normals(depth, K_SMALL, offset_px=1025)
    with pytest.raises(ValueError, match="max_depth_m"):
        depth_normals(depth, K_SMALL, max_depth_m=2000)
    with pytest.raises(ValueError, match="neighbour_threshold_m"):
        depth_normals(depth, K_SMALL, neighbour_threshold_m=0.0)
    with pytest.raises(ValueError, match="at least 1 mm"):
        depth_normals(depth, K_SMALL, neighbour_threshold_m=0.0004)
    with pytest.raises(TypeError, match="uint16"):
        depth_normals_mm(depth, FX, FY)
    with pytest.raises(ValueError, match=r"shape \(H, W\)"):
        depth_normals_mm(np.ones((2, H, W), np.uint16), FX, FY)
    with pytest.raises(ValueError, match="fy"):
        depth_normals_mm(np.ones((H, W), np.uint16), FX, -1.0)
    with pytest.raises(TypeError, match="max_depth_mm"):
        depth_normals_mm(np.ones((H, W), np.uint16), FX, FY, max_depth_mm=2.0)


def test_mesh_face_normals_are_unit_outward_and_zero_for_a_degenerate_face():
    vertices = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [2, 0, 0]], float)
    faces = np.array([[0, 2, 1], [0, 1, 3], [1, 2, 3], [0, 1, 4]])  # the last one is flat: a line
    n = mesh_face_normals(vertices, faces)
    np.testing.assert_allclose(n[:3], [[0, 0, -1], [0, -1, 0], np.ones(3) / np.sqrt(3)], atol=1e-12)
    np.testing.assert_array_equal(n[3], 0.0)
