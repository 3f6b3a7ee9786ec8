"""Point-to-plane ICP refinement: it pulls a perturbed pose back onto the observed surface, and it
keeps the input pose when the data cannot support a refinement."""

import numpy as np
import pytest
import trimesh

from uni6d.geometry import axis_angle_to_matrix
from uni6d.metrics import add
from uni6d.models3d import ObjectModel
from uni6d.refine import IcpConfig, ModelSurface, observed_points, refine_pose_icp


@pytest.fixture(scope="module")
def block():
    # an asymmetric block with a notch: no symmetry that ICP could slide along
    box = trimesh.creation.box(extents=(0.10, 0.06, 0.04))
    wedge = trimesh.creation.box(extents=(0.03, 0.03, 0.03))
    wedge.apply_translation((0.045, 0.03, 0.02))
    both = trimesh.util.concatenate([box, wedge])
    model = ObjectModel.from_mesh(1, "block", np.asarray(both.vertices), np.asarray(both.faces), n_points=2000)
    return model, ModelSurface(model, n_points=4000)


def _scan(surface: ModelSurface, R: np.ndarray, t: np.ndarray, noise_m: float, seed: int = 0) -> np.ndarray:
    """What a depth camera at the origin sees: the front-facing surface points, with noise."""
    rng = np.random.default_rng(seed)
    pts = surface.points @ R.T + t
    facing = np.einsum("ij,ij->i", surface.normals @ R.T, pts) < 0
    return pts[facing] + rng.normal(0, noise_m, (int(facing.sum()), 3))


def test_icp_recovers_a_perturbed_pose(block):
    model, surface = block
    R_gt = axis_angle_to_matrix(np.array([0.4, -0.6, 0.3]))
    t_gt = np.array([0.05, -0.02, 0.6])
    observed = _scan(surface, R_gt, t_gt, noise_m=0.0005)
    R0 = axis_angle_to_matrix(np.array([0.05, 0.04, -0.06])) @ R_gt  # ~5 deg off
    t0 = t_gt + np.array([0.008, -0.006, 0.01])  # ~1.4 cm off
    before = add(model.points, R0, t0, R_gt, t_gt)
    res = refine_pose_icp(R0, t0, observed, surface)
    after = add(model.points, res.R, res.t, R_gt, t_gt)
    assert res.accepted and res.inliers > 200 and res.rmse_m < 0.002
    assert before > 0.01 and after < 0.002  # ADD from > 1 cm to < 2 mm
    np.testing.assert_allclose(res.R @ res.R.T, np.eye(3), atol=1e-9)
    assert np.linalg.det(res.R) == pytest.approx(1.0)


def test_the_input_pose_is_kept_when_icp_cannot_refine(block):
    model, surface = block
    R, t = np.eye(3), np.array([0.0, 0.0, 0.5])
    few = _scan(surface, R, t, 0.0)[:10]
    res = refine_pose_icp(R, t, few, surface, IcpConfig(min_inliers=30))
    assert not res.accepted and np.array_equal(res.R, R) and np.array_equal(res.t, t)
    # points far from the model (a wrong detection): no correspondences within max_distance
    far = _scan(surface, R, t + np.array([0.2, 0.0, 0.0]), 0.0)
    res = refine_pose_icp(R, t, far, surface)
    assert not res.accepted and np.array_equal(res.t, t)
    # a refinement that would move the object by more than max_shift_m is refused
    shifted = _scan(surface, R, t + np.array([0.0, 0.0, 0.03]), 0.0)  # 3 cm further away
    loose = IcpConfig(max_distance_m=0.06, iterations=40)
    assert refine_pose_icp(R, t, shifted, surface, loose).t[2] == pytest.approx(0.53, abs=0.002)  # it would follow
    res = refine_pose_icp(R, t, shifted, surface, IcpConfig(max_distance_m=0.06, iterations=40, max_shift_m=0.01))
    assert not res.accepted and np.array_equal(res.t, t)


def test_observed_points_back_project_the_mask():
    K = np.array([[500.0, 0, 32], [0, 500.0, 24], [0, 0, 1]])
    depth = np.zeros((48, 64))
    depth[24, 32] = 0.8  # the principal point
    depth[24, 42] = 1.0  # 10 px right
    depth[10, 10] = 0.5  # outside the mask
    mask = np.zeros((48, 64), bool)
    mask[20:30, 30:50] = True
    pts = observed_points(depth, mask, K)
    np.testing.assert_allclose(sorted(pts.tolist()), [[0.0, 0.0, 0.8], [0.02, 0.0, 1.0]])


def test_point_cloud_models_get_unoriented_pca_normals(block):
    model, _ = block
    cloud = ObjectModel(1, "cloud", model.points, None, model.points, model.diameter, model.bbox_min, model.bbox_size)
    surface = ModelSurface(cloud)
    assert not surface.oriented
    np.testing.assert_allclose(np.linalg.norm(surface.normals, axis=1), 1.0, atol=1e-9)


def test_config_errors():
    with pytest.raises(ValueError, match="max_distance_m"):
        IcpConfig(max_distance_m=0)
    with pytest.raises(ValueError, match="iterations"):
        IcpConfig(iterations=0)
