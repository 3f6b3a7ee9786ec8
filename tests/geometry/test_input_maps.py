import math

import numpy as np
import pytest

from uni6d.geometry import crop_intrinsics
from uni6d.geometry.input_maps import (
    IMAGENET_MEAN,
    IMAGENET_STD,
    InputSpec,
    InputStack,
    build_input_stack,
    normalise_rgb,
    positional_encoding,
    preprocess_frame,
    uv_map,
    xy_map,
)

K = np.array([[500.0, 0.0, 3.5], [0.0, 400.0, 2.5], [0.0, 0.0, 1.0]])


def test_uv_map_hand_values():
    uv = uv_map(4, 8)
    assert uv.shape == (2, 4, 8) and uv.dtype == np.float32
    # pixel (u=3, v=2): u / W = 3 / 8, v / H = 2 / 4
    assert uv[0, 2, 3] == pytest.approx(3 / 8)
    assert uv[1, 2, 3] == pytest.approx(2 / 4)
    assert uv.min() == 0.0 and uv[0].max() == pytest.approx(7 / 8)


def test_xy_map_hand_values_and_zero_depth():
    depth = np.full((6, 8), 2.0, np.float32)
    depth[0, 0] = 0.0
    xy = xy_map(depth, K)
    # u = 7: X = (7 - 3.5) * 2 / 500; v = 5: Y = (5 - 2.5) * 2 / 400
    assert xy[0, 5, 7] == pytest.approx((7 - 3.5) * 2 / 500)
    assert xy[1, 5, 7] == pytest.approx((5 - 2.5) * 2 / 400)
    assert xy[:, 0, 0].tolist() == [0.0, 0.0]


def test_xy_map_rejects_millimetres():
    with pytest.raises(ValueError, match="millimetres"):
        xy_map(np.full((4, 4), 800.0, np.float32), K)
    with pytest.raises(TypeError, match="depth_scale"):
        xy_map(np.full((4, 4), 800, np.uint16), K)


def test_positional_encoding_values_and_order():
    uv = uv_map(4, 8)
    pe = positional_encoding(uv, levels=2)
    assert pe.shape == (8, 4, 8)
    u, v = 2 / 8, 1 / 4  # pixel (u=2, v=1)
    expected = [
        math.sin(math.pi * u),
        math.sin(2 * math.pi * u),
        math.cos(math.pi * u),
        math.cos(2 * math.pi * u),
        math.sin(math.pi * v),
        math.sin(2 * math.pi * v),
        math.cos(math.pi * v),
        math.cos(2 * math.pi * v),
    ]
    np.testing.assert_allclose(pe[:, 1, 2], expected, atol=1e-6)
    with pytest.raises(ValueError, match="levels"):
        positional_encoding(uv, levels=0)
    with pytest.raises(ValueError, match=r"\(2, H, W\)"):
        positional_encoding(uv[0], levels=2)


def test_normalise_rgb():
    mean_px = np.round(np.asarray(IMAGENET_MEAN) * 255).astype(np.uint8)
    rgb = np.broadcast_to(mean_px, (2, 3, 3)).copy()
    rgb[0, 0] = 255
    out = normalise_rgb(rgb)
    assert out.shape == (3, 2, 3)
    np.testing.assert_allclose(out[:, 1, 1], (mean_px / 255 - IMAGENET_MEAN) / np.asarray(IMAGENET_STD), atol=1e-6)
    np.testing.assert_allclose(out[:, 0, 0], (1 - np.asarray(IMAGENET_MEAN)) / np.asarray(IMAGENET_STD), atol=1e-6)
    with pytest.raises(ValueError, match="uint8"):
        normalise_rgb(rgb.astype(np.float32))


def test_spec_channels_follow_switches():
    full = InputSpec()
    assert full.num_channels == 3 + 1 + 2 + 2 + 3 + 4 * 4
    assert InputSpec(uv=False, xy=False, nrm=False, pe=False).channels == ("r", "g", "b", "d")
    assert InputSpec(rgb=False, depth=False, uv=False, xy=False, nrm=False, pe_levels=1).num_channels == 4
    with pytest.raises(ValueError, match="at least one"):
        InputSpec(rgb=False, depth=False, uv=False, xy=False, nrm=False, pe=False)
    with pytest.raises(ValueError, match="depth_divisor"):
        InputSpec(depth_divisor=0.0)


def _plane_frame(h=48, w=64, z=1.0):
    K_img = np.array([[60.0, 0.0, w / 2 - 0.5], [0.0, 60.0, h / 2 - 0.5], [0.0, 0.0, 1.0]])
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
    depth = np.full((h, w), z, np.float32)
    return rgb, depth, K_img


