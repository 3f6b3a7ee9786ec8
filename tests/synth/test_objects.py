"""Tests of uni6d.synth.objects: the default object set, user folders and the BOP model files."""

from __future__ import annotations

import json
import math
import pickle

import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree
from scipy.spatial.distance import pdist

from uni6d.geometry import axis_angle_to_matrix
from uni6d.models3d import ObjectModel, load_bop_models, load_mesh
from uni6d.synth.objects import (
    DEFAULT_OBJECT_NAMES,
    SynthObject,
    default_object_set,
    load_object_folder,
    write_bop_models,
)

from conftest import reference_path  # tests/conftest.py


@pytest.fixture(scope="module")
def objects() -> dict[str, SynthObject]:
    return {o.name: o for o in default_object_set()}


def _rot(axis, angle: float) -> np.ndarray:
    return axis_angle_to_matrix(np.asarray(axis, dtype=np.float64) * angle)


def _nn_distance(vertices: np.ndarray, R: np.ndarray, t=np.zeros(3)) -> np.ndarray:
    """(N,) distance from each transformed vertex to the nearest original vertex."""
    d, _ = cKDTree(vertices).query(vertices @ R.T + t)
    return d


def _max_edge(model: ObjectModel) -> float:
    v = model.vertices[model.faces]
    return float(np.max(np.linalg.norm(v - np.roll(v, 1, axis=1), axis=2)))


def _signed_volume(vertices: np.ndarray, faces: np.ndarray) -> float:
    v = vertices[faces]
    return float(np.einsum("ij,ij->i", v[:, 0], np.cross(v[:, 1], v[:, 2])).sum() / 6.0)


# --------------------------------------------------------------------------------------------
# Default set
# --------------------------------------------------------------------------------------------
def test_default_set_ids_names_sizes_and_centres(objects):
    listed = default_object_set()
    assert [o.obj_id for o in listed] == list(range(1, len(DEFAULT_OBJECT_NAMES) + 1))
    assert tuple(o.name for o in listed) == DEFAULT_OBJECT_NAMES
    assert 6 <= len(listed) <= 10
    for o in listed:
        m = o.model
        assert m.obj_id == o.obj_id and len(m.faces) > 0 and np.all(np.isfinite(m.vertices))
        assert 0.05 <= m.bbox_size.max() <= 0.25, (o.name, m.bbox_size)
        np.testing.assert_allclose(m.bbox_min + m.bbox_size / 2, 0.0, atol=1e-6, err_msg=o.name)
        assert o.vertex_colors.shape == (len(m.vertices), 3) and o.vertex_colors.dtype == np.uint8
        assert o.mass_kg > 0 and o.source
    np.testing.assert_allclose(objects["can"].model.bbox_size, [0.070, 0.070, 0.100], atol=1e-6)
    np.testing.assert_allclose(objects["brick"].model.bbox_size, [0.050, 0.075, 0.040], atol=1e-6)
    np.testing.assert_allclose(objects["ring"].model.bbox_size, [0.110, 0.110, 0.030], atol=1e-6)
    assert objects["duck"].model.bbox_size.max() == pytest.approx(0.090, abs=1e-6)
    # the duck stands z-up: its height (83.8 mm) exceeds its width (62.7 mm), as in bop_mini
    np.testing.assert_allclose(objects["duck"].model.bbox_size, [0.090, 0.0626838, 0.0837792], atol=1e-6)


def test_default_set_is_cached_and_read_only():
    first, second = default_object_set(), default_object_set()
    assert first is not second and all(a is b for a, b in zip(first, second))
    with pytest.raises(ValueError):
        first[0].vertex_colors[0, 0] = 1
    with pytest.raises(ValueError):
        first[0].model.vertices[0, 0] = 1.0


def test_objects_pickle_for_worker_processes(objects):
    duck = pickle.loads(pickle.dumps(objects["duck"]))
    np.testing.assert_array_equal(duck.model.vertices, objects["duck"].model.vertices)
    np.testing.assert_array_equal(duck.uv, objects["duck"].uv)
    assert (duck.texture_path, duck.mass_kg) == (objects["duck"].texture_path, objects["duck"].mass_kg)


