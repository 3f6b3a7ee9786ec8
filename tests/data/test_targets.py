"""Tests of uni6d.data.targets: re-projected targets (SPEC §2.3) on bop_mini, and their cache."""

from __future__ import annotations

import dataclasses
import json

import cv2
import numpy as np
import pytest
from scipy.spatial import cKDTree

from uni6d.data.targets import InstanceTargets, TargetCache, compute_targets
from uni6d.geometry import depth_normals
from uni6d.models3d import load_bop_models
from uni6d.render import PybulletRenderer
from uni6d.structures import Instance, RGBDFrame

from conftest import REFERENCE, reference_path  # tests/conftest.py

BOP = REFERENCE / "bop_mini"
SCENE = BOP / "test" / "000001"
FIELDS = [f.name for f in dataclasses.fields(InstanceTargets)]


class CountingRenderer:
    """A MeshRenderer that forwards to another and counts the render calls."""

    def __init__(self, inner):
        self.inner = inner
        self.renders = 0
        self.alone_renders = 0

    def add_mesh(self, *args, **kwargs):
        return self.inner.add_mesh(*args, **kwargs)

    def has_mesh(self, mesh_id):
        return self.inner.has_mesh(mesh_id)

    def render(self, *args, **kwargs):
        self.renders += 1
        return self.inner.render(*args, **kwargs)

    def render_each(self, *args, **kwargs):
        self.alone_renders += 1
        return self.inner.render_each(*args, **kwargs)

    def close(self):
        self.inner.close()


@pytest.fixture(scope="module")
def models():
    reference_path(BOP)
    return load_bop_models(BOP / "models", n_points=10)


@pytest.fixture(scope="module")
def renderer():
    with PybulletRenderer() as r:
        yield r


def _frame(im: int, with_full: bool = False) -> RGBDFrame:
    """bop_mini image ``im`` as an RGBDFrame, read straight from the BOP files."""
    reference_path(SCENE)
    cam = json.loads((SCENE / "scene_camera.json").read_text())[str(im)]
    gts = json.loads((SCENE / "scene_gt.json").read_text())[str(im)]
    rgb = cv2.cvtColor(cv2.imread(str(SCENE / "rgb" / f"{im:06d}.png")), cv2.COLOR_BGR2RGB)
    raw = cv2.imread(str(SCENE / "depth" / f"{im:06d}.png"), cv2.IMREAD_UNCHANGED)
    read = lambda kind, g: cv2.imread(str(SCENE / kind / f"{im:06d}_{g:06d}.png"), cv2.IMREAD_GRAYSCALE) > 0
    instances = [
        Instance(
            obj_id=a["obj_id"],
            R_m2c=np.array(a["cam_R_m2c"]).reshape(3, 3),
            t_m2c=np.array(a["cam_t_m2c"]) / 1000.0,
            mask_visib=read("mask_visib", g),
            mask_full=read("mask", g) if with_full else None,
            gt_id=g,
        )
        for g, a in enumerate(gts)
    ]
    depth = (raw.astype(np.float64) * cam["depth_scale"] / 1000.0).astype(np.float32)
    return RGBDFrame(
        rgb=rgb,
        depth_m=depth,
        K=np.array(cam["cam_K"]).reshape(3, 3),
        instances=instances,
        frame_id=f"000001/{im:06d}",
        scene_id=1,
        im_id=im,
    )


@pytest.fixture(scope="module")
def computed(models, renderer):
    """{im: (frame, targets)} for two images (4 has the most occlusion), default options."""
    out = {}
    for im in (1, 4):
        frame = _frame(im)
        out[im] = (frame, compute_targets(frame, models, renderer))
    return out


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    return float((a & b).sum() / max((a | b).sum(), 1))


_SURFACE_INDEX: dict[int, tuple] = {}


