"""Tests of uni6d.render: the pybullet TinyRenderer set up as the reference data was made."""

from __future__ import annotations

import json
import pickle

import cv2
import numpy as np
import pytest

from uni6d.models3d import load_bop_models
from uni6d.render import Light, MeshRenderer, PybulletRenderer, RenderOutput

from conftest import REFERENCE, reference_path  # tests/conftest.py

BOP = REFERENCE / "bop_mini"
SCENE = BOP / "test" / "000001"

# A quad of half-extent 1 in the z = 0 plane, both triangles facing -z (towards a camera at
# the origin looking down +z): face 0 covers x > y, face 1 covers x < y.
QUAD_V = np.array([[-1.0, -1.0, 0.0], [1.0, -1.0, 0.0], [1.0, 1.0, 0.0], [-1.0, 1.0, 0.0]])
QUAD_F = np.array([[0, 2, 1], [0, 3, 2]])
EYE = np.eye(3)


@pytest.fixture(scope="module")
def renderer():
    with PybulletRenderer() as r:
        yield r


@pytest.fixture(scope="module")
def bop():
    """Models, cameras and annotations of bop_mini, read directly from the files."""
    reference_path(SCENE)
    models = load_bop_models(BOP / "models", n_points=10)
    cams = json.loads((SCENE / "scene_camera.json").read_text())
    gts = json.loads((SCENE / "scene_gt.json").read_text())
    infos = json.loads((SCENE / "scene_gt_info.json").read_text())
    images = {}
    for im in sorted(gts, key=int):
        K = np.array(cams[im]["cam_K"], float).reshape(3, 3)
        objs = [
            (a["obj_id"], np.array(a["cam_R_m2c"]).reshape(3, 3), np.array(a["cam_t_m2c"]) / 1000.0) for a in gts[im]
        ]
        raw = cv2.imread(str(SCENE / "depth" / f"{int(im):06d}.png"), cv2.IMREAD_UNCHANGED)
        depth = raw.astype(np.float64) * cams[im]["depth_scale"] / 1000.0
        read = lambda kind, g: cv2.imread(str(SCENE / kind / f"{int(im):06d}_{g:06d}.png"), cv2.IMREAD_GRAYSCALE) > 0
        images[int(im)] = dict(
            K=K,
            objects=objs,
            depth=depth,
            visib=[read("mask_visib", g) for g in range(len(objs))],
            full=[read("mask", g) for g in range(len(objs))],
            visib_fract=[x["visib_fract"] for x in infos[im]],
        )
    return models, images


@pytest.fixture(scope="module")
def bop_renderer(bop):
    models, _ = bop
    with PybulletRenderer() as r:
        for obj_id, m in models.items():
            r.add_mesh(obj_id, m.vertices, m.faces)
        yield r


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    return float((a & b).sum() / max((a | b).sum(), 1))


def _quad_renderer(scale: float, mesh_id: int = 1, **kwargs) -> PybulletRenderer:
    r = PybulletRenderer(**kwargs)
    r.add_mesh(mesh_id, QUAD_V * scale, QUAD_F)
    return r


# --------------------------------------------------------------------------------------------
# camera model, by hand
# --------------------------------------------------------------------------------------------
def test_fronto_parallel_rectangle_covers_the_pixel_centres_inside_its_projection(renderer):
    # x in [-0.05, 0.03], y in [-0.04, 0.025] at Z = 0.5 m; fx 200, fy 210, cx 41.3, cy 29.6:
    # u in [41.3 - 200*0.1, 41.3 + 200*0.06] = [21.3, 53.3] -> columns 22..53
    # v in [29.6 - 210*0.08, 29.6 + 210*0.05] = [12.8, 40.1] -> rows 13..40
    V = np.array([[-0.05, -0.04, 0.0], [0.03, -0.04, 0.0], [0.03, 0.025, 0.0], [-0.05, 0.025, 0.0]])
    renderer.add_mesh(901, V, QUAD_F)
    K = np.array([[200.0, 0.0, 41.3], [0.0, 210.0, 29.6], [0.0, 0.0, 1.0]])
    out = renderer.render(K, 80, 60, [(901, EYE, np.array([0.0, 0.0, 0.5]))])
    want = np.zeros((60, 80), bool)
    want[13:41, 22:54] = True
    np.testing.assert_array_equal(out.instance >= 0, want)
    np.testing.assert_array_equal(out.instance[want], 0)
    assert out.depth_m.dtype == np.float32 and out.instance.dtype == np.int32
    np.testing.assert_allclose(out.depth_m[want], 0.5, atol=1e-6)
    assert np.all(out.depth_m[~want] == 0)