def test_diameters_are_the_largest_vertex_distance(objects):
    for o in objects.values():
        assert o.model.diameter == pytest.approx(pdist(o.model.vertices).max(), abs=1e-12), o.name
    assert objects["can"].model.diameter == pytest.approx(math.hypot(0.070, 0.100), abs=1e-8)
    assert objects["brick"].model.diameter == pytest.approx(math.sqrt(0.05**2 + 0.075**2 + 0.04**2), abs=1e-8)
    assert objects["ring"].model.diameter == pytest.approx(0.110, abs=1e-8)  # opposite outer vertices


def test_faces_wind_outwards(objects):
    # Every object is geometrically closed (the mug's handle ends are buried in its wall).
    for o in objects.values():
        assert _signed_volume(o.model.vertices, o.model.faces) > 0, o.name


def test_every_default_object_renders_without_holes_from_six_views(objects):
    render = pytest.importorskip("uni6d.render")
    size = 96
    K = np.array([[110.0, 0.0, 47.5], [0.0, 110.0, 47.5], [0.0, 0.0, 1.0]])
    views = [
        np.eye(3),
        _rot([1, 0, 0], np.pi),
        _rot([1, 0, 0], np.pi / 2),
        _rot([1, 0, 0], -np.pi / 2),
        _rot([0, 1, 0], np.pi / 2),
        _rot([0, 1, 0], -np.pi / 2),
    ]
    culled, both = render.PybulletRenderer(), render.PybulletRenderer()
    try:
        for o in objects.values():
            m = o.model
            culled.add_mesh(o.obj_id, m.vertices, m.faces, o.vertex_colors)
            both.add_mesh(o.obj_id, m.vertices, m.faces, o.vertex_colors, double_sided=True)
            t = np.array([0.0, 0.0, 1.2 * m.diameter / (size / K[0, 0])])
            for R in views:
                a = culled.render(K, size, size, [(o.obj_id, R, t)])
                b = both.render(K, size, size, [(o.obj_id, R, t)])
                fg = b.instance >= 0
                assert fg.sum() > 200, o.name
                # A face wound inwards, or a hole, shows as a pixel the culled render misses or
                # sees deeper; silhouette pixels are left out (grazing faces flip either way).
                inner = fg.copy()
                inner[1:-1, 1:-1] &= fg[:-2, 1:-1] & fg[2:, 1:-1] & fg[1:-1, :-2] & fg[1:-1, 2:]
                assert np.all(a.instance[inner] >= 0), o.name
                np.testing.assert_allclose(a.depth_m[inner], b.depth_m[inner], atol=1e-5, err_msg=o.name)
    finally:
        culled.close()
        both.close()


def test_listed_discrete_symmetries_map_shape_and_colour_onto_themselves(objects):
    brick = objects["brick"].model
    assert len(brick.symmetries_discrete) == 3
    expected = [np.diag([1.0, -1, -1, 1]), np.diag([-1.0, 1, -1, 1]), np.diag([-1.0, -1, 1, 1])]
    for T, E in zip(brick.symmetries_discrete, expected):
        np.testing.assert_array_equal(T, E)
    np.testing.assert_array_equal(objects["wedge"].model.symmetries_discrete[0], np.diag([-1.0, -1, 1, 1]))
    n_checked = 0
    for o in objects.values():
        v = o.model.vertices
        # exact for the procedural ring and the unit-cube brick; the wedge's OBJ holds 1 um
        tol = 2e-6 if o.name == "wedge" else 1e-7
        for T in o.model.symmetries_discrete:
            d, nearest = cKDTree(v).query(v @ T[:3, :3].T + T[:3, 3])
            assert d.max() < tol, (o.name, d.max())
            np.testing.assert_array_equal(o.vertex_colors[nearest], o.vertex_colors, err_msg=o.name)
            n_checked += 1
    assert n_checked == 5  # brick x 3, ring x 1, wedge x 1


