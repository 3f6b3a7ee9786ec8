"""The rendered step-2 training source (uni6d.data.render_source) and its share in PoseTrainingSet."""

from __future__ import annotations

import functools
import math
import pickle

import numpy as np
import pytest
import torch
from scipy import stats

from uni6d.config import apply_overrides, load_config, to_dict
from uni6d.config.pose import PoseConfig
from uni6d.data import open_dataset
from uni6d.data.pose_dataset import PoseTrainingSet, pose_collate
from uni6d.data.render_source import RenderedCropSource, tabletop_rotations, uniform_rotations
from uni6d.geometry import geodesic_angle
from uni6d.render import PybulletRenderer
from uni6d.synth.noise import SensorNoiseConfig, apply_depth_noise

from conftest import SMALL_POSE  # tests/conftest.py, which also holds the tiny_data fixture

NOISE = functools.partial(apply_depth_noise, config=SensorNoiseConfig())


def _cfg(tiny_data, *overrides) -> PoseConfig:
    data = to_dict(load_config(PoseConfig, "pose", "tiny"))
    data["data"]["path"] = str(tiny_data)
    data["loss"]["target_cache"] = str(tiny_data / "targets_cache")
    return apply_overrides(PoseConfig, data, SMALL_POSE + list(overrides))


def _frames(tiny_data):
    return open_dataset(tiny_data, split="train_pbr")


def _source(tiny_data, *overrides, noise=NOISE) -> RenderedCropSource:
    cfg = _cfg(tiny_data, *overrides)
    frames = _frames(tiny_data)
    models = frames.models()
    return RenderedCropSource(models, sorted(models), cfg.render, frames, depth_noise=noise)


def _pixels(mask: np.ndarray) -> np.ndarray:
    v, u = np.nonzero(mask)
    return np.stack([u, v], 1).astype(np.float64)


# --------------------------------------------------------------------------------------------
# rotations (no rendering)
# --------------------------------------------------------------------------------------------
def _haar_angle_cdf(theta):
    # the angle of a Haar-uniform rotation has density (1 - cos θ) / π on [0, π]
    return (theta - np.sin(theta)) / math.pi


def test_uniform_rotations_have_the_haar_angle_distribution_and_moments():
    R = uniform_rotations(4000, np.random.default_rng(0))
    assert np.allclose(R @ R.transpose(0, 2, 1), np.eye(3), atol=1e-12) and np.allclose(np.linalg.det(R), 1.0)
    theta = np.asarray(geodesic_angle(R, np.broadcast_to(np.eye(3), R.shape)))
    assert stats.kstest(theta, _haar_angle_cdf).pvalue > 1e-3
    # every column is uniform on the sphere: each coordinate uniform on [-1, 1] (Archimedes)
    for k in range(3):
        assert stats.kstest(R[:, 2, k], stats.uniform(loc=-1, scale=2).cdf).pvalue > 1e-3
    # the test tells: rotations about one axis only (a tabletop set) fail it
    table = tabletop_rotations(4000, np.random.default_rng(0), 0.0, (math.radians(25), math.radians(80)))
    theta_table = np.asarray(geodesic_angle(table, np.broadcast_to(np.eye(3), table.shape)))
    assert stats.kstest(theta_table, _haar_angle_cdf).pvalue < 1e-3


def test_tabletop_rotations_keep_the_model_upright_at_the_scenes_elevations():
    lo, hi = math.radians(25), math.radians(80)
    R = tabletop_rotations(2000, np.random.default_rng(1), 0.0, (lo, hi))
    up = R[:, :, 2]  # the model's +z (the support normal) in the camera frame
    # no camera roll: the normal has no image-x component, points up the image and towards the camera
    assert np.allclose(up[:, 0], 0.0, atol=1e-12) and (up[:, 1] < 0).all() and (up[:, 2] < 0).all()
    elevation = np.arcsin(-up[:, 2])
    assert elevation.min() >= lo - 1e-9 and elevation.max() <= hi + 1e-9
    assert stats.kstest(elevation, stats.uniform(loc=lo, scale=hi - lo).cdf).pvalue > 1e-3
    tilted = tabletop_rotations(2000, np.random.default_rng(1), math.radians(10), (lo, hi))
    # the tilt moves the normal off the tilt-free one by at most 10 degrees
    cos = np.sum(tilted[:, :, 2] * up, axis=1)
    assert np.degrees(np.arccos(np.clip(cos, -1, 1))).max() <= 10 + 1e-6


