"""The abc fit [ours]: on exact ray-cast frames the training target's abc map gives back its pose,
RANSAC keeps it with 30-40 % of the cells wrong where a plain Kabsch fit does not, too little
input keeps the network's pose, and PoseEstimator / the CLI wire it as ``rotation_from="abc"``."""

from __future__ import annotations

import numpy as np
import pytest

from uni6d.geometry import axis_angle_to_matrix, geodesic_angle, is_rotation_matrix
from uni6d.inference.abc_fit import (
    AbcFitConfig,
    abc_cell_points,
    decode_abc,
    fit_pose_abc,
    fit_pose_correspondences,
    kabsch_weighted,
)

K = np.array([[280.0, 0.0, 159.5], [0.0, 280.0, 119.5], [0.0, 0.0, 1.0]])  # the lite camera, 320x240
POSES = {
    "duck": ((2.1, -0.7, 1.3), (0.03, -0.02, 0.62)),
    "mug": ((1.0, 1.0, -1.6), (0.02, 0.04, 0.7)),
    "bunny": ((-0.4, 2.5, 0.9), (-0.05, 0.03, 0.55)),
}


@pytest.fixture(scope="module")
def objects():
    from uni6d.synth.objects import default_object_set

    return {o.name: o for o in default_object_set()}


def _exact(obj, R, t, size=28):
    """An exact frame of ``obj`` alone at (R, t) and the 28x28 abc map that training regresses
    (the targets code: compute_targets, then build_target_batch over the detection box)."""
    from uni6d.data.instance_inputs import InstanceCropConfig, build_instance_batch, build_target_batch
    from uni6d.data.targets import compute_targets
    from uni6d.geometry import InputStack
    from uni6d.render import PybulletRenderer
    from uni6d.structures import Detections, Instance, RGBDFrame

    with PybulletRenderer() as r:
        r.add_mesh(obj.obj_id, obj.model.vertices, obj.model.faces)
        depth = r.render(K, 320, 240, [(obj.obj_id, R, t)])
        depth_m, mask = depth.depth_m.astype(np.float32), depth.instance == 0
        frame = RGBDFrame(np.full((240, 320, 3), 128, np.uint8), depth_m, K, [Instance(obj.obj_id, R, t, mask)])
        targets = compute_targets(frame, {obj.obj_id: obj.model}, r)
    ys, xs = np.nonzero(mask)
    box = np.array([[xs.min(), ys.min(), xs.max() + 1, ys.max() + 1]], np.float64)
    dets = Detections(obj_ids=np.array([obj.obj_id]), scores=np.ones(1), boxes=box, masks=mask[None])
    batch = build_instance_batch(InputStack(depth_m[None], ("d",)), frame, InstanceCropConfig(), detections=dets)
    maps = build_target_batch(targets, batch, out_size=size, groups=("abc",), models={obj.obj_id: obj.model})
    return {
        "depth": depth_m,
        "mask": mask,
        "dets": dets,
        "box": batch.boxes_image[0].numpy().astype(np.float64),
        "abc": maps["abc"][0].numpy(),
        "cells": maps["mask"][0].numpy(),
    }


def _deg(R_a, R_b) -> float:
    return float(np.degrees(geodesic_angle(R_a, R_b)))


def test_the_weighted_kabsch_is_scipys_rotation_and_ignores_zero_weights():
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(0)
    m = rng.uniform(-0.05, 0.05, (40, 3))
    R, t = axis_angle_to_matrix(np.array([0.4, -1.2, 2.0])), np.array([0.02, -0.01, 0.6])
    p = m @ R.T + t + rng.normal(scale=1e-3, size=m.shape)
    w = rng.uniform(0.2, 1.0, 40)
    R_w, t_w = kabsch_weighted(m, p, w)
    # the oracle: scipy's weighted rotation of the weighted-centred points
    c_m, c_p = np.average(m, 0, w), np.average(p, 0, w)
    R_ref = Rotation.align_vectors(p - c_p, m - c_m, weights=w)[0].as_matrix()
    np.testing.assert_allclose(R_w, R_ref, atol=1e-9)
    np.testing.assert_allclose(t_w, c_p - R_ref @ c_m, atol=1e-9)
    # a point of weight 0 changes nothing, however far off; and the result is never a reflection
    far = np.vstack([m, [[1.0, 1.0, 1.0]]]), np.vstack([p, [[-5.0, 3.0, 9.0]]]), np.append(w, 0.0)
    np.testing.assert_allclose(kabsch_weighted(*far)[0], R_w, atol=1e-12)
    R_m, _ = kabsch_weighted(m, -p)  # a mirrored set: the best proper rotation, det +1
    assert np.all(is_rotation_matrix(R_m, atol=1e-9)) and np.isclose(np.linalg.det(R_m), 1.0)
    # batched: each item as on its own
    R_b, t_b = kabsch_weighted(np.stack([m, m[::-1]]), np.stack([p, p[::-1]]))
    np.testing.assert_allclose(R_b[0], kabsch_weighted(m, p)[0], atol=1e-12)
    np.testing.assert_allclose(t_b[1], kabsch_weighted(m, p)[1], atol=1e-12)