def test_continuous_symmetries_hold_to_the_tessellation(objects):
    for name in ("can", "ring"):
        m = objects[name].model
        assert len(m.symmetries_continuous) == 1
        np.testing.assert_array_equal(m.symmetries_continuous[0]["axis"], [0.0, 0.0, 1.0])
        np.testing.assert_array_equal(m.symmetries_continuous[0]["offset"], [0.0, 0.0, 0.0])
        # Any rotation about z moves a vertex at most half a section from a vertex: 2 r sin(pi / 2n).
        r_max = np.linalg.norm(m.vertices[:, :2], axis=1).max()
        n_sections = 40 if name == "can" else 64
        bound = 2 * r_max * math.sin(math.pi / (2 * n_sections)) + 1e-7
        assert bound < 0.6 * _max_edge(m)
        for angle in (0.1, 0.77, 1.9, 3.0):
            assert _nn_distance(m.vertices, _rot([0, 0, 1], angle)).max() <= bound, (name, angle)
    # The same test fails for an object without the symmetry.
    mug = objects["mug"].model
    assert _nn_distance(mug.vertices, _rot([0, 0, 1], 0.77)).max() > 0.02


def test_can_colours_depend_on_height_only_and_break_the_flip(objects):
    can = objects["can"]
    v, c = can.model.vertices, can.vertex_colors
    # Rotation invariance of the colours: every face has one colour, and faces at the same
    # height and of the same kind (cap or side) have the same one, whatever their angle.
    f = can.model.faces
    face_colors = c[f]  # (F, 3 corners, 3)
    assert np.all(face_colors == face_colors[:, :1])
    tri = v[f]
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    is_cap = np.abs(normal[:, 2]) > 0.5 * np.linalg.norm(normal, axis=1)
    keys = np.column_stack([np.round(tri[:, :, 2].mean(axis=1), 7), is_cap])
    groups = np.unique(keys, axis=0)
    assert len(groups) > 10
    for key in groups:
        at = np.all(keys == key, axis=1)
        assert at.sum() >= 40 and len(np.unique(face_colors[at, 0], axis=0)) == 1
    # The flip about x maps the shape onto itself but not the colours: top lid silver, bottom gold.
    assert _nn_distance(v, _rot([1, 0, 0], np.pi)).max() < 1e-7
    top = v[:, 2] > 0.05 - 1e-9
    bottom = v[:, 2] < -0.05 + 1e-9
    cap_top = top & (np.linalg.norm(v[:, :2], axis=1) < 0.035 - 1e-6)
    cap_bottom = bottom & (np.linalg.norm(v[:, :2], axis=1) < 0.035 - 1e-6)
    assert np.all(c[cap_top] == [200, 200, 205]) and np.all(c[cap_bottom] == [217, 191, 51])
    assert not can.model.symmetries_discrete


def test_unannotated_flips_are_not_symmetries(objects):
    for name in ("duck", "mug", "bunny"):
        v = objects[name].model.vertices
        assert not objects[name].model.is_symmetric
        for axis in ([1, 0, 0], [0, 1, 0], [0, 0, 1]):
            assert _nn_distance(v, _rot(axis, np.pi)).max() > 0.005, (name, axis)
    # The brick's three flips are all: a quarter turn is not one (75 mm vs 50 mm sides).
    assert _nn_distance(objects["brick"].model.vertices, _rot([0, 0, 1], np.pi / 2)).max() > 0.01
    # The wedge tapers upwards: flips about horizontal axes are not symmetries.
    for axis in ([1, 0, 0], [0, 1, 0]):
        assert _nn_distance(objects["wedge"].model.vertices, _rot(axis, np.pi)).max() > 0.01, axis


def test_ring_symmetry_set_includes_the_flip_about_every_horizontal_axis(objects):
    ring = objects["ring"].model
    R, t = ring.symmetry_transformations()
    assert len(R) == 2 * 315  # {identity, flip about x} x 315 rotations about z
    np.testing.assert_allclose(t, 0.0, atol=1e-15)
    # The flip about y (Rz(pi) after Rx(pi)) is in the set to within half a step (315 is odd).
    cos = (np.einsum("sij,ij->s", R, np.diag([-1.0, 1.0, -1.0])) - 1) / 2
    assert np.arccos(np.clip(cos, -1, 1)).min() <= math.pi / 315 + 1e-9
    # Every transformation of the set maps the ring onto itself to within the tessellation.
    bound = 2 * 0.055 * math.sin(math.pi / 128) + 1e-7
    for k in range(0, len(R), 7):
        assert _nn_distance(ring.vertices, R[k], t[k]).max() <= bound, k


