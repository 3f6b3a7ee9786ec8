import numpy as np
import pytest

from uni6d.geometry.depth_completion import (
    BLUR_TYPES,
    CROSS_KERNEL_3,
    CROSS_KERNEL_5,
    CROSS_KERNEL_7,
    DIAMOND_KERNEL_5,
    FILL_METHODS,
    fill_depth_fast,
    fill_depth_holes,
    fill_depth_multiscale,
)

MAP_KEYS = ("00", "01", "02", "03", "04", "05")
YCB_FACTOR_DEPTH = np.float32(10000.0)


@pytest.fixture(scope="module")
def ref(reference):
    with np.load(reference / "depth_fill.npz") as data:
        return {k: data[k] for k in data.files}


def _plane_with_hole(depth: float = 0.8, shape=(64, 80), hole=(slice(25, 40), slice(30, 48))):
    d = np.full(shape, depth, np.float32)
    d[hole] = 0.0
    return d


# ---------------------------------------------------------------- reference maps (peer outputs)


@pytest.mark.parametrize("key", MAP_KEYS)
def test_multiscale_matches_ffb6d_fill_missing(ref, key):
    depth = ref[f"depth_m_{key}"]
    before = depth.copy()
    out = fill_depth_multiscale(depth)
    expected = ref[f"fill_missing_m_{key}"]
    assert out.dtype == np.float32 and out.shape == depth.shape
    np.testing.assert_array_equal(depth, before)  # not in place
    # ip_basic returns max_depth - d < 0 beyond max_depth (map 00 has a wall at 3.9 m);
    # we return 0 there, so the peer's "empty" is its zeros plus its negatives.
    np.testing.assert_array_equal(out == 0, expected <= 0)
    keep = expected > 0
    np.testing.assert_allclose(out[keep], expected[keep], rtol=0, atol=5e-6)


def test_multiscale_beyond_max_depth_is_zero_not_negative(ref):
    expected = ref["fill_missing_m_00"]
    beyond = expected < 0
    assert beyond.sum() > 1000  # the map really exercises the case
    out = fill_depth_multiscale(ref["depth_m_00"])
    assert out.min() == 0.0
    assert (out[beyond] == 0).all()


@pytest.mark.parametrize("key", MAP_KEYS)
def test_fast_matches_ip_basic_fill_in_fast(ref, key):
    depth = ref[f"depth_m_{key}"]
    before = depth.copy()
    out = fill_depth_fast(depth)
    expected = ref[f"fill_in_fast_m_{key}"]
    assert out.dtype == np.float32
    np.testing.assert_array_equal(depth, before)  # ip_basic works in place; we must not
    np.testing.assert_array_equal(out == 0, expected == 0)
    np.testing.assert_allclose(out, expected, rtol=0, atol=1e-4)


@pytest.mark.parametrize("key", MAP_KEYS)
def test_raw_units_call_reproduced_through_metres(ref, key):
    # FFB6D's YCB call: raw / factor_depth, fill in metres, * factor_depth.
    raw = ref[f"depth_raw_{key}"]
    out_raw = fill_depth_multiscale(raw.astype(np.float32) / YCB_FACTOR_DEPTH) * YCB_FACTOR_DEPTH
    expected = ref[f"fill_missing_raw_{key}"]
    np.testing.assert_array_equal(out_raw == 0, expected <= 0)
    keep = expected > 0
    np.testing.assert_allclose(out_raw[keep], expected[keep], rtol=0, atol=0.05)


def test_reference_maps_actually_have_holes_that_get_filled(ref):
    # Guards the comparisons above against a trivial identity implementation.
    depth = ref["depth_m_03"]  # sparse_random: 60 % dropout
    out = fill_depth_multiscale(depth)
    assert (depth == 0).mean() > 0.5
    assert (out == 0).mean() < 0.01


# ---------------------------------------------------------------- hand cases


@pytest.mark.parametrize("blur_type", BLUR_TYPES)
def test_multiscale_fills_plane_hole_with_plane_value(blur_type):
    d = _plane_with_hole(0.8)
    out = fill_depth_multiscale(d, blur_type=blur_type)
    # 3 - (3 - 0.8) in float32 is 0.8 to within one ulp of 2.2
    np.testing.assert_allclose(out, 0.8, rtol=0, atol=1e-6)


@pytest.mark.parametrize("blur_type", BLUR_TYPES)
def test_fast_fills_plane_hole_with_plane_value(blur_type):
    d = _plane_with_hole(0.8, hole=(slice(28, 34), slice(36, 42)))
    out = fill_depth_fast(d, blur_type=blur_type)
    # Filtering at the inverted 100 - 0.8 = 99.2 rounds to a few ulp (ulp(99.2) = 7.6e-6); this
    # is the amplification behind the reference tolerance of 1e-4.
    np.testing.assert_allclose(out, 0.8, rtol=0, atol=3e-5)


