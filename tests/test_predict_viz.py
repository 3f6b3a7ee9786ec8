"""Overlays and the file inputs of `uni6d predict`."""

import json

import cv2
import numpy as np
import pytest

from uni6d.apps.predict import frames_from_files, read_camera
from uni6d.models3d import ObjectModel
from uni6d.structures import PoseEstimate
from uni6d.viz import draw_poses, object_colour

K = np.array([[100.0, 0, 31.5], [0, 100.0, 23.5], [0, 0, 1]])


def _cube_model(obj_id=3, half=0.02):
    g = np.linspace(-half, half, 5)
    pts = np.array([[x, y, z] for x in g for y in g for z in g])
    return ObjectModel(
        obj_id=obj_id,
        name="cube",
        vertices=pts,
        faces=None,
        points=pts,
        diameter=float(2 * half * 3**0.5),
        bbox_min=np.full(3, -half),
        bbox_size=np.full(3, 2 * half),
    )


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
    est = PoseEstimate(
        obj_id=9, R_m2c=np.eye(3), t_m2c=np.array([0.0, 0.0, 0.5]), score=0.5, box=np.array([10, 20, 30, 40.0])
    )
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


def test_camera_errors_name_the_camera_file(tmp_path):
    cases = [
        ({"K": [[100, 0, "a"], [0, 100, 23.5], [0, 0, 1]]}, r"cam.json: 'K' must hold numbers"),
        ({"fx": "100", "fy": 100, "cx": 31.5, "cy": 23.5}, r"cam.json: fx, fy, cx, cy must hold numbers"),
        ({"K": [[100, 0, 31.5], [0, 100, 23.5]]}, r"cam.json: 'K' must hold 9 numbers .*got 6"),
        ({"K": [[100, 0, 31.5], [0, 100], [0, 0, 1]]}, r"cam.json: 'K' must hold numbers"),  # ragged
        ({"fx": 0, "fy": 100, "cx": 31.5, "cy": 23.5}, r"cam.json: K must have positive focal lengths"),
        ({"K": [100, 0, 31.5, 0, 100, 23.5, 0, 0, 2]}, r"cam.json: K last row must be \[0, 0, 1\]"),
    ]
    cam = tmp_path / "cam.json"
    for data, message in cases:
        cam.write_text(json.dumps(data))
        with pytest.raises(ValueError, match=message):
            read_camera(cam)
    cam.write_text('{"K": [NaN, 0, 31.5, 0, 100, 23.5, 0, 0, 1]}')  # Python's json reads NaN
    with pytest.raises(ValueError, match=r"cam.json: 'K' must hold finite numbers"):
        read_camera(cam)
    cam.write_bytes(b"\xff\xfe\x00")
    with pytest.raises(ValueError, match=r"camera file .*cam.json: cannot read it as JSON"):
        read_camera(cam)


def _write_frames(root, sizes, depth_mm=1234):
    (root / "rgb").mkdir(parents=True, exist_ok=True)
    (root / "depth").mkdir(exist_ok=True)
    for k, (rgb_size, depth_size) in enumerate(sizes):
        cv2.imwrite(str(root / "rgb" / f"{k:06d}.png"), np.full((*rgb_size, 3), 7, np.uint8))
        cv2.imwrite(str(root / "depth" / f"{k:06d}.png"), np.full(depth_size, depth_mm, np.uint16))
    cam = root / "camera.json"
    cam.write_text(json.dumps({"K": K.tolist()}))
    return root / "rgb", root / "depth", cam


def test_frame_files_are_checked_before_any_frame_is_used(tmp_path):
    rgb, depth, cam = _write_frames(tmp_path, [((8, 10), (8, 10)), ((8, 10), (8, 10)), ((8, 10), (6, 10))])
    files = frames_from_files(rgb, depth, cam)
    assert len(files) == 3
    with pytest.raises(ValueError, match=r"depth/000002.png: depth is \(6, 10\), the rgb 000002.png is \(8, 10\)"):
        files.check()
    (depth / "000002.png").unlink()
    cv2.imwrite(str(depth / "000002.png"), np.full((8, 10), 1234, np.uint16))
    with pytest.raises(ValueError, match=r"000000.png looks like millimetres.*--depth-scale"):
        frames_from_files(rgb, depth, cam, depth_scale=1.0).check()
    with pytest.raises(ValueError, match=r"--depth-scale must be a number > 0"):
        frames_from_files(rgb, depth, cam, depth_scale=0.0)


class _Estimator:
    """Stands in for a PoseEstimator: one pose per frame; fails on frame ``fail_at``."""

    method, precision, device, min_score = "uni6dv2", "fp32", "cpu", 0.3

    def __init__(self, fail_at=None):
        self.fail_at, self.calls = fail_at, 0

    def predict(self, rgb, depth_m, K):
        if self.calls == self.fail_at:
            raise ValueError(f"frame {self.calls} is bad")
        self.calls += 1
        return [
            PoseEstimate(
                obj_id=3,
                R_m2c=np.eye(3),
                t_m2c=np.array([0.0, 0.0, 0.5]),
                score=0.9,
                box=np.array([1.0, 2, 30, 40]),
                timings_ms={"total": 5.0},
            )
        ]


def test_predict_writes_all_or_nothing(tmp_path):
    from uni6d.apps.predict import predict_frames

    rgb, depth, cam = _write_frames(tmp_path / "in", [((48, 64), (48, 64))] * 3, depth_mm=500)
    out = tmp_path / "new" / "pred"
    with pytest.raises(ValueError, match="frame 2 is bad"):
        predict_frames(
            _Estimator(fail_at=2), frames_from_files(rgb, depth, cam), out, models={3: _cube_model()}, progress=False
        )
    assert not (tmp_path / "new").exists()  # nothing of frames 0 and 1, not even the folders it made
    # into an existing folder: its other files stay, and a failure adds nothing
    out.mkdir(parents=True)
    (out / "notes.txt").write_text("mine")
    with pytest.raises(ValueError):
        predict_frames(_Estimator(fail_at=1), frames_from_files(rgb, depth, cam), out, progress=False)
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt"]
    record = predict_frames(
        _Estimator(),
        frames_from_files(rgb, depth, cam),
        out,
        models={3: _cube_model()},
        names={3: "cube"},
        progress=False,
    )
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt", "overlays", "predictions.json"]
    assert sorted(p.name for p in (out / "overlays").iterdir()) == ["000000.png", "000001.png", "000002.png"]
    assert json.loads((out / "predictions.json").read_text()) == record
    assert record["n_frames"] == 3 and record["frames"][1]["poses"][0]["name"] == "cube"
    assert record["frames"][1]["poses"][0]["t_m"] == [0.0, 0.0, 0.5]
