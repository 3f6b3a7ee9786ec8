import math

import numpy as np
import pytest
import torch
from scipy import stats
from scipy.spatial.transform import Rotation

from uni6d.geometry.rotations import (
    axis_angle_to_matrix,
    geodesic_angle,
    is_rotation_matrix,
    matrix_to_axis_angle,
    matrix_to_quaternion,
    matrix_to_rotation_6d,
    quaternion_to_matrix,
    random_rotations,
    rotation_6d_to_matrix,
)

# 90 degrees about z: x -> y, y -> -x
RZ90 = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
QZ90 = np.array([math.cos(math.pi / 4), 0.0, 0.0, math.sin(math.pi / 4)])


def rot(axis, angle):
    """Rotation about a unit axis (scipy oracle)."""
    return Rotation.from_rotvec(np.asarray(axis, float) / np.linalg.norm(axis) * angle).as_matrix()


def scipy_quat(R):
    """scipy quaternion (x, y, z, w) -> (w, x, y, z) with w >= 0."""
    q = np.roll(Rotation.from_matrix(R).as_quat(), 1, axis=-1)
    return q * np.where(q[..., :1] < 0, -1.0, 1.0)


@pytest.fixture
def special_rotations():
    """Identity, exact 180 degrees about x, y, z and an oblique axis, near 0 and near pi."""
    axis = np.array([1.0, 2.0, -2.0]) / 3.0
    return np.stack(
        [
            np.eye(3),
            np.diag([1.0, -1.0, -1.0]),
            np.diag([-1.0, 1.0, -1.0]),
            np.diag([-1.0, -1.0, 1.0]),
            2 * np.outer(axis, axis) - np.eye(3),  # 180 degrees about `axis`
            rot(axis, 1e-9),
            rot(axis, 1e-4),
            rot(axis, math.pi - 1e-7),
            rot([0.0, 0.0, 1.0], math.pi - 1e-4),
        ]
    )


# ------------------------------------------------------------------ hand values
def test_hand_values_90_about_z():
    np.testing.assert_allclose(quaternion_to_matrix(QZ90), RZ90, atol=1e-15)
    np.testing.assert_allclose(matrix_to_quaternion(RZ90), QZ90, atol=1e-15)
    np.testing.assert_allclose(axis_angle_to_matrix(np.array([0.0, 0.0, math.pi / 2])), RZ90, atol=1e-15)
    np.testing.assert_allclose(matrix_to_axis_angle(RZ90), [0.0, 0.0, math.pi / 2], atol=1e-15)
    # 6D = first column (0, 1, 0) then second column (-1, 0, 0)
    np.testing.assert_array_equal(matrix_to_rotation_6d(RZ90), [0.0, 1.0, 0.0, -1.0, 0.0, 0.0])
    np.testing.assert_allclose(rotation_6d_to_matrix(np.array([0.0, 1.0, 0.0, -1.0, 0.0, 0.0])), RZ90, atol=1e-15)
    assert geodesic_angle(np.eye(3), RZ90) == pytest.approx(math.pi / 2, abs=1e-15)


# ------------------------------------------------------------------ quaternions
def test_matrix_to_quaternion_matches_scipy(special_rotations):
    R = np.concatenate([special_rotations, random_rotations(64, seed=1)])
    q = matrix_to_quaternion(R)
    assert q.shape == (len(R), 4)
    assert (q[:, 0] >= 0).all()
    np.testing.assert_allclose(np.linalg.norm(q, axis=-1), 1.0, atol=1e-15)
    # at w = 0 the sign is free: compare |<q, q_scipy>| = 1
    np.testing.assert_allclose(np.abs((q * scipy_quat(R)).sum(-1)), 1.0, atol=1e-12)
    np.testing.assert_allclose(quaternion_to_matrix(q), R, atol=1e-12)


def test_quaternion_to_matrix_normalises_and_matches_scipy():
    q = np.random.default_rng(0).normal(size=(10, 4))
    expected = Rotation.from_quat(np.roll(q, -1, axis=-1)).as_matrix()
    np.testing.assert_allclose(quaternion_to_matrix(q), expected, atol=1e-12)
    np.testing.assert_allclose(quaternion_to_matrix(3.7 * q), expected, atol=1e-12)
    np.testing.assert_allclose(quaternion_to_matrix(-q), expected, atol=1e-12)