def _distance_to_surface(points: np.ndarray, model, k: int = 8) -> np.ndarray:
    """Distance of each point to the mesh, (P,) m: exact point-triangle distance to the faces of
    the k nearest of 100k area-uniform surface samples (trimesh.proximity needs rtree). Never
    more than the distance to the nearest sample, and exact once a candidate is the right face."""
    if model.obj_id not in _SURFACE_INDEX:
        rng = np.random.default_rng(0)
        tri = model.vertices[model.faces]
        area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
        face_of = rng.choice(len(tri), size=100_000, p=area / area.sum())
        r1, r2 = np.sqrt(rng.random(len(face_of))), rng.random(len(face_of))
        w = np.stack([1 - r1, r1 * (1 - r2), r1 * r2], axis=1)
        samples = np.einsum("nk,nkd->nd", w, tri[face_of])
        _SURFACE_INDEX[model.obj_id] = (tri, face_of, cKDTree(samples))
    tri, face_of, tree = _SURFACE_INDEX[model.obj_id]
    _, idx = tree.query(points, k=k)
    cand = tri[face_of[idx]]  # (P, k, 3 corners, 3)
    return np.min(
        _point_triangle_distance(points[:, None, :], cand[..., 0, :], cand[..., 1, :], cand[..., 2, :]), axis=1
    )


def _point_triangle_distance(p, a, b, c):
    """Exact distance from points p to triangles (a, b, c), broadcast over leading dims."""
    n = np.cross(b - a, c - a)
    n = n / np.linalg.norm(n, axis=-1, keepdims=True)
    d = np.sum((p - a) * n, axis=-1)
    q = p - d[..., None] * n  # projection onto the plane
    inside = np.ones(d.shape, bool)
    for u, v in ((a, b), (b, c), (c, a)):
        inside &= np.sum(np.cross(v - u, q - u) * n, axis=-1) >= 0
    best = np.where(inside, np.abs(d), np.inf)
    for u, v in ((a, b), (b, c), (c, a)):
        e = v - u
        s = np.clip(np.sum((p - u) * e, axis=-1) / np.sum(e * e, axis=-1), 0.0, 1.0)
        best = np.minimum(best, np.linalg.norm(p - (u + s[..., None] * e), axis=-1))
    return best


# --------------------------------------------------------------------------------------------
# the targets themselves
# --------------------------------------------------------------------------------------------
def test_abc_lies_on_the_model_surface_and_maps_back_to_xyz(computed, models):
    for im, (frame, targets) in computed.items():
        K = frame.K
        for inst, tg in zip(frame.instances, targets):
            m = tg.mask_visib
            where = f"image {im} gt {inst.gt_id}"
            assert tg.obj_id == inst.obj_id and tg.gt_id == inst.gt_id
            if m.sum() < 50:
                continue
            abc = tg.abc[:, m].T.astype(np.float64)
            some = np.random.default_rng(im).choice(len(abc), size=min(len(abc), 3000), replace=False)
            dist = _distance_to_surface(abc[some], models[inst.obj_id])
            assert dist.max() < 1e-3, where  # the brief's bound
            # exact where a candidate face is the right one: float32 depth, micrometres
            assert np.median(dist) < 2e-6 and np.quantile(dist, 0.9) < 2e-5, where
            # (x, y, d) = R (a, b, c) + T for every visible point
            np.testing.assert_allclose(abc @ inst.R_m2c.T + inst.t_m2c, tg.xyz[:, m].T, atol=1e-6, err_msg=where)
            # depth target = Z of xyz, and X, Y are its back-projection through K
            np.testing.assert_array_equal(tg.xyz[2][m], tg.depth_m[m])
            v, u = np.nonzero(m)
            Z = tg.depth_m[m].astype(np.float64)
            np.testing.assert_allclose(tg.xyz[0][m], (u - K[0, 2]) * Z / K[0, 0], atol=1e-7)
            np.testing.assert_allclose(tg.xyz[1][m], (v - K[1, 2]) * Z / K[1, 1], atol=1e-7)
            assert np.all(tg.depth_m[m] > 0)
            for name in ("depth_m", "xyz", "abc", "normals"):
                assert not getattr(tg, name)[..., ~m].any(), f"{name} outside the mask, {where}"
            assert tg.xyz.dtype == tg.abc.dtype == tg.normals.dtype == tg.depth_m.dtype == np.float32
            assert tg.xyz.shape == tg.abc.shape == tg.normals.shape == (3, frame.height, frame.width)


