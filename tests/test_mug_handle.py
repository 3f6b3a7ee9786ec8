"""benchmarks/study/mug_handle.py: the mug's visible handle pixels."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from uni6d.structures import Instance, RGBDFrame

from conftest import study_script  # tests/conftest.py


@pytest.fixture(scope="module")
def mug_handle():
    with study_script("mug_handle") as module:
        yield module


def _mug_points(rng, side: float) -> np.ndarray:
    # a cylinder of radius 4 cm about (0, -2 cm) * side, its handle a blob out to +6 cm * side
    a = rng.uniform(0, 2 * np.pi, 4000)
    body = np.stack([0.04 * np.cos(a), -0.02 * side + 0.04 * np.sin(a), rng.uniform(-0.05, 0.05, 4000)], 1)
    handle = np.stack(
        [rng.uniform(-0.005, 0.005, 300), side * rng.uniform(0.025, 0.06, 300), rng.uniform(-0.03, 0.03, 300)], 1
    )
    return np.concatenate([body, handle])


def test_the_body_axis_is_the_end_of_the_y_range_away_from_the_handle(mug_handle):
    rng = np.random.default_rng(0)
    for side in (1.0, -1.0):
        centre, radius = mug_handle.body_axis(_mug_points(rng, side))
        assert np.allclose(centre, [0.0, -0.02 * side], atol=1e-3) and radius == pytest.approx(0.04, abs=1e-3)


def test_handle_pixels_count_the_mask_pixels_on_the_handle_under_the_gt_pose(mug_handle):
    # a 20 x 20 px patch of depth 2.5 m seen straight on (5 mm per pixel, over the 4 mm
    # tolerance); under a pose that puts the model's handle surface on the patch's left half,
    # exactly those 200 px count, not the mask's other pixels
    K = np.array([[500.0, 0, 20], [0, 500.0, 20], [0, 0, 1]])
    depth = np.zeros((40, 40), np.float32)
    depth[10:30, 10:30] = 2.5
    ys, xs = np.mgrid[10:30, 10:20]
    left = np.stack([(xs.ravel() - 20) * 2.5 / 500, (ys.ravel() - 20) * 2.5 / 500, np.full(xs.size, 2.5)], 1)
    R, t = np.eye(3), np.array([0.0, 0.0, 0.0])
    mask = depth > 0
    frame = RGBDFrame(
        rgb=np.zeros((40, 40, 3), np.uint8),
        depth_m=depth,
        K=K,
        instances=[Instance(obj_id=3, R_m2c=R, t_m2c=t, mask_visib=mask)],
    )
    handle = cKDTree(left)  # the handle's surface in the model frame = camera frame under (I, 0)
    assert mug_handle.handle_pixels(frame, frame.instances[0], handle) == 200
    moved = Instance(obj_id=3, R_m2c=R, t_m2c=np.array([0.0, 0.0, 0.02]), mask_visib=mask)  # 2 cm behind
    assert mug_handle.handle_pixels(frame, moved, handle) == 0