# --------------------------------------------------------------------------------------------
# one view: exact targets from the same render
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("overrides", [["render.occluder_p=1.0"], ["render.background=procedural"]])
def test_a_views_targets_are_exact(tiny_data, overrides):
    source = _source(tiny_data, *overrides)
    for seed in range(3):
        view = source.view(np.random.default_rng(seed))
        frame, targets = view.frame, view.targets
        (inst,) = frame.instances
        mask = targets.mask_visib
        assert mask.sum() > 20 and np.array_equal(inst.mask_visib, mask)
        K = frame.K
        uv = _pixels(mask)
        # abc lifted by the GT pose projects onto its own mask pixel (<< 0.5 px)
        abc = targets.abc[:, mask].T.astype(np.float64)
        X = abc @ inst.R_m2c.T + inst.t_m2c
        proj = X @ K.T
        assert np.abs(proj[:, :2] / proj[:, 2:] - uv).max() < 0.5
        # the frame is the view's window of the image, with the window's K
        (x0, y0), (width, height) = view.origin, view.image_size
        assert (width, height) == (320, 240) and frame.width * frame.height < 0.6 * width * height
        assert x0 + frame.width <= width and y0 + frame.height <= height
        K_image = K.copy()
        K_image[:2, 2] += (x0, y0)
        # D* is the render's depth on the mask, the noise-free one: a new renderer at the image's
        # camera gives the same pixels and depths (at the window's own camera, the same pixels)
        with PybulletRenderer() as r:
            for obj_id, R, t in view.objects:
                model = source.models[obj_id]
                if not r.has_mesh(obj_id):
                    r.add_mesh(obj_id, model.vertices, model.faces)
            again = r.render(K_image, width, height, view.objects)
            own = r.render(K, frame.width, frame.height, view.objects)
        win = (slice(y0, y0 + frame.height), slice(x0, x0 + frame.width))
        assert np.array_equal(again.instance[win] == 0, mask) and np.array_equal(own.instance == 0, mask)
        assert not (again.instance[~_inside(win, again.instance.shape)] == 0).any()  # the window holds it
        assert np.abs(targets.depth_m[mask] - own.depth_m[mask]).max() < 1e-5
        assert np.array_equal(view.clean_depth_m[mask], again.depth_m[win][mask])
        assert np.array_equal(targets.depth_m[mask], again.depth_m[win][mask])
        # XY* is the back-projection of D*
        Z = targets.depth_m[mask].astype(np.float64)
        assert np.allclose(targets.xyz[0, mask], (uv[:, 0] - K[0, 2]) * Z / K[0, 0], atol=1e-6)
        assert np.allclose(targets.xyz[1, mask], (uv[:, 1] - K[1, 2]) * Z / K[1, 1], atol=1e-6)
        # unit normals that face the camera
        n = targets.normals[:, mask]
        ok = np.abs(n).sum(axis=0) > 0
        assert ok.mean() > 0.8 and np.allclose(np.linalg.norm(n[:, ok], axis=0), 1.0, atol=1e-5)
        # the sensor noise changed the observed depth on the object, by millimetres
        diff = np.abs(frame.depth_m[mask] - view.clean_depth_m[mask])[frame.depth_m[mask] > 0]
        assert 1e-4 < np.median(diff) < 0.02
        # the object sits in the configured range and its sphere inside the image
        assert 0.4 < inst.t_m2c[2] < 0.95
    source.close()


def test_an_occluder_hides_part_of_the_instance(tiny_data):
    source = _source(tiny_data, "render.occluder_p=1.0", "render.min_visib_fract=0.0")
    fractions = [source.view(np.random.default_rng(seed)).frame.instances[0].visib_fract for seed in range(8)]
    assert min(fractions) < 0.95  # some views are occluded
    assert all(0.0 <= f <= 1.0 for f in fractions)