def test_masses_are_volume_times_density(objects):
    n, r, h = 40, 0.035, 0.100
    can_volume = 0.5 * n * r**2 * math.sin(2 * math.pi / n) * h  # the 40-gon prism
    assert objects["can"].mass_kg == pytest.approx(900.0 * can_volume, rel=1e-6)
    assert objects["brick"].mass_kg == pytest.approx(600.0 * 0.05 * 0.075 * 0.04, rel=1e-6)
    R, rr = 0.040, 0.015
    assert objects["ring"].mass_kg == pytest.approx(1100.0 * 2 * math.pi**2 * R * rr**2, rel=0.02)
    # The wedge is a prismatoid: V = h / 6 (A_bottom + 4 A_middle + A_top), from its corners.
    v = objects["wedge"].model.vertices
    bottom, top = v[v[:, 2] < v[:, 2].min() + 1e-9], v[v[:, 2] > v[:, 2].max() - 1e-9]
    size_b, size_t = np.ptp(bottom[:, :2], axis=0), np.ptp(top[:, :2], axis=0)
    middle = (size_b + size_t) / 2
    h = np.ptp(v[:, 2])
    wedge_volume = h / 6 * (np.prod(size_b) + 4 * np.prod(middle) + np.prod(size_t))
    assert objects["wedge"].mass_kg == pytest.approx(700.0 * wedge_volume, rel=1e-6)


def test_duck_and_mug_are_the_bop_mini_models(objects):
    models = reference_path("bop_mini", "models")
    for name, obj_id in (("duck", 2), ("mug", 3)):
        path = models / f"obj_{obj_id:06d}.ply"
        v, f = load_mesh(path, "mm")
        ours = objects[name]
        # the reference PLY is rounded to 1e-4 mm
        np.testing.assert_allclose(ours.model.vertices, v, atol=1e-7, rtol=0, err_msg=name)
        # The duck's texture seams are split vertices (same position, own uv). The order of the
        # copies comes from trimesh's OBJ loader and differs between CPUs (numpy's SIMD sorts
        # break ties differently: the reference was written on an AVX-512 Intel, where an AVX2
        # AMD swaps the copies of 394 of 4212 faces), so faces and colours are compared at the
        # face corners: the same position and the same colour at every corner.
        _, first = np.unique(v, axis=0, return_inverse=True)
        np.testing.assert_array_equal(first.reshape(-1)[ours.model.faces], first.reshape(-1)[f], err_msg=name)
        ref_colors = np.asarray(trimesh.load(path, process=False).visual.vertex_colors)[:, :3]
        np.testing.assert_array_equal(ours.vertex_colors[ours.model.faces], ref_colors[f], err_msg=name)


def test_duck_keeps_its_texture(objects):
    duck = objects["duck"]
    assert duck.texture_path is not None and duck.texture_path.name == "duckCM.png" and duck.texture_path.is_file()
    assert duck.uv.shape == (len(duck.model.vertices), 2)
    assert len(np.unique(duck.vertex_colors, axis=0)) > 20  # sampled from the image, not uniform
    assert all(o.texture_path is None and o.uv is None for o in objects.values() if o.name != "duck")


# --------------------------------------------------------------------------------------------
# User folder
# --------------------------------------------------------------------------------------------
def _box(extents_mm, centre_mm) -> trimesh.Trimesh:
    box = trimesh.creation.box(extents=extents_mm)
    box.apply_translation(centre_mm)
    return box


