"""LinemodDataset on the reference mini dataset (shared/reference/linemod_mini, MANIFEST §7)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

from uni6d.data.base import DatasetError
from uni6d.data.linemod import LinemodDataset
from uni6d.data.presets import LINEMOD_K

from conftest import REFERENCE, requires_reference  # tests/conftest.py

ROOT = REFERENCE / "linemod_mini"
TRUTH = REFERENCE / "linemod_mini_truth.json"

pytestmark = requires_reference("linemod_mini", "linemod_mini_truth.json")


@pytest.fixture(scope="module")
def truth() -> dict:
    return json.loads(TRUTH.read_text())


@pytest.fixture(scope="module")
def frames() -> dict:
    """Every frame of both splits, by frame id."""
    out = {}
    for split in ("train", "test"):
        out.update({f.frame_id: f for f in LinemodDataset(ROOT, split=split)})
    return out


def _copy(tmp_path: Path) -> Path:
    dst = tmp_path / "lm"
    shutil.copytree(ROOT, dst)
    return dst


def _read_ply_vertices_mm(path: Path) -> np.ndarray:
    """The x y z columns of an ASCII PLY's vertex element (an independent parser)."""
    lines = path.read_text().splitlines()
    n = int(next(line.split()[2] for line in lines if line.startswith("element vertex")))
    start = lines.index("end_header") + 1
    return np.array([[float(v) for v in line.split()[:3]] for line in lines[start : start + n]])


def test_splits(truth):
    assert LinemodDataset(ROOT, split="train").frame_ids() == ["01/0000"]
    test = LinemodDataset(ROOT)
    assert test.split == "test" and test.frame_ids() == ["01/0001", "01/0002"]
    assert [int(f[-4:]) for f in test.frame_ids()] == truth["test"]
    assert test.obj_ids == (1,)
    assert test.info.name == "linemod" and test.info.symmetric("linemod") == (10, 11)


def test_poses_k_boxes_match_truth(frames, truth):
    assert len(frames) == 3
    for tf in truth["frames"]:
        frame = frames[f"01/{tf['frame']}"]
        assert (frame.scene_id, frame.im_id) == (1, int(tf["frame"]))
        np.testing.assert_array_equal(frame.K, np.reshape(truth["K"], (3, 3)))
        np.testing.assert_array_equal(frame.K, LINEMOD_K)
        # Only the sequence's object is annotated although two clutter objects are in view.
        assert len(tf["clutter_unannotated"]) == 2
        assert [(i.obj_id, i.gt_id) for i in frame.instances] == [(1, 0)]
        inst = frame.instances[0]
        np.testing.assert_allclose(inst.R_m2c, np.reshape(tf["R_m2c"], (3, 3)), rtol=0, atol=1e-12)
        np.testing.assert_allclose(inst.t_m2c, tf["t_m2c_m"], rtol=0, atol=1e-9)
        # obj_bb's w = x_last - x_first, so the box is the mask's tight box (x_max = last + 1).
        x, y, w, h = tf["obj_bb"]
        np.testing.assert_array_equal(inst.box, [x, y, x + w + 1, y + h + 1])
        rows, cols = np.nonzero(inst.mask_visib)
        np.testing.assert_array_equal(inst.box, [cols.min(), rows.min(), cols.max() + 1, rows.max() + 1])
        assert inst.visib_fract is None


def test_masks_depth_rgb_pixel_exact(frames):
    for frame_id, frame in frames.items():
        name = f"{frame_id[3:]}.png"
        raw_mask = cv2.imread(str(ROOT / "data" / "01" / "mask" / name), cv2.IMREAD_UNCHANGED)
        expected = (raw_mask == 255).any(axis=2)
        inst = frame.instances[0]
        np.testing.assert_array_equal(inst.mask_visib, expected)
        assert inst.mask_full is inst.mask_visib
        raw_depth = cv2.imread(str(ROOT / "data" / "01" / "depth" / name), cv2.IMREAD_UNCHANGED)
        assert frame.depth_m.dtype == np.float32
        np.testing.assert_allclose(frame.depth_m, raw_depth * 1e-3, rtol=1e-6, atol=0)
        bgr = cv2.imread(str(ROOT / "data" / "01" / "rgb" / name), cv2.IMREAD_COLOR)
        np.testing.assert_array_equal(frame.rgb, bgr[:, :, ::-1])


