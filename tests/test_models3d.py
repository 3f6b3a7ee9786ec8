"""Tests of uni6d.models3d: mesh loading, points, diameter, bbox, symmetries, BOP models."""

from __future__ import annotations

import dataclasses
import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial import cKDTree

from uni6d.models3d import (
    ObjectModel,
    compute_bbox,
    compute_diameter,
    farthest_point_sampling,
    load_bop_models,
    load_mesh,
    load_models_info,
    sample_points,
    symmetry_transformations,
)

from conftest import REFERENCE, reference_path  # tests/conftest.py

BOP_MODELS = REFERENCE / "bop_mini" / "models"


def _distance_to_mesh(points: np.ndarray, vertices: np.ndarray, faces: np.ndarray, chunk: int = 256) -> np.ndarray:
    """Exact point-to-triangle-mesh distance by brute force: (P,) m (trimesh.proximity needs rtree)."""
    a, b, c = (vertices[faces[:, k]] for k in range(3))
    n = np.cross(b - a, c - a)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    edges = ((a, b), (b, c), (c, a))
    out = np.empty(len(points))
    for s in range(0, len(points), chunk):
        p = points[s : s + chunk, None, :]
        d = np.sum((p - a) * n, axis=-1)  # signed distance to each face plane
        q = p - d[..., None] * n
        inside = np.ones(d.shape, bool)
        for u, v in edges:
            inside &= np.sum(np.cross(v - u, q - u) * n, axis=-1) >= -1e-15
        best = np.where(inside, np.abs(d), np.inf)
        for u, v in edges:  # projection outside: the closest point is on an edge
            e = v - u
            w = np.clip(np.sum((p - u) * e, axis=-1) / np.sum(e * e, axis=-1), 0.0, 1.0)
            best = np.minimum(best, np.linalg.norm(p - (u + w[..., None] * e), axis=-1))
        out[s : s + chunk] = best.min(axis=1)
    return out


def _read_ascii_ply_xyz_mm(path: Path) -> np.ndarray:
    """Vertex x, y, z of an ascii PLY, parsed independently of trimesh."""
    lines = path.read_text().splitlines()
    n_vert = next(int(l.split()[2]) for l in lines if l.startswith("element vertex"))
    start = lines.index("end_header") + 1
    return np.array([[float(x) for x in l.split()[:3]] for l in lines[start : start + n_vert]])


def _box_mesh(ex: float, ey: float, ez: float) -> tuple[np.ndarray, np.ndarray]:
    """Axis-aligned box centred at 0 with the given extents (m): 8 vertices, 12 triangles."""
    v = np.array([[x, y, z] for x in (-ex / 2, ex / 2) for y in (-ey / 2, ey / 2) for z in (-ez / 2, ez / 2)])
    f = np.array(
        [
            [0, 1, 3],
            [0, 3, 2],
            [4, 6, 7],
            [4, 7, 5],  # x = -/+
            [0, 4, 5],
            [0, 5, 1],
            [2, 3, 7],
            [2, 7, 6],  # y = -/+
            [0, 2, 6],
            [0, 6, 4],
            [1, 5, 7],
            [1, 7, 3],  # z = -/+
        ]
    )
    return v, f


# ------------------------------------------------------------------------------ diameter, bbox
def test_unit_cube_diameter_is_space_diagonal():
    cube = np.array([[x, y, z] for x in (0.0, 1.0) for y in (0.0, 1.0) for z in (0.0, 1.0)])
    expected = math.sqrt(1.0**2 + 1.0**2 + 1.0**2)
    assert compute_diameter(cube) == pytest.approx(expected, abs=1e-15)
    assert compute_diameter(cube, brute_force_max_points=0) == pytest.approx(expected, abs=1e-15)
    assert compute_diameter(np.array([[0.3, 0.2, 0.1]])) == 0.0


def test_diameter_hull_path_equals_brute_force_on_large_sets():
    rng = np.random.default_rng(0)
    ball = rng.normal(size=(5000, 3)) * np.array([0.05, 0.03, 0.02])
    assert compute_diameter(ball) == compute_diameter(ball, brute_force_max_points=10**9)
    # Flat set (no 3D hull): falls back to all pairs. 5000 points on a circle of r = 0.04 m,
    # an even count, so opposite points are exactly 2 r apart.
    theta = 2.0 * np.pi * np.arange(5000) / 5000
    circle = np.stack([0.04 * np.cos(theta), 0.04 * np.sin(theta), np.zeros_like(theta)], axis=1)
    assert compute_diameter(circle) == pytest.approx(2 * 0.04, abs=1e-15)