def test_build_input_stack_groups_match_their_functions():
    rgb, depth, K_img = _plane_frame()
    spec = InputSpec(depth_divisor=2.0, pe_levels=3)
    stack = build_input_stack(rgb, depth, K_img, spec)
    assert stack.data.shape == (spec.num_channels, 48, 64) and stack.data.dtype == np.float32
    assert stack.channels == spec.channels
    np.testing.assert_array_equal(stack.group("rgb"), normalise_rgb(rgb))
    np.testing.assert_allclose(stack.group("depth")[0], 0.5)  # 1 m / 2 m
    np.testing.assert_array_equal(stack.group("uv"), uv_map(48, 64))
    np.testing.assert_array_equal(stack.group("xy"), xy_map(depth, K_img))
    np.testing.assert_array_equal(stack.group("pe"), positional_encoding(uv_map(48, 64), 3))
    # a fronto-parallel plane: normals point at the camera, (0, 0, -1), away from the 5-6 px border
    nrm = stack.group("nrm")
    inner = nrm[:, 10:-10, 10:-10].reshape(3, -1).T
    np.testing.assert_allclose(inner, np.broadcast_to([0.0, 0.0, -1.0], inner.shape), atol=1e-6)
    with pytest.raises(KeyError, match="pe"):
        build_input_stack(rgb, depth, K_img, InputSpec(pe=False)).group("pe")


def test_build_input_stack_size_mismatch():
    rgb, depth, K_img = _plane_frame()
    with pytest.raises(ValueError, match="size"):
        build_input_stack(rgb[:-1], depth, K_img)


def test_preprocess_frame_fills_holes_before_stacking():
    rgb, depth, K_img = _plane_frame()
    holed = depth.copy()
    holed[20:24, 30:34] = 0.0
    filled, stack = preprocess_frame(rgb, holed, K_img, InputSpec(), fill="multiscale")
    assert holed[21, 31] == 0.0  # the caller's array is untouched
    assert filled[21, 31] == pytest.approx(1.0, abs=1e-3)
    assert stack.group("depth")[0, 21, 31] == pytest.approx(1.0 / 2.0, abs=1e-3)
    _, raw_stack = preprocess_frame(rgb, holed, K_img, InputSpec(), fill="none")
    assert raw_stack.group("depth")[0, 21, 31] == 0.0


def _curved_frame(h=60, w=80):
    """A tilted, bumpy surface seen by a camera with a non-integer principal point."""
    K_img = np.array([[70.0, 0.0, 37.3], [0.0, 72.0, 31.7], [0.0, 0.0, 1.0]])
    rng = np.random.default_rng(3)
    rgb = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
    v, u = np.mgrid[0:h, 0:w]
    depth = (0.8 + 0.004 * u + 0.002 * v + 0.01 * np.sin(u / 5.0) * np.cos(v / 7.0)).astype(np.float32)
    return rgb, depth, K_img


def test_a_windows_stack_is_the_images_at_the_same_pixels():
    rgb, depth, K_img = _curved_frame()
    spec = InputSpec(depth_divisor=2.0, pe_levels=4)
    full = build_input_stack(rgb, depth, K_img, spec)
    x0, y0, x1, y1 = 13, 9, 61, 47
    K_win = crop_intrinsics(K_img, np.array([x0, y0, x1, y1], np.float64))
    win = build_input_stack(rgb[y0:y1, x0:x1], depth[y0:y1, x0:x1], K_win, spec, origin=(x0, y0), image_size=(80, 60))
    assert win.origin == (x0, y0) and win.image_size == (80, 60) and win.is_window
    assert full.origin == (0, 0) and full.image_size == (80, 60) and not full.is_window
    ref = full.data[:, y0:y1, x0:x1]
    for c, name in enumerate(spec.channels):
        if name in ("nx", "ny", "nz"):
            continue
        # bit for bit: u / W, v / H and PE of the ORIGINAL image, XY from the image's rays
        np.testing.assert_array_equal(win.data[c], ref[c], err_msg=name)
    # hand value: window pixel (row 2, column 5) is image pixel (18, 11)
    assert win.data[spec.channels.index("u"), 2, 5] == np.float32(18) / np.float32(80)
    assert win.data[spec.channels.index("v"), 2, 5] == np.float32(11) / np.float32(60)
    # the normals read 7 px of neighbours (the 5 px offset, 6 on the far side, then a 3x3
    # median): equal away from the window's border, which they treat as the image's
    nrm = [spec.channels.index(n) for n in ("nx", "ny", "nz")]
    inner = (slice(None), slice(7, -7), slice(7, -7))
    np.testing.assert_array_equal(win.data[nrm][inner], ref[nrm][inner])
    assert np.abs(win.data[nrm][inner]).min(axis=0).min() > 0.01  # valid normals were compared


def test_a_window_needs_an_image_that_holds_it():
    rgb, depth, K_img = _curved_frame()
    with pytest.raises(ValueError, match="needs image_size"):
        build_input_stack(rgb[5:], depth[5:], K_img, origin=(0, 5))
    with pytest.raises(ValueError, match="does not lie inside"):
        build_input_stack(rgb[5:], depth[5:], K_img, origin=(0, 6), image_size=(80, 60))
    with pytest.raises(ValueError, match="origin must be"):
        build_input_stack(rgb, depth, K_img, origin=(-1, 0), image_size=(80, 60))
    with pytest.raises(ValueError, match="image_size must be"):
        InputStack(np.zeros((1, 4, 4), np.float32), ("d",), image_size=(4.0, 4))