def test_tilted_plane_depth_is_the_ray_intersection_at_each_pixel_centre(renderer):
    # model plane z = 0, rotated 30 deg about y, 0.6 m ahead: camera-frame plane n . x = n . t
    renderer.add_mesh(902, QUAD_V * 0.08, QUAD_F)
    a = np.deg2rad(30.0)
    R = np.array([[np.cos(a), 0.0, np.sin(a)], [0.0, 1.0, 0.0], [-np.sin(a), 0.0, np.cos(a)]])
    t = np.array([0.01, -0.005, 0.6])
    K = np.array([[150.0, 0.0, 39.7], [0.0, 150.0, 30.2], [0.0, 0.0, 1.0]])
    out = renderer.render(K, 80, 60, [(902, R, t)])
    v, u = np.nonzero(out.instance == 0)
    assert len(u) > 500
    n = R[:, 2]
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones(len(u))], axis=1)
    Z = (n @ t) / (rays @ n)
    np.testing.assert_allclose(out.depth_m[v, u], Z, atol=2e-6)


def test_out_of_view_object_gives_background(renderer):
    renderer.add_mesh(903, QUAD_V * 0.01, QUAD_F)
    K = np.array([[100.0, 0.0, 20.0], [0.0, 100.0, 15.0], [0.0, 0.0, 1.0]])
    out = renderer.render(K, 40, 30, [(903, EYE, np.array([5.0, 0.0, 1.0]))], rgb=True, face_ids=True)
    assert np.all(out.instance == -1) and np.all(out.depth_m == 0) and np.all(out.face == -1)
    assert out.rgb.shape == (30, 40, 3) and not out.rgb.any()
    assert all(o.instance.max() == -1 for o in renderer.render_each(K, 40, 30, [(903, EYE, np.array([5.0, 0.0, 1.0]))]))


# --------------------------------------------------------------------------------------------
# the reference dataset
# --------------------------------------------------------------------------------------------
def test_bop_mini_masks_and_depth_match_the_dataset(bop, bop_renderer):
    models, images = bop
    for im, d in images.items():
        scene = bop_renderer.render(d["K"], 640, 480, d["objects"], face_ids=True)
        alone = bop_renderer.render_each(d["K"], 640, 480, d["objects"])
        dataset_depth = d["depth"]
        for g, (obj_id, R, t) in enumerate(d["objects"]):
            where = f"image {im} gt {g}"
            full = alone[g].instance == g
            assert np.all(alone[g].instance[~full] == -1), where
            assert _iou(full, d["full"][g]) >= 0.98, where
            # BOP's visibility test (delta 15 mm, holes count as visible) on the alone render
            vis_bop = full & ((np.abs(alone[g].depth_m - dataset_depth) < 0.015) | (dataset_depth == 0))
            visible = scene.instance == g
            if d["visib_fract"][g] >= 0.1:
                assert _iou(vis_bop, d["visib"][g]) >= 0.98, where
                # winning the z-test implies BOP-visible (the tolerance only adds pixels)
                assert (visible & ~d["visib"][g]).sum() <= 0.005 * visible.sum(), where
            # where the instance is visible and the sensor saw it, rendered = dataset depth
            sel = visible & d["visib"][g] & (dataset_depth > 0)
            if sel.sum() > 100:
                assert np.median(np.abs(scene.depth_m[sel] - dataset_depth[sel])) < 1e-4, where
            # the alone depth equals the scene depth wherever the instance wins
            np.testing.assert_allclose(alone[g].depth_m[visible], scene.depth_m[visible], atol=5e-6)

        # face ids: every pixel's back-projected point lies on the plane of its decoded face
        v, u = np.nonzero(scene.instance >= 0)
        Z = scene.depth_m[v, u].astype(np.float64)
        K = d["K"]
        pts = np.stack([(u - K[0, 2]) * Z / K[0, 0], (v - K[1, 2]) * Z / K[1, 1], Z], axis=1)
        for g, (obj_id, R, t) in enumerate(d["objects"]):
            sel = scene.instance[v, u] == g
            if not sel.any():
                continue
            m = models[obj_id]
            face = scene.face[v[sel], u[sel]]
            assert face.min() >= 0 and face.max() < len(m.faces)
            a, b, c = (m.vertices[m.faces[face, k]] @ R.T + t for k in range(3))
            normal = np.cross(b - a, c - a)
            normal /= np.linalg.norm(normal, axis=1, keepdims=True)
            dist = np.abs(np.sum((pts[sel] - a) * normal, axis=1))
            assert np.quantile(dist, 0.99) < 1e-5 and np.median(dist) < 1e-6, f"image {im} gt {g}"


