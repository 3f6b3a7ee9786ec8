import json

import numpy as np
import pytest
from pycocotools.coco import COCO

from uni6d.data.base import DatasetInfo, PoseDataset
from uni6d.data.coco import encode_mask_rle, export_coco, image_file_name
from uni6d.data.image_io import read_rgb
from uni6d.structures import Instance, RGBDFrame

H, W = 32, 48


def rect(r0, r1, c0, c1):
    m = np.zeros((H, W), bool)
    m[r0:r1, c0:c1] = True
    return m


def ellipse(cx, cy, a, b):
    v, u = np.mgrid[:H, :W]
    return ((u - cx) / a) ** 2 + ((v - cy) / b) ** 2 <= 1.0


# ellipse(30, 20, 8, 5) spans columns 22..38 and rows 15..25
ELLIPSE = ellipse(30, 20, 8, 5)
ELLIPSE_FULL = ellipse(30, 20, 10, 7) | ELLIPSE


def inst(obj_id, mask, **kw):
    return Instance(obj_id=obj_id, R_m2c=np.eye(3), t_m2c=[0.0, 0.0, 0.5], mask_visib=mask, **kw)


class TinyDataset(PoseDataset):
    def __init__(self, frames, obj_ids=(1, 2, 5)):
        self.root, self.split = "/mem/tiny", "test"
        self.info = DatasetInfo(name="tiny", obj_ids=obj_ids, obj_names={1: "duck", 2: "mug"})
        self._frames = {f.frame_id: f for f in frames}

    def frame_ids(self):
        return list(self._frames)

    def load_frame(self, frame_id):
        return self._frames[frame_id]

    def _load_models(self):
        return {}


def frame(frame_id, instances, im_id):
    rgb = np.random.default_rng(im_id).integers(0, 256, (H, W, 3), dtype=np.uint8)
    return RGBDFrame(
        rgb=rgb,
        depth_m=np.ones((H, W), np.float32),
        K=np.eye(3),
        instances=instances,
        frame_id=frame_id,
        scene_id=1,
        im_id=im_id,
    )


def tiny_dataset():
    f0 = frame(
        "000001/000000",
        [
            inst(1, rect(4, 10, 5, 20), visib_fract=1.0, mask_full=rect(4, 10, 5, 20), gt_id=0),
            inst(2, ELLIPSE, visib_fract=0.5, mask_full=ELLIPSE_FULL, gt_id=1),
            inst(1, np.zeros((H, W), bool), visib_fract=0.0, mask_full=rect(0, 3, 0, 3), gt_id=2),
        ],
        im_id=0,
    )
    f1 = frame(
        "000001/000001",
        [
            inst(2, rect(20, 30, 0, 8), visib_fract=0.2, mask_full=rect(12, 30, 0, 8), gt_id=0),
        ],
        im_id=1,
    )
    f2 = frame("000001/000002", [], im_id=2)
    return TinyDataset([f0, f1, f2])