def test_quaternion_round_trip_batch_shape():
    R = random_rotations(12, seed=2).reshape(3, 4, 3, 3)
    q = matrix_to_quaternion(R)
    assert q.shape == (3, 4, 4)
    np.testing.assert_allclose(quaternion_to_matrix(q), R, atol=1e-12)


def test_quaternion_errors():
    with pytest.raises(ValueError, match="non-zero norm"):
        quaternion_to_matrix(np.array([[1.0, 0, 0, 0], [0.0, 0, 0, 0]]))
    with pytest.raises(ValueError, match=r"q must have shape \(\*, 4\)"):
        quaternion_to_matrix(np.zeros(3))
    with pytest.raises(ValueError, match=r"R must have shape \(\*, 3, 3\)"):
        matrix_to_quaternion(np.zeros((3, 4)))
    with pytest.raises(TypeError, match="q must be a numpy array or torch tensor"):
        quaternion_to_matrix("wxyz")


# ------------------------------------------------------------------ axis-angle
def test_axis_angle_matches_scipy(special_rotations):
    R = np.concatenate([special_rotations, random_rotations(64, seed=3)])
    aa = matrix_to_axis_angle(R)
    angle = np.linalg.norm(aa, axis=-1)
    assert (angle <= math.pi + 1e-12).all()
    np.testing.assert_allclose(angle, Rotation.from_matrix(R).magnitude(), atol=1e-12)
    np.testing.assert_allclose(axis_angle_to_matrix(aa), R, atol=1e-12)
    np.testing.assert_allclose(axis_angle_to_matrix(Rotation.from_matrix(R).as_rotvec()), R, atol=1e-12)


@pytest.mark.parametrize("angle", [0.0, 1e-12, 1e-6, 9.9e-4, 1.01e-3, 0.5, math.pi - 1e-6])
def test_axis_angle_round_trip_small_and_large(angle):
    aa = np.array([2.0, -1.0, 2.0]) / 3.0 * angle
    R = axis_angle_to_matrix(aa)
    np.testing.assert_allclose(R, Rotation.from_rotvec(aa).as_matrix(), rtol=0, atol=1e-15)
    np.testing.assert_allclose(matrix_to_axis_angle(R), aa, rtol=0, atol=1e-12 if angle > 3 else 1e-15)


def test_axis_angle_zero_is_identity_with_finite_gradient():
    aa = torch.zeros(3, dtype=torch.float64, requires_grad=True)
    R = axis_angle_to_matrix(aa)
    assert torch.equal(R, torch.eye(3, dtype=torch.float64))
    (R * torch.arange(9.0, dtype=torch.float64).reshape(3, 3)).sum().backward()
    assert torch.isfinite(aa.grad).all()
    # dR/daa at 0 is skew(.): d/daa sum(W * skew(aa)) = vee(W - W^T) = (W21 - W12, W02 - W20, W10 - W01)
    torch.testing.assert_close(aa.grad, torch.tensor([7.0 - 5.0, 2.0 - 6.0, 3.0 - 1.0], dtype=torch.float64))


def test_axis_angle_errors():
    with pytest.raises(ValueError, match=r"aa must have shape \(\*, 3\)"):
        axis_angle_to_matrix(np.zeros((2, 4)))
    with pytest.raises(ValueError, match=r"R must have shape \(\*, 3, 3\)"):
        matrix_to_axis_angle(np.zeros((3,)))


# ------------------------------------------------------------------ 6D
def test_6d_layout_is_first_two_columns_and_round_trips(special_rotations):
    R = np.concatenate([special_rotations, random_rotations(32, seed=4)])
    d6 = matrix_to_rotation_6d(R)
    np.testing.assert_array_equal(d6[:, :3], R[:, :, 0])
    np.testing.assert_array_equal(d6[:, 3:], R[:, :, 1])
    np.testing.assert_allclose(rotation_6d_to_matrix(d6), R, atol=1e-12)


