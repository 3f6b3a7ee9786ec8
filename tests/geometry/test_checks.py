"""check_intrinsics: every malformed K fails at the check, naming K, never deep in np.linalg."""

import numpy as np
import pytest

from uni6d.geometry import depth_to_points
from uni6d.geometry.checks import check_intrinsics

K = [[500.0, 0.0, 319.5], [0.0, 510.0, 239.5], [0.0, 0.0, 1.0]]


def test_valid_K_is_returned_as_float64():
    out = check_intrinsics(np.array(K, np.float32))
    assert out.dtype == np.float64 and np.allclose(out, K)
    skewed = np.array(K)
    skewed[0, 1] = 2.0  # a real skew keeps det = fx * fy: fine
    np.testing.assert_array_equal(check_intrinsics(skewed), skewed)


def test_singular_K_with_positive_focals_is_refused():
    with pytest.raises(ValueError, match=r"cam_K is singular or ill-conditioned \(det 0"):
        check_intrinsics([[1, 1, 0], [1, 1, 0], [0, 0, 1]], "cam_K")
    nearly = np.array([[500.0, 500.0, 0.0], [500.0, 500.0 + 1e-6, 0.0], [0.0, 0.0, 1.0]])  # det 5e-4
    with pytest.raises(ValueError, match="singular or ill-conditioned"):
        check_intrinsics(nearly)
    with pytest.raises(ValueError, match="K is singular"):  # before: a bare "Singular matrix"
        depth_to_points(np.full((4, 4), 0.5, np.float32), np.array([[1.0, 1, 0], [1, 1, 0], [0, 0, 1]]))


@pytest.mark.parametrize(
    "bad",
    [
        [[500, 0, "a"], [0, 500, 240], [0, 0, 1]],  # a string: numpy makes it a '<U' array
        [[500, 0, None], [0, 500, 240], [0, 0, 1]],  # None: an object array
        [[500, 0, 320], [0, 500], [0, 0, 1]],  # ragged
    ],
)
def test_non_numeric_K_is_a_type_error_naming_K(bad):
    with pytest.raises(TypeError, match=r"^K must be a 3x3 numeric intrinsics matrix"):
        check_intrinsics(bad)


def test_non_finite_focal_and_last_row():
    nan_cx = np.array(K)
    nan_cx[0, 2] = np.nan
    with pytest.raises(ValueError, match="K must be finite"):
        check_intrinsics(nan_cx)
    with pytest.raises(ValueError, match="positive focal lengths, got fx=-500"):
        check_intrinsics(np.diag([-500.0, 500.0, 1.0]))
    with pytest.raises(ValueError, match=r"last row must be \[0, 0, 1\]"):
        check_intrinsics(np.diag([500.0, 500.0, 2.0]))
    with pytest.raises(ValueError, match=r"3x3 intrinsics matrix in pixels, got shape \(4, 4\)"):
        check_intrinsics(np.eye(4))


# ---------------------------------------------------------------- the shared scalar checks
from uni6d.geometry.checks import (  # noqa: E402
    check_choice,
    check_fraction,
    check_int,
    check_integer,
    check_positive_int,
    check_range,
    check_rng,
    check_size,
    is_int,
)


def test_int_checks_refuse_bools_and_keep_each_call_sites_wording():
    assert is_int(3) and is_int(np.int64(3)) and not is_int(True) and not is_int(np.bool_(True))
    assert not is_int(np.int64(3), numpy_ints=False) and not is_int(3.0)
    assert check_int(np.int32(4), "iters", 1) == 4 and type(check_int(np.int32(4), "iters", 1)) is int
    with pytest.raises(ValueError, match=r"^iters must be an integer >= 1, got 0$"):
        check_int(0, "iters", 1, noun="an integer")
    with pytest.raises(ValueError, match=r"^blocks must be an int >= 0, got True$"):
        check_int(True, "blocks", 0)
    with pytest.raises(ValueError, match=r"^k must be an int, got 2.0$"):
        check_int(2.0, "k")
    with pytest.raises(TypeError, match=r"^scene must be an int \(0-based\), got str '1'$"):
        check_integer("1", "scene", 0, unit=" (0-based)", show_value=True)
    with pytest.raises(ValueError, match=r"^scene must be >= 0 \(0-based\), got -1$"):
        check_integer(-1, "scene", 0, unit=" (0-based)")
    with pytest.raises(ValueError, match=r"^size must be a positive int \(pixels\), got 0$"):
        check_positive_int(0, "size", " (pixels)")


def test_choice_fraction_range_size_and_rng_checks():
    assert check_choice("even", "spacing", ("even", "first")) == "even"
    with pytest.raises(ValueError, match=r"^spacing must be one of \('even', 'first'\), got 'odd'$"):
        check_choice("odd", "spacing", ("even", "first"))
    assert check_fraction(1, "p") == 1.0 and check_fraction(0.5, "p", upper=0.5) == 0.5
    with pytest.raises(ValueError, match="p"):
        check_fraction(1.01, "p")
    with pytest.raises(TypeError, match="p"):
        check_fraction(None, "p")
    assert check_range([0.2, 0.4], "scale") == (0.2, 0.4)
    for bad in ([0.4, 0.2], [-1.0, 0.2], [0.2]):
        with pytest.raises(ValueError, match="scale"):
            check_range(bad, "scale")
    assert check_size((64, 48), "out_size") == (64, 48)
    with pytest.raises(ValueError, match="out_size"):
        check_size((64, 0), "out_size")
    rng = np.random.default_rng(0)
    assert check_rng(rng) is rng
    with pytest.raises(TypeError, match="rng"):
        check_rng(np.random.RandomState(0))