def test_cropped_window_renders_the_same_pixels_as_the_full_image(bop):
    models, images = bop
    d = images[2]
    outs = []
    for crop in (True, False):
        with PybulletRenderer(crop_to_objects=crop) as r:
            for obj_id, m in models.items():
                r.add_mesh(obj_id, m.vertices, m.faces)
            outs.append(r.render(d["K"], 640, 480, d["objects"], face_ids=True))
    cropped, full = outs
    np.testing.assert_array_equal(cropped.instance, full.instance)
    # a ray through a shared edge may pick either face, as float rounding has it
    assert np.mean(cropped.face == full.face) > 0.999
    np.testing.assert_allclose(cropped.depth_m, full.depth_m, atol=5e-6)


def test_obj_file_path_for_big_meshes_matches_the_in_memory_path(bop, tmp_path, monkeypatch):
    import tempfile

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))  # where the renderer's files go
    models, images = bop
    d = images[1]
    objs = [o for o in d["objects"] if o[0] in (2, 3)]
    K = d["K"] * np.array([[0.25], [0.25], [1.0]])  # 160x120 view of the same scene
    K[0, 2], K[1, 2] = (d["K"][0, 2] + 0.5) * 0.25 - 0.5, (d["K"][1, 2] + 0.5) * 0.25 - 0.5
    outs = []
    for limit in (3, 131072):  # 3: every mesh goes through an OBJ file
        with PybulletRenderer(max_inline_vertices=limit) as r:
            for obj_id in (2, 3):
                r.add_mesh(obj_id, models[obj_id].vertices, models[obj_id].faces, double_sided=(obj_id == 3))
            outs.append(r.render(K, 160, 120, objs, face_ids=True))
            assert list(tmp_path.iterdir()) == []  # the OBJ and texture files are read and gone
    via_obj, inline = outs
    assert (inline.instance >= 0).sum() > 1000
    np.testing.assert_array_equal(via_obj.instance, inline.instance)
    np.testing.assert_array_equal(via_obj.face, inline.face)
    np.testing.assert_allclose(via_obj.depth_m, inline.depth_m, atol=5e-6)


