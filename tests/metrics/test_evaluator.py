"""uni6d.metrics.evaluator.PoseEvaluator on hand-made instance sets."""

from __future__ import annotations

import numpy as np
import pytest

from uni6d.metrics import PoseEvaluator

ORIGIN = np.zeros((1, 3))  # a one-point model: ADD = ADD-S = |t_est - t_gt| exactly
I3 = np.eye(3)
T_GT = np.array([0.0, 0.0, 1.0])


def shifted(dx: float) -> np.ndarray:
    return T_GT + np.array([dx, 0.0, 0.0])


def ring(radius: float, n: int = 24) -> np.ndarray:
    ang = np.arange(n) * 2 * np.pi / n  # n even: a 180 deg turn about z maps it onto itself
    return np.stack([radius * np.cos(ang), radius * np.sin(ang), np.zeros(n)], axis=1)


ROT_Z_180 = np.diag([-1.0, -1.0, 1.0])


@pytest.fixture
def two_objects() -> PoseEvaluator:
    ev = PoseEvaluator(
        model_points={1: ORIGIN, 2: ORIGIN, 9: ORIGIN},
        diameters={1: 0.3, 2: 0.05, 9: 0.1},  # ACC thresholds 0.03 m and 0.005 m
        names={1: "can", 2: "brick"},
    )
    ev.add_estimate(1, I3, shifted(0.02), I3, T_GT, key=(1, 1, 0))
    ev.add_estimate(1, I3, shifted(0.04), I3, T_GT, key=(1, 2, 0))
    ev.add_estimate(2, I3, shifted(0.01), I3, T_GT, key=(1, 1, 1))
    ev.add_estimate(2, I3, shifted(0.001), I3, T_GT, key=(1, 2, 1))
    ev.add_miss(2, key=(1, 3, 1))
    return ev


def test_per_object_pooled_and_mean_differ_as_computed(two_objects):
    ev = two_objects
    rows = {r["obj_id"]: r for r in ev.per_object()}
    assert sorted(rows) == [1, 2]  # obj 9 has no instance: no row, not in the mean
    # VOCap = exact area + d_max / (0.1 n), in percent
    auc1 = 100 * ((0.8 + 0.6) / 2 + 0.04 / (0.1 * 2))  # 90
    auc2 = 100 * ((0.9 + 0.99 + 0.0) / 3 + 0.01 / (0.1 * 3))  # 66.33
    auc_all = 100 * ((0.8 + 0.6 + 0.9 + 0.99 + 0.0) / 5 + 0.04 / (0.1 * 5))  # 73.8
    for key in ("add_s_auc", "add_or_add_s_auc"):
        assert rows[1][key] == pytest.approx(auc1, abs=1e-5)
        assert rows[2][key] == pytest.approx(auc2, abs=1e-5)
        assert ev.pooled()[key] == pytest.approx(auc_all, abs=1e-5)
        assert ev.mean_of_objects()[key] == pytest.approx((auc1 + auc2) / 2, abs=1e-5)
    # ACC ADD(S) < 0.1 d: obj 1 keeps 0.02 < 0.03; obj 2 keeps 0.001 < 0.005; the miss never counts
    assert rows[1]["add_or_add_s_acc"] == pytest.approx(100 * 1 / 2)
    assert rows[2]["add_or_add_s_acc"] == pytest.approx(100 * 1 / 3)
    assert ev.pooled()["add_or_add_s_acc"] == pytest.approx(100 * 2 / 5)
    assert ev.mean_of_objects()["add_or_add_s_acc"] == pytest.approx(100 * (1 / 2 + 1 / 3) / 2)
    assert (rows[1]["n_instances"], rows[1]["n_missed"]) == (2, 0)
    assert (rows[2]["n_instances"], rows[2]["n_missed"]) == (3, 1)
    assert (ev.pooled()["n_instances"], ev.pooled()["n_missed"]) == (5, 1)
    assert rows[1]["name"] == "can" and rows[2]["name"] == "brick"


def test_raw_errors_retrievable_and_misses_are_inf(two_objects):
    ev = two_objects
    e2 = ev.errors(2)
    np.testing.assert_allclose(e2["add"][:2], [0.01, 0.001], atol=1e-15)
    assert np.isinf(e2["add"][2]) and np.isinf(e2["add_s"][2]) and np.isinf(e2["add_or_add_s"][2])
    assert ev.errors()["add"].shape == (5,)
    records = ev.instances()
    assert [r["key"] for r in records] == [(1, 1, 0), (1, 2, 0), (1, 1, 1), (1, 2, 1), (1, 3, 1)]
    assert [r["missed"] for r in records] == [False, False, False, False, True]
    records[0]["add"] = -1.0  # a copy: the evaluator's state is not changed through it
    assert ev.errors(1)["add"][0] == pytest.approx(0.02, abs=1e-15)