def test_the_cells_are_the_targets_cells_and_the_pose_relates_them_exactly(objects):
    obj = objects["duck"]
    R, t = axis_angle_to_matrix(np.array(POSES["duck"][0])), np.array(POSES["duck"][1])
    f = _exact(obj, R, t)
    observed, weights = abc_cell_points(f["depth"], f["mask"], K, f["box"], size=28)
    assert observed.shape == (28, 28, 3) and weights.shape == (28, 28)
    np.testing.assert_array_equal(weights > 0, f["cells"])  # the cells training uses, no more, no fewer
    assert weights[weights > 0].min() >= 0.5 and weights.max() <= 1.0 + 1e-12
    model_points = decode_abc(f["abc"], obj.model)
    cells = f["cells"]
    # a cell's target is the mean of R^T (x - t) over its pixels, its observed point the mean of x
    np.testing.assert_allclose(model_points[cells] @ R.T + t, observed[cells], atol=2e-5)
    # the decode is the targets' normalisation undone: inside the model box
    lo, hi = np.asarray(obj.model.bbox_min), np.asarray(obj.model.bbox_min) + np.asarray(obj.model.bbox_size)
    assert np.all(model_points[cells] >= lo - 1e-6) and np.all(model_points[cells] <= hi + 1e-6)


@pytest.mark.parametrize("name", ["duck", "mug", "bunny"])
def test_the_exact_abc_map_of_a_known_pose_gives_it_back(objects, name):
    obj = objects[name]
    R, t = axis_angle_to_matrix(np.array(POSES[name][0])), np.array(POSES[name][1])
    f = _exact(obj, R, t)
    R0, t0 = np.eye(3), np.array([0.0, 0.0, 0.5])  # the network's pose: anything
    res = fit_pose_abc(f["abc"], f["box"], f["depth"], f["mask"], K, obj.model, R0, t0)
    assert res.accepted and res.reason == ""
    assert res.cells == int(f["cells"].sum()) > 300 and res.inliers == res.cells
    assert _deg(res.R, R) < 0.1  # measured: 1e-5 deg (exact up to float32 maps)
    assert np.linalg.norm(res.t - t) < 5e-4  # measured: 1e-5 mm
    assert res.rmse_m < 1e-4 and np.all(is_rotation_matrix(res.R, atol=1e-9))


@pytest.mark.parametrize("name, fraction", [("duck", 0.3), ("mug", 0.35), ("bunny", 0.4)])
@pytest.mark.parametrize("outliers", ["random", "another pose"])
def test_ransac_keeps_the_pose_with_wrong_cells_where_a_plain_kabsch_fit_does_not(objects, name, fraction, outliers):
    obj = objects[name]
    R, t = axis_angle_to_matrix(np.array(POSES[name][0])), np.array(POSES[name][1])
    f = _exact(obj, R, t)
    observed, weights = abc_cell_points(f["depth"], f["mask"], K, f["box"], size=28)
    rng = np.random.default_rng(3)
    abc = f["abc"].copy()
    ii, jj = np.nonzero(f["cells"])
    bad = rng.choice(len(ii), int(fraction * len(ii)), replace=False)
    if outliers == "random":  # anywhere in the model box: a head that has not learnt these cells
        abc[:, ii[bad], jj[bad]] = rng.uniform(0.0, 1.0, (3, len(bad)))
    else:  # the cells of the object turned 90 deg about its z axis: a head that confuses two sides
        R_wrong = R @ axis_angle_to_matrix(np.array([0.0, 0.0, np.pi / 2]))
        m_wrong = (observed[ii[bad], jj[bad]] - t) @ R_wrong  # R_wrong^T (x - t)
        abc[:, ii[bad], jj[bad]] = ((m_wrong - obj.model.bbox_min) / obj.model.bbox_size).T
    res = fit_pose_abc(abc, f["box"], f["depth"], f["mask"], K, obj.model, np.eye(3), np.zeros(3))
    assert res.accepted
    assert _deg(res.R, R) < 2.0 and np.linalg.norm(res.t - t) < 0.003  # measured: < 0.3 deg, < 0.2 mm
    # the wrong cells lie within 0.1 d of the pose now and then, the right ones always
    assert len(ii) - len(bad) <= res.inliers < len(ii) - 0.5 * len(bad)
    # the same correspondences with the same weights, without RANSAC: pulled off by the wrong cells
    cells = weights > 0
    R_p, t_p = kabsch_weighted(decode_abc(abc, obj.model)[cells], observed[cells], weights[cells])
    assert _deg(R_p, R) > 5 * _deg(res.R, R)  # measured over 20 draws: at least 11x
    if outliers == "random":
        # random cells, uncorrelated with the points, mostly shrink the cross-covariance: the plain
        # fit's rotation can stay within 1-2 deg (0.7-7 deg over 20 draws), its translation not
        assert np.linalg.norm(t_p - t) > 0.003  # measured 4.0-13 mm over 20 draws
    else:
        assert _deg(R_p, R) > 10.0  # measured 19-31 deg over 20 draws


