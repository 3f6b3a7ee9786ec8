"""uni6d.metrics.pose_errors: bop_toolkit reference values, batches, hand cases, errors."""

from __future__ import annotations

import numpy as np
import pytest

from uni6d.metrics import (
    add,
    add_or_add_s,
    add_s,
    mspd,
    mssd,
    pose_errors,
    proj,
    rotation_error_deg,
    rotation_error_sym_deg,
    stack_symmetries,
    translation_error,
)

# MANIFEST tolerances (float64 implementation).
TOL_M = dict(abs=1e-9, rel=1e-9)
TOL_RE_DEG = dict(abs=1e-5)
TOL_PX = dict(abs=1e-6, rel=1e-9)

K_YCB = np.array([[1066.778, 0.0, 312.9869], [0.0, 1067.487, 241.3109], [0.0, 0.0, 1.0]])


def rot_z(angle_rad: float) -> np.ndarray:
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rot_x(angle_rad: float) -> np.ndarray:
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def ring(radius: float, n: int = 36, heights=(-0.05, 0.05)) -> np.ndarray:
    """Points on a cylinder about z; n even, so a 180 deg turn about z maps it onto itself."""
    ang = np.arange(n) * 2 * np.pi / n
    return np.concatenate(
        [np.stack([radius * np.cos(ang), radius * np.sin(ang), np.full(n, h)], axis=1) for h in heights]
    )


# ----------------------------------------------------------------------------- reference
@pytest.fixture(scope="module")
def ref(reference):
    with np.load(reference / "metrics.npz") as z:
        data = {k: z[k] for k in z.files}
    n = int(data["n_cases"])
    data["pts"] = [data[f"pts_{i:02d}"] for i in range(n)]
    data["syms"] = [(data[f"syms_R_{i:02d}"], data[f"syms_t_{i:02d}"]) for i in range(n)]
    return data


def _pose(ref, i):
    return ref["R_est"][i], ref["t_est"][i], ref["R_gt"][i], ref["t_gt"][i]


@pytest.mark.parametrize("i", range(40))
def test_reference_case_one_by_one(ref, i):
    assert int(ref["n_cases"]) == 40
    pts, syms, K = ref["pts"][i], ref["syms"][i], ref["K"][i]
    R_est, t_est, R_gt, t_gt = _pose(ref, i)
    assert add(pts, R_est, t_est, R_gt, t_gt) == pytest.approx(ref["add"][i], **TOL_M)
    assert add_s(pts, R_est, t_est, R_gt, t_gt) == pytest.approx(ref["adi"][i], **TOL_M)
    assert translation_error(t_est, t_gt) == pytest.approx(ref["te"][i], **TOL_M)
    assert rotation_error_deg(R_est, R_gt) == pytest.approx(ref["re"][i], **TOL_RE_DEG)
    assert mssd(pts, R_est, t_est, R_gt, t_gt, syms) == pytest.approx(ref["mssd"][i], **TOL_M)
    assert mspd(pts, R_est, t_est, R_gt, t_gt, K, syms) == pytest.approx(ref["mspd"][i], **TOL_PX)
    assert proj(pts, R_est, t_est, R_gt, t_gt, K) == pytest.approx(ref["proj"][i], **TOL_PX)