def test_sensor_noise_is_required_or_switched_off(tiny_data):
    with pytest.raises(ValueError, match="render.sensor_noise needs depth_noise"):
        _source(tiny_data, noise=None)
    view = _source(tiny_data, "render.sensor_noise=false", noise=None).view(np.random.default_rng(0))
    assert np.array_equal(view.frame.depth_m, view.clean_depth_m)


# --------------------------------------------------------------------------------------------
# the share in PoseTrainingSet
# --------------------------------------------------------------------------------------------
def _assert_same_sample(a, b):
    assert a.frame_id == b.frame_id
    for x, y in [(a.batch.inputs, b.batch.inputs), (a.R_gt, b.R_gt), (a.t_gt, b.t_gt), (a.labels, b.labels)]:
        assert torch.equal(x, y)
    assert torch.equal(a.batch.K_crop, b.batch.K_crop) and a.targets.keys() == b.targets.keys()
    assert all(torch.equal(a.targets[k], b.targets[k]) for k in a.targets)


def test_rendered_samples_are_pose_samples_with_a_consistent_crop(tiny_data):
    ds = PoseTrainingSet(_frames(tiny_data), _cfg(tiny_data, "render.share=1.0"), depth_noise=NOISE)
    samples = [ds[i] for i in range(3)]
    scene = PoseTrainingSet(_frames(tiny_data), _cfg(tiny_data), train=True)[0]
    batch = pose_collate(samples + [scene])  # rendered and scene samples collate together
    assert len(batch) == 3 + len(scene.labels) and batch.targets.keys() == scene.targets.keys()
    for i, s in enumerate(samples):
        assert s.frame_id == f"render/0/{i}" and len(s.labels) == 1
        assert s.batch.inputs.shape[1] == scene.batch.inputs.shape[1]
        # K_crop maps the GT points of the (crop) mask onto the crop mask's pixels (< 0.5 px):
        # abc of the 2s x 2s targets lifted by the GT pose sit inside the instance box of the crop
        R, t, K = s.R_gt[0].double(), s.t_gt[0].double(), s.batch.K_crop[0].double()
        on = s.targets["mask"][0]
        model = ds.models[int(s.batch.obj_ids[0])]
        lo, size_m = torch.tensor(np.array(model.bbox_min)), torch.tensor(np.array(model.bbox_size))
        abc = s.targets["abc"][0][:, on].T.double() * size_m + lo  # the targets are box-normalised
        X = abc @ R.T + t
        uv = X @ K.T
        uv = uv[:, :2] / uv[:, 2:]
        x0, y0, x1, y1 = s.batch.boxes_crop[0].double()
        assert ((uv[:, 0] > x0 - 0.5) & (uv[:, 0] < x1 + 0.5) & (uv[:, 1] > y0 - 0.5) & (uv[:, 1] < y1 + 0.5)).all()
        # and each pooled abc lands near its bin's centre (a bin spans (x1 - x0) / 2s px)
        size = on.shape[0]
        rows, cols = torch.nonzero(on, as_tuple=True)
        centre_u = x0 + (cols.double() + 0.5) * (x1 - x0) / size
        centre_v = y0 + (rows.double() + 0.5) * (y1 - y0) / size
        bin_px = float(max(x1 - x0, y1 - y0)) / size
        assert torch.median(torch.hypot(uv[:, 0] - centre_u, uv[:, 1] - centre_v)) < bin_px
        # the centroid of the masked observed depth is near the object
        assert torch.linalg.norm(s.batch.centroids[0] - s.t_gt[0]) < 0.1


def test_the_same_seed_gives_the_same_rendered_sample_in_any_process(tiny_data):
    cfg = _cfg(tiny_data, "render.share=1.0", "render.occluder_p=0.5")
    a = PoseTrainingSet(_frames(tiny_data), cfg, depth_noise=NOISE)
    b = PoseTrainingSet(_frames(tiny_data), cfg, depth_noise=NOISE)
    for i in range(2):
        _assert_same_sample(a[i], b[i])
    a.set_epoch(1)
    assert not torch.equal(a[0].R_gt, b[0].R_gt)  # a new epoch renders new views
    # the source crosses processes without its renderer (each worker opens its own)
    source = pickle.loads(pickle.dumps(b.render_source))
    assert source._renderer is None and b.render_source._renderer is not None
    loader = torch.utils.data.DataLoader(b, batch_size=1, num_workers=2, collate_fn=pose_collate)
    b.set_epoch(1)
    first = next(iter(loader))  # a worker's own renderer gives the sample of the main process
    assert torch.equal(first.R_gt, a[0].R_gt) and torch.equal(first.batch.inputs, a[0].batch.inputs)


