"""The depth fit [ours]: on exact ray-cast frames it recovers a known pose from an arbitrary start
rotation (any listed equivalent for a symmetric object), and PoseEstimator wires it as ``refine="fit"``."""

from __future__ import annotations

import numpy as np
import pytest

from uni6d.geometry import axis_angle_to_matrix, geodesic_angle, is_rotation_matrix
from uni6d.inference.depth_fit import DepthFitConfig, FitModel, fit_pose_depth, so3_grid
from uni6d.refine import observed_points

K = np.array([[280.0, 0.0, 159.5], [0.0, 280.0, 119.5], [0.0, 0.0, 1.0]])  # the lite camera, 320x240


@pytest.fixture(scope="module")
def objects():
    from uni6d.synth.objects import default_object_set

    return {o.name: o for o in default_object_set()}


def _frame(obj, R, t):
    """An exact depth frame of ``obj`` alone at (R, t): depth (H, W) m and its visible mask."""
    from uni6d.render import PybulletRenderer

    with PybulletRenderer() as r:
        r.add_mesh(obj.obj_id, obj.model.vertices, obj.model.faces)
        out = r.render(K, 320, 240, [(obj.obj_id, R, t)])
    return out.depth_m, out.instance == 0


def _symmetric_error_deg(model, R_est, R_gt) -> float:
    """The least angle between R_est and any listed equivalent R_gt R_s (BOP's symmetry set)."""
    R_s, _ = model.symmetry_transformations()
    return float(np.degrees(geodesic_angle(R_est[None], R_gt @ R_s)).min())


def test_so3_grid_is_deterministic_rotations_and_near_uniform():
    grid = so3_grid(4608)
    assert grid.shape == (4608, 3, 3) and np.all(is_rotation_matrix(grid, atol=1e-9))
    np.testing.assert_array_equal(grid, so3_grid(4608))
    # near-uniform: the mean of a uniform rotation is 0, and no rotation is far from the grid
    assert np.abs(grid.mean(0)).max() < 0.01
    probe = axis_angle_to_matrix(np.random.default_rng(0).normal(size=(200, 3)))
    tr = np.einsum("aij,bij->ab", probe, grid)  # trace(A^T B)
    nearest_deg = np.degrees(np.arccos(np.clip((tr.max(1) - 1) / 2, -1, 1)))
    assert nearest_deg.max() < 15.0  # measured: at most 12.9 deg over 5000 random rotations, median 7.5


@pytest.mark.parametrize(
    "name, aa, t",
    [
        ("duck", (2.1, -0.7, 1.3), (0.03, -0.02, 0.62)),
        ("bunny", (-0.4, 2.5, 0.9), (-0.05, 0.03, 0.55)),
        ("mug", (1.0, 1.0, -1.6), (0.02, 0.04, 0.7)),
    ],
)
def test_the_fit_recovers_a_known_pose_of_a_non_symmetric_object(objects, name, aa, t):
    obj = objects[name]
    R_gt, t_gt = axis_angle_to_matrix(np.array(aa)), np.array(t)
    depth, mask = _frame(obj, R_gt, t_gt)
    observed = observed_points(depth, mask, K)
    R_start = axis_angle_to_matrix(np.array([0.3, -2.0, 0.5]))  # arbitrary, far from the truth
    t_start = t_gt + np.array([0.006, -0.005, 0.006])  # ~1 cm off
    assert np.degrees(geodesic_angle(R_start, R_gt)) > 60
    res = fit_pose_depth(observed, depth, K, R_start, t_start, FitModel(obj.model))
    assert res.accepted
    assert np.degrees(geodesic_angle(res.R, R_gt)) < 2.0
    assert np.linalg.norm(res.t - t_gt) < 0.003
    assert np.all(is_rotation_matrix(res.R, atol=1e-6))


# the can is listed as symmetric about its axis only (its colours break the flip that its shape
# has), so the depth alone cannot tell its ends apart: the fit is tested on shapes whose
# listed symmetries are all of their shape's
@pytest.mark.parametrize("name", ["ring", "brick"])
def test_a_symmetric_object_gets_one_of_its_listed_equivalents(objects, name):
    obj = objects[name]
    R_gt, t_gt = axis_angle_to_matrix(np.array([0.9, -0.5, 0.4])), np.array([-0.02, 0.01, 0.6])
    depth, mask = _frame(obj, R_gt, t_gt)
    observed = observed_points(depth, mask, K)
    res = fit_pose_depth(observed, depth, K, np.eye(3), t_gt + 0.006, FitModel(obj.model))
    assert _symmetric_error_deg(obj.model, res.R, R_gt) < 2.0
    assert np.linalg.norm(res.t - t_gt) < 0.005