def test_reference_batches_where_points_are_shared(ref):
    # Group the cases whose model points and symmetries are identical, evaluate each group as a batch.
    n = int(ref["n_cases"])
    groups: list[list[int]] = []
    for i in range(n):
        for g in groups:
            j = g[0]
            same_pts = ref["pts"][j].shape == ref["pts"][i].shape and np.array_equal(ref["pts"][j], ref["pts"][i])
            same_syms = ref["syms"][j][0].shape == ref["syms"][i][0].shape and all(
                np.array_equal(a, b) for a, b in zip(ref["syms"][j], ref["syms"][i])
            )
            if same_pts and same_syms:
                g.append(i)
                break
        else:
            groups.append([i])
    shared = [g for g in groups if len(g) > 1]
    assert len(shared) >= 3, "the reference set should contain cases that share model points"
    for g in shared:
        idx = np.array(g)
        pts, syms = ref["pts"][g[0]], ref["syms"][g[0]]
        poses = (ref["R_est"][idx], ref["t_est"][idx], ref["R_gt"][idx], ref["t_gt"][idx])
        K = ref["K"][idx]
        checks = {
            "add": add(pts, *poses),
            "adi": add_s(pts, *poses),
            "te": translation_error(poses[1], poses[3]),
            "mssd": mssd(pts, *poses, syms),
        }
        for key, got in checks.items():
            assert isinstance(got, np.ndarray) and got.shape == (len(g),)
            np.testing.assert_allclose(got, ref[key][idx], rtol=1e-9, atol=1e-9, err_msg=key)
        np.testing.assert_allclose(rotation_error_deg(poses[0], poses[2]), ref["re"][idx], rtol=0, atol=1e-5)
        np.testing.assert_allclose(mspd(pts, *poses, K, syms), ref["mspd"][idx], rtol=1e-9, atol=1e-6)
        np.testing.assert_allclose(proj(pts, *poses, K), ref["proj"][idx], rtol=1e-9, atol=1e-6)


def test_batch_equals_per_sample_oracle(ref):
    # All 40 poses applied to one model: the batched path must equal the per-pose path.
    pts, syms = ref["pts"][16], ref["syms"][16]  # brick, 4 discrete transforms
    poses = (ref["R_est"], ref["t_est"], ref["R_gt"], ref["t_gt"])
    K = ref["K"]
    for name, fn, extra in [
        ("add", add, ()),
        ("add_s", add_s, ()),
        ("mssd", mssd, (syms,)),
        ("mspd", mspd, (K, syms)),
        ("proj", proj, (K,)),
    ]:
        batch = fn(pts, *poses, *extra)
        singles = []
        for i in range(len(poses[0])):
            per_extra = tuple(e[i] if e is K else e for e in extra)
            singles.append(fn(pts, *(p[i] for p in poses), *per_extra))
        np.testing.assert_allclose(batch, singles, rtol=1e-12, atol=1e-15, err_msg=name)


# ----------------------------------------------------------------------------- hand cases
def test_translation_only_offset():
    pts = np.random.default_rng(0).uniform(-0.05, 0.05, (200, 3))
    R = rot_x(0.3) @ rot_z(1.1)
    t_gt = np.array([0.1, -0.05, 0.8])
    t_est = t_gt + np.array([0.01, 0.0, 0.0])
    assert add(pts, R, t_est, R, t_gt) == pytest.approx(0.01, abs=1e-15)
    assert translation_error(t_est, t_gt) == pytest.approx(0.01, abs=1e-15)
    assert mssd(pts, R, t_est, R, t_gt) == pytest.approx(0.01, abs=1e-15)
    assert rotation_error_deg(R, R) == pytest.approx(0.0, abs=1e-5)
    # ADD-S can only be smaller than ADD: each GT point has its own shifted copy at 0.01 m.
    assert 0.0 < add_s(pts, R, t_est, R, t_gt) <= 0.01 + 1e-15


def test_single_point_rotation_about_origin():
    pts = np.array([[0.05, 0.0, 0.0]])
    t = np.array([0.0, 0.0, 1.0])
    # 90 deg about z moves (r, 0, 0) to (0, r, 0): distance r * sqrt(2).
    assert add(pts, rot_z(np.pi / 2), t, np.eye(3), t) == pytest.approx(0.05 * np.sqrt(2), abs=1e-15)
    assert add_s(pts, rot_z(np.pi / 2), t, np.eye(3), t) == pytest.approx(0.05 * np.sqrt(2), abs=1e-15)
    assert rotation_error_deg(rot_z(np.pi / 2), np.eye(3)) == pytest.approx(90.0, abs=1e-9)
    assert rotation_error_deg(rot_z(np.pi), np.eye(3)) == pytest.approx(180.0, abs=1e-5)
    # translation does not enter the rotation error, rotation not the translation error
    assert translation_error(t, t) == 0.0


