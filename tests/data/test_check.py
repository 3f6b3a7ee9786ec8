"""uni6d data check / export-gt / format detection on the reference tiny datasets."""

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from uni6d.apps.cli import main
from uni6d.data.base import DatasetError
from uni6d.data.check import check_dataset
from uni6d.data.detect import detect_format, open_dataset

from conftest import reference_path  # tests/conftest.py

MINIS = {"bop": "bop_mini", "ycbv": "ycbv_orig_mini", "linemod": "linemod_mini"}


@pytest.mark.parametrize("fmt", sorted(MINIS))
def test_reference_datasets_are_detected_and_pass(fmt):
    root = reference_path(MINIS[fmt])
    assert detect_format(root)[0] == fmt
    report = check_dataset(root)
    assert report.ok, report.to_text()
    n_frames = {"bop": 5, "ycbv": 3, "linemod": 2}[fmt]
    n_inst = {"bop": 25, "ycbv": 12, "linemod": 2}[fmt]
    assert report.summary["frames_read"] == n_frames and report.summary["instances"] == n_inst


def test_bop_split_folder_is_accepted_as_path():
    root = reference_path("bop_mini")
    assert detect_format(root / "test") == ("bop", root, "test")
    assert open_dataset(root / "test").frame_ids()[0] == "000001/000001"
    with pytest.raises(ValueError, match="conflicts"):
        open_dataset(root / "test", split="train_pbr")


def test_unknown_folder_is_a_clear_error(tmp_path):
    with pytest.raises(DatasetError, match="not a dataset folder"):
        detect_format(tmp_path)
    report = check_dataset(tmp_path / "missing")
    assert not report.ok and report.errors[0].kind == "open"


def _broken_bop_copy(tmp_path: Path) -> Path:
    root = tmp_path / "bop_broken"
    shutil.copytree(reference_path("bop_mini"), root)
    scene = root / "test" / "000001"
    # frame 1: depth in the wrong unit (a depth_scale 10000x too large)
    cam = json.loads((scene / "scene_camera.json").read_text())
    cam["1"]["depth_scale"] = 1000.0
    (scene / "scene_camera.json").write_text(json.dumps(cam))
    # frame 2: a truncated colour PNG
    rgb = scene / "rgb" / "000002.png"
    rgb.write_bytes(rgb.read_bytes()[:2000])
    # frame 3: a mask of the wrong size
    import cv2

    cv2.imwrite(str(scene / "mask_visib" / "000003_000001.png"), np.zeros((240, 320), np.uint8))
    # frame 4: a pose that is not a rotation; frame 5: an object id without a model
    gt = json.loads((scene / "scene_gt.json").read_text())
    gt["4"][0]["cam_R_m2c"] = [2 * v for v in gt["4"][0]["cam_R_m2c"]]
    gt["5"][1]["obj_id"] = 9
    (scene / "scene_gt.json").write_text(json.dumps(gt))
    return root


def test_check_reports_every_planted_defect(tmp_path):
    root = _broken_bop_copy(tmp_path)
    report = check_dataset(root)
    assert not report.ok
    by_frame = {p.frame: p for p in report.errors}
    assert set(by_frame) == {f"000001/00000{i}" for i in range(1, 6)}, report.to_text()
    assert by_frame["000001/000001"].kind == "depth-unit" and "millimetres" in by_frame["000001/000001"].message
    assert (
        by_frame["000001/000002"].file.endswith("rgb/000002.png") and "truncated" in by_frame["000001/000002"].message
    )
    assert "000003_000001.png" in by_frame["000001/000003"].message and "size" in by_frame["000001/000003"].message
    assert "not a rotation" in by_frame["000001/000004"].message and "gt_id 0" in by_frame["000001/000004"].message
    assert by_frame["000001/000005"].kind == "model" and "obj_id 9" in by_frame["000001/000005"].message
    assert by_frame["000001/000005"].file.endswith("scene_gt.json")
    # the reader refuses the millimetre depth (the one unit rule), naming the file and the fix
    assert by_frame["000001/000001"].file.endswith("depth/000001.png")
    assert "depth_scale" in by_frame["000001/000001"].message
    assert report.summary["frames_read"] == 1  # frame 5 loads; 1, 2, 3, 4 cannot


