"""YcbvDataset on the reference mini dataset (shared/reference/ycbv_orig_mini, MANIFEST §6)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
import scipy.io
from scipy.spatial.distance import pdist

from uni6d.data.base import DatasetError
from uni6d.data.presets import YCBV_CAMERAS
from uni6d.data.ycbv import SYN_SCENE_ID, YcbvDataset, ycbv_camera_for_video

from conftest import REFERENCE, requires_reference  # tests/conftest.py

ROOT = REFERENCE / "ycbv_orig_mini"
TRUTH = REFERENCE / "ycbv_orig_mini_truth.json"

pytestmark = requires_reference("ycbv_orig_mini", "ycbv_orig_mini_truth.json")


@pytest.fixture(scope="module")
def truth() -> dict:
    return json.loads(TRUTH.read_text())


@pytest.fixture(scope="module")
def ds() -> YcbvDataset:
    return YcbvDataset(ROOT)


@pytest.fixture(scope="module")
def frames(ds) -> dict:
    return {f.frame_id: f for f in ds}


def _copy(tmp_path: Path) -> Path:
    dst = tmp_path / "ycbv"
    shutil.copytree(ROOT, dst)
    return dst


def _in_dilated_mask_fraction(points_m, R, t, K, mask) -> float:
    """Share of in-image projected model points that land in the 3x3-dilated mask (nearest pixel)."""
    cam = points_m @ R.T + t
    uv = np.rint(cam[:, :2] / cam[:, 2:] * [K[0, 0], K[1, 1]] + [K[0, 2], K[1, 2]]).astype(int)
    h, w = mask.shape
    inside = (uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0) & (uv[:, 1] < h) & (cam[:, 2] > 0)
    dilated = cv2.dilate(mask.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    return float(dilated[uv[inside, 1], uv[inside, 0]].mean())


def test_keyframe_split_lists_the_three_frames(ds, frames, truth):
    assert ds.frame_ids() == ["0048/000001", "0048/000002", "0048/000003"]
    assert [f["item"] for f in truth["frames"]] == ds.frame_ids()
    assert len(ds) == 3
    assert [(f.scene_id, f.im_id) for f in frames.values()] == [(48, 1), (48, 2), (48, 3)]


def test_poses_k_and_class_ids_match_truth(frames, truth):
    for tf in truth["frames"]:
        frame = frames[tf["item"]]
        np.testing.assert_array_equal(frame.K, np.reshape(tf["K"], (3, 3)))
        # Video 48 < 60: the camera-1 intrinsics.
        np.testing.assert_array_equal(frame.K, YCBV_CAMERAS["uw_k1"])
        assert [i.obj_id for i in frame.instances] == [ti["cls_index"] for ti in tf["instances"]]
        assert [i.gt_id for i in frame.instances] == [ti["index_in_meta"] for ti in tf["instances"]]
        for inst, ti in zip(frame.instances, tf["instances"]):
            np.testing.assert_allclose(inst.R_m2c, np.reshape(ti["R_m2c"], (3, 3)), rtol=0, atol=1e-12)
            np.testing.assert_allclose(inst.t_m2c, ti["t_m2c_m"], rtol=0, atol=1e-12)
            assert inst.mask_full is None and inst.visib_fract is None


def test_class_mapping_and_info(ds, frames, truth):
    expected = {
        "can": (1, "002_master_chef_can"),
        "duck": (5, "006_mustard_bottle"),
        "mug": (14, "025_mug"),
        "brick": (21, "061_foam_brick"),
    }
    for ti in truth["frames"][0]["instances"]:
        obj_id, name = expected[ti["mesh"]]
        assert ti["cls_index"] == obj_id and ti["class_name"] == name
        assert ds.info.name_of(obj_id) == name
    assert ds.info.name == "ycbv_orig"
    assert ds.info.symmetric("posecnn") == (13, 16, 19, 20, 21)
    assert ds.info.depth_fill == "multiscale"


def test_masks_boxes_depth_pixel_exact(frames, truth):
    for tf in truth["frames"]:
        frame = frames[tf["item"]]
        prefix = ROOT / "data" / tf["item"]
        label = cv2.imread(f"{prefix}-label.png", cv2.IMREAD_UNCHANGED)
        for inst, ti in zip(frame.instances, tf["instances"]):
            expected = label == ti["cls_index"]
            np.testing.assert_array_equal(inst.mask_visib, expected)
            assert int(inst.mask_visib.sum()) == ti["verification"]["label_px"]
            rows, cols = np.nonzero(expected)
            np.testing.assert_array_equal(inst.box, [cols.min(), rows.min(), cols.max() + 1, rows.max() + 1])
        raw = cv2.imread(f"{prefix}-depth.png", cv2.IMREAD_UNCHANGED)
        assert frame.depth_m.dtype == np.float32
        np.testing.assert_allclose(frame.depth_m, raw / 10000.0, rtol=1e-6, atol=0)
        bgr = cv2.imread(f"{prefix}-color.png", cv2.IMREAD_COLOR)
        np.testing.assert_array_equal(frame.rgb, bgr[:, :, ::-1])


def test_models_points_and_frame(ds, frames, truth):
    models = ds.models()
    assert sorted(models) == [1, 5, 14, 21]
    for obj_id, model in models.items():
        path = ROOT / "models" / model.name / "points.xyz"
        text = [[float(v) for v in line.split()] for line in path.read_text().splitlines() if line.strip()]
        assert model.points.shape == (2620, 3) and len(text) == 2620
        np.testing.assert_allclose(model.points, text, rtol=0, atol=1e-6)
        assert model.faces is None
        assert model.diameter == pytest.approx(float(pdist(model.points).max()), abs=1e-12)

    offsets_rejected = 0
    for tf in truth["frames"]:
        frame = frames[tf["item"]]
        for inst, ti in zip(frame.instances, tf["instances"]):
            pts = models[inst.obj_id].points
            frac = _in_dilated_mask_fraction(pts, inst.R_m2c, inst.t_m2c, frame.K, inst.mask_visib)
            assert frac >= 0.95, (tf["item"], inst.obj_id, frac)
            # The same points in the bbox-centred mesh frame (a different model frame, as BOP's
            # ycbv is) must fail the check when the offset is large: the test sees frame mix-ups.
            offset = np.asarray(ti["model_offset_vs_centred_mesh_m"])
            if np.linalg.norm(offset) > 0.015:
                wrong = _in_dilated_mask_fraction(pts - offset, inst.R_m2c, inst.t_m2c, frame.K, inst.mask_visib)
                assert wrong < 0.95
                offsets_rejected += 1
    assert offsets_rejected >= 3


def test_obj_ids_filter_and_no_masks():
    ds = YcbvDataset(ROOT, obj_ids=[14, 21], load_masks=False)
    frame = ds[0]
    assert [(i.obj_id, i.gt_id) for i in frame.instances] == [(14, 2), (21, 3)]
    assert all(i.mask_visib is None and i.box is None for i in frame.instances)
    assert sorted(ds.models()) == [14, 21]
    with pytest.raises(DatasetError, match="003_cracker_box"):
        YcbvDataset(ROOT, obj_ids=[2]).models()
    with pytest.raises(ValueError, match="obj_ids"):
        YcbvDataset(ROOT, obj_ids=[22])


def test_camera_fallback_by_video():
    np.testing.assert_array_equal(ycbv_camera_for_video(59), YCBV_CAMERAS["uw_k1"])
    np.testing.assert_array_equal(ycbv_camera_for_video(60), YCBV_CAMERAS["cmu_k2"])
    np.testing.assert_array_equal(ycbv_camera_for_video(SYN_SCENE_ID), YCBV_CAMERAS["uw_k1"])


def test_single_instance_meta_without_intrinsics_and_data_syn(tmp_path, truth):
    root = _copy(tmp_path)
    meta_path = root / "data" / "0048" / "000001-meta.mat"
    meta = scipy.io.loadmat(meta_path)
    # One instance saved as (3, 4), no intrinsic_matrix: K falls back to the video's camera.
    scipy.io.savemat(
        meta_path,
        {
            "poses": meta["poses"][:, :, 2],
            "cls_indexes": np.array([[14]], np.uint8),
            "factor_depth": meta["factor_depth"],
        },
    )
    syn = root / "data_syn"
    syn.mkdir()
    for kind in ("color.png", "depth.png", "label.png", "meta.mat"):
        shutil.copy(root / "data" / "0048" / f"000002-{kind}", syn / f"000007-{kind}")

    frame = YcbvDataset(root).load_frame("0048/000001")
    ti = truth["frames"][0]["instances"][2]
    assert [(i.obj_id, i.gt_id) for i in frame.instances] == [(14, 0)]
    np.testing.assert_allclose(frame.instances[0].R_m2c, np.reshape(ti["R_m2c"], (3, 3)), atol=1e-12)
    np.testing.assert_array_equal(frame.K, YCBV_CAMERAS["uw_k1"])

    ds_syn = YcbvDataset(root, split="data_syn")
    assert ds_syn.frame_ids() == ["syn/000007"]
    f_syn = ds_syn[0]
    assert (f_syn.scene_id, f_syn.im_id) == (SYN_SCENE_ID, 7)
    t2 = truth["frames"][1]["instances"]
    np.testing.assert_allclose([i.t_m2c for i in f_syn.instances], [ti["t_m2c_m"] for ti in t2], atol=1e-12)
    assert "data_syn" in YcbvDataset(root).available_splits()


def test_missing_meta_names_file_and_frame(tmp_path):
    root = _copy(tmp_path)
    ds = YcbvDataset(root)
    (root / "data" / "0048" / "000002-meta.mat").unlink()
    with pytest.raises(DatasetError, match=r"000002-meta\.mat.*0048/000002"):
        ds.load_frame("0048/000002")
    # A fresh reader rejects the image set that lists the frame.
    with pytest.raises(DatasetError, match=r"keyframe\.txt.*0048/000002"):
        YcbvDataset(root)


def test_meta_without_poses_names_the_key(tmp_path):
    root = _copy(tmp_path)
    meta_path = root / "data" / "0048" / "000003-meta.mat"
    meta = scipy.io.loadmat(meta_path)
    scipy.io.savemat(meta_path, {k: v for k, v in meta.items() if not k.startswith("__") and k != "poses"})
    ds = YcbvDataset(root)
    with pytest.raises(DatasetError, match=r"000003-meta\.mat.*'poses'"):
        ds.load_frame("0048/000003")
    assert len(ds.load_frame("0048/000001").instances) == 4


def _edit_meta(root: Path, frame: str, **changes) -> None:
    meta_path = root / "data" / "0048" / f"{frame}-meta.mat"
    meta = {k: v for k, v in scipy.io.loadmat(meta_path).items() if not k.startswith("__")}
    meta.update(changes)
    scipy.io.savemat(meta_path, meta)


def test_wrong_factor_depth_names_the_depth_file(tmp_path):
    root = _copy(tmp_path)
    _edit_meta(root, "000002", factor_depth=np.array([[10.0]]))  # 1000x too small a divisor: "millimetres"
    ds = YcbvDataset(root)
    with pytest.raises(
        DatasetError, match=r"000002-depth\.png \(frame 0048/000002\) looks like millimetres.*--depth-scale"
    ):
        ds.load_frame("0048/000002")
    assert ds.load_frame("0048/000001").depth_stats.n_valid > 0


def test_singular_intrinsic_matrix_names_the_meta_file(tmp_path):
    root = _copy(tmp_path)
    _edit_meta(root, "000003", intrinsic_matrix=np.array([[1.0, 1, 0], [1, 1, 0], [0, 0, 1]]))
    with pytest.raises(DatasetError, match=r"000003-meta\.mat.*'intrinsic_matrix' is singular"):
        YcbvDataset(root).load_frame("0048/000003")


def test_truncated_color_png_names_file_and_frame(tmp_path):
    root = _copy(tmp_path)
    color = root / "data" / "0048" / "000001-color.png"
    color.write_bytes(color.read_bytes()[:200])
    with pytest.raises(DatasetError, match=r"000001-color\.png.*0048/000001"):
        YcbvDataset(root)[0]


def test_unknown_split_lists_image_sets():
    with pytest.raises(DatasetError, match=r"'val'.*\['keyframe'\]"):
        YcbvDataset(ROOT, split="val")
    with pytest.raises(DatasetError, match="data_syn"):
        YcbvDataset(ROOT, split="data_syn")


def test_conflicting_classes_txt(tmp_path):
    root = _copy(tmp_path)
    lines = (root / "classes.txt").read_text().splitlines()
    lines[0], lines[1] = lines[1], lines[0]
    (root / "classes.txt").write_text("\n".join(lines) + "\n")
    with pytest.raises(DatasetError, match=r"classes\.txt line 1.*003_cracker_box.*002_master_chef_can"):
        YcbvDataset(root)