def test_symmetric_cylinder_flip_add_s_zero_add_large():
    r = 0.04
    pts = ring(r)
    R_gt, t = rot_x(0.4), np.array([0.0, 0.02, 0.7])
    R_est = R_gt @ rot_z(np.pi)  # 180 deg about the model's own axis
    # every point moves to the diametrically opposite one: 2 r
    assert add(pts, R_est, t, R_gt, t) == pytest.approx(2 * r, abs=1e-12)
    assert add_s(pts, R_est, t, R_gt, t) == pytest.approx(0.0, abs=1e-12)
    assert add_or_add_s(pts, R_est, t, R_gt, t, symmetric=True) == pytest.approx(0.0, abs=1e-12)
    assert add_or_add_s(pts, R_est, t, R_gt, t, symmetric=False) == pytest.approx(2 * r, abs=1e-12)
    assert mssd(pts, R_est, t, R_gt, t) == pytest.approx(2 * r, abs=1e-12)  # identity only
    flip = (np.stack([np.eye(3), rot_z(np.pi)]), np.zeros((2, 3)))
    assert mssd(pts, R_est, t, R_gt, t, flip) == pytest.approx(0.0, abs=1e-12)
    assert mspd(pts, R_est, t, R_gt, t, K_YCB, flip) == pytest.approx(0.0, abs=1e-8)


def test_mssd_symmetry_about_offset_axis_needs_its_translation():
    # Cylinder whose axis passes through c (not the model origin): x -> R_s (x - c) + c.
    c = np.array([0.012, -0.007, 0.02])
    pts = ring(0.03) + c
    R_s = rot_z(np.pi)
    t_s = c - R_s @ c
    R_gt, t_gt = rot_x(-0.2), np.array([0.05, 0.0, 0.9])
    R_est, t_est = R_gt @ R_s, R_gt @ t_s + t_gt  # the GT pose composed with the symmetry
    with_t = (np.stack([np.eye(3), R_s]), np.stack([np.zeros(3), t_s]))
    without_t = (np.stack([np.eye(3), R_s]), np.zeros((2, 3)))
    assert mssd(pts, R_est, t_est, R_gt, t_gt, with_t) == pytest.approx(0.0, abs=1e-12)
    # forgetting t_s leaves the offset of the turned axis: |t_s| for every point
    assert mssd(pts, R_est, t_est, R_gt, t_gt, without_t) == pytest.approx(np.linalg.norm(t_s), abs=1e-12)


def test_add_s_direction_is_gt_to_estimate():
    rng = np.random.default_rng(3)
    pts = rng.normal(0, 0.03, (60, 3))
    R_gt, t_gt = np.eye(3), np.array([0.0, 0.0, 0.8])
    R_est, t_est = rot_z(0.5) @ rot_x(0.3), t_gt + np.array([0.004, -0.002, 0.01])
    gt = pts @ R_gt.T + t_gt
    est = pts @ R_est.T + t_est
    pair = np.linalg.norm(gt[:, None, :] - est[None, :, :], axis=-1)  # (gt i, est j)
    gt_to_est = pair.min(axis=1).mean()
    est_to_gt = pair.min(axis=0).mean()
    assert abs(gt_to_est - est_to_gt) > 1e-5  # the case does tell the directions apart
    assert add_s(pts, R_est, t_est, R_gt, t_gt) == pytest.approx(gt_to_est, abs=1e-15)


