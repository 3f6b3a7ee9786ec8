"""Tests of uni6d.data.bop: the reader against shared/reference/bop_mini, error paths on broken
copies, writer round trips, and the BOP19 results CSV."""

from __future__ import annotations

import json
import os
import shutil
import stat
from pathlib import Path

import cv2
import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from uni6d.data.base import DatasetError
from uni6d.data.bop import (
    BopDataset,
    BopResult,
    BopTarget,
    bop_gt_info_entry,
    bop_image_path,
    bop_results_name,
    bop_scene_camera_entry,
    bop_scene_gt_entry,
    parse_bop_results_name,
    read_bop_results,
    read_bop_targets,
    write_bop_results,
    write_bop_targets,
    write_camera_json,
    write_models_info,
    write_scene_json,
)
from uni6d.data.image_io import write_depth_png, write_png
from uni6d.geometry import project_points, transform_points
from uni6d.models3d import ObjectModel
from uni6d.structures import box_from_mask

from conftest import REFERENCE, reference_path  # tests/conftest.py

BOP_MINI = REFERENCE / "bop_mini"
TRUTH = REFERENCE / "bop_mini_truth.json"
SCENE = BOP_MINI / "test" / "000001"


@pytest.fixture(scope="module")
def truth() -> dict:
    return json.loads(reference_path(TRUTH).read_text())


@pytest.fixture(scope="module")
def ds() -> BopDataset:
    return BopDataset(reference_path(BOP_MINI))


@pytest.fixture(scope="module")
def frames(ds) -> dict:
    return {f.frame_id: f for f in ds}


def _writable_copy(tmp_path: Path) -> Path:
    """A copy of bop_mini that can be broken (the reference files are read-only)."""
    root = tmp_path / "bop_mini"
    shutil.copytree(reference_path(BOP_MINI), root)
    for dirpath, _, filenames in os.walk(root):
        os.chmod(dirpath, stat.S_IRWXU)
        for name in filenames:
            os.chmod(Path(dirpath) / name, stat.S_IRUSR | stat.S_IWUSR)
    return root


# --------------------------------------------------------------------------------------------
# Reader on the reference data
# --------------------------------------------------------------------------------------------
def test_frame_ids_and_generic_info(ds, frames):
    assert ds.frame_ids() == [f"000001/{i:06d}" for i in range(1, 6)]
    assert len(ds) == 5 and ds[-1].frame_id == "000001/000005"
    f = frames["000001/000003"]
    assert (f.scene_id, f.im_id) == (1, 3) and f.rgb.shape == (480, 640, 3) and f.depth_m.dtype == np.float32
    # bop_mini is no preset: the info comes from models_info.json (can and brick list symmetries).
    assert ds.info.name == "bop_mini" and ds.info.obj_ids == (1, 2, 3, 4)
    assert ds.info.symmetric("bop") == (1, 4)
    assert ds.info.name_of(2) == "obj_000002"
    assert ds.models_dir == BOP_MINI / "models"  # no models_eval/ in bop_mini
    assert BopDataset(BOP_MINI, preset="ycbv").info.symmetric("posecnn") == (13, 16, 19, 20, 21)


def test_poses_K_and_visibility_equal_the_truth(frames, truth):
    assert len(truth["instances"]) == 25
    for rec in truth["instances"]:
        frame = frames[f"{rec['scene_id']:06d}/{rec['im_id']:06d}"]
        inst = {i.gt_id: i for i in frame.instances}[rec["gt_id"]]
        assert inst.obj_id == rec["obj_id"]
        np.testing.assert_allclose(inst.R_m2c, np.reshape(rec["R_m2c"], (3, 3)), rtol=0, atol=1e-12)
        np.testing.assert_allclose(inst.t_m2c, rec["t_m2c_m"], rtol=0, atol=1e-12)
        np.testing.assert_array_equal(frame.K, np.reshape(rec["K"], (3, 3)))
        assert inst.visib_fract == pytest.approx(rec["visib_fract"], abs=1e-12)


