"""The synthetic generator: BOP output that our reader and checker accept, masks that agree with
the poses, visibility counts, reproducibility, resume, the sensor domain, presets and the CLI."""

from __future__ import annotations

import dataclasses
import filecmp
import json
import math
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from uni6d.data.bop import BopDataset, read_bop_targets
from uni6d.data.check import check_dataset
from uni6d.geometry import project_points, transform_points
from uni6d.render import Light, PybulletRenderer
from uni6d.synth.generate import (
    CONFIG_FILE,
    SYNTH_PRESETS,
    SplitConfig,
    SynthConfig,
    generate_dataset,
    synth_preset,
)
from uni6d.synth.noise import SensorNoiseConfig
from uni6d.synth.objects import default_object_set
from uni6d.synth.scene import (
    CameraConfig,
    PlacedMesh,
    SceneAssets,
    SceneConfig,
    SceneLayout,
    ViewConfig,
    camera_matrix,
    look_at,
    render_view,
)

NEAR = ViewConfig(distance_m=(0.4, 0.6))
SCENE = SceneConfig(support_cells=12, support_variants=2, distractor_variants=5, n_objects=(4, 6))


def small_config(**split_overrides) -> SynthConfig:
    """Two clean scenes of two views and one sensor scene of two views, 160x120."""
    splits = (
        SplitConfig("train_pbr", "clean", n_scenes=2, views_per_scene=2, first_scene_id=0, view=NEAR),
        SplitConfig("test", "sensor", n_scenes=1, views_per_scene=2, first_scene_id=10, view=NEAR, targets=True),
    )
    splits = tuple(dataclasses.replace(s, **split_overrides.get(s.name, {})) for s in splits)
    return SynthConfig(
        seed=7, camera=CameraConfig(width=160, height=120, fx=140.0, fy=140.0), scene=SCENE, splits=splits
    )


@pytest.fixture(scope="module")
def objects():
    return default_object_set()


@pytest.fixture(scope="module")
def dataset(tmp_path_factory, objects):
    root = tmp_path_factory.mktemp("synth") / "ds"
    summary = generate_dataset(root, small_config(), objects=objects, workers=1, progress=False)
    return root, summary


def tree_differences(a: Path, b: Path) -> list[str]:
    """Relative paths that differ (content or presence) between two folders."""
    files_a = {p.relative_to(a) for p in a.rglob("*") if p.is_file()}
    files_b = {p.relative_to(b) for p in b.rglob("*") if p.is_file()}
    diff = sorted(str(p) for p in files_a ^ files_b)
    diff += sorted(str(p) for p in files_a & files_b if not filecmp.cmp(a / p, b / p, shallow=False))
    return diff


# --------------------------------------------------------------------------------------
# the written dataset
# --------------------------------------------------------------------------------------
def test_dataset_reads_and_checks(dataset):
    root, summary = dataset
    assert summary.complete
    counts = {s.name: (s.scenes, s.frames, s.instances) for s in summary.splits}
    assert counts["train_pbr"][:2] == (2, 4) and counts["test"][:2] == (1, 2)
    for split in ("train_pbr", "test"):
        report = check_dataset(root, split=split)
        assert report.ok, report.to_text()
        ds = BopDataset(root, split=split)
        assert len(ds.frame_ids()) == counts[split][1]
        n_inst = sum(len(ds.load_frame(f).instances) for f in ds.frame_ids())
        assert n_inst == counts[split][2] >= 4 * counts[split][1]  # every frame shows several objects
    assert sorted(p.name for p in (root / "train_pbr").iterdir()) == ["000000", "000001"]
    assert sorted(p.name for p in (root / "test").iterdir()) == ["000010"]
    camera = json.loads((root / "camera.json").read_text())
    assert (camera["width"], camera["height"], camera["depth_scale"]) == (160, 120, 0.1)
    assert camera["cx"] == 79.5 and camera["cy"] == 59.5
    assert sorted(p.name for p in (root / "models").glob("obj_*.ply")) == [f"obj_{i:06d}.ply" for i in range(1, 8)]
    saved = json.loads((root / CONFIG_FILE).read_text())
    assert saved["config"]["seed"] == 7 and [s["name"] for s in saved["config"]["splits"]] == ["train_pbr", "test"]