def test_diameter_matches_bop_toolkit_reference():
    ref = np.load(reference_path("metrics.npz"))
    for k in range(int(ref["n_cases"])):
        pts = ref[f"pts_{k:02d}"]
        expected = float(ref["diameter"][k])
        assert compute_diameter(pts) == pytest.approx(expected, abs=1e-9, rel=1e-9), k
        assert compute_diameter(pts, brute_force_max_points=0) == pytest.approx(expected, abs=1e-9, rel=1e-9), k


def test_bbox_of_known_points():
    pts = np.array([[0.1, -0.2, 0.3], [-0.05, 0.4, 0.0], [0.02, 0.0, -0.1]])
    lo, size = compute_bbox(pts)
    np.testing.assert_allclose(lo, [-0.05, -0.2, -0.1], atol=1e-15)
    np.testing.assert_allclose(size, [0.1 + 0.05, 0.4 + 0.2, 0.3 + 0.1], atol=1e-15)


# ------------------------------------------------------------------------------ sampling
def test_sample_points_on_box_surface_area_weighted_and_deterministic():
    ex, ey, ez = 0.1, 0.2, 0.3
    v, f = _box_mesh(ex, ey, ez)
    pts = sample_points(v, f, 4000, seed=3)
    assert pts.shape == (4000, 3)
    np.testing.assert_array_equal(pts, sample_points(v, f, 4000, seed=3))
    assert not np.array_equal(pts, sample_points(v, f, 4000, seed=4))
    half = np.array([ex, ey, ez]) / 2
    # Inside the box and on one of its faces.
    assert np.all(np.abs(pts) <= half + 1e-12)
    assert np.max(np.min(np.abs(np.abs(pts) - half), axis=1)) < 1e-12
    # Share on the two z faces = their area / total area = 2 ex ey / (2 (ex ey + ex ez + ey ez)).
    on_z = np.abs(np.abs(pts[:, 2]) - ez / 2) < 1e-12
    expected = ex * ey / (ex * ey + ex * ez + ey * ez)
    assert abs(on_z.mean() - expected) < 0.03  # 5 sigma of a binomial with n = 4000


def test_sample_points_uniform_inside_a_triangle():
    v = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    pts = sample_points(v, np.array([[0, 1, 2]]), 20000, seed=0)
    # Uniform density: the mean is the centroid (1/3, 1/3), and the corner triangle x + y < 1/2
    # (similar, scale 1/2) holds (1/2)^2 = 1/4 of the samples.
    np.testing.assert_allclose(pts.mean(axis=0), [1 / 3, 1 / 3, 0.0], atol=0.01)
    assert abs(np.mean(pts[:, 0] + pts[:, 1] < 0.5) - 0.25) < 0.015
    assert np.all(pts[:, :2] >= 0) and np.all(pts[:, 0] + pts[:, 1] <= 1 + 1e-12) and np.all(pts[:, 2] == 0)


def test_sample_points_lie_on_a_real_mesh():
    v, f = load_mesh(reference_path(BOP_MODELS / "obj_000002.ply"), unit="mm")
    pts = sample_points(v, f, 100, seed=0)
    assert _distance_to_mesh(pts, v, f).max() < 1e-12
    # Not just the vertices: uniform surface samples are almost surely off them.
    assert cKDTree(v).query(pts)[0].min() > 1e-9


def test_sample_points_without_faces_is_a_vertex_subset():
    v = np.arange(30, dtype=float).reshape(10, 3) * 0.01
    sub = sample_points(v, None, 4, seed=1)
    assert sub.shape == (4, 3)
    assert len({tuple(r) for r in sub}) == 4
    assert all(any(np.array_equal(r, x) for x in v) for r in sub)
    more = sample_points(v, np.zeros((0, 3), int), 13, seed=1)  # n > N: every vertex appears
    assert more.shape == (13, 3)
    assert {tuple(r) for r in more} == {tuple(r) for r in v}