def test_symmetric_flag_switches_add_or_add_s():
    r = 0.06  # a 180 deg flip moves every point by 2 r = 0.12 m > 0.1 m
    ev = PoseEvaluator(
        model_points={3: ring(r), 4: ring(r)},
        diameters={3: 2 * r, 4: 2 * r},
        symmetric_ids=[3],
        names={3: "bowl", 4: "mug"},
    )
    rec_sym = ev.add_estimate(3, ROT_Z_180, T_GT, I3, T_GT)
    rec_non = ev.add_estimate(4, ROT_Z_180, T_GT, I3, T_GT)
    assert rec_sym["add"] == pytest.approx(2 * r, abs=1e-12)
    assert rec_sym["add_s"] == pytest.approx(0.0, abs=1e-12)
    assert rec_sym["add_or_add_s"] == rec_sym["add_s"]
    assert rec_non["add_or_add_s"] == rec_non["add"] == pytest.approx(2 * r, abs=1e-12)
    rows = {row["obj_id"]: row for row in ev.per_object()}
    assert rows[3]["add_or_add_s_auc"] == pytest.approx(100.0, abs=1e-5)
    assert rows[4]["add_or_add_s_auc"] == 0.0  # 0.12 m is beyond the 0.1 m range
    assert rows[4]["add_s_auc"] == pytest.approx(100.0, abs=1e-5)  # ADD-S is reported for every object
    assert rows[3]["add_or_add_s_acc"] == 100.0 and rows[4]["add_or_add_s_acc"] == 0.0
    assert rows[3]["symmetric"] is True and rows[4]["symmetric"] is False


def test_markdown_and_rows(two_objects):
    ev = PoseEvaluator({1: ORIGIN, 2: ORIGIN}, {1: 0.3, 2: 0.05}, symmetric_ids=[2], names={1: "can", 2: "brick"})
    ev.add_estimate(1, I3, shifted(0.02), I3, T_GT)
    ev.add_estimate(1, I3, shifted(0.05), I3, T_GT)
    ev.add_miss(2)
    md = ev.to_markdown(decimals=1)
    lines = md.strip().splitlines()
    assert lines[0] == "| Object | ADD-S AUC | ADD(S) AUC | ADD(S) < 0.1d | RE (deg) | N | missed |"
    # can: (0.8 + 0.5) / 2 + 0.05 / 0.2 = 0.9; ACC: 0.02 < 0.03 only; the right rotations: RE 0
    assert lines[2] == "| can | 90.0 | 90.0 | 50.0 | 0.0 | 2 | 0 |"
    assert lines[3] == "| **brick** | 0.0 | 0.0 | 0.0 | - | 1 | 1 |"  # symmetric: bold; nothing matched: no RE
    # pooled: (0.8 + 0.5) / 3 + 0.05 / 0.3 = 0.6; ACC 1 / 3
    assert lines[4] == "| ALL (pooled) | 60.0 | 60.0 | 33.3 | 0.0 | 3 | 1 |"
    assert lines[5] == "| MEAN (per object) | 45.0 | 45.0 | 25.0 | 0.0 | 3 | 1 |"
    assert len(lines) == 6
    rows = two_objects.to_rows()
    assert [r["name"] for r in rows] == ["can", "brick", "ALL", "MEAN"]
    assert set(rows[0]) == {
        "obj_id",
        "name",
        "symmetric",
        "n_instances",
        "n_missed",
        "add_s_auc",
        "add_or_add_s_auc",
        "add_or_add_s_acc",
        "n_matched",
        "median_re_deg",
        "median_re_sym_deg",
        "median_re_or_re_sym_deg",
    }


def rot_x(deg: float) -> np.ndarray:
    c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_z(deg: float) -> np.ndarray:
    c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


R_GT = rot_x(40.0) @ rot_z(17.0)  # not about z: the symmetry composes on the model side, R_gt R_s
TWO_FOLD_Z = [{"R": np.eye(3), "t": np.zeros(3)}, {"R": ROT_Z_180, "t": np.zeros(3)}]  # a box's half turn


