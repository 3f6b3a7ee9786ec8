"""Crop-resolution rotation views (uni6d.data.rotation_views) for the XYZ rotation branch."""

from __future__ import annotations

import functools

import numpy as np
import pytest
import torch
import trimesh
from scipy.spatial import cKDTree

from uni6d.data import open_dataset
from uni6d.data.rotation_views import RotationViewConfig, RotationViewSet, RotationViewSource, rotation_collate
from uni6d.synth.noise import SensorNoiseConfig, apply_depth_noise

CLEAN = RotationViewConfig(occluder_p=0.0, mask_jitter_p=0.0, fill="none")


def _source(tiny_data, cfg=CLEAN, noise=None) -> RotationViewSource:
    frames = open_dataset(tiny_data, split="train_pbr")
    first = frames.load_frame(frames.frame_ids()[0])
    models = frames.models()
    return RotationViewSource(models, sorted(models), first.K, first.width, first.height, cfg, depth_noise=noise)


def test_view_points_lie_on_the_model_surface_at_the_gt_pose(tiny_data):
    # the crop's X, Y (through K_crop) and Z = d * divisor, mapped into the model frame with the
    # GT pose, must land on the model: a wrong crop camera or a wrong pose moves them off it
    source = _source(tiny_data)
    rng = np.random.default_rng(3)
    for _ in range(6):
        v = source.view(rng)
        mask = v.images[0] > 0
        assert mask.sum() > 50
        z = v.images[0][mask] * CLEAN.depth_divisor
        pts = np.stack([v.images[1][mask], v.images[2][mask], z], 1)
        model_pts = (pts - v.t_m2c) @ v.R_m2c  # R^T (p - t), row vectors
        model = source.models[v.obj_id]
        # a dense surface sample (~0.5 mm apart) stands in for the surface
        surface = cKDTree(trimesh.Trimesh(model.vertices, model.faces, process=False).sample(60000, seed=0))
        dist = surface.query(model_pts)[0]
        assert np.median(dist) < 0.001, (v.obj_id, np.median(dist))  # metres
        # the same points through a rotation 20 degrees off (about x) are far off the surface
        wrong = (pts - v.t_m2c) @ (v.R_m2c @ _rot_x(0.35))
        assert np.median(surface.query(wrong)[0]) > 0.003