def test_check_depth_rule_no_valid_pixel_and_saturated_pixels(tmp_path):
    import cv2

    root = tmp_path / "bop_depth"
    shutil.copytree(reference_path("bop_mini"), root)
    depth_dir = root / "test" / "000001" / "depth"
    cv2.imwrite(str(depth_dir / "000002.png"), np.zeros((480, 640), np.uint16))  # the sensor gave nothing
    raw = cv2.imread(str(depth_dir / "000003.png"), cv2.IMREAD_UNCHANGED)
    raw[:3, :4] = 65535  # 6.5 m at 0.1 mm per unit: within range, kept
    cv2.imwrite(str(depth_dir / "000003.png"), raw)
    cam_path = root / "test" / "000001" / "scene_camera.json"
    cam = json.loads(cam_path.read_text())
    raw = cv2.imread(str(depth_dir / "000004.png"), cv2.IMREAD_UNCHANGED) // 10
    raw[:2, :5] = 65535  # 65.5 m at 1 mm per unit: beyond the sensor range, set to missing
    cv2.imwrite(str(depth_dir / "000004.png"), raw)
    cam["4"]["depth_scale"] = 1.0
    cam_path.write_text(json.dumps(cam))
    report = check_dataset(root)
    assert [(p.kind, p.frame) for p in report.errors] == [("depth", "000001/000002")], report.to_text()
    assert report.errors[0].file.endswith("depth/000002.png") and "no valid pixel" in report.errors[0].message
    assert report.summary["frames_read"] == 4 and report.summary["depth_out_of_range_px"] == 10
    assert "beyond the sensor range (set to missing): 10" in report.to_text()


def test_check_empty_split(tmp_path):
    root = tmp_path / "bop_empty"
    shutil.copytree(reference_path("bop_mini") / "models", root / "models")
    (root / "test" / "000001").mkdir(parents=True)
    (root / "test" / "000001" / "scene_camera.json").write_text("{}")
    (root / "test" / "000001" / "scene_gt.json").write_text("{}")
    report = check_dataset(root)
    assert not report.ok and {p.kind for p in report.errors} & {"empty-split", "open"}


def test_cli_check_exit_codes(tmp_path, capsys):
    assert main(["data", "check", str(reference_path("linemod_mini"))]) == 0
    assert "OK" in capsys.readouterr().out
    assert main(["data", "check", str(_broken_bop_copy(tmp_path))]) == 1
    out = capsys.readouterr().out
    assert "FAILED with 5 error(s)" in out and "Traceback" not in out


@pytest.mark.parametrize("fmt", sorted(MINIS))
def test_export_gt_matches_the_truth_files(fmt, tmp_path, capsys):
    root = reference_path(MINIS[fmt])
    out = tmp_path / "gt.json"
    assert main(["data", "export-gt", str(root), "--out", str(out)]) == 0
    assert "wrote" in capsys.readouterr().out
    record = json.loads(out.read_text())
    assert record["format"] == fmt and record["units"] == "m"
    dataset = open_dataset(root)
    assert [f["frame_id"] for f in record["frames"]] == dataset.frame_ids()
    for f in record["frames"]:
        frame = dataset.load_frame(f["frame_id"])
        np.testing.assert_array_equal(f["K"], frame.K)
        assert [i["obj_id"] for i in f["instances"]] == [i.obj_id for i in frame.instances]
        for exported, inst in zip(f["instances"], frame.instances):
            np.testing.assert_array_equal(exported["R_m2c"], inst.R_m2c)
            np.testing.assert_array_equal(exported["t_m2c"], inst.t_m2c)
            assert 0.2 < exported["t_m2c"][2] < 3.0  # metres, not millimetres


def test_cli_export_coco_reads_back_with_pycocotools(tmp_path, capsys):
    from pycocotools.coco import COCO

    root = reference_path("bop_mini")
    out = tmp_path / "coco.json"
    assert main(["data", "export-coco", str(root), "--out", str(out), "--min-visib-fract", "0.1"]) == 0
    assert "24 annotations" in capsys.readouterr().out  # the 0.057-visible instance is skipped
    coco = COCO(str(out))
    dataset = open_dataset(root)
    frame = dataset.load_frame("000001/000001")
    image_id = next(i["id"] for i in coco.dataset["images"] if i["frame_id"] == "000001/000001")
    anns = coco.loadAnns(coco.getAnnIds(imgIds=[image_id]))
    assert sorted(a["category_id"] for a in anns) == sorted(i.obj_id for i in frame.instances)
    for ann in anns:
        inst = next(i for i in frame.instances if i.gt_id == ann["gt_id"])
        np.testing.assert_array_equal(coco.annToMask(ann).astype(bool), inst.mask_visib)