def test_masks_are_pixel_exact(frames):
    for frame in frames.values():
        assert [i.gt_id for i in frame.instances] == [0, 1, 2, 3, 4]
        for inst in frame.instances:
            for folder, mask in (("mask_visib", inst.mask_visib), ("mask", inst.mask_full)):
                path = SCENE / folder / f"{frame.im_id:06d}_{inst.gt_id:06d}.png"
                png = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
                assert mask.dtype == bool
                np.testing.assert_array_equal(mask, png > 0)


def test_box_comes_from_bbox_visib(frames):
    info = json.loads((SCENE / "scene_gt_info.json").read_text())
    for frame in frames.values():
        for inst in frame.instances:
            x, y, w, h = info[str(frame.im_id)][inst.gt_id]["bbox_visib"]
            # BOP's w is last - first column; our x_max is the last column + 1.
            np.testing.assert_array_equal(inst.box, [x, y, x + w + 1, y + h + 1])
            np.testing.assert_array_equal(inst.box, box_from_mask(inst.mask_visib))


def test_depth_is_png_times_depth_scale_in_metres(frames):
    for frame in frames.values():
        png = cv2.imread(str(SCENE / "depth" / f"{frame.im_id:06d}.png"), cv2.IMREAD_UNCHANGED)
        expected = png.astype(np.float64) * 0.1 / 1000.0  # depth_scale 0.1 mm per unit
        np.testing.assert_allclose(frame.depth_m, expected, rtol=1e-6, atol=0)
        valid = frame.depth_m[frame.depth_m > 0]
        assert valid.size > 0.5 * frame.depth_m.size
        assert 0.2 < valid.min() and valid.max() < 3.0
        assert np.array_equal(frame.depth_m == 0, png == 0)


def test_model_vertices_project_into_the_masks(ds, frames):
    models = ds.models()
    assert sorted(models) == [1, 2, 3, 4]
    kernel = np.ones((3, 3), np.uint8)
    checked = 0
    for frame in frames.values():
        for inst in frame.instances:
            pts = transform_points(np.asarray(models[inst.obj_id].vertices), inst.R_m2c, inst.t_m2c)
            uv = np.rint(project_points(pts, frame.K)).astype(int)
            inside = (pts[:, 2] > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < 640) & (uv[:, 1] >= 0) & (uv[:, 1] < 480)
            if inside.sum() < 20:
                continue
            mask = cv2.dilate(inst.mask_full.astype(np.uint8), kernel) > 0
            frac = mask[uv[inside, 1], uv[inside, 0]].mean()
            assert frac >= 0.95, (frame.frame_id, inst.gt_id, frac)
            checked += 1
    assert checked == 25


def test_visibility_filter_and_bop19_targets_drop_the_occluded_mug(ds):
    dropped = ("000001/000005", 2)  # MANIFEST: (im 5, gt 2, obj 3, visib_fract 0.057)

    def kept(d: BopDataset) -> set:
        return {(f.frame_id, i.gt_id) for f in d for i in f.instances}

    everything = kept(ds)
    assert len(everything) == 25 and dropped in everything
    by_visib = kept(BopDataset(BOP_MINI, min_visib_fract=0.1))
    assert by_visib == everything - {dropped}
    by_targets = BopDataset(BOP_MINI, targets="bop19")
    assert kept(by_targets) == everything - {dropped}
    assert by_targets.frame_ids() == ds.frame_ids()


def test_bop19_targets_equal_the_file(ds, truth):
    listed = json.loads((BOP_MINI / "test_targets_bop19.json").read_text())
    expected = [BopTarget(t["scene_id"], t["im_id"], t["obj_id"], t["inst_count"]) for t in listed]
    assert read_bop_targets(BOP_MINI / "test_targets_bop19.json") == expected
    assert ds.enumerate_targets(min_visib_fract=0.1) == expected
    assert [t._asdict() for t in expected] == [
        {k: t[k] for k in ("scene_id", "im_id", "obj_id", "inst_count")} for t in truth["test_targets_bop19"]
    ]
    # With no visibility threshold the mug of image 5 is a target too.
    assert BopTarget(1, 5, 3, 1) in ds.enumerate_targets(min_visib_fract=0.0)