def test_6d_gram_schmidt_of_non_orthogonal_input():
    # a1 = (2, 0, 0) -> b1 = (1, 0, 0); a2 = (1, 3, 0) minus its b1 part = (0, 3, 0) -> b2 = (0, 1, 0)
    np.testing.assert_allclose(rotation_6d_to_matrix(np.array([2.0, 0, 0, 1, 3, 0])), np.eye(3), atol=1e-15)
    d6 = np.random.default_rng(5).normal(size=(16, 6))
    R = rotation_6d_to_matrix(d6)
    a1, a2 = d6[:, :3], d6[:, 3:]
    b1 = a1 / np.linalg.norm(a1, axis=1, keepdims=True)
    u2 = a2 - (b1 * a2).sum(1, keepdims=True) * b1
    b2 = u2 / np.linalg.norm(u2, axis=1, keepdims=True)
    np.testing.assert_allclose(R[:, :, 0], b1, atol=1e-14)
    np.testing.assert_allclose(R[:, :, 1], b2, atol=1e-14)
    np.testing.assert_allclose(R[:, :, 2], np.cross(b1, b2), atol=1e-14)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-12)
    np.testing.assert_allclose(np.swapaxes(R, 1, 2) @ R, np.broadcast_to(np.eye(3), R.shape), atol=1e-12)
    assert is_rotation_matrix(R).all()


def test_6d_errors():
    with pytest.raises(ValueError, match="degenerate"):
        rotation_6d_to_matrix(np.array([0.0, 0, 0, 1, 0, 0]))
    with pytest.raises(ValueError, match="degenerate"):
        rotation_6d_to_matrix(np.array([1.0, 2, 3, -2, -4, -6]))
    with pytest.raises(ValueError, match=r"d6 must have shape \(\*, 6\)"):
        rotation_6d_to_matrix(np.zeros((2, 9)))
    with pytest.raises(ValueError, match=r"R must have shape \(\*, 3, 3\)"):
        matrix_to_rotation_6d(np.zeros((9,)))


# ------------------------------------------------------------------ geodesic angle
def test_geodesic_angle_known_pairs(special_rotations):
    R = random_rotations(16, seed=6)
    np.testing.assert_allclose(geodesic_angle(R, R), 0.0, atol=1e-7)
    Rt = torch.from_numpy(R).float()
    assert geodesic_angle(Rt, Rt).abs().max() < 1e-6  # no acos: float32 stays exact near 0
    assert geodesic_angle(np.eye(3), np.diag([1.0, -1.0, -1.0])) == pytest.approx(math.pi, abs=1e-15)
    a, b = 0.3, 2.9
    x = [1.0, 0.0, 0.0]
    assert geodesic_angle(rot(x, a), rot(x, b)) == pytest.approx(b - a, abs=1e-14)
    assert geodesic_angle(rot(x, -a), rot(x, b)) == pytest.approx(2 * math.pi - a - b, abs=1e-14)
    S = np.concatenate([R, special_rotations])
    expected = (Rotation.from_matrix(S[:-1]).inv() * Rotation.from_matrix(S[1:])).magnitude()
    np.testing.assert_allclose(geodesic_angle(S[:-1], S[1:]), expected, atol=1e-12)
    np.testing.assert_allclose(geodesic_angle(S[:-1], S[1:]), geodesic_angle(S[1:], S[:-1]), atol=1e-14)


def test_geodesic_angle_broadcasts():
    R = random_rotations(6, seed=7).reshape(2, 3, 3, 3)
    out = geodesic_angle(R, np.eye(3))
    assert out.shape == (2, 3)
    np.testing.assert_allclose(out, Rotation.from_matrix(R.reshape(-1, 3, 3)).magnitude().reshape(2, 3), atol=1e-12)


def test_geodesic_angle_gradient_finite_at_0_and_pi():
    for R2 in (torch.eye(3), torch.diag(torch.tensor([1.0, -1.0, -1.0]))):
        R1 = torch.eye(3, dtype=torch.float64, requires_grad=True)
        geodesic_angle(R1, R2.double()).backward()
        assert torch.isfinite(R1.grad).all()


def test_geodesic_angle_errors():
    with pytest.raises(ValueError, match=r"R2 must have shape \(\*, 3, 3\)"):
        geodesic_angle(np.eye(3), np.zeros((3, 2)))