# --------------------------------------------------------------------------------------------
# appearance
# --------------------------------------------------------------------------------------------
def test_vertex_colours_flat_shade_each_face_with_the_mean_of_its_corners():
    # corners 0 and 2 black; face 0 = (0, 2, 1) -> mean (240, 30, 0) / 3, face 1 = (0, 3, 2) -> (0, 30, 240) / 3
    colors = np.array([[0, 0, 0], [240, 30, 0], [0, 0, 0], [0, 30, 240]], np.uint8)
    K = np.array([[100.0, 0.0, 19.5], [0.0, 100.0, 19.5], [0.0, 0.0, 1.0]])
    with PybulletRenderer() as r:
        r.add_mesh(1, QUAD_V * 0.05, QUAD_F, vertex_colors=colors)
        albedo = Light(ambient=1.0, diffuse=0.0, specular=0.0)
        out = r.render(K, 40, 40, [(1, EYE, np.array([0.0, 0.0, 0.5]))], rgb=True, face_ids=True, light=albedo)
    # at 0.5 m the quad spans u, v in 19.5 +- 10; (u=27, v=12): x > y -> face 0
    assert out.face[12, 27] == 0 and out.face[27, 12] == 1
    np.testing.assert_array_equal(out.rgb[12, 27], [80, 10, 0])
    np.testing.assert_array_equal(out.rgb[27, 12], [0, 10, 80])
    assert not out.rgb[out.instance < 0].any() and not out.rgb[0, 0].any()


def test_headlight_brightens_faces_that_face_the_camera():
    K = np.array([[100.0, 0.0, 19.5], [0.0, 100.0, 19.5], [0.0, 0.0, 1.0]])
    objs = [(1, EYE, np.array([0.0, 0.0, 0.5]))]
    with _quad_renderer(0.05) as r:
        front = r.render(
            K, 40, 40, objs, rgb=True, light=Light(direction=(0.0, 0.0, -1.0), ambient=0.2, diffuse=0.8, specular=0.0)
        )
        back = r.render(
            K, 40, 40, objs, rgb=True, light=Light(direction=(0.0, 0.0, 1.0), ambient=0.2, diffuse=0.8, specular=0.0)
        )
        # Lambert: a face tilted 30 deg about x gets cos 30 of the headlight's diffuse term
        a = np.deg2rad(30.0)
        R = np.array([[1.0, 0.0, 0.0], [0.0, np.cos(a), -np.sin(a)], [0.0, np.sin(a), np.cos(a)]])
        tilted = r.render(
            K, 40, 40, [(1, R, objs[0][2])], rgb=True, light=Light(ambient=0.0, diffuse=1.0, specular=0.0)
        )
    # default grey 178: lit 178 * (0.2 + 0.8) = 178, unlit 178 * 0.2 = 35.6; the headlight
    # lies on the z axis, where TinyRenderer's own light frame degenerates (see _light_direction)
    assert abs(int(front.rgb[20, 20, 0]) - 178) <= 1 and abs(int(back.rgb[20, 20, 0]) - 36) <= 1
    assert abs(int(tilted.rgb[20, 20, 0]) - 178 * np.cos(a)) <= 1


def test_back_faces_are_culled_unless_double_sided():
    K = np.array([[100.0, 0.0, 19.5], [0.0, 100.0, 19.5], [0.0, 0.0, 1.0]])
    with PybulletRenderer() as r:
        r.add_mesh(1, QUAD_V * 0.05, QUAD_F[:, ::-1])  # facing away from the camera
        r.add_mesh(2, QUAD_V * 0.05, QUAD_F[:, ::-1], double_sided=True)
        one = r.render(K, 40, 40, [(1, EYE, np.array([0.0, 0.0, 0.5]))])
        two = r.render(K, 40, 40, [(2, EYE, np.array([0.0, 0.0, 0.5]))], face_ids=True)
    assert (one.instance >= 0).sum() == 0
    assert (two.instance == 0).sum() == 20 * 20
    np.testing.assert_allclose(two.depth_m[two.instance == 0], 0.5, atol=1e-6)
    assert two.face[12, 27] == 0 and two.face[27, 12] == 1  # the reversed copy keeps the face index