def test_targets_list_the_visible_instances(dataset):
    root, _ = dataset
    targets = read_bop_targets(root / "test_targets_bop19.json")
    info = json.loads((root / "test" / "000010" / "scene_gt_info.json").read_text())
    gt = json.loads((root / "test" / "000010" / "scene_gt.json").read_text())
    expected = {}
    for im in gt:
        for g, i in zip(gt[im], info[im]):
            if i["visib_fract"] >= 0.1:
                key = (10, int(im), g["obj_id"])
                expected[key] = expected.get(key, 0) + 1
    assert {(t.scene_id, t.im_id, t.obj_id): t.inst_count for t in targets} == expected
    assert len(BopDataset(root, split="test", targets="bop19").frame_ids()) == 2
    assert not (root / "train_pbr_targets_bop19.json").exists()


def test_projected_model_points_fall_inside_the_masks(dataset):
    root, _ = dataset
    kernel = np.ones((3, 3), np.uint8)
    for split in ("train_pbr", "test"):
        ds = BopDataset(root, split=split, models_dir="models")
        models = ds.models()
        for fid in ds.frame_ids():
            frame = ds.load_frame(fid)
            h, w = frame.depth_m.shape
            clean_depth = None
            if split == "train_pbr":
                clean_depth = frame.depth_m
            for inst in frame.instances:
                points = transform_points(models[inst.obj_id].vertices, inst.R_m2c, inst.t_m2c)
                uv = np.rint(project_points(points, frame.K)).astype(int)
                inside = (uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0) & (uv[:, 1] < h)
                assert inside.sum() >= 10, (fid, inst.obj_id)
                u, v = uv[inside, 0], uv[inside, 1]
                full = cv2.dilate(inst.mask_full.astype(np.uint8), kernel) > 0
                assert full[v, u].mean() >= 0.95, (fid, inst.obj_id, full[v, u].mean())
                if clean_depth is not None:
                    # visible vertices: the rendered depth at their pixel is their own depth
                    seen = np.abs(clean_depth[v, u] - points[inside, 2]) < 0.003
                    if seen.sum() >= 5:
                        visib = cv2.dilate(inst.mask_visib.astype(np.uint8), kernel) > 0
                        assert visib[v[seen], u[seen]].mean() >= 0.95, (fid, inst.obj_id)


def test_gt_info_agrees_with_the_masks(dataset):
    root, _ = dataset
    for split in ("train_pbr", "test"):
        ds = BopDataset(root, split=split)
        for fid in ds.frame_ids():
            scene, im = fid.split("/")
            info = json.loads((root / split / scene / "scene_gt_info.json").read_text())[str(int(im))]
            frame = ds.load_frame(fid)
            assert len(info) == len(frame.instances) > 0
            for inst, entry in zip(frame.instances, info):
                visib, full = inst.mask_visib, inst.mask_full
                assert entry["px_count_visib"] == int(visib.sum()) > 0  # hidden objects are dropped
                assert not (visib & ~full).any()
                assert entry["px_count_all"] >= int(full.sum())
                assert entry["visib_fract"] == pytest.approx(entry["px_count_visib"] / entry["px_count_all"])
                assert entry["px_count_valid"] == int((full & (frame.depth_m > 0)).sum())
                rows, cols = np.flatnonzero(visib.any(1)), np.flatnonzero(visib.any(0))
                assert entry["bbox_visib"] == [cols[0], rows[0], cols[-1] - cols[0], rows[-1] - rows[0]]
                x, y, bw, bh = entry["bbox_obj"]
                rows, cols = np.flatnonzero(full.any(1)), np.flatnonzero(full.any(0))
                assert x <= cols[0] and y <= rows[0] and x + bw >= cols[-1] and y + bh >= rows[-1]
                if entry["px_count_all"] == int(full.sum()):  # wholly inside: the same box
                    assert [x, y, bw, bh] == [cols[0], rows[0], cols[-1] - cols[0], rows[-1] - rows[0]]


