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