def test_the_same_mesh_twice_and_pooled_bodies_hidden_when_unused():
    K = np.array([[100.0, 0.0, 39.5], [0.0, 100.0, 19.5], [0.0, 0.0, 1.0]])
    left, right = (1, EYE, np.array([-0.1, 0.0, 0.5])), (1, EYE, np.array([0.1, 0.0, 0.5]))
    with _quad_renderer(0.02) as r:
        both = r.render(K, 80, 40, [left, right])
        assert (both.instance == 0).sum() == (both.instance == 1).sum() == 8 * 8
        assert both.instance[19, 19] == 0 and both.instance[19, 59] == 1
        only = r.render(K, 80, 40, [right])  # the second body of the pool must not show
        assert (only.instance == 0).sum() == 64 and (only.instance == 0)[19, 59]
        each = r.render_each(K, 80, 40, [left, right])
    assert [np.unique(o.instance).tolist() for o in each] == [[-1, 0], [-1, 1]]


# --------------------------------------------------------------------------------------------
# lifetime and errors
# --------------------------------------------------------------------------------------------
def test_renderers_coexist_with_their_own_meshes_and_close_independently():
    K = np.array([[100.0, 0.0, 19.5], [0.0, 100.0, 19.5], [0.0, 0.0, 1.0]])
    objs = [(1, EYE, np.array([0.0, 0.0, 0.5]))]
    small, big = _quad_renderer(0.02), _quad_renderer(0.05)
    assert isinstance(small, MeshRenderer) and isinstance(small.render(K, 40, 40, objs), RenderOutput)
    assert (small.render(K, 40, 40, objs).instance == 0).sum() == 8 * 8
    assert (big.render(K, 40, 40, objs).instance == 0).sum() == 20 * 20
    small.close()
    small.close()  # idempotent
    with pytest.raises(RuntimeError, match="closed"):
        small.render(K, 40, 40, objs)
    assert (big.render(K, 40, 40, objs).instance == 0).sum() == 20 * 20
    with big:
        pass
    with pytest.raises(RuntimeError, match="closed"):
        big.add_mesh(2, QUAD_V, QUAD_F)


def test_errors_name_the_argument(renderer):
    renderer.add_mesh(950, QUAD_V * 0.05, QUAD_F)
    K = np.array([[100.0, 0.0, 19.5], [0.0, 100.0, 19.5], [0.0, 0.0, 1.0]])
    ok = (950, EYE, np.array([0.0, 0.0, 0.5]))
    with pytest.raises(ValueError, match="K must be a 3x3"):
        renderer.render(K[:2], 40, 40, [ok])
    with pytest.raises(ValueError, match="width"):
        renderer.render(K, 0, 40, [ok])
    with pytest.raises(KeyError, match="mesh_id 951 is not registered"):
        renderer.render(K, 40, 40, [(951, EYE, np.zeros(3))])
    with pytest.raises(ValueError, match=r"objects\[0\] R_m2c is not a rotation"):
        renderer.render(K, 40, 40, [(950, 2 * EYE, np.zeros(3))])
    with pytest.raises(ValueError, match=r"objects\[1\] t_m2c"):
        renderer.render_each(K, 40, 40, [ok, (950, EYE, np.zeros(2))])
    with pytest.raises(ValueError, match="already registered"):
        renderer.add_mesh(950, QUAD_V, QUAD_F)
    with pytest.raises(ValueError, match="faces must index vertices"):
        renderer.add_mesh(952, QUAD_V, QUAD_F + 2)
    with pytest.raises(ValueError, match="vertex_colors must have shape"):
        renderer.add_mesh(953, QUAD_V, QUAD_F, vertex_colors=np.zeros((3, 3), np.uint8))
    with pytest.raises(TypeError, match="vertex_colors must be uint8"):
        renderer.add_mesh(954, QUAD_V, QUAD_F, vertex_colors=np.zeros((4, 3)))
    with pytest.raises(ValueError, match="near_m"):
        PybulletRenderer(near_m=1.0, far_m=0.5)
    with pytest.raises(TypeError, match="cannot be pickled"):
        pickle.dumps(renderer)
    assert not renderer.has_mesh(952) and renderer.has_mesh(950)