def test_model_units_diameter_and_frame(frames, truth):
    models = LinemodDataset(ROOT).models()
    assert list(models) == [1]
    model = models[1]
    info = yaml.safe_load((ROOT / "models" / "models_info.yml").read_text())
    assert model.diameter == pytest.approx(info[1]["diameter"] * 1e-3, abs=1e-6)
    assert model.diameter == pytest.approx(truth["object"]["diameter_mm"] * 1e-3, abs=1e-6)
    vertices_mm = _read_ply_vertices_mm(ROOT / "models" / "obj_01.ply")
    assert model.vertices.shape == (453, 3) and model.faces.shape == (902, 3)
    np.testing.assert_allclose(model.vertices, vertices_mm * 1e-3, rtol=0, atol=1e-7)
    np.testing.assert_allclose(model.bbox_size, [0.039865, 0.0621304, 0.085], atol=1e-6)

    for frame in frames.values():
        inst = frame.instances[0]
        cam = model.vertices @ inst.R_m2c.T + inst.t_m2c
        uv = np.rint(cam[:, :2] / cam[:, 2:] * [frame.K[0, 0], frame.K[1, 1]] + [frame.K[0, 2], frame.K[1, 2]])
        uv = uv.astype(int)
        inside = (uv[:, 0] >= 0) & (uv[:, 0] < frame.width) & (uv[:, 1] >= 0) & (uv[:, 1] < frame.height)
        assert inside.all()
        dilated = cv2.dilate(inst.mask_visib.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
        assert dilated[uv[inside, 1], uv[inside, 0]].mean() >= 0.95
        # In mm (a missed conversion) the object would sit 1000x farther and collapse to a point.
        assert np.ptp(uv[:, 0]) > 20


def test_other_objects_in_gt_are_ignored(tmp_path):
    root = _copy(tmp_path)
    gt_path = root / "data" / "01" / "gt.yml"
    gt = yaml.safe_load(gt_path.read_text())
    # As in folder 02 of the real data, the list also holds other objects of the scene.
    other = {"cam_R_m2c": [1, 0, 0, 0, 1, 0, 0, 0, 1], "cam_t_m2c": [0, 0, 900], "obj_bb": [0, 0, 5, 5], "obj_id": 5}
    gt[1] = [other, *gt[1], {**other, "obj_id": 9}]
    gt_path.write_text(yaml.safe_dump(gt))
    frame = LinemodDataset(root).load_frame("01/0001")
    assert [(i.obj_id, i.gt_id) for i in frame.instances] == [(1, 1)]
    np.testing.assert_allclose(frame.instances[0].t_m2c, np.asarray(gt[1][1]["cam_t_m2c"]) * 1e-3, atol=1e-12)


def test_no_masks():
    frame = LinemodDataset(ROOT, load_masks=False)[0]
    inst = frame.instances[0]
    assert inst.mask_visib is None and inst.mask_full is None
    np.testing.assert_array_equal(inst.box, [321, 229, 366, 276])


def test_missing_gt_and_info_name_the_file(tmp_path):
    root = _copy(tmp_path)
    (root / "data" / "01" / "gt.yml").unlink()
    with pytest.raises(DatasetError, match=r"gt\.yml"):
        LinemodDataset(root)
    root2 = _copy(tmp_path / "b")
    (root2 / "data" / "01" / "info.yml").unlink()
    with pytest.raises(DatasetError, match=r"info\.yml"):
        LinemodDataset(root2)


def test_split_frame_without_image(tmp_path):
    root = _copy(tmp_path)
    (root / "data" / "01" / "rgb" / "0002.png").unlink()
    with pytest.raises(DatasetError, match=r"test\.txt.*01/0002.*rgb/0002\.png"):
        LinemodDataset(root)
    assert LinemodDataset(root, split="train").frame_ids() == ["01/0000"]


def test_wrong_length_rotation(tmp_path):
    root = _copy(tmp_path)
    gt_path = root / "data" / "01" / "gt.yml"
    gt = yaml.safe_load(gt_path.read_text())
    gt[2][0]["cam_R_m2c"] = gt[2][0]["cam_R_m2c"][:8]
    gt_path.write_text(yaml.safe_dump(gt))
    ds = LinemodDataset(root)
    with pytest.raises(DatasetError, match=r"gt\.yml frame 2 \(01/0002\).*cam_R_m2c must have 9 numbers, got 8"):
        ds.load_frame("01/0002")
    assert len(ds.load_frame("01/0001").instances) == 1


def _edit_info(root: Path, frame: int, **changes) -> None:
    info_path = root / "data" / "01" / "info.yml"
    info = yaml.safe_load(info_path.read_text())
    info[frame].update(changes)
    info_path.write_text(yaml.safe_dump(info))


def test_wrong_depth_scale_and_singular_K_name_the_file(tmp_path):
    root = _copy(tmp_path)
    _edit_info(root, 1, depth_scale=0.001)  # 1000x too small: objects at ~1 mm
    _edit_info(root, 2, cam_K=[1.0, 1, 0, 1, 1, 0, 0, 0, 1])
    ds = LinemodDataset(root)
    with pytest.raises(DatasetError, match=r"depth/0001\.png \(frame 01/0001\) is implausibly small.*--depth-scale"):
        ds.load_frame("01/0001")
    with pytest.raises(DatasetError, match=r"info\.yml frame 2 \(01/0002\): cam_K is singular"):
        ds.load_frame("01/0002")


def test_truncated_rgb_and_unknown_split_and_obj(tmp_path):
    root = _copy(tmp_path)
    rgb = root / "data" / "01" / "rgb" / "0001.png"
    rgb.write_bytes(rgb.read_bytes()[:100])
    with pytest.raises(DatasetError, match=r"rgb/0001\.png.*01/0001"):
        LinemodDataset(root)[0]
    with pytest.raises(DatasetError, match=r"'val'.*\['test', 'train'\]"):
        LinemodDataset(ROOT, split="val")
    with pytest.raises(DatasetError, match=r"obj_ids \[2\].*\[1\]"):
        LinemodDataset(ROOT, obj_ids=[2])


def test_diameter_comes_from_models_info(tmp_path):
    root = _copy(tmp_path)
    info_path = root / "models" / "models_info.yml"
    info = yaml.safe_load(info_path.read_text())
    info[1]["diameter"] = 123.5
    info_path.write_text(yaml.safe_dump(info))
    assert LinemodDataset(root).models()[1].diameter == pytest.approx(0.1235, abs=1e-12)