# ------------------------------------------------------------------ gradcheck (float64, what losses use)
def _double(x):
    return torch.tensor(x, dtype=torch.float64, requires_grad=True)


def test_gradcheck_rotation_6d_to_matrix():
    d6 = _double(np.random.default_rng(8).normal(size=(4, 6)))
    assert torch.autograd.gradcheck(rotation_6d_to_matrix, (d6,))


def test_gradcheck_quaternion_to_matrix():
    q = _double(np.random.default_rng(9).normal(size=(4, 4)))
    assert torch.autograd.gradcheck(quaternion_to_matrix, (q,))


@pytest.mark.parametrize("scale", [1.0, 1e-4])  # the second runs the Taylor branch
def test_gradcheck_axis_angle_to_matrix(scale):
    aa = _double(np.random.default_rng(10).normal(size=(4, 3)) * scale)
    assert torch.autograd.gradcheck(axis_angle_to_matrix, (aa,))


def test_gradcheck_matrix_to_quaternion_and_axis_angle():
    R = _double(random_rotations(4, seed=11))
    assert torch.autograd.gradcheck(matrix_to_quaternion, (R,))
    assert torch.autograd.gradcheck(matrix_to_axis_angle, (R,))


def test_gradcheck_geodesic_angle_away_from_0():
    R1 = _double(random_rotations(4, seed=12))
    R2 = _double(random_rotations(4, seed=13))
    assert torch.autograd.gradcheck(geodesic_angle, (R1, R2))


# ------------------------------------------------------------------ random rotations
def test_random_rotations_determinism_and_dtypes():
    a = random_rotations(8, seed=42)
    assert a.shape == (8, 3, 3) and a.dtype == np.float64 and is_rotation_matrix(a).all()
    np.testing.assert_array_equal(a, random_rotations(8, seed=42))
    assert not np.allclose(a, random_rotations(8, seed=43))
    g1, g2 = torch.Generator().manual_seed(5), torch.Generator().manual_seed(5)
    np.testing.assert_array_equal(random_rotations(4, g1), random_rotations(4, g2))
    n1, n2 = np.random.default_rng(3), np.random.default_rng(3)
    np.testing.assert_array_equal(random_rotations(4, n1), random_rotations(4, n2))
    t = random_rotations(8, seed=42, dtype=torch.float32)
    assert isinstance(t, torch.Tensor) and t.dtype == torch.float32
    np.testing.assert_allclose(t.numpy(), a, atol=1e-6)
    assert random_rotations(3, seed=0, dtype=np.float32).dtype == np.float32
    assert random_rotations(0, seed=0).shape == (0, 3, 3)


def test_random_rotations_uniform_on_so3():
    R = random_rotations(20000, seed=0)
    # Haar measure: E[R] = 0; angle density (1 - cos t) / pi with mean pi/2 + 2/pi
    assert np.abs(R.mean(axis=0)).max() < 0.02
    angle = geodesic_angle(R, np.eye(3))
    assert angle.mean() == pytest.approx(math.pi / 2 + 2 / math.pi, abs=0.02)
    assert stats.kstest(angle, lambda t: (t - np.sin(t)) / math.pi).pvalue > 1e-3
    # the axis is uniform on the sphere: each component of the unit axis has mean 0
    axis = matrix_to_axis_angle(R) / angle[:, None]
    assert np.abs(axis.mean(axis=0)).max() < 0.02


def test_random_rotations_errors():
    with pytest.raises(ValueError, match="n must be a non-negative int"):
        random_rotations(-1)
    with pytest.raises(ValueError, match="n must be a non-negative int"):
        random_rotations(2.0)
    with pytest.raises(TypeError, match="seed must be"):
        random_rotations(2, seed="abc")
    with pytest.raises(TypeError, match="dtype must be a floating dtype"):
        random_rotations(2, dtype=torch.int64)


# ------------------------------------------------------------------ is_rotation_matrix
def test_is_rotation_matrix():
    M = np.stack([np.eye(3), np.diag([1.0, 1.0, -1.0]), 1.01 * np.eye(3), RZ90 + 1e-7, RZ90 + 1e-3])
    mask = is_rotation_matrix(M)
    assert mask.dtype == np.bool_
    np.testing.assert_array_equal(mask, [True, False, False, True, False])
    assert is_rotation_matrix(M.reshape(5, 1, 3, 3)).shape == (5, 1)
    assert not bool(is_rotation_matrix(RZ90 + 1e-7, atol=1e-9))
    with pytest.raises(ValueError, match="atol"):
        is_rotation_matrix(np.eye(3), atol=-1.0)