def test_obj_ids_skip_empty_and_no_masks():
    bricks = BopDataset(reference_path(BOP_MINI), obj_ids=[4], load_masks=False)
    frame = bricks[0]
    assert [(i.gt_id, i.obj_id) for i in frame.instances] == [(3, 4), (4, 4)]
    assert all(i.mask_visib is None and i.mask_full is None for i in frame.instances)
    np.testing.assert_array_equal(frame.instances[0].box, [162, 272, 302, 448])  # bbox_visib [162, 272, 139, 175]
    assert sorted(bricks.models()) == [4]
    mugs = BopDataset(BOP_MINI, obj_ids=[3], min_visib_fract=0.1, skip_empty=True)
    assert mugs.frame_ids() == [f"000001/{i:06d}" for i in range(1, 5)]


# --------------------------------------------------------------------------------------------
# Error paths on broken copies
# --------------------------------------------------------------------------------------------
def test_missing_scene_gt_names_the_file(tmp_path):
    root = _writable_copy(tmp_path)
    (root / "test" / "000001" / "scene_gt.json").unlink()
    with pytest.raises(DatasetError, match=r"scene_gt\.json"):
        BopDataset(root)


def test_missing_scene_camera_names_the_file(tmp_path):
    root = _writable_copy(tmp_path)
    (root / "test" / "000001" / "scene_camera.json").unlink()
    with pytest.raises(DatasetError, match=r"scene_camera\.json"):
        BopDataset(root)


def test_truncated_rgb_names_file_and_frame(tmp_path):
    root = _writable_copy(tmp_path)
    path = root / "test" / "000001" / "rgb" / "000002.png"
    path.write_bytes(path.read_bytes()[:2000])
    d = BopDataset(root)
    d.load_frame("000001/000001")  # the others still read
    with pytest.raises(DatasetError) as err:
        d.load_frame("000001/000002")
    assert "rgb/000002.png" in str(err.value) and "000001/000002" in str(err.value)


def _scene_camera(root: Path, im_id: str, **changes) -> None:
    path = root / "test" / "000001" / "scene_camera.json"
    cams = json.loads(path.read_text())
    cams[im_id].update(changes)
    path.write_text(json.dumps(cams))