def test_too_little_to_fit_keeps_the_input_pose_and_says_why(objects):
    obj = objects["duck"]
    R, t = axis_angle_to_matrix(np.array(POSES["duck"][0])), np.array(POSES["duck"][1])
    f = _exact(obj, R, t)
    R0, t0 = axis_angle_to_matrix(np.array([0.1, 0.2, 0.3])), np.array([0.01, 0.0, 0.6])
    # a mask of a few pixels covers too few cells
    tiny_mask = np.zeros_like(f["mask"])
    ys, xs = np.nonzero(f["mask"])
    tiny_mask[ys[:4], xs[:4]] = True
    res = fit_pose_abc(f["abc"], f["box"], f["depth"], tiny_mask, K, obj.model, R0, t0)
    assert not res.accepted and res.reason == "too few cells" and res.cells < 10
    assert np.array_equal(res.R, R0) and np.array_equal(res.t, t0) and np.isnan(res.rmse_m)
    # no depth under the mask: no cell at all
    res = fit_pose_abc(f["abc"], f["box"], np.zeros_like(f["depth"]), f["mask"], K, obj.model, R0, t0)
    assert not res.accepted and res.cells == 0
    # a map of noise (a head that learnt nothing) agrees with the depth on a few cells only
    noise = np.random.default_rng(0).uniform(0.0, 1.0, f["abc"].shape).astype(np.float32)
    res = fit_pose_abc(noise, f["box"], f["depth"], f["mask"], K, obj.model, R0, t0)
    assert not res.accepted and res.reason == "too few inliers" and res.cells > 300
    assert res.inliers < 0.1 * res.cells  # measured: at most 18 of ~500 over 20 noise maps
    assert np.array_equal(res.R, R0) and np.array_equal(res.t, t0)
    rng = np.random.default_rng(0)
    p = rng.uniform(-0.05, 0.05, (30, 3)) + [0.0, 0.0, 0.6]
    # every model point on one line: no minimal set spans a triangle
    line = np.outer(np.linspace(0, 0.1, 30), [1.0, 0.0, 0.0])
    res = fit_pose_correspondences(line, p, None, 0.1, R0, t0)
    assert not res.accepted and res.reason == "degenerate cells" and np.array_equal(res.R, R0)
    # 3 cells agree on a pose, 27 lie metres away from any: too few inliers
    m = rng.uniform(-0.05, 0.05, (30, 3))
    p = m @ R.T + t
    p[3:] += rng.uniform(2.0, 3.0, (27, 3))
    res = fit_pose_correspondences(m, p, None, 0.1, R0, t0)
    assert not res.accepted and res.reason == "too few inliers" and res.inliers < 8
    assert np.array_equal(res.t, t0)
    # 12 of 100 agree: more than min_inliers (8), less than min_inlier_fraction (20 %) of the cells
    m = rng.uniform(-0.05, 0.05, (100, 3))
    p = m @ R.T + t
    p[12:] += rng.uniform(2.0, 3.0, (88, 3))
    many = 10000  # hypotheses: all 3 among the 12 is a 1-in-580 draw, so some are (P(none) ~ 3e-8)
    res = fit_pose_correspondences(m, p, None, 0.1, R0, t0, AbcFitConfig(iterations=many))
    assert not res.accepted and res.reason == "too few inliers" and res.inliers == 12
    res = fit_pose_correspondences(m, p, None, 0.1, R0, t0, AbcFitConfig(iterations=many, min_inlier_fraction=0.1))
    assert res.accepted and res.inliers == 12 and _deg(res.R, R) < 1e-6