def test_farthest_point_sampling_on_a_line():
    pts = np.stack([np.arange(10.0), np.zeros(10), np.zeros(10)], axis=1)
    # 0, then the far end 9, then the middle (4 and 5 tie at distance 4: lowest index).
    np.testing.assert_array_equal(farthest_point_sampling(pts, 3), [0, 9, 4])
    np.testing.assert_array_equal(farthest_point_sampling(pts, 2, start_index=6), [6, 0])


# ------------------------------------------------------------------------------ symmetries
def test_symmetry_transformations_match_bop_toolkit_reference():
    ref = np.load(reference_path("metrics.npz"))
    cases = json.loads(reference_path("metrics_cases.json").read_text())["cases"]
    n_sym = 0
    for case in cases:
        R, t = symmetry_transformations(case["model_info_symmetries"], max_sym_disc_step=0.01)
        R_ref, t_ref = ref[f"syms_R_{case['key']}"], ref[f"syms_t_{case['key']}"]
        assert R.shape == R_ref.shape and t.shape == t_ref.shape, case["symmetry_name"]
        np.testing.assert_allclose(R, R_ref, rtol=0, atol=1e-12)
        np.testing.assert_allclose(t, t_ref, rtol=0, atol=1e-12)
        n_sym += case["symmetric_object"]
    assert n_sym >= 5  # the continuous, offset, combined and discrete cases were all compared


def test_continuous_symmetry_by_hand():
    offset = [0.012, -0.007, 0.02]
    R, t = symmetry_transformations({"symmetries_continuous": [{"axis": [0, 0, 2.0], "offset": offset}]}, 0.5)
    assert R.shape == (7, 3, 3)  # ceil(pi / 0.5) = 7 steps, identity included
    np.testing.assert_array_equal(R[0], np.eye(3))
    a = 2 * 2 * np.pi / 7  # entry 2 = two steps of 2 pi / 7 about +z
    np.testing.assert_allclose(R[2], [[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]], atol=1e-15)
    # Every rotation keeps the axis point fixed: R offset + t = offset.
    np.testing.assert_allclose(R @ offset + t, np.tile(offset, (7, 1)), atol=1e-15)
    # Discrete (outer) x continuous (inner): R = R_cont @ R_disc, t = R_cont t_disc + t_cont.
    flip = np.diag([1.0, -1.0, -1.0, 1.0])
    flip[:3, 3] = [0.0, 0.0, 0.01]
    R2, t2 = symmetry_transformations(
        {
            "symmetries_discrete": [flip.reshape(-1).tolist()],
            "symmetries_continuous": [{"axis": [0, 0, 1], "offset": [0, 0, 0]}],
        },
        0.5,
    )
    assert R2.shape == (14, 3, 3)
    np.testing.assert_allclose(R2[7 + 2], R[2] @ flip[:3, :3], atol=1e-15)
    np.testing.assert_allclose(t2[7 + 2], R[2] @ [0.0, 0.0, 0.01], atol=1e-15)


def test_symmetry_transformations_without_symmetries_is_identity():
    R, t = symmetry_transformations({"diameter": 0.1})
    np.testing.assert_array_equal(R, np.eye(3)[None])
    np.testing.assert_array_equal(t, np.zeros((1, 3)))


def test_symmetry_transformations_errors():
    flip_mm = np.diag([1.0, -1.0, -1.0, 1.0])
    flip_mm[:3, 3] = [0.0, 0.0, 40.0]  # 40 mm, not metres
    with pytest.raises(ValueError, match="millimetres"):
        symmetry_transformations({"symmetries_discrete": [flip_mm.reshape(-1).tolist()]})
    with pytest.raises(ValueError, match="16 numbers"):
        symmetry_transformations({"symmetries_discrete": [[1.0, 0.0, 0.0]]})
    with pytest.raises(ValueError, match="non-zero"):
        symmetry_transformations({"symmetries_continuous": [{"axis": [0, 0, 0], "offset": [0, 0, 0]}]})
    with pytest.raises(ValueError, match="max_sym_disc_step"):
        symmetry_transformations({}, max_sym_disc_step=0.0)
    with pytest.raises(TypeError, match="model_info"):
        symmetry_transformations([1, 2])