def _rot_x(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def test_crop_has_the_short_side_and_holds_the_box(tiny_data):
    cfg = RotationViewConfig(short_sides=(48, 64), max_long=80, occluder_p=0.0, mask_jitter_p=0.0)
    source = _source(tiny_data, cfg)
    rng = np.random.default_rng(0)
    for _ in range(8):
        v = source.view(rng)
        _, h, w = v.images.shape
        assert min(h, w) in (48, 64) or max(h, w) == 80
        assert max(h, w) <= 80
        x0, y0, x1, y1 = v.box
        assert 0 <= x0 < x1 <= w and 0 <= y0 < y1 <= h
        # the object fills about 1 / (1 + expand) of the crop's sides (the expanded box)
        assert 0.6 < max((x1 - x0) / w, (y1 - y0) / h) <= 1.0


def test_views_are_seeded_by_epoch_and_index_and_the_held_out_set_is_fixed(tiny_data):
    source = _source(
        tiny_data, RotationViewConfig(), noise=functools.partial(apply_depth_noise, config=SensorNoiseConfig())
    )
    views = RotationViewSet(source, sorted(source.models), 4, seed=1)
    a = views[2]
    assert torch.equal(views[2]["images"], a["images"])
    views.set_epoch(1)
    assert not torch.equal(views[2]["R"], a["R"])
    fixed = RotationViewSet(source, sorted(source.models), 4, seed=1, fixed=True)
    b = fixed[2]
    fixed.set_epoch(5)
    assert torch.equal(fixed[2]["R"], b["R"])
    batch = rotation_collate([views[i] for i in range(4)])
    assert batch["images"].shape[:2] == (4, 3) and batch["labels"].dtype == torch.int64
    assert torch.allclose(batch["R"] @ batch["R"].transpose(1, 2), torch.eye(3).expand(4, 3, 3), atol=1e-5)


def test_bad_arguments_are_refused(tiny_data):
    frames = open_dataset(tiny_data, split="train_pbr")
    models = frames.models()
    K = np.array([[300.0, 0, 160], [0, 300.0, 120], [0, 0, 1]])
    with pytest.raises(ValueError, match="obj_ids must name"):
        RotationViewSource(models, [], K, 320, 240)
    with pytest.raises(ValueError, match="obj_id 99"):
        RotationViewSource(models, [99], K, 320, 240)
    with pytest.raises(TypeError, match="depth_noise must be callable"):
        RotationViewSource(models, sorted(models), K, 320, 240, depth_noise=3)
    source = RotationViewSource(models, sorted(models), K, 320, 240)
    with pytest.raises(ValueError, match="length must be"):
        RotationViewSet(source, sorted(models), 0)
    with pytest.raises(ValueError, match="lack the source's obj_ids"):
        RotationViewSet(source, sorted(models)[:1], 3)


def test_object_weights_set_how_often_each_object_is_drawn(tiny_data):
    frames = open_dataset(tiny_data, split="train_pbr")
    first = frames.load_frame(frames.frame_ids()[0])
    models = frames.models()
    ids = sorted(models)[:2]
    cfg = RotationViewConfig(occluder_p=0.0, mask_jitter_p=0.0, fill="none", short_sides=(32,), max_long=48)
    make = functools.partial(RotationViewSource, models, ids, first.K, first.width, first.height, cfg)
    weighted, plain = make(obj_weights=[1.0, 9.0]), make()
    drawn = [weighted.view(np.random.default_rng(i)).obj_id for i in range(100)]
    assert 75 <= drawn.count(ids[1]) <= 100  # 90 expected; binomial sd 3
    uniform = [plain.view(np.random.default_rng(i)).obj_id for i in range(100)]
    assert 30 <= uniform.count(ids[1]) <= 70
    # no weights draws as before weights existed: the same views as a source built without them
    again = make(obj_weights=None).view(np.random.default_rng(7))
    np.testing.assert_array_equal(again.images, plain.view(np.random.default_rng(7)).images)
    for bad in ([1.0], [1.0, 0.0], [1.0, float("nan")]):
        with pytest.raises(ValueError, match="obj_weights must be 2 numbers > 0"):
            make(obj_weights=bad)


def _scenes(tiny_data, jitter_p: float = 0.0):
    from uni6d.data.instance_inputs import InstanceCropConfig
    from uni6d.data.rotation_views import SceneRotationViews

    datasets = [open_dataset(tiny_data, split=s) for s in ("train_pbr", "train_real")]
    crop = InstanceCropConfig(short_sides=(48, 64), max_long=80, expand=0.3, mask_jitter_p=jitter_p)
    return datasets, SceneRotationViews(datasets, sorted(datasets[0].models()), crop, "none", 2.0, 0.1)


def test_scene_crops_are_views_of_the_annotated_instances(tiny_data):
    # a scene crop's X, Y, Z mapped into the model frame with the frame's GT pose land on the
    # model (clean train_pbr depth; the real split's noise moves its points by millimetres)
    datasets, scenes = _scenes(tiny_data)
    assert len(scenes.frames) == sum(len(ds.frame_ids()) for ds in datasets)
    rng = np.random.default_rng(5)
    models = datasets[0].models()
    surfaces = {}
    for _ in range(8):
        v = scenes.view(rng)
        _, h, w = v.images.shape
        assert max(h, w) <= 80 and (min(h, w) in (48, 64) or max(h, w) >= 79)  # or the long side capped
        x0, y0, x1, y1 = v.box
        assert 0 <= x0 < x1 <= w + 1e-3 and 0 <= y0 < y1 <= h + 1e-3
        mask = v.images[0] > 0
        assert mask.sum() > 20 and not v.images[:, ~mask].any()  # every channel 0 off the mask
        pts = np.stack([v.images[1][mask], v.images[2][mask], v.images[0][mask] * 2.0], 1)
        model = models[v.obj_id]
        if v.obj_id not in surfaces:
            mesh = trimesh.Trimesh(model.vertices, model.faces, process=False)
            surfaces[v.obj_id] = cKDTree(mesh.sample(60000, seed=0))
        dist = surfaces[v.obj_id].query((pts - v.t_m2c) @ v.R_m2c)[0]
        assert np.median(dist) < 0.01 * model.diameter + 0.002, (v.obj_id, np.median(dist))
        assert np.median(surfaces[v.obj_id].query((pts - v.t_m2c) @ (v.R_m2c @ _rot_x(0.35)))[0]) > np.median(dist)


class _Counted:
    """Scene crops that count the views drawn from them."""

    def __init__(self, scenes) -> None:
        self.scenes, self.obj_ids, self.drawn = scenes, scenes.obj_ids, 0

    def view(self, rng):
        self.drawn += 1
        return self.scenes.view(rng)


def test_the_mix_draws_scene_crops_at_its_share_and_none_at_zero(tiny_data):
    from uni6d.data.rotation_views import MixedViewSource

    _, scenes = _scenes(tiny_data)
    renders = _source(tiny_data)
    # share 0: the renders alone, view for view (no extra draw)
    alone = [renders.view(np.random.default_rng((1, i))) for i in range(3)]
    mixed = MixedViewSource(renders, scenes, 0.0)
    for i, v in enumerate(alone):
        assert np.array_equal(mixed.view(np.random.default_rng((1, i))).images, v.images)

    # share 0.5: a view is a scene crop exactly when its rng's first draw is under the share
    spy = _Counted(scenes)
    half = MixedViewSource(renders, spy, 0.5)
    for i in range(30):
        half.view(np.random.default_rng((2, i)))
    expected = sum(np.random.default_rng((2, i)).random() < 0.5 for i in range(30))
    assert spy.drawn == expected and 8 < expected < 22
    with pytest.raises(ValueError, match="scene_share must be in"):
        MixedViewSource(renders, scenes, 1.5)
    set_ = RotationViewSet(half, sorted(renders.obj_ids), 4, seed=0)
    assert len(rotation_collate([set_[i] for i in range(4)])["labels"]) == 4


def test_the_mix_keeps_renders_alone_before_its_first_scene_epoch(tiny_data):
    from uni6d.data.rotation_views import MixedViewSource

    _, scenes = _scenes(tiny_data)
    renders = _source(tiny_data)

    # share 1 from epoch 2: epochs 0 and 1 are the renders alone, view for view; the set passes
    # its epoch on to the mix
    spy = _Counted(scenes)
    later = MixedViewSource(renders, spy, 1.0, from_epoch=2)
    set_ = RotationViewSet(later, sorted(renders.obj_ids), 3, seed=4)
    plain = RotationViewSet(renders, sorted(renders.obj_ids), 3, seed=4)
    for epoch in (0, 1):
        set_.set_epoch(epoch)
        plain.set_epoch(epoch)
        for i in range(3):
            assert torch.equal(set_[i]["images"], plain[i]["images"])
    assert spy.drawn == 0
    set_.set_epoch(2)
    for i in range(3):
        set_[i]
    assert spy.drawn == 3 and later.epoch == 2
    for bad in (-1, 1.5, True):
        with pytest.raises(ValueError, match="from_epoch must be an int >= 0"):
            MixedViewSource(renders, scenes, 0.5, from_epoch=bad)