def test_bad_arguments_are_refused_by_name(objects):
    model = objects["duck"].model
    m, w = np.zeros((12, 3)), np.ones(12)
    with pytest.raises(ValueError, match="AbcFitConfig.iterations must be an int >= 1, got 0"):
        AbcFitConfig(iterations=0)
    with pytest.raises(ValueError, match="AbcFitConfig.inlier_threshold must be > 0"):
        AbcFitConfig(inlier_threshold=0.0)
    with pytest.raises(ValueError, match=r"AbcFitConfig.min_cover must lie in \(0, 1\]"):
        AbcFitConfig(min_cover=1.5)
    with pytest.raises(ValueError, match=r"observed must be an \(M, 3\) array"):
        fit_pose_correspondences(m, np.zeros((12, 2)), w, 0.1, np.eye(3), np.zeros(3))
    with pytest.raises(ValueError, match="must pair up, got 12 and 11"):
        fit_pose_correspondences(m, np.zeros((11, 3)), w, 0.1, np.eye(3), np.zeros(3))
    with pytest.raises(ValueError, match="weights must be"):
        fit_pose_correspondences(m, m, -w, 0.1, np.eye(3), np.zeros(3))
    with pytest.raises(ValueError, match="diameter_m must be a length > 0"):
        fit_pose_correspondences(m, m, w, 0.0, np.eye(3), np.zeros(3))
    with pytest.raises(TypeError, match="cfg must be an AbcFitConfig"):
        fit_pose_correspondences(m, m, w, 0.1, np.eye(3), np.zeros(3), cfg={})
    with pytest.raises(ValueError, match=r"abc must be a \(3, h, w\) map"):
        decode_abc(np.zeros((28, 28)), model)
    with pytest.raises(TypeError, match="model must be a uni6d.models3d.ObjectModel"):
        decode_abc(np.zeros((3, 28, 28)), "duck")
    depth, mask = np.ones((20, 20)), np.ones((20, 20), bool)
    with pytest.raises(ValueError, match="box must be"):
        abc_cell_points(depth, mask, K, np.array([5.0, 5.0, 5.0, 9.0]))
    with pytest.raises(ValueError, match=r"mask must be \(20, 20\)"):
        abc_cell_points(depth, mask[:10], K, np.array([0.0, 0.0, 9.0, 9.0]))
    with pytest.raises(ValueError, match="model_points and observed must both be"):
        kabsch_weighted(np.zeros((4, 3)), np.zeros((5, 3)))


def _tiny_pose(obj_id, abc=True, method="uni6dv2"):
    import torch

    from uni6d.config import PoseConfig, load_config
    from uni6d.data.pose_dataset import instance_crop_config
    from uni6d.inference.pose import PoseCheckpoint
    from uni6d.models.build import build_pose_network

    torch.manual_seed(0)
    cfg = load_config(PoseConfig, "pose", "tiny", [f"method={method}"] + ([] if abc else ["model.abc=false"]))
    return PoseCheckpoint(
        model=build_pose_network(cfg, 1).eval(), cfg=cfg, class_ids=(obj_id,), crop_cfg=instance_crop_config(cfg)
    )