def test_too_few_points_keep_the_input_pose_and_bad_settings_are_refused(objects):
    obj = objects["duck"]
    fm = FitModel(obj.model, DepthFitConfig(grid_size=64))
    R, t = np.eye(3), np.array([0.0, 0.0, 0.6])
    res = fit_pose_depth(np.zeros((5, 3)), np.zeros((240, 320), np.float32), K, R, t, fm)
    assert not res.accepted and np.array_equal(res.R, R) and np.array_equal(res.t, t)
    with pytest.raises(ValueError, match="grid_size"):
        DepthFitConfig(grid_size=0)
    with pytest.raises(ValueError, match="truncation_m"):
        DepthFitConfig(truncation_m=0.0)
    with pytest.raises(ValueError, match="prerefine_iterations must be an int >= 0"):
        DepthFitConfig(prerefine_iterations=-1)
    with pytest.raises(TypeError, match="ObjectModel"):
        FitModel("duck")


def test_the_estimator_refuses_fit_without_models_and_times_it(objects):
    import torch

    from uni6d.config import PoseConfig, load_config
    from uni6d.data.pose_dataset import instance_crop_config
    from uni6d.inference.estimator import REFINEMENTS, PoseEstimator
    from uni6d.inference.pose import PoseCheckpoint
    from uni6d.models.build import build_pose_network
    from uni6d.structures import Detections

    assert REFINEMENTS == ("none", "icp", "fit")
    torch.manual_seed(0)
    cfg = load_config(PoseConfig, "pose", "tiny")
    duck = objects["duck"]
    pose = PoseCheckpoint(
        model=build_pose_network(cfg, 1).eval(), cfg=cfg, class_ids=(duck.obj_id,), crop_cfg=instance_crop_config(cfg)
    )
    with pytest.raises(ValueError, match=r"refine='fit' needs the object models \(models=...\): none given"):
        PoseEstimator(pose, refine="fit")
    R_gt, t_gt = axis_angle_to_matrix(np.array([2.1, -0.7, 1.3])), np.array([0.03, -0.02, 0.62])
    depth, mask = _frame(duck, R_gt, t_gt)
    ys, xs = np.nonzero(mask)
    dets = Detections(
        obj_ids=np.array([duck.obj_id]),
        scores=np.ones(1),
        boxes=np.array([[xs.min(), ys.min(), xs.max() + 1, ys.max() + 1]], np.float64),
        masks=mask[None],
    )
    rgb = np.full((240, 320, 3), 128, np.uint8)
    plain = PoseEstimator(pose).predict(rgb, depth, K, detections=dets)
    est = PoseEstimator(pose, refine="fit", models={duck.obj_id: duck.model})
    out = est.predict(rgb, depth, K, detections=dets)
    assert len(out) == 1 and "refine" in out[0].timings_ms and "refine" not in plain[0].timings_ms
    # an untrained network's rotation is anything; the fit's is the truth
    assert np.degrees(geodesic_angle(plain[0].R_m2c, R_gt)) > 10
    assert np.degrees(geodesic_angle(out[0].R_m2c, R_gt)) < 2.0


def test_cli_evaluate_and_predict_with_the_fit_label_it_as_their_own_run(tiny_runs, tiny_data, tmp_path):
    import json

    from uni6d.apps.cli import main

    ckpt = str(tiny_runs["uni6dv2"] / "final.pth")
    out = tmp_path / "fit"
    args = ["evaluate", "--step", "pose", "--checkpoint", ckpt, "--oracle", "masks", "--max-frames", "2"]
    assert main([*args, "--refine", "fit", "--out", str(out)]) == 0
    record = json.loads((out / "results.json").read_text())
    assert record["method"] == "uni6dv2" and record["refine"] == "fit"
    assert record["method_label"] == "uni6dv2 + depth fit"
    assert "refine" in record["timings_ms"]
    assert record["bop_results"].startswith("uni6dv2+fit_")
    assert (out / "tables.md").read_text().startswith("# uni6dv2 + depth fit on ")
    # the fit's poses are its own: the depth, not the 4-iteration network, sets their rotation
    assert main([*args, "--out", str(tmp_path / "plain")]) == 0
    plain = json.loads((tmp_path / "plain" / "results.json").read_text())
    assert plain["method_label"] == "uni6dv2" and plain["bop_results"].startswith("uni6dv2_")
    fit_add_s = np.median([i["add_s_m"] for i in record["instances"]])
    assert fit_add_s < np.median([i["add_s_m"] for i in plain["instances"]])

    pred = tmp_path / "pred"
    cmd = ["predict", "--checkpoint", ckpt, "--data", str(tiny_data), "--split", "test", "--max-frames", "1"]
    assert main([*cmd, "--refine", "fit", "--no-overlays", "--out", str(pred)]) == 0
    frames = json.loads((pred / "predictions.json").read_text())["frames"]
    assert frames and all("refine" in f["timings_ms"] for f in frames if f["poses"])