def world_poses(scene_dir: Path) -> dict[int, list[np.ndarray]]:
    """{obj_id: [4x4 model -> world pose from each view]} of a scene (obj_ids are distinct)."""
    cams = json.loads((scene_dir / "scene_camera.json").read_text())
    gts = json.loads((scene_dir / "scene_gt.json").read_text())
    world: dict[int, list[np.ndarray]] = {}
    for im, entries in gts.items():
        R_w2c = np.array(cams[im]["cam_R_w2c"]).reshape(3, 3)
        t_w2c = np.array(cams[im]["cam_t_w2c"]) / 1000.0
        for g in entries:
            R = np.array(g["cam_R_m2c"]).reshape(3, 3)
            t = np.array(g["cam_t_m2c"]) / 1000.0
            T = np.eye(4)
            T[:3, :3], T[:3, 3] = R_w2c.T @ R, R_w2c.T @ (t - t_w2c)
            world.setdefault(g["obj_id"], []).append(T)
    return world


def assert_resting_on_the_support(scene_dir: Path, vertices: dict[int, np.ndarray]) -> None:
    lowest = []
    for obj_id, poses in world_poses(scene_dir).items():
        for T in poses[1:]:
            np.testing.assert_allclose(T, poses[0], atol=1e-5)  # static across views
        lowest.append((vertices[obj_id] @ poses[0][:3, :3].T + poses[0][:3, 3])[:, 2].min())
    # nothing sinks into the support, and the pile stands on it
    assert min(lowest) > -0.002 and min(abs(z) for z in lowest) < 0.002, lowest


def test_views_of_a_scene_share_one_settled_arrangement(dataset, objects):
    root, _ = dataset
    vertices = {o.obj_id: np.asarray(o.model.vertices) for o in objects}
    for scene_dir in sorted((root / "train_pbr").iterdir()):
        assert_resting_on_the_support(scene_dir, vertices)


def test_sensor_domain_noises_depth_but_keeps_the_clean_annotations(dataset, objects, tmp_path):
    root, _ = dataset
    clean_cfg = small_config(test={"domain": "clean"})
    clean_cfg = dataclasses.replace(clean_cfg, splits=(clean_cfg.split("test"),))
    clean_root = tmp_path / "clean"
    generate_dataset(clean_root, clean_cfg, objects=objects, progress=False)
    noisy, clean = root / "test" / "000010", clean_root / "test" / "000010"
    assert (noisy / "scene_gt.json").read_text() == (clean / "scene_gt.json").read_text()
    info_n = json.loads((noisy / "scene_gt_info.json").read_text())
    info_c = json.loads((clean / "scene_gt_info.json").read_text())
    for im in info_n:
        for a, b in zip(info_n[im], info_c[im]):
            assert {k: v for k, v in a.items() if k != "px_count_valid"} == {
                k: v for k, v in b.items() if k != "px_count_valid"
            }
            assert a["px_count_valid"] < b["px_count_valid"]  # dropouts inside the silhouettes
    assert tree_differences(noisy / "mask_visib", clean / "mask_visib") == []
    assert tree_differences(noisy / "mask", clean / "mask") == []
    for im in range(2):
        read = lambda folder, sub: cv2.imread(str(folder / sub / f"{im:06d}.png"), cv2.IMREAD_UNCHANGED)
        d_noisy = read(noisy, "depth").astype(np.float64) * 1e-4
        d_clean = read(clean, "depth").astype(np.float64) * 1e-4
        both = (d_noisy > 0) & (d_clean > 0)
        error = (d_noisy - d_clean)[both]
        # robust sigma (edges jump by cm under lateral noise): Nguyen's ~1.3-1.6 mm at 0.4-0.6 m
        sigma = 1.4826 * np.median(np.abs(error - np.median(error)))
        assert 0.0008 < sigma < 0.003 and error.std() > sigma
        assert abs(np.median(error)) < 0.0005
        assert ((d_clean > 0) & (d_noisy == 0)).mean() > 0.001  # dropouts and holes
        assert not np.array_equal(read(noisy, "rgb"), read(clean, "rgb"))