def test_saturated_depth_pixels_are_missing_not_an_error(tmp_path):
    root = _writable_copy(tmp_path)
    path = root / "test" / "000001" / "depth" / "000001.png"
    raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    far = np.zeros(raw.shape, bool)
    far[:2, :5] = True
    cv2.imwrite(str(path), np.where(far, np.uint16(65535), raw // 10).astype(np.uint16))
    _scene_camera(root, "1", depth_scale=1.0)  # whole mm: 65535 = 65.5 m, beyond any sensor
    frame = BopDataset(root).load_frame("000001/000001")
    assert (frame.depth_m[far] == 0).all() and frame.depth_stats.n_out_of_range == 10
    np.testing.assert_allclose(frame.depth_m[~far], (raw // 10)[~far] * 1e-3, rtol=1e-6)
    assert frame.depth_stats.n_valid == int(((raw // 10) > 0)[~far].sum())


@pytest.mark.parametrize(
    "depth_scale, why",
    [(1e-4, "too small"), (1000.0, "millimetres")],  # 1000x too small / 10000x too large
)
def test_wrong_depth_scale_names_file_frame_and_flag(tmp_path, depth_scale, why):
    root = _writable_copy(tmp_path)
    _scene_camera(root, "2", depth_scale=depth_scale)
    d = BopDataset(root)
    d.load_frame("000001/000001")  # the others still read
    with pytest.raises(DatasetError) as err:
        d.load_frame("000001/000002")
    msg = str(err.value)
    assert (
        "depth/000002.png" in msg
        and "000001/000002" in msg
        and "check --depth-scale / the dataset's depth_scale" in msg
    )
    assert ("implausibly small" if why == "too small" else "looks like millimetres") in msg
    assert err.value.path.endswith("depth/000002.png")


def test_depth_without_a_valid_pixel_is_an_error(tmp_path):
    root = _writable_copy(tmp_path)
    path = root / "test" / "000001" / "depth" / "000003.png"
    cv2.imwrite(str(path), np.zeros((480, 640), np.uint16))
    with pytest.raises(DatasetError, match=r"depth/000003\.png \(frame 000001/000003\) has no valid pixel"):
        BopDataset(root).load_frame("000001/000003")


def test_singular_cam_K_names_the_file(tmp_path):
    root = _writable_copy(tmp_path)
    _scene_camera(root, "1", cam_K=[1, 1, 0, 1, 1, 0, 0, 0, 1])
    with pytest.raises(DatasetError, match=r"scene_camera\.json \(frame 000001/000001\) cam_K is singular"):
        BopDataset(root).load_frame("000001/000001")


def test_mask_of_wrong_size_names_mask_and_frame(tmp_path):
    root = _writable_copy(tmp_path)
    path = root / "test" / "000001" / "mask_visib" / "000003_000001.png"
    cv2.imwrite(str(path), np.full((240, 320), 255, np.uint8))
    with pytest.raises(DatasetError) as err:
        BopDataset(root).load_frame("000001/000003")
    msg = str(err.value)
    assert "mask_visib/000003_000001.png" in msg and "000001/000003" in msg and "(240, 320)" in msg


def test_unknown_and_empty_split_list_the_available_ones(tmp_path):
    with pytest.raises(DatasetError, match=r"'val'.*\['test'\]"):
        BopDataset(reference_path(BOP_MINI), split="val")
    root = _writable_copy(tmp_path)
    (root / "train_pbr").mkdir()
    with pytest.raises(DatasetError, match=r"empty.*\['test'\]"):
        BopDataset(root, split="train_pbr")


def test_bad_rotation_names_file_frame_and_gt_id(tmp_path):
    root = _writable_copy(tmp_path)
    path = root / "test" / "000001" / "scene_gt.json"
    gt = json.loads(path.read_text())
    gt["4"][2]["cam_R_m2c"] = gt["4"][2]["cam_R_m2c"][:8]
    path.write_text(json.dumps(gt))
    d = BopDataset(root)
    with pytest.raises(DatasetError) as err:
        d.load_frame("000001/000004")
    msg = str(err.value)
    assert "scene_gt.json" in msg and "000001/000004" in msg and "gt_id 2" in msg and "9 finite numbers" in msg


def test_targets_outside_the_split_are_an_error(tmp_path):
    path = tmp_path / "targets.json"
    write_bop_targets(path, [BopTarget(1, 1, 1, 1), BopTarget(1, 9, 1, 1)])
    with pytest.raises(DatasetError, match=r"scene 1 image 9"):
        BopDataset(reference_path(BOP_MINI), targets=path)
    write_bop_targets(path, [BopTarget(1, 1, 4, 3)])  # image 1 annotates two bricks, not three
    with pytest.raises(DatasetError, match=r"3 instances of obj_id 4"):
        BopDataset(BOP_MINI, targets=path).load_frame("000001/000001")


# --------------------------------------------------------------------------------------------
# Writers: a tiny scene round trip
# --------------------------------------------------------------------------------------------
def _box_model(obj_id: int, extents_m, **symmetries) -> tuple[ObjectModel, trimesh.Trimesh]:
    mesh = trimesh.creation.box(extents=extents_m)
    model = ObjectModel.from_mesh(obj_id, f"obj_{obj_id:06d}", mesh.vertices, mesh.faces, n_points=50, **symmetries)
    return model, mesh


def test_written_scene_reads_back_equal(tmp_path):
    rng = np.random.default_rng(3)
    root = tmp_path / "tiny"
    h, w, depth_scale = 40, 56, 0.1
    K = np.array([[60.5, 0.0, 27.25], [0.0, 61.0, 19.5], [0.0, 0.0, 1.0]])

    brick, brick_mesh = _box_model(1, (0.05, 0.075, 0.04), symmetries_discrete=[np.diag([1.0, -1.0, -1.0, 1.0])])
    can, can_mesh = _box_model(
        7, (0.07, 0.07, 0.1), symmetries_continuous=[{"axis": [0, 0, 1], "offset": [0.0, 0.0, 0.01]}]
    )
    models_dir = root / "models"
    write_models_info(models_dir / "models_info.json", {1: brick, 7: can})
    for obj_id, mesh in ((1, brick_mesh), (7, can_mesh)):
        mm = trimesh.Trimesh(mesh.vertices * 1000.0, mesh.faces, process=False)
        mm.export(models_dir / f"obj_{obj_id:06d}.ply", encoding="ascii")
    write_camera_json(root / "camera.json", K, w, h, depth_scale)

    scene = root / "train_pbr" / "000003"
    cams, gts, infos, expected = {}, {}, {}, {}
    for im_id in (0, 4):
        R_w2c = Rotation.random(random_state=im_id).as_matrix()
        t_w2c = rng.uniform(-0.2, 0.2, 3)
        cams[im_id] = bop_scene_camera_entry(K, depth_scale, R_w2c, t_w2c)
        depth = np.round(rng.uniform(0.3, 1.5, (h, w)) / 1e-4) * 1e-4
        depth[:3] = 0.0
        write_png(bop_image_path(scene, "rgb", im_id), rng.integers(0, 256, (h, w, 3), dtype=np.uint8))
        write_depth_png(bop_image_path(scene, "depth", im_id), depth, depth_scale / 1000.0)
        gts[im_id], infos[im_id], expected[im_id] = [], [], []
        for gt_id, obj_id in enumerate((1, 7, 1)):
            R = Rotation.random(random_state=10 * im_id + gt_id).as_matrix()
            t = rng.uniform([-0.1, -0.1, 0.4], [0.1, 0.1, 1.2])
            full = np.zeros((h, w), bool)
            full[5 + gt_id : 20 + gt_id, 8 + 9 * gt_id : 30 + 6 * gt_id] = True
            visib = full.copy()
            visib[:, : 12 + 9 * gt_id] = False
            if gt_id == 2:
                visib[:] = False  # fully occluded: bbox_visib [-1, -1, -1, -1]
            write_png(bop_image_path(scene, "mask", im_id, gt_id), full)
            write_png(bop_image_path(scene, "mask_visib", im_id, gt_id), visib)
            gts[im_id].append(bop_scene_gt_entry(obj_id, R, t))
            infos[im_id].append(bop_gt_info_entry(visib, full, depth))
            expected[im_id].append((obj_id, R, t, full, visib, visib.sum() / full.sum()))
        expected[im_id + 100] = (R_w2c, t_w2c, depth)
    write_scene_json(scene, cams, gts, infos)
    assert infos[0][2]["bbox_visib"] == [-1, -1, -1, -1] and infos[0][2]["visib_fract"] == 0.0
    assert infos[0][0]["px_count_valid"] == int((expected[0][0][3] & (expected[100][2] > 0)).sum())

    d = BopDataset(root, split="train_pbr")
    assert d.frame_ids() == ["000003/000000", "000003/000004"]
    assert d.info.obj_ids == (1, 7) and d.info.symmetric("bop") == (1, 7)
    for im_id in (0, 4):
        frame = d.load_frame(f"000003/{im_id:06d}")
        assert (frame.scene_id, frame.im_id) == (3, im_id)
        np.testing.assert_array_equal(frame.K, K)
        R_w2c, t_w2c, depth = expected[im_id + 100]
        np.testing.assert_allclose(frame.depth_m, depth, rtol=1e-6, atol=1e-7)
        cam = d.camera(frame.frame_id)
        np.testing.assert_allclose(cam.R_w2c, R_w2c, rtol=0, atol=1e-15)
        np.testing.assert_allclose(cam.t_w2c, t_w2c, rtol=0, atol=1e-15)
        assert cam.depth_scale == depth_scale
        for inst, (obj_id, R, t, full, visib, frac) in zip(frame.instances, expected[im_id], strict=True):
            assert inst.obj_id == obj_id
            np.testing.assert_allclose(inst.R_m2c, R, rtol=0, atol=1e-15)
            np.testing.assert_allclose(inst.t_m2c, t, rtol=0, atol=1e-15)
            np.testing.assert_array_equal(inst.mask_full, full)
            np.testing.assert_array_equal(inst.mask_visib, visib)
            np.testing.assert_array_equal(inst.box, box_from_mask(visib))  # zeros when invisible
            assert inst.visib_fract == pytest.approx(frac, abs=1e-15)
    assert not d.load_frame("000003/000000").instances[2].box.any()

    models = d.models()
    assert models[1].diameter == pytest.approx(brick.diameter, abs=1e-12)
    np.testing.assert_allclose(models[7].symmetries_continuous[0]["offset"], [0.0, 0.0, 0.01], atol=1e-15)
    np.testing.assert_allclose(models[1].symmetries_discrete[0], np.diag([1.0, -1.0, -1.0, 1.0]), atol=0)
    np.testing.assert_allclose(models[7].vertices, can.vertices, atol=1e-9)

    write_bop_targets(root / "targets.json", d.enumerate_targets(min_visib_fract=0.1))
    assert read_bop_targets(root / "targets.json") == [
        BopTarget(3, 0, 1, 1),
        BopTarget(3, 0, 7, 1),
        BopTarget(3, 4, 1, 1),
        BopTarget(3, 4, 7, 1),
    ]
    chosen = BopDataset(root, split="train_pbr", targets=root / "targets.json")
    assert [i.gt_id for i in chosen[0].instances] == [0, 1]


def test_grey_jpeg_images_are_found(tmp_path):
    root = _writable_copy(tmp_path)
    scene = root / "test" / "000001"
    grey = cv2.cvtColor(cv2.imread(str(scene / "rgb" / "000001.png")), cv2.COLOR_BGR2GRAY)
    (scene / "gray").mkdir()
    cv2.imwrite(str(scene / "gray" / "000001.jpg"), grey, [cv2.IMWRITE_JPEG_QUALITY, 100])
    shutil.rmtree(scene / "rgb")
    frame = BopDataset(root).load_frame("000001/000001")
    assert frame.rgb.shape == (480, 640, 3)
    np.testing.assert_array_equal(frame.rgb[..., 0], frame.rgb[..., 2])
    assert np.abs(frame.rgb[..., 0].astype(int) - grey).mean() < 1.0


def test_models_info_round_trip(tmp_path, ds):
    original = json.loads((BOP_MINI / "models" / "models_info.json").read_text())
    write_models_info(tmp_path / "models_info.json", ds.models())
    written = json.loads((tmp_path / "models_info.json").read_text())
    assert sorted(written) == sorted(original)
    for key, entry in original.items():
        out = written[key]
        assert out["diameter"] == pytest.approx(entry["diameter"], abs=1e-9)
        for name in ("min_x", "min_y", "min_z", "size_x", "size_y", "size_z"):
            assert out[name] == pytest.approx(entry[name], abs=1e-3)  # from the PLY vertices (1e-4 mm)
        assert ("symmetries_discrete" in out) == ("symmetries_discrete" in entry)
        assert out.get("symmetries_discrete") == entry.get("symmetries_discrete")
        assert out.get("symmetries_continuous", []) == [
            {"axis": [float(v) for v in s["axis"]], "offset": [float(v) for v in s["offset"]]}
            for s in entry.get("symmetries_continuous", [])
        ]


# --------------------------------------------------------------------------------------------
# Results CSV
# --------------------------------------------------------------------------------------------
def _results(n: int) -> list[BopResult]:
    rng = np.random.default_rng(0)
    return [
        BopResult(
            1,
            1 + k // 2,
            1 + k,
            float(rng.random()),
            Rotation.random(random_state=k).as_matrix(),
            rng.uniform(-0.3, 0.9, 3),
            0.05 * (1 + k // 2),
        )
        for k in range(n)
    ]


def test_results_csv_round_trip(tmp_path):
    rows = _results(5)
    path = write_bop_results(tmp_path / "uni6dv2_ycbv-test.csv", rows)
    lines = path.read_text().splitlines()
    assert lines[0] == "scene_id,im_id,obj_id,score,R,t,time" and len(lines) == 6
    fields = lines[1].split(",")
    assert fields[:3] == ["1", "1", "1"] and len(fields[4].split()) == 9
    np.testing.assert_allclose([float(v) for v in fields[5].split()], rows[0].t_m2c * 1000.0, rtol=1e-15)
    back = read_bop_results(path)
    assert len(back) == 5
    for a, b in zip(rows, back, strict=True):
        for name in ("scene_id", "im_id", "obj_id", "score", "time_s"):
            assert getattr(a, name) == getattr(b, name)
        np.testing.assert_array_equal(a.R_m2c, b.R_m2c)
        np.testing.assert_allclose(a.t_m2c, b.t_m2c, rtol=0, atol=1e-15)


def test_results_file_name_rule(tmp_path):
    assert parse_bop_results_name("uni6dv2_ycbv-test.csv") == ("uni6dv2", "ycbv", "test")
    assert parse_bop_results_name("/x/m-1_tless-test-primesense.csv") == ("m-1", "tless", "test-primesense")
    assert bop_results_name("uni6dv2", "lmo") == "uni6dv2_lmo-test.csv"
    for bad in ("my_method_ycbv-test.csv", "uni6d_bop_mini-test.csv", "uni6d_ycbv.csv", "uni6d_ycbv-test.txt"):
        with pytest.raises(ValueError, match="METHOD_DATASET-SPLIT"):
            parse_bop_results_name(bad)
    with pytest.raises(ValueError, match="METHOD_DATASET-SPLIT"):
        write_bop_results(tmp_path / "my_method_ycbv-test.csv", _results(1))
    assert not (tmp_path / "my_method_ycbv-test.csv").exists()


def test_results_csv_errors(tmp_path):
    rows = _results(2)  # both in image 1
    clash = [rows[0], BopResult(**{**rows[1].__dict__, "time_s": 9.0})]
    with pytest.raises(ValueError, match="different times"):
        write_bop_results(tmp_path / "a_ycbv-test.csv", clash)
    bad_R = [BopResult(**{**rows[0].__dict__, "R_m2c": 2.0 * np.eye(3)})]
    with pytest.raises(ValueError, match="rotation"):
        write_bop_results(tmp_path / "a_ycbv-test.csv", bad_R)
    path = tmp_path / "a_ycbv-test.csv"
    path.write_text(
        "scene_id,im_id,obj_id,score,R,t,time\n"
        "1,1,1,0.5,1 0 0 0 1 0 0 0 1,0 0 500,-1\n"
        "1,2,1,0.5,1 0 0,0 0 1,-1\n"  # R has 3 numbers
    )
    with pytest.raises(ValueError, match="line 3"):
        read_bop_results(path)


def test_relative_root_finds_its_models(monkeypatch):
    root = reference_path("bop_mini")
    monkeypatch.chdir(root.parent)
    ds = BopDataset("bop_mini", split="test")
    assert ds.models_dir == Path("bop_mini") / "models"
    assert sorted(ds.models()) == [1, 2, 3, 4]