def test_projection_errors_of_a_lateral_shift():
    # Planar model at depth Z shifted by dx: every point moves fx * dx / Z pixels in u.
    pts = np.array([[0.0, 0.0, 0.0], [0.02, 0.01, 0.0], [-0.03, 0.02, 0.0]])
    Z, dx = 0.8, 0.004
    t_gt = np.array([0.0, 0.0, Z])
    t_est = t_gt + np.array([dx, 0.0, 0.0])
    expected_px = K_YCB[0, 0] * dx / Z
    assert proj(pts, np.eye(3), t_est, np.eye(3), t_gt, K_YCB) == pytest.approx(expected_px, rel=1e-12)
    assert mspd(pts, np.eye(3), t_est, np.eye(3), t_gt, K_YCB) == pytest.approx(expected_px, rel=1e-12)


def test_rotation_error_clips_rounding_beyond_one():
    # A slightly scaled identity has trace > 3: arccos would be NaN without the clip.
    R = np.eye(3) * (1 + 1e-12)
    assert rotation_error_deg(R, np.eye(3)) == 0.0


def test_return_types_single_and_batch():
    pts = ring(0.03, n=8)
    R = np.stack([np.eye(3), rot_z(0.1)])
    t = np.array([[0.0, 0.0, 1.0], [0.0, 0.01, 1.0]])
    single = add(pts, R[1], t[1], R[0], t[0])
    assert type(single) is float
    batch = add(pts, R, t, R[[0, 0]], t[[0, 0]])
    assert isinstance(batch, np.ndarray) and batch.shape == (2,) and batch.dtype == np.float64
    assert batch[0] == 0.0 and batch[1] == pytest.approx(single, abs=1e-15)
    assert type(rotation_error_deg(R[0], R[1])) is float
    assert rotation_error_deg(R, R[::-1]).shape == (2,)
    assert type(translation_error(t[0], t[1])) is float
    np.testing.assert_allclose(translation_error(t, t[::-1]), [0.01, 0.01], atol=1e-15)


def test_stack_symmetries_accepts_bop_style_dicts():
    R_s = np.stack([np.eye(3), rot_z(np.pi)])
    t_s = np.array([[0.0, 0.0, 0.0], [0.01, 0.0, 0.0]])
    dicts = [{"R": R_s[i], "t": t_s[i].reshape(3, 1)} for i in range(2)]
    for syms in (dicts, (R_s, t_s), {"R": R_s, "t": t_s}):
        R_out, t_out = stack_symmetries(syms)
        np.testing.assert_array_equal(R_out, R_s)
        np.testing.assert_array_equal(t_out, t_s)
    R_id, t_id = stack_symmetries(None)
    np.testing.assert_array_equal(R_id, np.eye(3)[None])
    np.testing.assert_array_equal(t_id, np.zeros((1, 3)))
    pts = ring(0.02)
    args = (pts, rot_z(np.pi), np.array([0.01, 0, 1.0]), np.eye(3), np.array([0, 0, 1.0]))
    assert mssd(*args, dicts) == mssd(*args, (R_s, t_s)) == pytest.approx(0.0, abs=1e-12)


# ----------------------------------------------------------------------------- rotation_error_sym_deg
R_GT = rot_x(0.7) @ rot_z(0.3)  # not about z: composing the symmetry on the wrong side is a wrong answer
TWO_FOLD_Z = (np.stack([np.eye(3), rot_z(np.pi)]), np.zeros((2, 3)))  # a box's 180 deg turn about its z