def test_share_zero_is_the_scene_set_and_a_share_keeps_the_scene_items(tiny_data):
    frames = _frames(tiny_data)
    plain = PoseTrainingSet(frames, _cfg(tiny_data), depth_noise=NOISE)
    half = PoseTrainingSet(frames, _cfg(tiny_data, "render.share=0.5"), depth_noise=NOISE)
    assert plain.render_source is None and not any(plain.is_rendered(i) for i in range(1000))
    # the draw is its own: the items that stay scene items are exactly those of share 0
    rendered = [half.is_rendered(i) for i in range(len(half))]
    for i in range(len(half)):
        if not rendered[i]:
            _assert_same_sample(plain[i], half[i])
        else:
            assert half[i].frame_id.startswith("render/")
    # about the share over many items (binomial, 2000 draws: sd 0.011)
    assert abs(np.mean([half.is_rendered(i) for i in range(2000)]) - 0.5) < 0.05
    # test-time sets never render
    assert PoseTrainingSet(frames, _cfg(tiny_data, "render.share=1.0"), train=False).render_source is None


# --------------------------------------------------------------------------------------------
# the window: the sample of the full frame, at the window's size
# --------------------------------------------------------------------------------------------
def _window_and_full_sets(tiny_data, *overrides, noise=NOISE):
    # mask jitter off: the crop keeps the GT mask (the random crop placement and scale stay)
    cfg = _cfg(tiny_data, "render.share=1.0", "instance.mask_jitter_p=0.0", *overrides)
    window = PoseTrainingSet(_frames(tiny_data), cfg, depth_noise=noise)
    full = PoseTrainingSet(_frames(tiny_data), cfg, depth_noise=noise)
    full.render_source.full_frame = True
    assert not window.render_source.full_frame
    return window, full


@pytest.mark.parametrize(
    "overrides",
    [["render.sensor_noise=false", "render.occluder_p=0.5"], ["render.occluder_p=1.0", "render.min_visib_fract=0.0"]],
)
def test_the_window_gives_the_full_frames_sample(tiny_data, overrides):
    noise = None if "render.sensor_noise=false" in overrides else NOISE
    window, full = _window_and_full_sets(tiny_data, *overrides, noise=noise)
    sizes = []
    for k in range(8):
        i = _item(window, k)
        full.set_epoch(window.epoch)
        # the views: the window of the full frame, arrays and targets alike
        a, b = (s.render_source.view(s.rng(i)) for s in (window, full))
        (x0, y0), (w, h) = a.origin, (a.frame.width, a.frame.height)
        assert a.image_size == b.image_size == (b.frame.width, b.frame.height) and b.origin == (0, 0)
        win = (slice(y0, y0 + h), slice(x0, x0 + w))
        sizes.append(w * h / (b.frame.width * b.frame.height))
        assert np.array_equal(a.frame.rgb, b.frame.rgb[win]) and np.array_equal(a.frame.depth_m, b.frame.depth_m[win])
        assert np.array_equal(a.clean_depth_m, b.clean_depth_m[win])
        assert np.array_equal(a.frame.K[:2, 2] + (x0, y0), b.frame.K[:2, 2]) and len(a.objects) == len(b.objects)
        for name in ("mask_visib", "mask_full", "depth_m"):
            assert np.array_equal(getattr(a.targets, name), getattr(b.targets, name)[win]), name
        for name in ("xyz", "normals", "abc"):
            assert np.array_equal(getattr(a.targets, name), getattr(b.targets, name)[(slice(None),) + win]), name
        # everything outside the window is background the crop never shows
        assert not b.targets.mask_full[~_inside(win, b.targets.mask_full.shape)].any()
        # the samples: every tensor the training reads, bit for bit (the renders are the image
        # camera's, the window holds every neighbourhood the crop's pixels read, so even the
        # non-local hole filling gives the same values here; UV / PE are the image's)
        sa, sb = window[i], full[i]
        assert len(sa.labels) == len(sb.labels)
        for name in ("inputs", "masks_crop", "boxes_crop", "boxes_image", "K_crop", "centroids", "image_hw"):
            assert torch.equal(getattr(sa.batch, name), getattr(sb.batch, name)), name
        assert sa.batch.transforms == sb.batch.transforms and sa.batch.channels == sb.batch.channels
        _assert_same_sample(sa, sb)
    assert max(sizes) < 0.6 and np.mean(sizes) < 0.35  # the windows are a fraction of the frame