# ------------------------------------------------------------------ numpy / torch dispatch
def test_numpy_in_numpy_out_dtype_preserved():
    R32 = random_rotations(3, seed=0).astype(np.float32)
    for fn in (matrix_to_quaternion, matrix_to_rotation_6d, matrix_to_axis_angle):
        out = fn(R32)
        assert isinstance(out, np.ndarray) and out.dtype == np.float32
    assert geodesic_angle(R32, R32).dtype == np.float32
    assert quaternion_to_matrix(QZ90).dtype == np.float64
    assert quaternion_to_matrix([1, 0, 0, 0]).dtype == np.float64  # lists compute in float64
    assert isinstance(quaternion_to_matrix(np.array([1, 0, 0, 0])), np.ndarray)  # ints -> float64


def test_torch_float32_in_torch_float32_out_with_autograd():
    d6 = torch.randn(5, 6, generator=torch.Generator().manual_seed(0), requires_grad=True)
    R = rotation_6d_to_matrix(d6)
    assert isinstance(R, torch.Tensor) and R.dtype == torch.float32
    angle = geodesic_angle(R, torch.eye(3))
    assert angle.dtype == torch.float32 and angle.shape == (5,)
    angle.sum().backward()
    assert d6.grad is not None and torch.isfinite(d6.grad).all() and d6.grad.abs().sum() > 0
    # numpy joins a torch call at the torch dtype
    out = geodesic_angle(R.detach(), np.eye(3))
    assert isinstance(out, torch.Tensor) and out.dtype == torch.float32
    assert matrix_to_quaternion(torch.eye(3, dtype=torch.float64)).dtype == torch.float64


# ------------------------------------------------------------------ project_to_so3
def test_project_to_so3_hand_cases_batch_and_errors():
    from uni6d.geometry.rotations import project_to_so3

    R = random_rotations(4, seed=3)
    np.testing.assert_allclose(project_to_so3(R), R, atol=1e-12)  # a rotation projects to itself
    np.testing.assert_allclose(project_to_so3(2.5 * RZ90), RZ90, atol=1e-12)  # scale is dropped
    # det < 0: diag(3, 2, -1) = U S V^T with U = diag(1, 1, -1), S = diag(3, 2, 1), V = I; the
    # nearest proper rotation flips the smallest singular direction back: U diag(1, 1, -1) V^T = I
    np.testing.assert_allclose(project_to_so3(np.diag([3.0, 2.0, -1.0])), np.eye(3), atol=1e-12)
    # the chordal mean of +-30 degrees about z is the identity
    mean = (rot([0, 0, 1], math.pi / 6) + rot([0, 0, 1], -math.pi / 6)) / 2
    np.testing.assert_allclose(project_to_so3(mean), np.eye(3), atol=1e-12)
    # noisy matrices: proper rotations, each nearer (Frobenius) to its matrix than other rotations
    M = R + np.random.default_rng(0).normal(scale=0.2, size=R.shape)
    P = project_to_so3(M.reshape(2, 2, 3, 3))
    assert P.shape == (2, 2, 3, 3) and P.dtype == np.float64
    P = P.reshape(4, 3, 3)
    assert is_rotation_matrix(P, atol=1e-12).all()
    np.testing.assert_array_equal(P, np.stack([project_to_so3(m) for m in M]))  # a batch is its items
    others = random_rotations(200, seed=4)
    for m, p in zip(M, P):
        assert np.linalg.norm(m - p) < np.linalg.norm(m - others, axis=(1, 2)).min()
    with pytest.raises(ValueError, match=r"M must have shape \(\*, 3, 3\), got \(3, 4\)"):
        project_to_so3(np.zeros((3, 4)))
    with pytest.raises(ValueError, match="M must be finite, got 1 non-finite value"):
        project_to_so3(np.diag([1.0, np.nan, 1.0]))