@pytest.mark.parametrize("method", ["uni6dv2", "uni6d"])
def test_the_estimator_takes_the_pose_from_the_abc_map_and_labels_it(objects, method):
    import torch
    from torch import nn

    from uni6d.evaluation.pose import bop_method_name, is_post_processed, method_label
    from uni6d.inference.estimator import ROTATION_SOURCES, PoseEstimator

    assert ROTATION_SOURCES == ("rt", "abc")
    duck = objects["duck"]
    R, t = axis_angle_to_matrix(np.array(POSES["duck"][0])), np.array(POSES["duck"][1])
    f = _exact(duck, R, t)
    pose = _tiny_pose(duck.obj_id, method=method)

    class ExactAbc(nn.Module):  # the abc head of a network that has learnt it perfectly
        def forward(self, features, labels):
            return torch.from_numpy(f["abc"])[None].expand(len(labels), -1, -1, -1)

    pose.model.abc_head = ExactAbc()
    rgb = np.full((240, 320, 3), 128, np.uint8)
    plain_est = PoseEstimator(pose)
    plain = plain_est.predict(rgb, f["depth"], K, detections=f["dets"])
    est = PoseEstimator(pose, rotation_from="abc", models={duck.obj_id: duck.model})
    (out,) = est.predict(rgb, f["depth"], K, detections=f["dets"])
    assert _deg(plain[0].R_m2c, R) > 10  # an untrained network's rotation is anything
    assert _deg(out.R_m2c, R) < 0.1  # the fit's rotation, with the network's translation
    np.testing.assert_array_equal(out.t_m2c, plain[0].t_m2c)
    assert "abc_fit" in out.timings_ms and "abc_fit" not in plain[0].timings_ms and "refine" not in out.timings_ms
    assert est.abc_fit_counts == {"fitted": 1, "kept_rt": 0}
    # no depth under the mask: the network's pose, counted as kept
    (kept,) = est.predict(rgb, np.where(f["mask"], 0.0, 0.6).astype(np.float32), K, detections=f["dets"])
    assert est.abc_fit_counts == {"fitted": 1, "kept_rt": 1} and _deg(kept.R_m2c, R) > 10
    assert method_label(est) == f"{method} + abc fit" and bop_method_name(est) == f"{method}+abc"
    assert is_post_processed(est) and not is_post_processed(plain_est) and method_label(plain_est) == method
    # the abc fit, then ICP from its pose (and the network's translation)
    both = PoseEstimator(pose, rotation_from="abc", refine="icp", models={duck.obj_id: duck.model})
    (out,) = both.predict(rgb, f["depth"], K, detections=f["dets"])
    assert {"abc_fit", "refine"} <= set(out.timings_ms)
    assert _deg(out.R_m2c, R) < 1.0 and np.linalg.norm(out.t_m2c - t) < 0.002
    assert method_label(both) == f"{method} + abc fit + ICP" and bop_method_name(both) == f"{method}+abc+icp"


def test_the_estimator_refuses_abc_without_an_abc_head_models_or_torch(objects):
    from uni6d.inference.estimator import PoseEstimator

    duck = objects["duck"]
    models = {duck.obj_id: duck.model}
    with pytest.raises(ValueError, match=r"rotation_from must be one of \('rt', 'abc'\), got 'aabc'"):
        PoseEstimator(_tiny_pose(duck.obj_id), rotation_from="aabc")
    with pytest.raises(ValueError, match="rotation_from='abc' needs a network with an abc head; this uni6dv2 "):
        PoseEstimator(_tiny_pose(duck.obj_id, abc=False), rotation_from="abc", models=models)
    with pytest.raises(ValueError, match=r"needs the object models \(models=...\) to decode the abc map"):
        PoseEstimator(_tiny_pose(duck.obj_id), rotation_from="abc")
    with pytest.raises(ValueError, match="rotation_from='abc' needs backend 'torch'"):
        PoseEstimator(_tiny_pose(duck.obj_id), rotation_from="abc", models=models, backend="onnxruntime")


def test_cli_evaluate_and_predict_with_the_abc_fit_label_it_as_their_own_run(tiny_runs, tiny_data, tmp_path):
    import json

    from uni6d.apps.cli import main

    ckpt = str(tiny_runs["uni6dv2"] / "final.pth")
    out = tmp_path / "abc"
    args = ["evaluate", "--step", "pose", "--checkpoint", ckpt, "--oracle", "masks", "--max-frames", "2"]
    assert main([*args, "--rotation-from", "abc", "--out", str(out)]) == 0
    record = json.loads((out / "results.json").read_text())
    assert record["method"] == "uni6dv2" and record["rotation_from"] == "abc" and record["refine"] == "none"
    assert record["method_label"] == "uni6dv2 + abc fit" and record["bop_results"].startswith("uni6dv2+abc_")
    assert "abc_fit" in record["timings_ms"]
    assert (out / "tables.md").read_text().startswith("# uni6dv2 + abc fit on ")
    # every evaluated instance was fitted or kept the network's pose, and the record says which
    found = sum(not i["missed"] for i in record["instances"])
    assert sum(record["abc_fit"].values()) == found > 0

    pred = tmp_path / "pred"
    cmd = ["predict", "--checkpoint", ckpt, "--data", str(tiny_data), "--split", "test", "--max-frames", "1"]
    assert main([*cmd, "--rotation-from", "abc", "--refine", "icp", "--no-overlays", "--out", str(pred)]) == 0
    written = json.loads((pred / "predictions.json").read_text())
    assert written["method_label"] == "uni6dv2 + abc fit + ICP" and written["rotation_from"] == "abc"
    assert all({"abc_fit", "refine"} <= set(f["timings_ms"]) for f in written["frames"] if f["poses"])