def test_folder_unit_conversion_keeps_the_model_frame(tmp_path):
    extents, centre = np.array([30.0, 50.0, 80.0]), np.array([10.0, -20.0, 5.0])  # mm
    loaded = {}
    for unit, per_mm, ext in (("mm", 1.0, ".ply"), ("cm", 0.1, ".obj"), ("m", 1e-3, ".ply")):
        folder = tmp_path / unit
        folder.mkdir()
        _box(extents * per_mm, centre * per_mm).export(folder / f"block{ext}")
        (o,) = load_object_folder(folder, unit)
        loaded[unit] = o
    for o in loaded.values():
        m = o.model
        np.testing.assert_allclose(m.bbox_size, extents * 1e-3, atol=1e-9)
        np.testing.assert_allclose(m.bbox_min + m.bbox_size / 2, centre * 1e-3, atol=1e-9)  # not re-centred
        assert m.diameter == pytest.approx(np.linalg.norm(extents) * 1e-3, abs=1e-9)
        assert o.mass_kg == pytest.approx(1000.0 * np.prod(extents) * 1e-9, rel=1e-6)
        assert o.name == "block" and o.obj_id == 1
    np.testing.assert_allclose(
        np.sort(loaded["mm"].model.vertices, axis=0), np.sort(loaded["m"].model.vertices, axis=0), atol=1e-9
    )


def test_folder_ids_follow_sorted_names_and_colours_come_from_the_file(tmp_path):
    coloured = _box([40.0, 40.0, 60.0], [0.0, 0.0, 0.0])
    coloured.visual.vertex_colors = np.tile([10, 200, 30, 255], (len(coloured.vertices), 1)).astype(np.uint8)
    coloured.export(tmp_path / "b_box.ply")
    _box([20.0, 60.0, 70.0], [0.0, 0.0, 0.0]).export(tmp_path / "a_box.obj")
    (tmp_path / "notes.txt").write_text("not a mesh")
    first, second = load_object_folder(tmp_path, "mm")
    assert (first.obj_id, first.name, second.obj_id, second.name) == (1, "a_box", 2, "b_box")
    assert np.all(second.vertex_colors == [10, 200, 30])
    assert np.all(first.vertex_colors == [217, 191, 51])  # palette colour of id 1
    assert first.source.endswith("a_box.obj")
    np.testing.assert_allclose(first.model.bbox_size, [0.020, 0.060, 0.070], atol=1e-9)


def test_folder_symmetries_json_is_read_in_the_folder_unit(tmp_path):
    # A 40 x 60 x 20 mm box centred at x = 10 mm: its symmetry about z passes through that centre.
    _box([40.0, 60.0, 20.0], [10.0, 0.0, 0.0]).export(tmp_path / "box.ply")
    flip_z = [-1, 0, 0, 20, 0, -1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1]  # x' = -x + 20 mm
    (tmp_path / "symmetries.json").write_text(
        json.dumps(
            {
                "box": {
                    "symmetries_discrete": [flip_z],
                    "symmetries_continuous": [],
                }
            }
        )
    )
    (o,) = load_object_folder(tmp_path, "mm")
    (T,) = o.model.symmetries_discrete
    np.testing.assert_allclose(T[:3, 3], [0.020, 0.0, 0.0], atol=1e-12)
    assert _nn_distance(o.model.vertices, T[:3, :3], T[:3, 3]).max() < 1e-9

    (c,) = load_object_folder(tmp_path, "mm", recentre=True)
    np.testing.assert_allclose(c.model.bbox_min + c.model.bbox_size / 2, 0.0, atol=1e-12)
    np.testing.assert_allclose(c.model.symmetries_discrete[0][:3, 3], 0.0, atol=1e-12)
    assert _nn_distance(c.model.vertices, c.model.symmetries_discrete[0][:3, :3]).max() < 1e-9

    # The argument overrides the file, per stem; a continuous offset follows the re-centring.
    cont = {"box": {"symmetries_continuous": [{"axis": [1, 0, 0], "offset": [10, 0, 0]}]}}
    (a,) = load_object_folder(tmp_path, "mm", symmetries=cont)
    assert not a.model.symmetries_discrete
    np.testing.assert_allclose(a.model.symmetries_continuous[0]["offset"], [0.010, 0.0, 0.0], atol=1e-12)
    (b,) = load_object_folder(tmp_path, "mm", symmetries=cont, recentre=True)
    np.testing.assert_allclose(b.model.symmetries_continuous[0]["offset"], 0.0, atol=1e-12)