def test_rendered_masks_and_depth_agree_with_the_dataset(computed):
    for im, (frame, targets) in computed.items():
        for g, (inst, tg) in enumerate(zip(frame.instances, targets)):
            where = f"image {im} gt {g}"
            mask_png = cv2.imread(str(SCENE / "mask" / f"{im:06d}_{g:06d}.png"), cv2.IMREAD_GRAYSCALE) > 0
            assert _iou(tg.mask_full, mask_png) >= 0.98, where  # rendered alone (the frame has none)
            assert not (tg.mask_visib & ~tg.mask_full).any(), where
            if inst.mask_visib.sum() < 1000:
                continue
            # BOP counts an occluded pixel visible when the occluder is within 15 mm, so the
            # z-test mask is a subset of mask_visib up to silhouette pixels
            assert (tg.mask_visib & ~inst.mask_visib).sum() <= 0.005 * tg.mask_visib.sum(), where
            assert _iou(tg.mask_visib, inst.mask_visib) >= 0.9, where
            sel = tg.mask_visib & inst.mask_visib & (frame.depth_m > 0)
            assert np.median(np.abs(tg.depth_m[sel] - frame.depth_m[sel])) < 1e-4, where


def test_depth_normals_are_the_input_operator_on_the_noiseless_depth_at_unit_length(computed):
    frame, targets = computed[4]
    scene_depth = np.sum([tg.depth_m for tg in targets], axis=0, dtype=np.float32)  # masks are disjoint
    expected = depth_normals(scene_depth, frame.K).transpose(2, 0, 1)
    for tg in targets:
        m = tg.mask_visib
        n = tg.normals[:, m]
        norm = np.linalg.norm(n, axis=0)
        nz = norm > 0
        # the operator's directions, rescaled to unit length (its median shortens some)
        ref = expected[:, m]
        ref_norm = np.linalg.norm(ref, axis=0)
        np.testing.assert_array_equal(nz, ref_norm > 0)
        np.testing.assert_allclose(n[:, nz], ref[:, nz] / ref_norm[nz], atol=1e-6)
        np.testing.assert_allclose(norm[nz], 1.0, atol=1e-6)
        if nz.sum() < 100:
            continue
        # pointing towards the camera (n_z <= 0), and facing it (n . x < 0 for the viewing ray
        # x) but for grazing pixels, where the fit's missing perspective term tips it over
        assert np.all(n[2] <= 0)
        assert np.mean(np.sum(n[:, nz] * tg.xyz[:, m][:, nz], axis=0) < 0) > 0.99


def test_mesh_normals_are_unit_face_normals_facing_the_camera(models, renderer, computed):
    frame, depth_targets = computed[1]
    targets = compute_targets(frame, models, renderer, normals="mesh")
    for tg, tg_depth in zip(targets, depth_targets):
        m = tg.mask_visib
        np.testing.assert_array_equal(tg.abc, tg_depth.abc)  # the geometry does not change
        n = tg.normals[:, m].astype(np.float64)
        np.testing.assert_allclose(np.linalg.norm(n, axis=0), 1.0, atol=1e-6)
        assert np.all(np.sum(n * tg.xyz[:, m], axis=0) < 0)
        # the depth-fit normals estimate the same surface (within the fit's slant error)
        nd = tg_depth.normals[:, m].astype(np.float64)
        ok = np.linalg.norm(nd, axis=0) > 0.99
        cos = np.sum(n[:, ok] * nd[:, ok], axis=0) / np.linalg.norm(nd[:, ok], axis=0)
        assert np.median(np.degrees(np.arccos(np.clip(cos, -1, 1)))) < 10.0