# ------------------------------------------------------------------------------ mesh files
def test_load_mesh_units_and_vertices():
    ply = reference_path(BOP_MODELS / "obj_000004.ply")
    v_mm_file = _read_ascii_ply_xyz_mm(ply)
    v_m, faces = load_mesh(ply, unit="mm")
    v_as_m, _ = load_mesh(ply, unit="m")
    v_cm, _ = load_mesh(ply, unit="cm")
    np.testing.assert_allclose(v_m, v_mm_file / 1000.0, rtol=0, atol=1e-7)  # float32 PLY: 1e-4 mm
    np.testing.assert_allclose(v_as_m, v_m * 1000.0, rtol=1e-15)
    np.testing.assert_allclose(v_cm, v_m * 10.0, rtol=1e-15)
    assert faces.shape == (1152, 3) and faces.dtype == np.int64


def test_load_mesh_concatenates_multi_part_obj(tmp_path):
    (tmp_path / "two.mtl").write_text("newmtl red\nKd 1 0 0\nnewmtl blue\nKd 0 0 1\n")
    (tmp_path / "two.obj").write_text(
        "mtllib two.mtl\no first\nv 0 0 0\nv 10 0 0\nv 0 10 0\nusemtl red\nf 1 2 3\n"
        "o second\nv 0 0 50\nv 10 0 50\nv 0 10 50\nusemtl blue\nf 4 5 6\n"
    )
    v, f = load_mesh(tmp_path / "two.obj", unit="mm")
    assert f.shape == (2, 3)
    expected = {
        (0.0, 0.0, 0.0),
        (0.01, 0.0, 0.0),
        (0.0, 0.01, 0.0),
        (0.0, 0.0, 0.05),
        (0.01, 0.0, 0.05),
        (0.0, 0.01, 0.05),
    }
    assert {tuple(np.round(r, 12)) for r in v} == expected
    # Faces still index triangles of one part each (z is constant within a face).
    assert np.all(np.ptp(v[f][:, :, 2], axis=1) == 0)


def test_load_mesh_point_cloud_ply_has_no_faces(tmp_path):
    p = tmp_path / "cloud.ply"
    p.write_text(
        "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
        "end_header\n1 2 3\n4 5 6\n7 8 9\n"
    )
    v, f = load_mesh(p, unit="mm")
    assert f is None
    np.testing.assert_allclose(v, np.arange(1, 10).reshape(3, 3) * 1e-3, rtol=1e-15)


def test_load_mesh_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="nope.ply"):
        load_mesh(tmp_path / "nope.ply", unit="mm")
    (tmp_path / "m.stl").write_text("solid x\nendsolid x\n")
    with pytest.raises(ValueError, match=r"m\.stl.*unsupported extension"):
        load_mesh(tmp_path / "m.stl", unit="mm")
    (tmp_path / "empty.obj").write_text("# nothing here\n")
    with pytest.raises(ValueError, match=r"empty\.obj is empty"):
        load_mesh(tmp_path / "empty.obj", unit="mm")
    ply = reference_path(BOP_MODELS / "obj_000004.ply")
    with pytest.raises(ValueError, match="unit must be one of"):
        load_mesh(ply, unit="inch")
    with pytest.raises(TypeError, match="unit must be a str"):
        load_mesh(ply, unit=None)


# ------------------------------------------------------------------------------ BOP models
def test_load_models_info_converts_mm_to_m(tmp_path):
    info = load_models_info(reference_path(BOP_MODELS / "models_info.json"))
    assert sorted(info) == [1, 2, 3, 4]
    assert info[1]["diameter"] == pytest.approx(122.06558191988437e-3, abs=1e-15)
    assert info[2]["min_y"] == pytest.approx(-31.3419e-3, abs=1e-15)
    assert info[3]["size_y"] == pytest.approx(121.633e-3, abs=1e-15)
    assert len(info[4]["symmetries_discrete"]) == 3
    # Translations and offsets are converted, rotations and axes are not.
    raw = {
        "7": {
            "diameter": 100.0,
            "symmetries_discrete": [[-1, 0, 0, 20, 0, -1, 0, -10, 0, 0, 1, 0, 0, 0, 0, 1]],
            "symmetries_continuous": [{"axis": [0, 0, 1], "offset": [12, -7, 20]}],
        }
    }
    p = tmp_path / "models_info.json"
    p.write_text(json.dumps(raw))
    conv = load_models_info(p)[7]
    np.testing.assert_allclose(
        conv["symmetries_discrete"][0], [-1, 0, 0, 0.02, 0, -1, 0, -0.01, 0, 0, 1, 0, 0, 0, 0, 1], atol=1e-15
    )
    np.testing.assert_allclose(conv["symmetries_continuous"][0]["offset"], [0.012, -0.007, 0.02], atol=1e-15)
    assert conv["symmetries_continuous"][0]["axis"] == [0, 0, 1]
    R, t = symmetry_transformations(conv)  # the converted entry feeds straight in
    assert R.shape == (2 * 315, 3, 3)