def test_folder_rewinds_a_closed_inside_out_mesh(tmp_path):
    box = _box([30.0, 40.0, 50.0], [0.0, 0.0, 0.0])
    inverted = trimesh.Trimesh(box.vertices, box.faces[:, ::-1], process=False)
    inverted.export(tmp_path / "inverted.ply")
    (o,) = load_object_folder(tmp_path, "mm")
    assert _signed_volume(o.model.vertices, o.model.faces) == pytest.approx(30 * 40 * 50 * 1e-9, rel=1e-6)


def test_folder_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="missing_folder"):
        load_object_folder(tmp_path / "missing_folder", "mm")
    with pytest.raises(ValueError, match="unit must be one of"):
        load_object_folder(tmp_path, "inch")
    with pytest.raises(TypeError, match="unit"):
        load_object_folder(tmp_path, 1000)
    (tmp_path / "readme.txt").write_text("no meshes here")
    with pytest.raises(ValueError, match=r"holds no mesh file.*\.ply"):
        load_object_folder(tmp_path, "mm")
    _box([30.0, 30.0, 30.0], [0.0, 0.0, 0.0]).export(tmp_path / "cube.ply")
    with pytest.raises(ValueError, match="'cuub'"):
        load_object_folder(tmp_path, "mm", symmetries={"cuub": {"symmetries_discrete": []}})
    with pytest.raises(ValueError, match="unknown keys"):
        load_object_folder(tmp_path, "mm", symmetries={"cube": {"symmetries": []}})
    with pytest.raises(ValueError, match="density_kg_m3"):
        load_object_folder(tmp_path, "mm", density_kg_m3=-1.0)
    with pytest.raises(ValueError, match="n_points"):
        load_object_folder(tmp_path, "mm", n_points=0)
    trimesh.PointCloud(np.random.default_rng(0).random((10, 3))).export(tmp_path / "points.ply")
    with pytest.raises(ValueError, match="no faces"):
        load_object_folder(tmp_path, "mm")


# --------------------------------------------------------------------------------------------
# BOP model files
# --------------------------------------------------------------------------------------------
def test_write_bop_models_round_trip(tmp_path, objects):
    listed = default_object_set()
    out = write_bop_models(listed, tmp_path / "models")
    assert out == tmp_path / "models"
    back = load_bop_models(out)
    assert sorted(back) == [o.obj_id for o in listed]
    for o in listed:
        b = back[o.obj_id]
        # float32 mm in the file; the models are rounded to it, so the round trip is exact
        np.testing.assert_allclose(b.vertices, o.model.vertices, atol=1e-7, rtol=0, err_msg=o.name)
        np.testing.assert_array_equal(b.vertices, o.model.vertices)
        np.testing.assert_array_equal(b.faces, o.model.faces)
        assert b.diameter == pytest.approx(o.model.diameter, abs=1e-12)
        np.testing.assert_allclose(b.bbox_size, o.model.bbox_size, atol=1e-12)
        assert len(b.symmetries_discrete) == len(o.model.symmetries_discrete)
        for Tb, To in zip(b.symmetries_discrete, o.model.symmetries_discrete):
            np.testing.assert_allclose(Tb, To, atol=1e-12)
        assert len(b.symmetries_continuous) == len(o.model.symmetries_continuous)
        for sb, so in zip(b.symmetries_continuous, o.model.symmetries_continuous):
            np.testing.assert_allclose(sb["axis"], so["axis"])
            np.testing.assert_allclose(sb["offset"], so["offset"], atol=1e-12)
        # colours, read by another PLY reader
        ply = trimesh.load(out / f"obj_{o.obj_id:06d}.ply", process=False)
        raw = ply.metadata["_ply_raw"]["vertex"]["data"]
        np.testing.assert_array_equal(np.column_stack([raw["red"], raw["green"], raw["blue"]]), o.vertex_colors)
        normals = np.column_stack([raw["nx"], raw["ny"], raw["nz"]])
        np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0, atol=1e-5)
    info = json.loads((out / "models_info.json").read_text())
    assert info["1"]["symmetries_continuous"] == [{"axis": [0.0, 0.0, 1.0], "offset": [0.0, 0.0, 0.0]}]
    assert info["4"]["size_y"] == pytest.approx(75.0, abs=1e-4)
    assert info["4"]["diameter"] == pytest.approx(math.sqrt(50**2 + 75**2 + 40**2), abs=1e-4)