def test_frame_mask_full_is_used_and_saves_the_alone_renders(models, renderer, computed):
    frame, targets = computed[1]
    with_full = _frame(1, with_full=True)
    counting = CountingRenderer(renderer)
    again = compute_targets(with_full, models, counting)
    assert (counting.renders, counting.alone_renders) == (1, 0)
    for inst, tg, tg_rendered in zip(with_full.instances, again, targets):
        np.testing.assert_array_equal(tg.mask_full, inst.mask_full)
        np.testing.assert_array_equal(tg.depth_m, tg_rendered.depth_m)
    counting = CountingRenderer(renderer)
    compute_targets(frame, models, counting)
    assert (counting.renders, counting.alone_renders) == (1, 1)  # one render_each for all


def test_dataset_visib_mode_removes_unannotated_occluders(models, renderer, computed):
    frame, targets = computed[1]
    hand = _frame(1)
    inst = hand.instances[0]
    ys, xs = np.nonzero(inst.mask_visib)
    block = np.zeros_like(inst.mask_visib)
    block[ys.min() : (ys.min() + ys.max()) // 2, :] = True  # an occluder over its upper half
    inst.mask_visib = inst.mask_visib & ~block
    occluded = compute_targets(hand, models, renderer, visib_mode="dataset")
    tg, ref = occluded[0], targets[0]
    assert tg.mask_visib.sum() > 1000 and not (tg.mask_visib & block).any()
    np.testing.assert_array_equal(tg.mask_visib, ref.mask_visib & inst.mask_visib)
    assert not tg.depth_m[block].any() and not tg.abc[:, block].any()
    keep = tg.mask_visib
    np.testing.assert_array_equal(tg.depth_m[keep], ref.depth_m[keep])
    np.testing.assert_array_equal(tg.mask_full, ref.mask_full)  # the silhouette is not occluded

    inst.mask_visib = None
    with pytest.raises(ValueError, match="visib_mode='dataset' needs mask_visib"):
        compute_targets(hand, models, renderer, visib_mode="dataset")


def test_errors_name_the_problem(models, renderer):
    frame = _frame(2)
    with pytest.raises(ValueError, match="no model for obj_id 3"):
        compute_targets(frame, {k: v for k, v in models.items() if k != 3}, renderer)
    bad = _frame(2)
    bad.K = np.eye(4)
    with pytest.raises(ValueError, match="frame.K must be a 3x3"):
        compute_targets(bad, models, renderer)
    with pytest.raises(ValueError, match="visib_mode must be one of"):
        compute_targets(frame, models, renderer, visib_mode="bop")
    with pytest.raises(ValueError, match="normals must be one of"):
        compute_targets(frame, models, renderer, normals="pca")
    empty = RGBDFrame(rgb=frame.rgb, depth_m=frame.depth_m, K=frame.K, frame_id="000001/000002")
    assert compute_targets(empty, models, renderer) == []


# --------------------------------------------------------------------------------------------
# cache
# --------------------------------------------------------------------------------------------
def test_cache_hit_returns_identical_arrays_without_rendering(tmp_path, models, renderer, computed):
    frame, targets = computed[4]
    cache = TargetCache(tmp_path, "bop_mini-test")
    counting = CountingRenderer(renderer)
    first = cache.get_or_compute(frame, models, counting)
    assert (counting.renders, counting.alone_renders) == (1, 1)
    second = cache.get_or_compute(frame, models, counting)
    assert (counting.renders, counting.alone_renders) == (1, 1)  # served from disk
    for a, b, c in zip(first, second, targets):
        for name in FIELDS:
            np.testing.assert_array_equal(getattr(b, name), getattr(a, name), err_msg=name)
            np.testing.assert_array_equal(getattr(a, name), getattr(c, name), err_msg=name)
    # one file per gt_id, cropped to the instance's box on disk
    files = sorted((tmp_path / "bop_mini-test").rglob("*.npz"))
    assert [f.name for f in files] == [f"{g:06d}.npz" for g in range(5)]
    assert all(f.parent.parts[-2:] == ("000001", "000004") for f in files)
    for f, tg in zip(files, first):
        with np.load(f) as data:
            x0, y0, x1, y1 = data["box"]
            union = tg.mask_visib | tg.mask_full
            assert data["depth_m"].shape == (y1 - y0, x1 - x0) and data["normals"].shape == (3, y1 - y0, x1 - x0)
            assert union.sum() == union[y0:y1, x0:x1].sum() and (y1 - y0) * (x1 - x0) < 0.2 * 640 * 480
            assert "xyz" not in data.files and "abc" not in data.files
    assert not list((tmp_path / "bop_mini-test").rglob("*.tmp"))


def test_corrupt_or_stale_cache_files_are_recomputed(tmp_path, models, renderer, computed):
    frame, targets = computed[1]
    cache = TargetCache(tmp_path, "bop_mini-test")
    counting = CountingRenderer(renderer)
    cache.get_or_compute(frame, models, counting)
    path = cache.path(frame.frame_id, 2)
    good = path.read_bytes()
    for damaged in (good[: len(good) // 2], b"not a zip file", b""):
        path.write_bytes(damaged)
        before = counting.renders
        out = cache.get_or_compute(frame, models, counting)
        assert counting.renders == before + 1
        for name in FIELDS:
            np.testing.assert_array_equal(getattr(out[2], name), getattr(targets[2], name), err_msg=name)
        assert path.stat().st_size > 1000  # rewritten whole
    # a changed annotation (pose) makes the stored file stale
    moved = _frame(1)
    moved.instances[0].t_m2c = moved.instances[0].t_m2c + np.array([0.0, 0.0, 0.01])
    before = counting.renders
    out = cache.get_or_compute(moved, models, counting)
    assert counting.renders == before + 1
    np.testing.assert_allclose(
        out[0].depth_m[out[0].mask_visib].mean(), targets[0].depth_m[targets[0].mask_visib].mean() + 0.01, atol=1e-3
    )
    # other options live in their own folder
    other = TargetCache(tmp_path, "bop_mini-test", normals="mesh")
    assert other.path(frame.frame_id, 0).parent != cache.path(frame.frame_id, 0).parent


def test_cache_rejects_unsafe_keys(tmp_path, models, renderer):
    with pytest.raises(ValueError, match="dataset_key"):
        TargetCache(tmp_path, "../outside")
    cache = TargetCache(tmp_path, "bop_mini")
    with pytest.raises(ValueError, match="frame_id"):
        cache.path("", 0)
    with pytest.raises(ValueError, match="frame_id"):
        cache.path("000001/../../x", 0)
    frame = _frame(3)
    frame.frame_id = ""
    with pytest.raises(ValueError, match="frame_id"):
        cache.get_or_compute(frame, models, renderer)


def test_dataset_mode_cache_is_stale_when_the_dataset_mask_changes(tmp_path, models, renderer):
    cache = TargetCache(tmp_path, "bop_mini-test", visib_mode="dataset")
    counting = CountingRenderer(renderer)
    frame = _frame(5, with_full=True)
    first = cache.get_or_compute(frame, models, counting)
    assert cache.get_or_compute(frame, models, counting)[1].mask_visib.sum() == first[1].mask_visib.sum()
    assert counting.renders == 1
    mask = frame.instances[1].mask_visib
    rows = np.flatnonzero(mask.any(axis=1))
    top = slice(rows[0], (rows[0] + rows[-1]) // 2)
    mask[top] = False  # a re-annotated mask
    again = cache.get_or_compute(frame, models, counting)
    assert counting.renders == 2
    assert first[1].mask_visib[top].sum() > 100 and not again[1].mask_visib[top].any()