@pytest.mark.parametrize(
    "content, message",
    [
        ("{not json", "not valid JSON"),
        ("[1, 2]", "JSON object"),
        ('{"one": {}}', "integer ids"),
        ('{"1": {"diameter": "big"}}', "diameter must be a finite number"),
        ('{"1": {"symmetries_discrete": [[1, 0]]}}', "16 numbers"),
    ],
)
def test_load_models_info_malformed_names_file(tmp_path, content, message):
    p = tmp_path / "bad_models_info.json"
    p.write_text(content)
    with pytest.raises(ValueError, match=message) as err:
        load_models_info(p)
    assert "bad_models_info.json" in str(err.value)


def test_load_bop_models_reference_objects():
    info_mm = json.loads(reference_path(BOP_MODELS / "models_info.json").read_text())
    models = load_bop_models(BOP_MODELS, n_points=200)
    assert sorted(models) == [1, 2, 3, 4]
    for obj_id, m in models.items():
        mm = info_mm[str(obj_id)]
        assert m.obj_id == obj_id and m.name == f"obj_{obj_id:06d}"
        v_file = _read_ascii_ply_xyz_mm(BOP_MODELS / f"obj_{obj_id:06d}.ply")
        # The PLY declares float32 vertices: 1e-4 mm (MANIFEST), not the text's float64 digits.
        np.testing.assert_allclose(m.vertices, v_file / 1000.0, rtol=0, atol=1e-7)
        assert m.diameter == pytest.approx(mm["diameter"] / 1000.0, abs=1e-6)
        assert compute_diameter(m.vertices) == pytest.approx(mm["diameter"] / 1000.0, abs=1e-6)
        np.testing.assert_allclose(m.bbox_min, [mm["min_x"] / 1e3, mm["min_y"] / 1e3, mm["min_z"] / 1e3], atol=1e-9)
        np.testing.assert_allclose(m.bbox_size, [mm["size_x"] / 1e3, mm["size_y"] / 1e3, mm["size_z"] / 1e3], atol=1e-9)
        assert m.points.shape == (200, 3)
        assert np.all((m.points >= m.bbox_min - 1e-12) & (m.points <= m.bbox_min + m.bbox_size + 1e-12))
    assert [models[i].is_symmetric for i in (1, 2, 3, 4)] == [True, False, False, True]
    assert models[2].symmetry_transformations()[0].shape == (1, 3, 3)
    sub = load_bop_models(BOP_MODELS, obj_ids=[4], n_points=10)
    assert list(sub) == [4]


def test_bop_brick_discrete_symmetries_map_the_model_onto_itself():
    brick = load_bop_models(reference_path(BOP_MODELS), obj_ids=[4], n_points=10)[4]
    R, t = brick.symmetry_transformations()
    assert R.shape == (4, 3, 3)
    tree = cKDTree(brick.vertices)
    for Ri, ti in zip(R, t):
        assert tree.query(brick.vertices @ Ri.T + ti)[0].max() < 1e-12
    # The check can fail: a 90 deg turn about z is not a symmetry of a 50 x 75 mm brick.
    Rz90 = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    assert tree.query(brick.vertices @ Rz90.T)[0].max() > 0.005