def _item(ds: PoseTrainingSet, k: int) -> int:
    """Item k of an endless stream of ``ds``: sets the epoch ``k // len(ds)``, returns the index."""
    ds.set_epoch(k // len(ds))
    return k % len(ds)


def _inside(win, shape) -> np.ndarray:
    inside = np.zeros(shape, bool)
    inside[win] = True
    return inside


def test_the_crop_lies_in_the_window(tiny_data):
    cfg = _cfg(tiny_data, "render.share=1.0", "render.occluder_p=0.5")  # with the mask jitter
    ds = PoseTrainingSet(_frames(tiny_data), cfg, depth_noise=NOISE)
    for k in range(12):
        i = _item(ds, k)
        view = ds.render_source.view(ds.rng(i))
        (x0, y0), (W, H) = view.origin, view.image_size
        x1, y1 = x0 + view.frame.width, y0 + view.frame.height
        s = ds[i]  # the same draws: this view, then its crop
        for crop in s.batch.transforms:
            bx0, by0, bx1, by1 = crop.box  # image pixels; the crop may pass the image's border
            assert max(bx0, 0) >= x0 - 1e-9 and max(by0, 0) >= y0 - 1e-9
            assert min(bx1, W) <= x1 + 1e-9 and min(by1, H) <= y1 + 1e-9


def test_the_full_image_paths_and_the_box_crop_render_the_full_frame(tiny_data):
    frames = _frames(tiny_data)
    for overrides, full_frame in (
        ((), False),
        (("instance.apply_mask=false",), True),
        (("model.denoising_level=feature",), True),
    ):
        ds = PoseTrainingSet(frames, _cfg(tiny_data, "render.share=1.0", *overrides), depth_noise=NOISE)
        assert ds.render_source.full_frame is full_frame, overrides
    view = ds.render_source.view(np.random.default_rng(0))
    assert view.origin == (0, 0) and view.image_size == (view.frame.width, view.frame.height)


def test_a_procedural_windows_background_is_the_images(tiny_data):
    from uni6d.data.render_source import _procedural_background

    K = _frames(tiny_data).load_frame(_frames(tiny_data).frame_ids()[0]).K
    rgb, depth = _procedural_background(np.random.default_rng(5), K, 320, 240, 0.7)
    rgb_w, depth_w = _procedural_background(
        np.random.default_rng(5), K, 90, 70, 0.7, origin=(200, 150), image_size=(320, 240)
    )
    win = (slice(150, 220), slice(200, 290))
    assert np.array_equal(depth_w, depth[win])  # the plane at the image's rays
    # the gradient is the image's (its pixel noise is drawn for the window: sd 8 per pixel)
    diff = rgb_w.astype(float) - rgb[win].astype(float)
    assert abs(diff.mean()) < 1.0 and 8 < diff.std() < 15


def test_the_sources_rotations_are_uniform_without_the_tabletop(tiny_data):
    source = _source(tiny_data, "render.tabletop_p=0.0")
    rng = np.random.default_rng(3)
    R = np.stack([source.rotation(rng) for _ in range(2000)])
    theta = np.asarray(geodesic_angle(R, np.broadcast_to(np.eye(3), R.shape)))
    assert stats.kstest(theta, _haar_angle_cdf).pvalue > 1e-3
    for k in range(3):
        assert stats.kstest(R[:, 2, k], stats.uniform(loc=-1, scale=2).cdf).pvalue > 1e-3
