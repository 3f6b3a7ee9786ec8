"""The depth unit rule (uni6d.geometry.depth_units): median-based, far pixels missing, errors by kind."""

import numpy as np
import pytest

from uni6d.geometry import (
    MAX_RANGE_M,
    DepthUnitError,
    check_depth_m,
    check_depth_units,
    check_metres_per_unit,
    sanitize_depth_m,
)


def _frame(value: float = 0.8, h: int = 48, w: int = 64) -> np.ndarray:
    depth = np.full((h, w), value, np.float32)
    depth[:4] = 0.0  # some holes
    return depth


def test_one_saturated_pixel_does_not_reject_a_frame():
    depth = _frame()
    depth[10, 20] = 65.535  # a saturated uint16 (65535 mm)
    assert check_depth_m(depth) is depth  # the helpers' check: accepted, untouched
    out, stats = sanitize_depth_m(depth)
    assert out[10, 20] == 0 and depth[10, 20] == np.float32(65.535)  # a copy is cleared
    assert (out[4:][out[4:] != 0] == np.float32(0.8)).all()
    assert (stats.n_out_of_range, stats.n_nonfinite) == (1, 0)
    assert stats.n_valid == (48 - 4) * 64 - 1 and stats.median_m == pytest.approx(0.8)
    assert stats.max_range_m == MAX_RANGE_M == 20.0


def test_clean_frame_is_not_copied():
    depth = _frame()
    out, stats = sanitize_depth_m(depth)
    assert out is depth and stats.n_out_of_range == 0 and stats.n_valid == 44 * 64


def test_millimetres_are_judged_by_the_median():
    mm = _frame(800.0)
    for check in (check_depth_m, check_depth_units, sanitize_depth_m):
        with pytest.raises(DepthUnitError, match=r"depth_m looks like millimetres.*median.*800.*divide by 1000") as err:
            check(mm)
        assert err.value.kind == "millimetres" and isinstance(err.value, ValueError)
    # a metre frame whose FAR half is beyond 20 m is still metres below the median
    mostly_near = _frame()
    mostly_near[30:] = 40.0  # 18 of 44 valid rows
    check_depth_m(mostly_near)
    assert sanitize_depth_m(mostly_near)[1].n_out_of_range == 18 * 64


@pytest.mark.parametrize(
    "depth, why",
    [
        (_frame(0.8) * 1e-3, "a scale 1000x too small: objects at 0.8 mm"),
        (np.tile(np.array([0, 1, 2], np.float32) * 1e-3, (8, 8)), "metres stored as uint16 (0/1/2) x 0.001"),
    ],
)
def test_too_small_depth_names_the_scale(depth, why):
    with pytest.raises(DepthUnitError, match=r"depth_m is implausibly small.*depth scale looks wrong") as err:
        sanitize_depth_m(depth)
    assert err.value.kind == "too-small", why
    check_depth_m(depth)  # the geometry helpers still take it (crops, tests with tiny scenes)


@pytest.mark.parametrize("fill", [0.0, np.nan])
def test_no_valid_pixel(fill):
    empty = np.full((6, 8), fill, np.float32)
    with pytest.raises(
        DepthUnitError, match=r"depth_m has no valid pixel \(all zero, NaN or inf\); check --depth-scale"
    ) as err:
        sanitize_depth_m(empty, hint="check --depth-scale")
    assert err.value.kind == "no-valid"
    out, stats = sanitize_depth_m(empty, require_valid=False)  # what RGBDFrame accepts (crops, renders)
    assert (out == 0).all() and stats.n_valid == 0 and np.isnan(stats.median_m)
    assert stats.n_nonfinite == (48 if np.isnan(fill) else 0)
    assert np.isnan(check_depth_units(empty, require_valid=False))


def test_sparse_valid_pixels_off_the_subsample_grid_are_found():
    depth = np.zeros((480, 640), np.float32)
    depth[1, 1] = 0.7  # the median subsample (stride 4) misses it; the full map does not
    assert check_depth_units(depth) == pytest.approx(0.7)


def test_negative_depth_is_an_error():
    depth = _frame()
    depth[5, 5] = -0.1
    for check in (check_depth_m, check_depth_units, sanitize_depth_m):
        with pytest.raises(DepthUnitError, match=r"depth_m must be >= 0.*-0.1") as err:
            check(depth)
        assert err.value.kind == "negative"


def test_nonfinite_and_far_pixels_become_missing_and_are_counted():
    depth = _frame().astype(np.float64)
    depth[20, :3] = np.nan
    depth[21, 0] = -np.inf
    depth[22, :2] = np.inf  # "infinitely far": beyond the range
    depth[23, :5] = 4.0
    out, stats = sanitize_depth_m(depth, max_range_m=3.0)  # a short-range sensor
    assert out.dtype == np.float32 and np.isfinite(out).all()
    assert (out[20, :3] == 0).all() and out[21, 0] == 0 and (out[22, :2] == 0).all() and (out[23, :5] == 0).all()
    assert (stats.n_nonfinite, stats.n_out_of_range, stats.max_range_m) == (4, 7, 3.0)
    assert stats.n_valid == 44 * 64 - 11
    with pytest.raises(ValueError, match="max_range_m"):
        sanitize_depth_m(depth, max_range_m=0.0)


def test_type_and_shape_errors_name_the_argument():
    with pytest.raises(TypeError, match="live_depth must be float32 metres, got uint16.*depth_scale"):
        sanitize_depth_m(np.zeros((4, 4), np.uint16), "live_depth")
    with pytest.raises(ValueError, match=r"live_depth must have shape \(H, W\)"):
        check_depth_units(np.zeros((4, 4, 1), np.float32), "live_depth")
    with pytest.raises(TypeError, match="numpy array"):
        check_depth_m([[0.5]])


@pytest.mark.parametrize("bad", [0, 0.0, -0.001, float("nan"), float("inf"), True])
def test_metres_per_unit_must_be_positive_and_finite(bad):
    with pytest.raises(ValueError, match="--depth-scale must be a finite number > 0"):
        check_metres_per_unit(bad, "--depth-scale")


def test_metres_per_unit():
    assert check_metres_per_unit(np.float32(0.001)) == pytest.approx(0.001)
    with pytest.raises(TypeError, match="metres_per_unit must be a number"):
        check_metres_per_unit("1mm")