# --------------------------------------------------------------------------------------
# reproducibility and resume
# --------------------------------------------------------------------------------------
def test_two_runs_give_identical_files_also_with_two_workers(dataset, objects, tmp_path):
    root, _ = dataset
    summary = generate_dataset(tmp_path / "again", small_config(), objects=objects, workers=2, progress=False)
    assert summary.workers == 2 and summary.complete
    assert tree_differences(root, tmp_path / "again") == []


def test_an_interrupted_run_resumes_to_the_same_dataset(dataset, objects, tmp_path):
    root, _ = dataset
    out = tmp_path / "resumed"
    first = generate_dataset(out, small_config(), objects=objects, max_new_scenes=1, progress=False)
    assert not first.complete and [s.scenes for s in first.splits] == [1, 0]
    # a scene killed half-way leaves a temporary folder with partial files
    stale = out / "train_pbr" / ".tmp-000001"
    (stale / "rgb").mkdir(parents=True)
    (stale / "rgb" / "000000.png").write_bytes(b"\x89PNG truncated")
    assert not check_dataset(out, split="test").ok  # the test split is still empty
    second = generate_dataset(out, small_config(), objects=objects, progress=False)
    assert second.complete and [s.scenes_generated for s in second.splits] == [1, 1]
    assert not stale.exists()
    assert tree_differences(root, out) == []
    third = generate_dataset(out, small_config(), objects=objects, progress=False)
    assert third.frames_generated == 0 and tree_differences(root, out) == []


def test_a_folder_of_another_dataset_is_refused(dataset, objects, tmp_path):
    root, _ = dataset
    with pytest.raises(ValueError, match="different config"):
        generate_dataset(root, dataclasses.replace(small_config(), seed=8), objects=objects, progress=False)
    with pytest.raises(ValueError, match="different objects"):
        generate_dataset(root, small_config(), objects=objects[:3], progress=False)
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "notes.txt").write_text("mine")
    with pytest.raises(ValueError, match="not empty"):
        generate_dataset(tmp_path / "other", small_config(), objects=objects, progress=False)


def test_a_dataset_written_before_the_new_noise_fields_resumes(dataset, objects, tmp_path):
    # synth_config.json of an older version lacks the noise fields added since (each off by
    # default): the same config with them at their defaults resumes; another value is refused
    root, _ = dataset
    out = tmp_path / "older"
    shutil.copytree(root, out)
    record = json.loads((out / "synth_config.json").read_text())
    for section, names in (
        ("depth_noise", ("flying_pixel_prob", "projector_offset_m", "dark_dropout_prob", "multipath_gain")),
        ("photometric_noise", ("exposure_ev", "vignetting")),
        ("light", ("temperature_shift",)),
    ):
        for name in names:
            del record["config"][section][name]
    del record["config"]["hard"]  # the hard domain came later too
    (out / "synth_config.json").write_text(json.dumps(record))
    again = generate_dataset(out, small_config(), objects=objects, progress=False)
    assert again.frames_generated == 0 and again.complete
    (out / "synth_config.json").write_text(json.dumps(record))
    harsher = dataclasses.replace(small_config(), depth_noise=SensorNoiseConfig(flying_pixel_prob=0.1))
    with pytest.raises(ValueError, match="different config"):
        generate_dataset(out, harsher, objects=objects, progress=False)