def _step_scene():
    """Near plane 0.6 m (columns < 40), far plane 0.9 m, a hole column on the step."""
    d = np.full((60, 80), 0.9, np.float32)
    d[:, :40] = 0.6
    d[:, 40] = 0.0
    d[10:16, 10:16] = 0.0  # a small hole inside the near plane
    return d


@pytest.mark.parametrize("fill", [fill_depth_multiscale, fill_depth_fast])
def test_nearest_surface_wins_in_a_hole_between_two_depths(fill):
    out = fill(_step_scene(), blur_type="none")
    # The inversion makes dilation take the nearest depth, so the step hole gets 0.6, not 0.9
    # (and not an average that would float between the surfaces).
    np.testing.assert_allclose(out[:, 40], 0.6, atol=1e-5)
    np.testing.assert_allclose(out[10:16, 10:16], 0.6, atol=1e-5)


@pytest.mark.parametrize("fill", [fill_depth_multiscale, fill_depth_fast])
def test_valid_pixels_away_from_edges_are_kept(fill):
    d = _step_scene()
    out = fill(d)
    # 3 px margin: beyond the 5x5 median/bilateral footprint of the step and of the hole.
    keep = np.zeros(d.shape, bool)
    keep[:, :36] = True
    keep[:, 45:] = True
    keep[7:19, 7:19] = False
    np.testing.assert_allclose(out[keep], d[keep], rtol=0, atol=1e-5)
    # ...while at the step the bilateral filter does blend (sigma 0.5 m vs a 0.3 m step),
    # which shows the mask above is not trivially everything.
    assert np.abs(out[:, 41] - 0.9).max() > 1e-3


def _empty_top(shape=(60, 80)):
    """Plane at 0.7 m whose top-most valid row is 20 + u // 4 in column u."""
    d = np.full(shape, 0.7, np.float32)
    top = 20 + np.arange(shape[1]) // 4
    rows = np.arange(shape[0])[:, None]
    d[rows < top[None, :]] = 0.0
    return d, top


def test_multiscale_keeps_pixels_above_top_of_each_column_empty():
    d, top = _empty_top()
    out = fill_depth_multiscale(d)
    rows = np.arange(d.shape[0])[:, None]
    # The near-bin dilation (7x7 cross) grows each surface 3 rows upwards before the top
    # mask is taken; nothing above that is filled.
    assert (out[rows < (top - 3)[None, :]] == 0).all()
    assert (out[rows >= top[None, :]] > 0).all()
    assert out[0].max() == 0


@pytest.mark.parametrize(
    "depth, grown_rows",
    [(0.5, 3), (1.0, 3), (1.0001, 2), (2.0, 2), (2.0001, 1), (2.5, 1)],
)
def test_multiscale_depth_bins_pick_the_dilation_kernel(depth, grown_rows):
    # Bins near (0.01, 1], med (1, 2], far > 2 m dilate with crosses 7, 5, 3, which grow a
    # band 3, 2, 1 rows upwards; the top mask then freezes that top row.
    d = np.zeros((60, 80), np.float32)
    d[30:] = depth
    out = fill_depth_multiscale(d)
    top_row = np.argmax(out > 0, axis=0)
    assert (top_row == 30 - grown_rows).all()


def test_multiscale_extrapolate_fills_to_the_top():
    d, _ = _empty_top()
    out = fill_depth_multiscale(d, extrapolate=True)
    np.testing.assert_allclose(out, 0.7, atol=1e-6)


def test_fast_keeps_top_empty_and_extrapolate_fills_it():
    d, top = _empty_top()
    rows = np.arange(d.shape[0])[:, None]
    out = fill_depth_fast(d)
    # fill_in_fast has no top mask; it reaches at most 6 rows up on this staircase: diamond
    # dilation 2, the 5x5 closing 1 at the stair corners, the 7x7 fill 3.
    assert (out[rows < (top - 6)[None, :]] == 0).all()
    assert (out[rows >= top[None, :]] > 0).all()
    out_x = fill_depth_fast(d, extrapolate=True)
    np.testing.assert_allclose(out_x, 0.7, rtol=0, atol=3e-5)  # float32 at 99.3, see above


def test_non_finite_pixels_are_missing():
    d = _plane_with_hole(0.8)
    with_nan = d.copy()
    with_nan[d == 0] = np.nan
    with_nan[0, 0] = np.inf
    d_inf_zero = d.copy()
    d_inf_zero[0, 0] = 0.0
    expected = fill_depth_multiscale(d_inf_zero)
    np.testing.assert_array_equal(fill_depth_multiscale(with_nan), expected)
    np.testing.assert_array_equal(fill_depth_fast(with_nan), fill_depth_fast(d_inf_zero))
    assert np.isnan(with_nan).sum() > 0  # the caller's array is untouched