def test_rotation_error_sym_of_a_two_fold_object():
    ten = np.radians(10.0)
    # 190 deg about the symmetry axis: 170 deg plain, 10 deg from the turned GT R_gt Rz(180)
    R_est = R_GT @ rot_z(np.pi + ten)
    assert rotation_error_deg(R_est, R_GT) == pytest.approx(170.0, abs=1e-9)
    assert rotation_error_sym_deg(R_est, R_GT, TWO_FOLD_Z) == pytest.approx(10.0, abs=1e-9)
    # 10 deg the other way is 10 deg either way
    assert rotation_error_sym_deg(R_GT @ rot_z(ten), R_GT, TWO_FOLD_Z) == pytest.approx(10.0, abs=1e-9)
    # the equivalent pose is no error; plain, it is the largest there is
    assert rotation_error_deg(R_GT @ rot_z(np.pi), R_GT) == pytest.approx(180.0, abs=1e-5)
    assert rotation_error_sym_deg(R_GT @ rot_z(np.pi), R_GT, TWO_FOLD_Z) == pytest.approx(0.0, abs=1e-5)
    # 30 deg about x, not a symmetry axis: the turned GT is 180 deg away, the plain angle stays
    assert rotation_error_sym_deg(R_GT @ rot_x(np.radians(30)), R_GT, TWO_FOLD_Z) == pytest.approx(30.0, abs=1e-9)
    # the symmetry acts in the model frame (R_gt R_s): R_s R_gt is another rotation, 80 deg off here
    assert rotation_error_deg(rot_z(np.pi) @ R_GT, R_GT @ rot_z(np.pi)) > 45.0


def test_rotation_error_sym_of_a_continuous_symmetry_in_bop_steps():
    from uni6d.models3d import symmetry_transformations

    R_s, t_s = symmetry_transformations({"symmetries_continuous": [{"axis": [0, 0, 1], "offset": [0, 0, 0]}]})
    assert R_s.shape == (315, 3, 3)
    R_est = R_GT @ rot_z(np.radians(90)) @ rot_x(np.radians(30))  # a free spin, then a 30 deg tilt
    # plain: arccos((tr(Rz90 Rx30) - 1) / 2) with tr = cos 30, 111.5 deg
    plain = np.degrees(np.arccos((np.cos(np.radians(30)) - 1) / 2))
    assert rotation_error_deg(R_est, R_GT) == pytest.approx(plain, abs=1e-9)
    # the nearest of the 315 turns (1.14 deg apart) is 0.29 deg from 90: a little over 30 deg
    assert 30.0 <= rotation_error_sym_deg(R_est, R_GT, (R_s, t_s)) < 30.3


def test_rotation_error_sym_with_identity_only_is_the_plain_angle(monkeypatch):
    from uni6d.geometry.rotations import random_rotations

    R_a, R_b = random_rotations(12, seed=1), random_rotations(12, seed=2)
    plain = rotation_error_deg(R_a, R_b)
    identity = [{"R": np.eye(3), "t": np.zeros(3)}]
    for syms in (None, identity, (np.eye(3)[None], np.zeros((1, 3)))):
        np.testing.assert_array_equal(rotation_error_sym_deg(R_a, R_b, syms), plain)
    assert type(rotation_error_sym_deg(R_a[0], R_b[0], None)) is float
    assert rotation_error_sym_deg(R_a[0], R_b[0], None) == plain[0]
    # a batch is the per-sample values, also when it is split into chunks
    monkeypatch.setattr(pose_errors, "_MAX_CHUNK_ELEMENTS", 9 * 2 * 5)  # 5 poses per chunk of 2 symmetries
    batch = rotation_error_sym_deg(R_a, R_b, TWO_FOLD_Z)
    assert batch.shape == (12,) and np.all(batch <= plain)
    one_by_one = [rotation_error_sym_deg(a, b, TWO_FOLD_Z) for a, b in zip(R_a, R_b)]
    np.testing.assert_array_equal(batch, one_by_one)
    turned = rotation_error_deg(R_a, R_b @ rot_z(np.pi))
    np.testing.assert_allclose(batch, np.minimum(plain, turned), atol=1e-12)