# --------------------------------------------------------------------------------------
# scene pieces
# --------------------------------------------------------------------------------------
def test_look_at_puts_the_target_at_the_principal_point_with_up_up():
    R, t = look_at([1.0, 0.0, 0.0], [0.0, 0.0, 0.0])
    np.testing.assert_allclose(R, [[0, 1, 0], [0, 0, -1], [-1, 0, 0]], atol=1e-12)
    np.testing.assert_allclose(t, [0, 0, 1], atol=1e-12)
    K = camera_matrix(CameraConfig(width=160, height=120, fx=100.0, fy=100.0))
    above = R @ np.array([0.0, 0.0, 0.1]) + t  # 10 cm above the target, 1 m away
    np.testing.assert_allclose(project_points(above[None], K)[0], [79.5, 59.5 - 100 * 0.1], atol=1e-9)
    R_roll, _ = look_at([1.0, 0.0, 0.0], [0.0, 0.0, 0.0], roll_rad=math.pi / 2)
    np.testing.assert_allclose(R_roll[2], R[2], atol=1e-12)  # roll keeps the optical axis
    with pytest.raises(ValueError, match="differ"):
        look_at([0, 0, 1], [0, 0, 1])


def test_fully_hidden_objects_are_dropped_from_the_frame(objects):
    assets = SceneAssets(objects[:2], SCENE, seed=0)
    K = camera_matrix(CameraConfig(width=160, height=120, fx=140.0, fy=140.0))
    R_w2c, t_w2c = look_at([0.0, -0.4, 0.15], [0.0, 0.0, 0.05])  # low: the horizon is in view
    eye = np.eye(3)
    layout = SceneLayout(
        objects=(
            PlacedMesh(1, eye, np.array([0.0, 0.0, 0.05])),  # the can, standing on the support
            PlacedMesh(2, eye, np.array([0.0, 0.0, -0.2])),  # the duck, under the support: hidden
            PlacedMesh(1, eye, np.array([3.0, 0.0, 0.05])),  # far outside the view
            PlacedMesh(1, eye, np.array([0.22, 0.0, 0.05])),  # across the image's right edge
        ),
        distractors=(),
        support=PlacedMesh(assets.supports[0].mesh_id, eye, np.zeros(3)),
        centre_m=np.zeros(3),
        steps=0,
        settled=True,
    )
    with PybulletRenderer() as renderer:
        assets.register(renderer)
        view = render_view(renderer, layout, K, 160, 120, R_w2c, t_w2c, Light(), np.random.default_rng(0))
        assert [i.obj_id for i in view.instances] == [1, 1] and view.n_hidden == 2
        inst, cut = view.instances
        assert inst.mask_visib.sum() == inst.mask_full.sum() == inst.px_count_all > 100
        # the truncated can counts its whole silhouette (3W x 3H canvas); its box leaves the image
        assert 1.3 * cut.mask_full.sum() < cut.px_count_all < 3 * cut.mask_full.sum()
        x, y, w, h = cut.bbox_obj
        assert x < 159 < x + w and cut.mask_full[:, -1].any()
        assert cut.px_count_all == pytest.approx(inst.px_count_all, rel=0.15)  # the same can, alike distance
        # above the support's far edge nothing is hit: no depth, a background colour
        sky = view.depth_m == 0
        assert 0.05 < sky.mean() < 0.7 and (view.rgb[sky] > 0).all(axis=1).mean() > 0.9