@pytest.fixture
def rotations() -> PoseEvaluator:
    """A 2-fold box (symmetric), a drill (not), a mug (only missed), a can (symmetric, no set given)."""
    ev = PoseEvaluator(
        model_points={5: ORIGIN, 6: ORIGIN, 7: ORIGIN, 8: ORIGIN},
        diameters={5: 0.1, 6: 0.1, 7: 0.1, 8: 0.1},
        symmetric_ids=[5, 8],
        names={5: "box", 6: "drill", 7: "mug", 8: "can"},
        symmetries={5: TWO_FOLD_Z, 6: None},
    )
    ev.add_estimate(5, R_GT @ rot_x(30.0), T_GT, R_GT, T_GT, key="tilted")  # 30 deg about x, not a symmetry axis
    ev.add_estimate(5, R_GT @ ROT_Z_180, T_GT, R_GT, T_GT, key="turned")  # the equivalent pose: 0
    ev.add_estimate(5, R_GT @ rot_z(190.0), T_GT, R_GT, T_GT, key="turned+10")  # 170 plain, 10 from the turned GT
    ev.add_miss(5, key="missed")
    ev.add_estimate(6, R_GT @ ROT_Z_180, T_GT, R_GT, T_GT)  # the drill has no symmetry: 180 either way
    ev.add_estimate(6, R_GT @ rot_z(20.0), T_GT, R_GT, T_GT)
    ev.add_miss(7)
    ev.add_estimate(8, R_GT @ rot_z(90.0), T_GT, R_GT, T_GT)
    return ev


def test_rotation_errors_per_instance(rotations):
    records = {r["key"]: r for r in rotations.instances() if r["obj_id"] == 5}
    for key, plain, sym in (("tilted", 30.0, 30.0), ("turned", 180.0, 0.0), ("turned+10", 170.0, 10.0)):
        assert records[key]["re_deg"] == pytest.approx(plain, abs=1e-5), key
        assert records[key]["re_sym_deg"] == pytest.approx(sym, abs=1e-5), key
        assert records[key]["re_or_re_sym_deg"] == records[key]["re_sym_deg"]  # the box is symmetric
    assert records["missed"]["missed"] and np.isinf(records["missed"]["re_or_re_sym_deg"])
    drill = rotations.rotation_errors(6)
    np.testing.assert_allclose(drill["re_deg"], [180.0, 20.0], atol=1e-5)
    np.testing.assert_array_equal(drill["re_sym_deg"], drill["re_deg"])  # identity only: the plain angle
    np.testing.assert_array_equal(drill["re_or_re_sym_deg"], drill["re_deg"])  # not symmetric: plain
    # the missed instances are left out: 3 box + 2 drill + 1 can
    assert rotations.rotation_errors()["re_deg"].shape == (6,) and rotations.rotation_errors(7)["re_deg"].size == 0
    # a symmetric object without its symmetry set: the symmetry-aware angle is unknown, not the plain one
    can = rotations.rotation_errors(8)
    assert can["re_deg"] == pytest.approx([90.0]) and np.isnan(can["re_sym_deg"][0])


def test_rotation_error_medians_per_object_pooled_and_mean(rotations):
    rows = {r["name"]: r for r in rotations.per_object()}
    box, drill, mug, can = rows["box"], rows["drill"], rows["mug"], rows["can"]
    assert (box["n_instances"], box["n_missed"], box["n_matched"]) == (4, 1, 3)
    assert box["median_re_deg"] == pytest.approx(170.0, abs=1e-5)  # of 30, 180, 170
    assert box["median_re_sym_deg"] == pytest.approx(10.0, abs=1e-5)  # of 30, 0, 10; the miss is left out
    assert box["median_re_or_re_sym_deg"] == box["median_re_sym_deg"]
    assert (
        drill["median_re_deg"] == drill["median_re_or_re_sym_deg"] == pytest.approx(100.0, abs=1e-5)
    )  # (180 + 20) / 2
    assert mug["n_matched"] == 0 and mug["median_re_deg"] is None and mug["median_re_or_re_sym_deg"] is None
    assert can["median_re_deg"] == pytest.approx(90.0) and can["median_re_or_re_sym_deg"] is None
    pooled = rotations.pooled()
    assert pooled["n_matched"] == 6
    # of 20 30 90 170 180 180 (box, drill, can together)
    assert pooled["median_re_deg"] == pytest.approx((90.0 + 170.0) / 2, abs=1e-5)
    assert pooled["median_re_or_re_sym_deg"] is None  # the can's is unknown
    mean = rotations.mean_of_objects()
    assert mean["n_matched"] == 6
    # over the objects with a matched instance (not the mug): box 170, drill 100, can 90
    assert mean["median_re_deg"] == pytest.approx((170.0 + 100.0 + 90.0) / 3, abs=1e-5)
    assert mean["median_re_or_re_sym_deg"] is None
    # the AUCs are those of the other tests: the rotations change no number they had
    assert box["add_s_auc"] == pytest.approx(100 * (3 / 4 + 0.0), abs=1e-5) and mug["add_s_auc"] == 0.0