def test_export_loads_with_pycocotools_and_masks_round_trip(tmp_path):
    ds = tiny_dataset()
    out = tmp_path / "coco" / "train.json"
    summary = export_coco(ds, out, progress=False)
    assert summary == {
        "path": str(out),
        "n_images": 3,
        "n_annotations": 3,
        "n_categories": 3,
        "n_skipped_empty": 1,
        "n_skipped_low_visib": 0,
    }
    assert [p.name for p in out.parent.iterdir()] == ["train.json"]  # no temp file left

    coco = COCO(str(out))
    assert coco.loadCats(coco.getCatIds()) == [
        {"id": 1, "name": "duck", "supercategory": "tiny"},
        {"id": 2, "name": "mug", "supercategory": "tiny"},
        {"id": 5, "name": "obj_000005", "supercategory": "tiny"},
    ]
    assert coco.loadImgs([1, 2, 3]) == [
        {
            "id": i + 1,
            "file_name": f"000001/00000{i}",
            "width": 48,
            "height": 32,
            "scene_id": 1,
            "im_id": i,
            "frame_id": f"000001/00000{i}",
        }
        for i in range(3)
    ]
    anns = coco.loadAnns(coco.getAnnIds())
    assert [(a["id"], a["image_id"], a["category_id"], a["gt_id"]) for a in anns] == [
        (1, 1, 1, 0),
        (2, 1, 2, 1),
        (3, 2, 2, 0),
    ]
    masks = [rect(4, 10, 5, 20), ELLIPSE, rect(20, 30, 0, 8)]
    for ann, mask in zip(anns, masks):
        np.testing.assert_array_equal(coco.annToMask(ann), mask.astype(np.uint8))
        assert ann["iscrowd"] == 0
    # rows 4..9, columns 5..19: 6 * 15 pixels
    assert anns[0]["bbox"] == [5.0, 4.0, 15.0, 6.0] and anns[0]["area"] == 6 * 15
    # columns 22..38 (17 px), rows 15..25 (11 px)
    assert anns[1]["bbox"] == [22.0, 15.0, 17.0, 11.0] and anns[1]["area"] == int(ELLIPSE.sum())
    assert anns[1]["area"] < 17 * 11
    assert anns[2]["bbox"] == [0.0, 20.0, 8.0, 10.0] and anns[2]["area"] == 80
    assert [a["visib_fract"] for a in anns] == [1.0, 0.5, 0.2]
    assert coco.getAnnIds(imgIds=[3]) == []
    # COCO's own box of the RLE agrees with ours
    from pycocotools import mask as mask_utils

    for ann in anns:
        assert list(mask_utils.toBbox(coco.annToRLE(ann))) == ann["bbox"]
    raw = json.loads(out.read_text())
    assert isinstance(raw["annotations"][0]["segmentation"]["counts"], str)
    assert raw["annotations"][0]["segmentation"]["size"] == [32, 48]


def test_full_masks_and_visibility_filter(tmp_path):
    out = tmp_path / "full.json"
    summary = export_coco(tiny_dataset(), out, use_visible_masks=False, min_visib_fract=0.3, progress=False)
    # the empty visible mask has a non-empty full mask (kept with visib 0.0 < 0.3 -> low visib),
    # the visib 0.2 instance is left out too
    assert summary["n_annotations"] == 2 and summary["n_skipped_low_visib"] == 2 and summary["n_skipped_empty"] == 0
    coco = COCO(str(out))
    anns = coco.loadAnns(coco.getAnnIds())
    np.testing.assert_array_equal(coco.annToMask(anns[1]), ELLIPSE_FULL.astype(np.uint8))
    # full ellipse: columns 20..40 (21 px), rows 13..27 (15 px)
    assert anns[1]["bbox"] == [20.0, 13.0, 21.0, 15.0] and anns[1]["area"] == int(ELLIPSE_FULL.sum())

    summary = export_coco(tiny_dataset(), out, min_visib_fract=0.3, progress=False)
    assert summary["n_skipped_empty"] == 1 and summary["n_skipped_low_visib"] == 1  # empty is checked first
    assert [a["visib_fract"] for a in json.loads(out.read_text())["annotations"]] == [1.0, 0.5]


def test_box_comes_from_the_instance_and_visib_from_masks(tmp_path):
    f = frame(
        "000003/000007",
        [
            inst(1, rect(2, 6, 2, 6), box=[1.0, 2.0, 7.5, 6.0], visib_fract=1.0),  # reader box, e.g. from scene_gt_info
            inst(2, rect(10, 14, 10, 20), mask_full=rect(10, 14, 10, 30)),  # no visib_fract: 40 / 80
        ],
        im_id=7,
    )
    out = tmp_path / "a.json"
    export_coco(TinyDataset([f]), out, min_visib_fract=0.4, progress=False)
    anns = json.loads(out.read_text())["annotations"]
    assert anns[0]["bbox"] == [1.0, 2.0, 6.5, 4.0]
    assert anns[1]["visib_fract"] == pytest.approx(0.5)


