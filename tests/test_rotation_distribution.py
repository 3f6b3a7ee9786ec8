"""benchmarks/study/rotation_distribution.py: the tilts of the scenes' GT instances."""

from __future__ import annotations

import json

import numpy as np
import pytest

from uni6d.geometry import axis_angle_to_matrix

from conftest import study_script  # tests/conftest.py


@pytest.fixture(scope="module")
def distribution():
    with study_script("rotation_distribution") as module:
        yield module


def _rot_x(deg: float) -> np.ndarray:
    return axis_angle_to_matrix(np.deg2rad(deg) * np.array([1.0, 0.0, 0.0]))


def test_scene_tilts_are_the_angles_of_the_model_z_from_the_world_z(distribution, tmp_path):
    # two scenes, the camera turned 90 deg about x in the second: the tilt is the model's own,
    # whatever the camera; only the first frames of the first scenes are read
    split = tmp_path / "test"
    for scene, R_w2c in ((0, np.eye(3)), (1, _rot_x(90.0))):
        folder = split / f"{scene:06d}"
        folder.mkdir(parents=True)
        cams = {str(im): {"cam_R_w2c": R_w2c.ravel().tolist()} for im in range(3)}
        gts = {
            str(im): [
                {"obj_id": 2, "cam_R_m2c": (R_w2c @ _rot_x(30.0 * (im + 1))).ravel().tolist()},
                {"obj_id": 3, "cam_R_m2c": (R_w2c @ _rot_x(180.0)).ravel().tolist()},
            ]
            for im in range(3)
        }
        (folder / "scene_camera.json").write_text(json.dumps(cams))
        (folder / "scene_gt.json").write_text(json.dumps(gts))
    tilts = distribution.scene_tilts(split, scenes=2, frames_per_scene=2)
    np.testing.assert_allclose(tilts[2], [30.0, 60.0, 30.0, 60.0], atol=1e-6)
    np.testing.assert_allclose(tilts[3], [180.0] * 4, atol=1e-6)
    assert list(distribution.scene_tilts(split, scenes=1, frames_per_scene=3)[2].round(6)) == [30.0, 60.0, 90.0]
