"""Overlays and the file inputs of `uni6d predict`."""

import json

import cv2
import numpy as np
import pytest

from uni6d.models3d import ObjectModel
from uni6d.predict import frames_from_files, read_camera
from uni6d.structures import PoseEstimate
from uni6d.viz import draw_poses, object_colour

K = np.array([[100.0, 0, 31.5], [0, 100.0, 23.5], [0, 0, 1]])


def _cube_model(obj_id=3, half=0.02):
    g = np.linspace(-half, half, 5)
    pts = np.array([[x, y, z] for x in g for y in g for z in g])
    return ObjectModel(obj_id=obj_id, name="cube", vertices=pts, faces=None, points=pts, diameter=float(2 * half * 3**0.5),
                       bbox_min=np.full(3, -half), bbox_size=np.full(3, 2 * half))  # fmt: skip


def test_draw_poses_paints_the_projected_model_in_the_objects_colour():
    rgb = np.zeros((48, 64, 3), np.uint8)
    est = PoseEstimate(obj_id=3, R_m2c=np.eye(3), t_m2c=np.array([0.0, 0.0, 0.5]), score=0.9)
    out = draw_poses(rgb, K, [est], {3: _cube_model()}, min_side=0)
    assert out.shape == rgb.shape and rgb.sum() == 0  # a new image, the input untouched
    # the cube (4 cm at 0.5 m, f = 100 px) spans ~8 px around the principal point
    centre = out[20:28, 28:36].reshape(-1, 3)
    assert (np.abs(centre.astype(int) - object_colour(3)).sum(1) < 60).any()
    assert out[:5, :5].sum() == 0 and out[-5:, :5].sum() == 0  # far corners stay black
    big = draw_poses(rgb, K, [est], {3: _cube_model()}, min_side=480)
    assert big.shape == (192, 256, 3)  # upscaled by an integer factor, at most 4

def test_draw_poses_without_a_model_labels_the_box_only():
    rgb = np.zeros((48, 64, 3), np.uint8)
    est = PoseEstimate(obj_id=9, R_m2c=np.eye(3), t_m2c=np.array([0.0, 0.0, 0.5]), score=0.5, box=np.array([10, 20, 30, 40.0]))
    out = draw_poses(rgb, K, [est], {}, names={9: "x"}, min_side=0)
    assert out[:17].sum() > 0 and out[24:].sum() == 0  # only the label, its baseline 4 px above the box top


def test_read_camera_layouts_and_errors(tmp_path):
    a = tmp_path / "a.json"
    a.write_text(json.dumps({"fx": 100, "fy": 101, "cx": 31.5, "cy": 23.5, "depth_scale": 0.1}))
    np.testing.assert_allclose(read_camera(a), [[100, 0, 31.5], [0, 101, 23.5], [0, 0, 1]])
    b = tmp_path / "b.json"
    b.write_text(json.dumps({"K": K.reshape(-1).tolist()}))
    np.testing.assert_allclose(read_camera(b), K)
    c = tmp_path / "c.json"
    c.write_text(json.dumps({"focal": 1}))
    with pytest.raises(ValueError, match="c.json: expected a JSON object with 'K'"):
        read_camera(c)


def test_frames_from_folders_pair_by_name(tmp_path):
    (tmp_path / "rgb").mkdir()
    (tmp_path / "depth").mkdir()
    for name in ("000001", "000002"):
        cv2.imwrite(str(tmp_path / "rgb" / f"{name}.png"), np.full((8, 10, 3), 7, np.uint8))
        cv2.imwrite(str(tmp_path / "depth" / f"{name}.png"), np.full((8, 10), 1234, np.uint16))
    cam = tmp_path / "camera.json"
    cam.write_text(json.dumps({"K": K.tolist()}))
    frames = list(frames_from_files(tmp_path / "rgb", tmp_path / "depth", cam, depth_scale=0.001))
    assert [f.frame_id for f in frames] == ["000001", "000002"]
    assert frames[0].depth_m.dtype == np.float32 and frames[0].depth_m[0, 0] == pytest.approx(1.234)
    (tmp_path / "depth" / "000002.png").unlink()
    with pytest.raises(ValueError, match=r"no depth image named like the rgb images \['000002.png'\]"):
        list(frames_from_files(tmp_path / "rgb", tmp_path / "depth", cam))
    with pytest.raises(ValueError, match="--rgb .*nope: no such file or folder"):
        list(frames_from_files(tmp_path / "nope", tmp_path / "depth", cam))