def test_rotation_error_column_in_markdown():
    ev = PoseEvaluator(
        {5: ORIGIN, 6: ORIGIN, 7: ORIGIN},
        {5: 0.1, 6: 0.1, 7: 0.1},
        symmetric_ids=[5],
        names={5: "box", 6: "drill", 7: "mug"},
        symmetries={5: TWO_FOLD_Z},
    )
    ev.add_estimate(5, R_GT @ rot_x(30.0), T_GT, R_GT, T_GT)
    ev.add_estimate(5, R_GT @ ROT_Z_180, T_GT, R_GT, T_GT)
    ev.add_estimate(5, R_GT @ rot_z(190.0), T_GT, R_GT, T_GT)
    ev.add_estimate(6, R_GT @ ROT_Z_180, T_GT, R_GT, T_GT)  # no set given, not symmetric: the identity
    ev.add_miss(7)
    cells = {line.split("|")[1].strip(): line.split("|")[5].strip() for line in ev.to_markdown().splitlines()[2:]}
    # RE(S): the box modulo its half turn (median of 30, 0, 10), the drill plain, the mug none;
    # pooled: the median of 0, 10, 30, 180; the mean of the objects with a median: (10 + 180) / 2
    assert cells == {
        "**box**": "10.0",
        "drill": "180.0",
        "mug": "-",
        "ALL (pooled)": "20.0",
        "MEAN (per object)": "95.0",
    }


def test_evaluator_errors():
    with pytest.raises(ValueError, match="diameters has no entry for obj_id 2"):
        PoseEvaluator({1: ORIGIN, 2: ORIGIN}, {1: 0.1})
    with pytest.raises(ValueError, match=r"diameters\[1\] must be a positive"):
        PoseEvaluator({1: ORIGIN}, {1: -0.1})
    with pytest.raises(ValueError, match=r"symmetric_ids \[5\] are not in model_points"):
        PoseEvaluator({1: ORIGIN}, {1: 0.1}, symmetric_ids=[5])
    with pytest.raises(ValueError, match=r"model_points\[1\]: points must have shape"):
        PoseEvaluator({1: np.zeros((4, 2))}, {1: 0.1})
    with pytest.raises(ValueError, match=r"symmetries has obj_ids \[3\] that are not in model_points"):
        PoseEvaluator({1: ORIGIN}, {1: 0.1}, symmetries={3: None})
    with pytest.raises(ValueError, match=r"symmetries\[1\]: syms R must have shape \(S, 3, 3\)"):
        PoseEvaluator({1: ORIGIN}, {1: 0.1}, symmetries={1: (I3, np.zeros(3))})
    with pytest.raises(TypeError, match="symmetries must be a mapping"):
        PoseEvaluator({1: ORIGIN}, {1: 0.1}, symmetries=[None])
    ev = PoseEvaluator({1: ORIGIN}, {1: 0.1})
    with pytest.raises(ValueError, match="no instances recorded"):
        ev.pooled()
    with pytest.raises(ValueError, match=r"obj_id 7 is not registered \(known ids \[1\]\)"):
        ev.add_estimate(7, I3, T_GT, I3, T_GT)
    with pytest.raises(TypeError, match="obj_id must be an int"):
        ev.add_miss("1")
    with pytest.raises(ValueError, match="add_estimate takes one pose"):
        ev.add_estimate(1, np.stack([I3, I3]), np.stack([T_GT] * 2), np.stack([I3, I3]), np.stack([T_GT] * 2))
    with pytest.raises(ValueError, match="t_est must be finite"):
        ev.add_estimate(1, I3, np.array([np.nan, 0, 1.0]), I3, T_GT)
    ev.add_miss(1, key="a")
    with pytest.raises(ValueError, match="key 'a' was already recorded"):
        ev.add_estimate(1, I3, T_GT, I3, T_GT, key="a")
    assert len(ev.instances()) == 1  # the failed calls recorded nothing