# --------------------------------------------------------------------------------------
# configs, presets, CLI
# --------------------------------------------------------------------------------------
def test_presets_and_config_errors():
    assert SYNTH_PRESETS == ("tiny", "demo", "lite", "lite_hard")
    for name in ("tiny", "lite"):
        config = synth_preset(name)
        assert [s.name for s in config.splits] == ["train_pbr", "train_real", "test", "test_far"]
        assert [s.domain for s in config.splits] == ["clean", "sensor", "sensor", "sensor"]
        near, far = config.split("test").view.distance_m, config.split("test_far").view.distance_m
        assert far[0] > near[1] == config.split("train_pbr").view.distance_m[1]
    lite = synth_preset("lite")
    assert sum(s.n_frames for s in lite.splits) >= 1000 and lite.split("test").targets
    # demo = the first scenes of lite: same seed, same scene ids and views, so the same frames
    demo = synth_preset("demo")
    assert demo.seed == lite.seed and [s.name for s in demo.splits] == ["train_pbr", "train_real", "test"]
    assert [s.n_frames for s in demo.splits] == [400, 200, 100]
    for split in demo.splits:
        assert dataclasses.replace(split, n_scenes=lite.split(split.name).n_scenes) == lite.split(split.name)
        assert split.scene_ids[0] == lite.split(split.name).scene_ids[0]
    assert synth_preset("tiny", seed=5).seed == 5 and synth_preset("tiny").seed != 5
    with pytest.raises(ValueError, match="preset"):
        synth_preset("huge")
    with pytest.raises(ValueError, match="overlap"):
        SynthConfig(
            splits=(
                SplitConfig("a", "clean", 3, 1, first_scene_id=0),
                SplitConfig("b", "clean", 3, 1, first_scene_id=2),
            )
        )
    with pytest.raises(ValueError, match="domain"):
        SplitConfig("a", "real", 1, 1)
    with pytest.raises(ValueError, match="name"):
        SplitConfig("Train/x", "clean", 1, 1)
    with pytest.raises(ValueError, match="distance_m"):
        ViewConfig(distance_m=(0.9, 0.5))
    with pytest.raises(ValueError, match="n_objects"):
        SceneConfig(n_objects=(0, 3))
    with pytest.raises(ValueError, match="workers"):
        generate_dataset("unused", small_config(), workers=0)


def test_cli_synth_tiny_then_data_check(tmp_path, capsys):
    from uni6d.apps.cli import main

    out = tmp_path / "tiny"
    assert main(["synth", "--preset", "tiny", "--out", str(out), "--seed", "3"]) == 0
    printed = capsys.readouterr().out
    assert "frames/s" in printed and "test_far" in printed
    assert json.loads((out / CONFIG_FILE).read_text())["config"]["seed"] == 3
    tiny = synth_preset("tiny")
    ds = BopDataset(out, split="train_pbr")
    assert len(ds.frame_ids()) == tiny.split("train_pbr").n_frames
    # the reader names the objects from synth_config.json (tables then read "duck", not obj_000002)
    assert [ds.info.name_of(i) for i in (1, 2, 3)] == ["can", "duck", "mug"]
    assert main(["data", "check", str(out), "--split", "test_far"]) == 0
    assert main(["synth", "--out", str(tmp_path / "x"), "--models", str(tmp_path)]) == 2
    assert "--unit" in capsys.readouterr().err


def test_cli_synth_with_a_folder_of_meshes_in_mm(tmp_path):
    import trimesh

    from uni6d.apps.cli import main

    meshes = tmp_path / "meshes"
    meshes.mkdir()
    box = trimesh.creation.box(extents=(40.0, 60.0, 80.0))
    box.apply_translation((100.0, 0.0, 0.0))  # the model frame's origin is outside the mesh
    box.export(meshes / "block.ply")
    trimesh.creation.icosphere(subdivisions=2, radius=30.0).export(meshes / "ball.ply")
    out = tmp_path / "out"
    assert main(["synth", "--preset", "tiny", "--out", str(out), "--models", str(meshes), "--unit", "mm"]) == 0
    info = json.loads((out / "models" / "models_info.json").read_text())
    assert sorted(info) == ["1", "2"]  # ids in file-name order: ball, block
    assert [round(info["2"][k], 3) for k in ("min_x", "size_x", "size_y", "size_z")] == [80.0, 40.0, 60.0, 80.0]
    assert check_dataset(out, split="train_pbr").ok
    vertices = {m.obj_id: np.asarray(m.vertices) for m in BopDataset(out, split="train_pbr").models().values()}
    for scene_dir in sorted((out / "train_pbr").iterdir()):
        assert_resting_on_the_support(scene_dir, vertices)