def test_rotation_error_sym_errors():
    with pytest.raises(ValueError, match="R_est and R_gt must have the same shape"):
        rotation_error_sym_deg(np.stack([np.eye(3)] * 2), np.eye(3), None)
    with pytest.raises(ValueError, match=r"R_gt must have shape \(3, 3\) or \(B, 3, 3\)"):
        rotation_error_sym_deg(np.eye(3), np.eye(4), None)
    with pytest.raises(TypeError, match="syms must be"):
        rotation_error_sym_deg(np.eye(3), np.eye(3), 42)
    with pytest.raises(ValueError, match="R_est must be finite"):
        rotation_error_sym_deg(np.full((3, 3), np.nan), np.eye(3), None)


# ----------------------------------------------------------------------------- error paths
P = ring(0.03, n=8)
I3, T = np.eye(3), np.array([0.0, 0.0, 1.0])


@pytest.mark.parametrize(
    "args, match",
    [
        ((P[:, :2], I3, T, I3, T), r"points must have shape \(N, 3\)"),
        ((P[:0], I3, T, I3, T), r"points must have shape \(N, 3\) with N >= 1"),
        ((np.where(P == P[0, 0], np.nan, P), I3, T, I3, T), "points must be finite"),
        ((P, np.eye(4)[:3], T, I3, T), r"R_est must have shape \(3, 3\)"),
        ((P, I3, T.reshape(3, 1), I3, T), r"t_est .* got \(3, 1\) — pass t.reshape\(3\)"),
        ((P, np.stack([I3, I3]), np.stack([T, T]), np.stack([I3] * 3), np.stack([T] * 3)), "batch sizes differ"),
        ((P, np.stack([I3, I3]), np.stack([T, T]), I3, T), "all single poses .* or all batched"),
        ((P, I3, np.array([0.0, np.inf, 1.0]), I3, T), "t_est must be finite"),
    ],
)
def test_shape_and_value_errors(args, match):
    with pytest.raises(ValueError, match=match):
        add(*args)
    with pytest.raises(ValueError, match=match):
        add_s(*args)


def test_type_errors():
    with pytest.raises(TypeError, match="points must be a numeric array"):
        add(np.array([["a", "b", "c"]]), I3, T, I3, T)
    with pytest.raises(TypeError, match="symmetric must be a bool"):
        add_or_add_s(P, I3, T, I3, T, symmetric="yes")
    with pytest.raises(TypeError, match="syms must be"):
        mssd(P, I3, T, I3, T, syms=42)


def test_K_errors():
    with pytest.raises(ValueError, match=r"K must have shape \(3, 3\)"):
        proj(P, I3, T, I3, T, K_YCB[:2])
    with pytest.raises(ValueError, match=r"K must have shape \(3, 3\) or \(2, 3, 3\)"):
        mspd(P, np.stack([I3] * 2), np.stack([T] * 2), np.stack([I3] * 2), np.stack([T] * 2), np.stack([K_YCB] * 3))
    nan_K = K_YCB.copy()
    nan_K[0, 2] = np.nan
    with pytest.raises(ValueError, match="K must be finite"):
        proj(P, I3, T, I3, T, nan_K)
    bad = K_YCB.copy()
    bad[0, 0] = -1.0
    with pytest.raises(ValueError, match="positive focal lengths"):
        proj(P, I3, T, I3, T, bad)


def test_symmetry_and_rotation_pair_errors():
    with pytest.raises(ValueError, match=r"syms t must have shape \(2, 3\)"):
        mssd(P, I3, T, I3, T, (np.stack([I3, I3]), np.zeros((3, 3))))
    with pytest.raises(ValueError, match=r"syms R must have shape \(S, 3, 3\)"):
        mssd(P, I3, T, I3, T, (I3, np.zeros(3)))
    with pytest.raises(ValueError, match="keys 'R' and 't'"):
        mssd(P, I3, T, I3, T, [{"R": I3}])
    with pytest.raises(ValueError, match="R_est and R_gt must have the same shape"):
        rotation_error_deg(np.stack([I3, I3]), I3)
    with pytest.raises(ValueError, match="t_est and t_gt must have the same shape"):
        translation_error(np.stack([T, T]), T)