def test_bop_can_continuous_symmetry_keeps_the_model_on_its_surface():
    can = load_bop_models(reference_path(BOP_MODELS), obj_ids=[1], n_points=10)[1]
    R, t = can.symmetry_transformations()
    assert R.shape == (315, 3, 3)
    verts = can.vertices[::10]
    moved = np.concatenate([verts @ R[i].T + t[i] for i in (1, 60, 157, 250, 314)])
    # A 40-section prism of r = 35 mm: a rotated rim point is at most the sagitta off the surface.
    sagitta = 0.035 * (1.0 - math.cos(math.pi / 40))
    assert _distance_to_mesh(moved, can.vertices, can.faces).max() <= sagitta + 1e-9
    tilted = verts @ np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]]).T  # 90 deg about x
    assert _distance_to_mesh(tilted, can.vertices, can.faces).max() > 10 * sagitta


def test_load_bop_models_errors(tmp_path):
    shutil.copy(reference_path(BOP_MODELS / "models_info.json"), tmp_path / "models_info.json")
    with pytest.raises(FileNotFoundError, match="obj_000001.ply"):
        load_bop_models(tmp_path, n_points=10)
    with pytest.raises(ValueError, match=r"no entry for obj_ids \[9\]"):
        load_bop_models(BOP_MODELS, obj_ids=[1, 9], n_points=10)
    with pytest.raises(FileNotFoundError, match="models_info.json"):
        load_bop_models(tmp_path / "missing_dir")


# ------------------------------------------------------------------------------ container
def test_object_model_is_frozen_and_validates():
    v, f = _box_mesh(0.1, 0.2, 0.3)
    m = ObjectModel.from_mesh(
        3, "box", v, f, n_points=50, seed=0, symmetries_continuous=[{"axis": [0, 0, 1], "offset": [0, 0, 0]}]
    )
    assert m.diameter == pytest.approx(math.sqrt(0.1**2 + 0.2**2 + 0.3**2), abs=1e-15)
    np.testing.assert_allclose(m.bbox_size, [0.1, 0.2, 0.3], atol=1e-15)
    assert m.is_symmetric and m.points.shape == (50, 3)
    with pytest.raises(dataclasses.FrozenInstanceError):
        m.diameter = 1.0
    with pytest.raises(ValueError, match="read-only"):
        m.points[0, 0] = 1.0
    v[0, 0] = 5.0  # the model holds its own copy
    assert m.vertices[0, 0] == -0.05
    with pytest.raises(ValueError, match=r"vertices must have shape \(N, 3\)"):
        ObjectModel.from_mesh(1, "bad", np.zeros((4, 2)), None)
    with pytest.raises(ValueError, match=r"faces indices must be in \[0, 8\)"):
        ObjectModel.from_mesh(1, "bad", v, f + 1)


def test_scale_symmetries_scales_only_the_lengths_and_names_a_bad_entry():
    from uni6d.models3d import scale_symmetries

    T = np.eye(4)
    T[:3, 3] = [10.0, 0.0, -20.0]  # mm
    info = {
        "symmetries_discrete": [T.reshape(16).tolist()],
        "symmetries_continuous": [{"axis": [0, 0, 1], "offset": [0, 5.0, 0]}],
        "diameter": 3.0,
    }
    out = scale_symmetries(info, 1e-3, "models_info.json object 3")
    assert set(out) == {"symmetries_discrete", "symmetries_continuous"}  # only the symmetry keys
    back = np.reshape(out["symmetries_discrete"][0], (4, 4))
    np.testing.assert_allclose(back[:3, 3], [0.01, 0.0, -0.02])
    np.testing.assert_array_equal(back[:3, :3], np.eye(3))  # rotations are unit-free
    assert out["symmetries_continuous"][0]["axis"] == [0, 0, 1]
    np.testing.assert_allclose(out["symmetries_continuous"][0]["offset"], [0, 0.005, 0])
    assert scale_symmetries({}, 1e-3, "x") == {}
    with pytest.raises(ValueError, match=r"^models_info.json object 3 symmetries_discrete\[0\] must hold 16 numbers"):
        scale_symmetries({"symmetries_discrete": [[1, 0]]}, 1e-3, "models_info.json object 3")
    with pytest.raises(ValueError, match=r"symmetries_continuous\[0\] must be an object with 'axis'"):
        scale_symmetries({"symmetries_continuous": [[0, 0, 1]]}, 1e-3, "cube")