def test_image_root_writes_pngs(tmp_path):
    ds = tiny_dataset()
    export_coco(ds, tmp_path / "a.json", image_root=tmp_path / "images", progress=False)
    images = json.loads((tmp_path / "a.json").read_text())["images"]
    assert [im["file_name"] for im in images] == ["000001/000000.png", "000001/000001.png", "000001/000002.png"]
    for im in images:
        np.testing.assert_array_equal(
            read_rgb(tmp_path / "images" / im["file_name"]), ds.load_frame(im["frame_id"]).rgb
        )
    assert image_file_name("real:000048/000001") == "real_000048/000001.png"
    assert image_file_name("../a b/./x") == "_/a_b/_/x.png"


def test_failed_export_keeps_the_previous_file(tmp_path, capsys):
    out = tmp_path / "a.json"
    export_coco(tiny_dataset(), out, progress=True)
    assert "COCO export" in capsys.readouterr().err
    before = out.read_text()
    bad = frame("000009/000000", [inst(9, rect(0, 4, 0, 4))], im_id=0)
    ds = tiny_dataset()
    ds._frames[bad.frame_id] = bad
    with pytest.raises(ValueError, match=r"frame 000009/000000, instance 0 \(obj_id 9\).*\[1, 2, 5\]"):
        export_coco(ds, out, progress=False)
    assert out.read_text() == before
    assert [p.name for p in tmp_path.iterdir()] == ["a.json"]


def test_encode_mask_rle_round_trip():
    from pycocotools import mask as mask_utils

    rle = encode_mask_rle(ELLIPSE)
    assert rle["size"] == [H, W] and isinstance(rle["counts"], str)
    np.testing.assert_array_equal(mask_utils.decode(rle).astype(bool), ELLIPSE)
    with pytest.raises(ValueError, match=r"mask must be an \(H, W\) array"):
        encode_mask_rle(np.zeros((2, 3, 4)))


@pytest.mark.parametrize(
    "kwargs, error, match",
    [
        ({"dataset": [1, 2]}, TypeError, "dataset must be a PoseDataset, got list"),
        ({"min_visib_fract": -0.1}, ValueError, r"min_visib_fract must lie in \[0, 1\], got -0.1"),
        ({"min_visib_fract": 1.5}, ValueError, "min_visib_fract must lie"),
        ({"min_visib_fract": float("nan")}, ValueError, "min_visib_fract must lie"),
        ({"min_visib_fract": "0.5"}, TypeError, "min_visib_fract must be a number"),
        ({"out_json": 3}, TypeError, "out_json must be a path"),
        ({"image_root": 3}, TypeError, "image_root must be a path or None"),
    ],
)
def test_bad_arguments(tmp_path, kwargs, error, match):
    args = {"dataset": tiny_dataset(), "out_json": tmp_path / "a.json", "progress": False}
    args.update(kwargs)
    with pytest.raises(error, match=match):
        export_coco(**args)
    assert not (tmp_path / "a.json").exists()


def test_missing_masks_and_unknown_visibility_name_the_frame(tmp_path):
    no_full = TinyDataset([frame("000002/000004", [inst(1, rect(0, 4, 0, 4), visib_fract=1.0)], im_id=4)])
    with pytest.raises(ValueError, match=r"frame 000002/000004.*no mask_full.*use_visible_masks=True"):
        export_coco(no_full, tmp_path / "a.json", use_visible_masks=False, progress=False)
    unknown = TinyDataset([frame("000002/000005", [inst(1, rect(0, 4, 0, 4))], im_id=5)])
    with pytest.raises(ValueError, match=r"frame 000002/000005.*no visib_fract"):
        export_coco(unknown, tmp_path / "a.json", min_visib_fract=0.1, progress=False)
    export_coco(unknown, tmp_path / "a.json", progress=False)  # no filter: unknown visibility is fine
    assert json.loads((tmp_path / "a.json").read_text())["annotations"][0]["visib_fract"] is None