def test_written_normals_point_out_and_the_texture_travels(tmp_path, objects):
    out = write_bop_models([objects["brick"], objects["duck"]], tmp_path)
    brick = trimesh.load(out / "obj_000004.ply", process=False).metadata["_ply_raw"]["vertex"]["data"]
    n = np.column_stack([brick["nx"], brick["ny"], brick["nz"]])
    assert np.all(np.einsum("ij,ij->i", n, objects["brick"].model.vertices) > 0)  # a centred convex box
    duck_ply = out / "obj_000002.ply"
    header = duck_ply.read_bytes().split(b"end_header")[0].decode()
    assert "comment TextureFile obj_000002.png" in header and "texture_u" in header
    assert (out / "obj_000002.png").read_bytes() == objects["duck"].texture_path.read_bytes()
    uv = trimesh.load(duck_ply, process=False).visual.uv
    np.testing.assert_allclose(uv, objects["duck"].uv, atol=1e-6)
    assert sorted(json.loads((out / "models_info.json").read_text())) == ["2", "4"]


def test_a_written_models_folder_reads_back_as_a_user_folder(tmp_path, objects):
    out = write_bop_models([objects["can"], objects["duck"]], tmp_path)
    can, duck = load_object_folder(out, "mm")  # obj_000001.ply, obj_000002.ply; json and png ignored
    assert (can.name, duck.name) == ("obj_000001", "obj_000002")
    np.testing.assert_array_equal(can.model.vertices, objects["can"].model.vertices)
    np.testing.assert_array_equal(can.vertex_colors, objects["can"].vertex_colors)
    assert duck.texture_path == out / "obj_000002.png"
    np.testing.assert_allclose(duck.uv, objects["duck"].uv, atol=1e-6)
    np.testing.assert_array_equal(duck.vertex_colors, objects["duck"].vertex_colors)
    assert duck.mass_kg == pytest.approx(1000.0 / 300.0 * objects["duck"].mass_kg, rel=1e-9)


def test_write_bop_models_errors(tmp_path, objects):
    with pytest.raises(ValueError, match="distinct obj_ids"):
        write_bop_models([objects["can"], objects["can"]], tmp_path)
    with pytest.raises(TypeError, match=r"objects\[1\]"):
        write_bop_models([objects["can"], objects["can"].model], tmp_path)
    with pytest.raises(TypeError, match="sequence of SynthObject"):
        write_bop_models(objects["can"], tmp_path)
    with pytest.raises(ValueError, match="at least one"):
        write_bop_models([], tmp_path)


def test_synth_object_checks_its_fields(objects):
    can = objects["can"]
    fields = dict(obj_id=1, name="can", model=can.model, vertex_colors=can.vertex_colors, mass_kg=0.3, source="test")
    assert SynthObject(**fields).mass_kg == 0.3
    with pytest.raises(ValueError, match="differs from model.obj_id"):
        SynthObject(**{**fields, "obj_id": 2})
    with pytest.raises(TypeError, match="uint8"):
        SynthObject(**{**fields, "vertex_colors": can.vertex_colors.astype(np.float32)})
    with pytest.raises(ValueError, match="one RGB per vertex"):
        SynthObject(**{**fields, "vertex_colors": can.vertex_colors[:-1]})
    with pytest.raises(ValueError, match="texture_path and uv go together"):
        SynthObject(**{**fields, "uv": np.zeros((len(can.model.vertices), 2))})
    with pytest.raises(ValueError, match="mass_kg"):
        SynthObject(**{**fields, "mass_kg": 0.0})