def test_float64_and_non_contiguous_input_give_the_float32_result(ref):
    depth = ref["depth_m_04"]
    expected = fill_depth_multiscale(depth)
    np.testing.assert_array_equal(fill_depth_multiscale(depth.astype(np.float64)), expected)
    np.testing.assert_array_equal(fill_depth_multiscale(np.asfortranarray(depth)), expected)


def test_default_kernels_are_the_ip_basic_kernels_and_read_only():
    np.testing.assert_array_equal(CROSS_KERNEL_3, [[0, 1, 0], [1, 1, 1], [0, 1, 0]])
    np.testing.assert_array_equal(
        DIAMOND_KERNEL_5,
        [[0, 0, 1, 0, 0], [0, 1, 1, 1, 0], [1, 1, 1, 1, 1], [0, 1, 1, 1, 0], [0, 0, 1, 0, 0]],
    )
    for size, kernel in ((5, CROSS_KERNEL_5), (7, CROSS_KERNEL_7)):
        expected = np.zeros((size, size), np.uint8)
        expected[size // 2] = 1
        expected[:, size // 2] = 1
        np.testing.assert_array_equal(kernel, expected)
        assert kernel.dtype == np.uint8
    with pytest.raises(ValueError):
        DIAMOND_KERNEL_5[0, 0] = 1


def test_custom_kernel_changes_the_result():
    d = np.zeros((40, 40), np.float32)
    d[::10, ::10] = 0.5  # sparse grid: the first dilation decides what gets filled
    small = fill_depth_fast(d, custom_kernel=np.ones((1, 1), np.uint8), blur_type="none")
    default = fill_depth_fast(d, blur_type="none")
    assert (small == 0).sum() > (default == 0).sum()


# ---------------------------------------------------------------- dispatch


def test_fill_depth_holes_dispatches(ref):
    depth = ref["depth_m_02"]
    np.testing.assert_array_equal(fill_depth_holes(depth), fill_depth_multiscale(depth))
    np.testing.assert_array_equal(fill_depth_holes(depth, "fast"), fill_depth_fast(depth))
    gauss = fill_depth_holes(depth, "fast", blur_type="gaussian")
    np.testing.assert_array_equal(gauss, fill_depth_fast(depth, blur_type="gaussian"))
    assert np.abs(gauss - fill_depth_fast(depth)).max() > 1e-4
    none = fill_depth_holes(depth, "none")
    np.testing.assert_array_equal(none, depth)
    assert none is not depth and not np.shares_memory(none, depth)


def test_fill_depth_holes_unknown_method_names_the_valid_ones():
    with pytest.raises(ValueError, match="multiscale") as err:
        fill_depth_holes(_plane_with_hole(), "bilinear")
    for name in FILL_METHODS:
        assert name in str(err.value)
    with pytest.raises(TypeError, match="none"):
        fill_depth_holes(_plane_with_hole(), "none", max_depth=3.0)


# ---------------------------------------------------------------- error paths


@pytest.mark.parametrize("fill", [fill_depth_multiscale, fill_depth_fast])
def test_rejects_raw_uint16_depth(fill):
    raw = np.full((8, 8), 8000, np.uint16)
    with pytest.raises(TypeError, match="depth_m.*uint16"):
        fill(raw)


@pytest.mark.parametrize("fill", [fill_depth_multiscale, fill_depth_fast])
def test_rejects_millimetre_depth(fill):
    with pytest.raises(ValueError, match="millimetres"):
        fill(np.full((8, 8), 800.0, np.float32))


@pytest.mark.parametrize("shape", [(8,), (8, 8, 1)])
def test_rejects_wrong_ndim(shape):
    with pytest.raises(ValueError, match=r"\(H, W\)"):
        fill_depth_multiscale(np.zeros(shape, np.float32))


def test_rejects_bad_options():
    d = _plane_with_hole()
    with pytest.raises(TypeError, match="numpy array"):
        fill_depth_fast(d.tolist())
    with pytest.raises(ValueError, match="blur_type"):
        fill_depth_multiscale(d, blur_type="box")
    with pytest.raises(ValueError, match="max_depth"):
        fill_depth_fast(d, max_depth=0.0)
    with pytest.raises(TypeError, match="max_depth"):
        fill_depth_multiscale(d, max_depth="3")
    with pytest.raises(ValueError, match="dilation_kernel_near"):
        fill_depth_multiscale(d, dilation_kernel_near=np.full((3, 3), 2, np.uint8))
    with pytest.raises(ValueError, match="custom_kernel"):
        fill_depth_fast(d, custom_kernel=np.ones(3, np.uint8))
