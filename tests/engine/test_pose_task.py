"""Step 2 end to end on generated tiny frames: samples, every ablation switch, overfitting both
methods, the CLI's train / evaluate --step pose."""

import dataclasses
import json
import types
from pathlib import Path

import numpy as np
import pytest
import torch

from uni6d.apps.cli import main
from uni6d.config import PoseConfig, apply_overrides, load_config, to_dict
from uni6d.data import open_dataset
from uni6d.data.pose_dataset import PoseTrainingSet, pose_collate
from uni6d.engine.checkpoint import load_checkpoint
from uni6d.engine.pose_task import PoseObjects, pose_loss
from uni6d.engine.train import StepContext
from uni6d.evaluation.oracle import gt_detections, match_estimates
from uni6d.inference.estimator import PoseEstimator
from uni6d.inference.pose import PoseCheckpoint
from uni6d.metrics.pose_errors import add, add_s
from uni6d.models.build import build_pose_network
from uni6d.structures import Instance, RGBDFrame

from conftest import SMALL_POSE as SMALL  # tests/conftest.py, which also holds the tiny_data fixture
from conftest import reference_path


def _cfg(tiny_data, *overrides) -> PoseConfig:
    base = load_config(PoseConfig, "pose", "tiny")
    data = to_dict(base)
    data["data"]["path"] = str(tiny_data)
    data["loss"]["target_cache"] = str(tiny_data / "targets_cache")
    return apply_overrides(PoseConfig, data, SMALL + list(overrides))


def _dataset(tiny_data, cfg, **kwargs):
    return PoseTrainingSet(open_dataset(tiny_data, split="train_pbr"), cfg, **kwargs)


def _ctx(epoch=0, iteration=0):
    return StepContext(epoch=epoch, iteration=iteration, iters_per_epoch=1, total_iters=1, device=torch.device("cpu"))


# --------------------------------------------------------------------------------------------
# samples
# --------------------------------------------------------------------------------------------
def test_sample_holds_the_frames_gt_instances_and_targets(tiny_data):
    cfg = _cfg(tiny_data)
    ds = _dataset(tiny_data, cfg, train=False)
    frame = ds.dataset.load_frame(ds._ids[0])
    sample = ds[0]
    kept = [i for i in frame.instances if i.visib_fract >= cfg.data.min_visib_fract and i.mask_visib.any()]
    assert len(sample.labels) == len(kept) > 0
    for b, inst in enumerate(kept):
        assert sample.labels[b] == ds.class_ids.index(inst.obj_id) + 1
        np.testing.assert_allclose(sample.R_gt[b].numpy(), inst.R_m2c, atol=1e-6)
        np.testing.assert_allclose(sample.t_gt[b].numpy(), inst.t_m2c, atol=1e-6)
    s = 2 * cfg.model.roi_size
    assert sample.targets["mask"].shape == (len(kept), s, s) and sample.targets["mask"].any()
    assert set(sample.targets) == {"mask", "depth", "xy", "nrm", "abc"}
    abc = sample.targets["abc"].permute(0, 2, 3, 1)[sample.targets["mask"]]
    assert abc.min() >= -0.01 and abc.max() <= 1.01  # normalised by the model box (SPEC §2.3)
    depth = sample.targets["depth"][:, 0][sample.targets["mask"]]
    assert depth.min() > 0.2 and depth.max() < 2.0  # metres: the tiny scenes are 0.3-1 m away
    # image level: the network's input is the masked crop, zero outside the instance mask
    assert sample.image is None and sample.batch.inputs.shape[1] == 27
    outside = ~sample.batch.masks_crop[:, None].expand_as(sample.batch.inputs)
    assert float(sample.batch.inputs[outside].abs().max()) == 0.0


def test_samples_are_deterministic_per_epoch(tiny_data):
    ds = _dataset(tiny_data, _cfg(tiny_data))
    a, b = ds[1], ds[1]
    torch.testing.assert_close(a.batch.inputs, b.batch.inputs)
    ds.set_epoch(1)
    c = ds[1]
    assert a.batch.inputs.shape != c.batch.inputs.shape or not torch.equal(a.batch.inputs, c.batch.inputs)


def test_feature_level_and_uni6d_samples_keep_the_full_image(tiny_data):
    for overrides in (["model.denoising_level=feature"], ["method=uni6d"]):
        ds = _dataset(tiny_data, _cfg(tiny_data, *overrides), train=False)
        sample = ds[0]
        frame = ds.dataset.load_frame(ds._ids[0])
        assert sample.image.shape == (27, frame.height, frame.width)
        assert sample.batch.inputs.shape[1] == 1  # no per-instance image copies
        np.testing.assert_array_equal(sample.masks_full.shape, (len(sample.labels), frame.height, frame.width))
        batch = pose_collate([ds[0], ds[1]])
        assert len(batch.images) == 2 and [len(b) for b in batch.boxes] == torch.bincount(batch.frame_index).tolist()


def test_collate_joins_frames_in_order(tiny_data):
    ds = _dataset(tiny_data, _cfg(tiny_data), train=False)
    a, b = ds[0], ds[1]
    batch = pose_collate([a, b])
    assert len(batch) == len(a.labels) + len(b.labels)
    assert batch.frame_index.tolist() == [0] * len(a.labels) + [1] * len(b.labels)
    torch.testing.assert_close(batch.t_gt, torch.cat([a.t_gt, b.t_gt]))
    assert all(box.shape == (1, 4) for box in batch.boxes)


# --------------------------------------------------------------------------------------------
# objects of the loss
# --------------------------------------------------------------------------------------------
def test_pose_objects_pad_symmetries_and_flag_nearest(tiny_data):
    ds = _dataset(tiny_data, _cfg(tiny_data))
    models = ds.models
    objects = PoseObjects.from_models(models, ds.class_ids, 50, symmetric_ids=ds.class_ids)
    assert objects.points.shape == (len(ds.class_ids), 50, 3)
    n_sym = [len(models[o].symmetries_discrete) + len(models[o].symmetries_continuous) for o in ds.class_ids]
    # nearest points only where the model lists no symmetry
    assert objects.use_nearest.tolist() == [n == 0 for n in n_sym]
    eye = torch.eye(3).expand_as(objects.sym_R[0, 0])
    torch.testing.assert_close(objects.sym_R[:, 0], eye.expand(len(ds.class_ids), 3, 3))  # entry 0 = identity
    assert objects.sym_R.shape[1] > 1  # the tiny objects include symmetric ones


# --------------------------------------------------------------------------------------------
# every ablation switch builds and trains a step
# --------------------------------------------------------------------------------------------
SWITCHES = {
    "default": [],
    "no_denoiser": ["model.denoiser=false"],
    "box_only": ["instance.apply_mask=false"],
    "feature_level": ["model.denoising_level=feature"],
    "feature_level_no_mask": ["model.denoising_level=feature", "instance.apply_mask=false"],
    "aux_d": ["model.aux_targets=[depth]"],
    "aux_d_xy": ["model.aux_targets=[depth, xy]"],
    "aux_d_nrm": ["model.aux_targets=[depth, nrm]"],
    "no_aux": ["model.aux_targets=[]"],
    "absolute_t": ["model.translation=absolute"],
    "no_abc": ["model.abc=false"],
    "rgbd_only": ["input.uv=false", "input.xy=false", "input.nrm=false", "input.pe=false"],
    "no_pe_no_nrm": ["input.pe=false", "input.nrm=false"],
    "uni6d": ["method=uni6d"],
    "uni6d_no_abc": ["method=uni6d", "model.abc=false"],
    "xyz_branch": ["model.rotation=xyz_branch", "model.xyz_size=16", "model.xyz_channels=[8,8]"],
    "uni6d_xyz_branch": ["method=uni6d", "model.rotation=xyz_branch", "model.xyz_size=16", "model.xyz_channels=[8,8]"],
}


@pytest.mark.parametrize("name", sorted(SWITCHES))
def test_every_switch_builds_and_trains_a_step(tiny_data, name):
    torch.manual_seed(0)
    cfg = _cfg(tiny_data, *SWITCHES[name])
    ds = _dataset(tiny_data, cfg)
    batch = pose_collate([ds[0], ds[1]])
    model = build_pose_network(cfg, len(ds.class_ids))
    objects = PoseObjects.from_models(ds.models, ds.class_ids, cfg.loss.n_points)
    out = pose_loss(model, batch, _ctx(), cfg=cfg, objects=objects)
    expected = {"loss", "rt"} | ({"abc"} if cfg.model.abc else set())
    if cfg.method == "uni6dv2" and cfg.model.aux_targets:
        expected.add("depth")
    if cfg.method == "uni6d":
        expected |= {"loss_objectness", "loss_rpn_box_reg", "loss_classifier", "loss_box_reg", "loss_mask"}
    assert set(out) == expected
    assert all(torch.isfinite(v) for v in out.values())
    assert float(out["rt"]) > 0.0
    out["loss"].backward()
    # every head the switches keep gets a gradient; the input conv sees every switched-on channel
    heads = ("rt_head", "abc_head", "aux_head", "denoiser", "xyz_branch")
    for pname, p in model.named_parameters():
        if p.requires_grad and pname.split(".")[0] in heads:
            assert p.grad is not None and p.grad.abs().sum() > 0, pname
    first = next(p for n, p in model.named_parameters() if p.ndim == 4)
    assert first.shape[1] == cfg.input.spec().num_channels
    assert first.grad.abs().sum(dim=(0, 2, 3)).gt(0).all()
    assert any(n.startswith("xyz_branch.") for n, _ in model.named_parameters()) == ("xyz_branch" in name)
    if cfg.model.denoiser and cfg.method == "uni6dv2":
        assert any(n.startswith("denoiser") for n, _ in model.named_parameters())
    if not cfg.model.denoiser:
        assert not any(n.startswith("denoiser") for n, _ in model.named_parameters())


def test_lambda0_counts_iterations_in_an_iteration_based_run(tiny_data):
    cfg = _cfg(
        tiny_data,
        "loss.lambda0_milestones=[3]",
        "loss.lambda0_values=[1.0, 7.0]",
        "model.aux_targets=[]",
        "model.abc=false",
    )
    ds = _dataset(tiny_data, cfg, train=False)
    batch = pose_collate([ds[0]])
    torch.manual_seed(0)
    model = build_pose_network(cfg, len(ds.class_ids)).eval()
    objects = PoseObjects.from_models(ds.models, ds.class_ids, cfg.loss.n_points)
    early = pose_loss(model, batch, _ctx(iteration=2), cfg=cfg, objects=objects)
    late = pose_loss(model, batch, _ctx(iteration=3), cfg=cfg, objects=objects)
    torch.testing.assert_close(early["loss"], early["rt"])
    torch.testing.assert_close(late["loss"], 7.0 * late["rt"])


# --------------------------------------------------------------------------------------------
# both methods overfit a handful of instances
# --------------------------------------------------------------------------------------------
def _overfit(tiny_data, method: str, steps: int, frames: int) -> tuple[float, float]:
    torch.manual_seed(0)
    overrides = [f"method={method}", "aug.depth_holes_p=0.0", "aug.photometric_p=0.0", f"data.max_frames={frames}"]
    cfg = _cfg(tiny_data, *overrides)
    ds = _dataset(tiny_data, cfg, train=False)  # test-time crops: deterministic inputs
    batch = pose_collate([ds[i] for i in range(frames)])
    model = build_pose_network(cfg, len(ds.class_ids))
    objects = PoseObjects.from_models(ds.models, ds.class_ids, cfg.loss.n_points)
    opt = torch.optim.Adam(model.parameters(), lr=3e-3)
    for step in range(steps):
        opt.zero_grad()
        out = pose_loss(model, batch, _ctx(), cfg=cfg, objects=objects)
        out["loss"].backward()
        opt.step()
    model.eval()
    # the user-facing API on the trained model, given the GT boxes and masks
    estimator = PoseEstimator(PoseCheckpoint(model=model, cfg=cfg, class_ids=ds.class_ids, crop_cfg=ds.crop_cfg))
    ratios = []
    for frame_id in ds._ids:
        frame = ds.dataset.load_frame(frame_id)
        frame = dataclasses.replace(frame, instances=[i for i in frame.instances if ds._usable(i)])
        estimates = estimator.predict(frame.rgb, frame.depth_m, frame.K, detections=gt_detections(frame))
        assert len(estimates) == len(frame.instances)
        assert set(estimates[0].timings_ms) >= {"preprocess", "crop_mask", "step2", "total"}
        for inst in frame.instances:
            (est,) = [e for e in estimates if e.obj_id == inst.obj_id and np.allclose(e.box, inst.box)]
            row = types.SimpleNamespace(R=est.R_m2c, t=est.t_m2c)
            model3d = ds.models[inst.obj_id]
            # ADD(S): ADD-S for the objects with symmetries (ADD of a symmetric object counts its
            # symmetric equivalents as errors; L_rt does not)
            symmetric = bool(model3d.symmetries_discrete or model3d.symmetries_continuous)
            err = (add_s if symmetric else add)(model3d.points, row.R, row.t, inst.R_m2c, inst.t_m2c)
            ratios.append(err / model3d.diameter)
    return float(np.mean(ratios)), len(ratios)


@pytest.mark.training
@pytest.mark.parametrize("method,steps,frames", [("uni6dv2", 100, 2), ("uni6d", 150, 1)])
def test_a_tiny_model_overfits_a_handful_of_instances(tiny_data, method, steps, frames):
    mean_ratio, n = _overfit(tiny_data, method, steps, frames)
    assert n >= 4
    assert mean_ratio < 0.10, f"mean ADD {mean_ratio:.3f} x diameter after {steps} steps"


# --------------------------------------------------------------------------------------------
# matching estimates to GT
# --------------------------------------------------------------------------------------------
def test_match_estimates_per_object_by_score_and_box_overlap():
    def inst(obj_id, box):
        return Instance(obj_id=obj_id, R_m2c=np.eye(3), t_m2c=np.array([0, 0, 1.0]), box=np.array(box, float))

    frame = RGBDFrame(
        rgb=np.zeros((20, 20, 3), np.uint8),
        depth_m=np.zeros((20, 20), np.float32),
        K=np.array([[10, 0, 10], [0, 10, 10], [0, 0, 1.0]]),
        instances=[inst(1, [0, 0, 5, 5]), inst(1, [10, 10, 15, 15]), inst(2, [0, 0, 4, 4])],
    )
    from uni6d.inference.pose import FramePoses

    poses = FramePoses(
        obj_ids=np.array([1, 1, 3]),
        scores=np.array([0.5, 0.9, 0.99]),
        R=np.zeros((3, 3, 3)),
        t=np.zeros((3, 3)),
        boxes=np.array([[0, 0, 5, 5], [9, 9, 15, 15], [0, 0, 4, 4.0]]),
        det_index=np.arange(3),
    )
    assert match_estimates(frame, poses.obj_ids, poses.scores, poses.boxes) == [0, 1, None]  # obj 2: missed


# --------------------------------------------------------------------------------------------
# the CLI
# --------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def cli_runs(tiny_runs):
    """Both methods trained through the CLI for 4 iterations (conftest.py's session runs)."""
    return {method: tiny_runs[method] for method in ("uni6dv2", "uni6d")}


def test_cli_train_writes_checkpoints_with_method_and_classes(cli_runs):
    for method, out in cli_runs.items():
        for name in ("final.pth", "last.pth", "config.yaml", "log.jsonl"):
            assert (out / name).stat().st_size > 0
        ckpt = load_checkpoint(out / "final.pth")
        assert ckpt["extra_state"]["task"] == "pose" and ckpt["extra_state"]["method"] == method
        assert ckpt["extra_state"]["class_ids"] == [1, 2, 3, 4, 5, 6, 7]
        assert ckpt["config"]["method"] == method
        assert len(ckpt["extra_state"]["channels"]) == 27
        steps = [json.loads(line) for line in (out / "log.jsonl").read_text().splitlines()]
        assert max(r["iteration"] for r in steps if r.get("event") == "train") == 3


@pytest.mark.parametrize("oracle", ["masks", "depth"])
def test_cli_evaluate_with_an_oracle_writes_tables(cli_runs, tmp_path, oracle, capsys):
    from uni6d.data.bop import read_bop_results
    from uni6d.metrics.accuracy import auc

    for method, run in cli_runs.items():
        out = tmp_path / method
        assert (
            main(
                [
                    "evaluate",
                    "--step",
                    "pose",
                    "--checkpoint",
                    str(run / "final.pth"),
                    "--out",
                    str(out),
                    "--oracle",
                    oracle,
                ]
            )
            == 0
        )
        record = json.loads((out / "results.json").read_text())
        assert record["oracle"] == oracle and record["pooled"]["n_instances"] > 0
        assert record["pooled"]["n_missed"] == 0  # GT boxes: every instance gets an estimate
        # the tables are the metrics of the per-instance errors in results.json
        errors = [i["add_s_m"] for i in record["instances"]]
        assert record["pooled"]["add_s_auc"] == pytest.approx(auc(np.array(errors, float), 0.1))
        table = (out / "tables.md").read_text()
        assert f"| ALL (pooled) | {record['pooled']['add_s_auc']:.2f} |" in table
        assert "## Accuracy of ADD(S) < 0.1 d" in table  # a synthetic dataset: both layouts
        assert "| step2 |" in table and "| total |" in table  # given boxes: both methods run the pose heads on them
        rows = read_bop_results(out / record["bop_results"])
        assert record["bop_results"].startswith(f"{method}_") and record["bop_results"].endswith("-test.csv")
        assert len(rows) == record["pooled"]["n_instances"]  # one estimate per GT box
        assert all(r.time_s > 0 for r in rows)
        assert (out / "curves.png").stat().st_size > 1000 and (out / "tables.csv").read_text().count("\n") > 2
        assert f"oracle {oracle}" in capsys.readouterr().out


def test_cli_uni6d_evaluates_with_its_own_detector(cli_runs, tmp_path):
    assert (
        main(
            [
                "evaluate",
                "--step",
                "pose",
                "--checkpoint",
                str(cli_runs["uni6d"] / "final.pth"),
                "--out",
                str(tmp_path),
                "--max-frames",
                "2",
            ]
        )
        == 0
    )
    record = json.loads((tmp_path / "results.json").read_text())
    # an untrained detector misses instances; each miss counts with infinite error (null in JSON)
    missed = [i for i in record["instances"] if i["missed"]]
    assert len(missed) == record["pooled"]["n_missed"]
    assert all(i["add_s_m"] is None for i in missed)


def test_cli_predict_writes_json_and_overlays(cli_runs, tiny_data, tmp_path):
    out = tmp_path / "pred"
    assert (
        main(
            [
                "predict",
                "--checkpoint",
                str(cli_runs["uni6d"] / "final.pth"),
                "--data",
                str(tiny_data),
                "--split",
                "test",
                "--max-frames",
                "2",
                "--min-score",
                "0",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    assert json.loads((out / "predictions.json").read_text())["min_score"] == 0.0
    record = json.loads((out / "predictions.json").read_text())
    assert record["n_frames"] == 2 and record["method"] == "uni6d"
    for frame in record["frames"]:
        for pose in frame["poses"]:
            R = np.array(pose["R"]).reshape(3, 3)
            np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-4)
            assert len(pose["t_m"]) == 3 and 0 <= pose["score"] <= 1
    pngs = sorted((out / "overlays").glob("*.png"))
    assert len(pngs) == 2
    import cv2

    image = cv2.imread(str(pngs[0]))
    assert image.shape == (480, 640, 3)  # 320x240 frames are drawn at 2x


def test_cli_pose_errors_are_one_line(cli_runs, tmp_path, capsys):
    ckpt = str(cli_runs["uni6dv2"] / "final.pth")
    # a Uni6Dv2 checkpoint that records no step 1, and one whose recorded step 1 is gone
    state = load_checkpoint(ckpt)
    for name, recorded in (("no_seg.pth", ""), ("gone_seg.pth", str(tmp_path / "gone.pth"))):
        state["config"]["seg_checkpoint"] = state["extra_state"]["seg_checkpoint"] = recorded
        torch.save(state, tmp_path / name)
    assert (
        main(["evaluate", "--step", "pose", "--checkpoint", str(tmp_path / "no_seg.pth"), "--out", str(tmp_path / "e")])
        == 2
    )
    assert "--seg-checkpoint" in capsys.readouterr().err
    assert (
        main(
            ["evaluate", "--step", "pose", "--checkpoint", str(tmp_path / "gone_seg.pth"), "--out", str(tmp_path / "e")]
        )
        == 2
    )
    err = capsys.readouterr().err
    assert "gone_seg.pth: its config's seg_checkpoint" in err and "gone.pth" in err and "--seg-checkpoint" in err
    assert main(["evaluate", "--step", "seg", "--checkpoint", ckpt, "--out", str(tmp_path)]) == 2
    assert "not a step-1" in capsys.readouterr().err or "seg" in capsys.readouterr().err
    assert (
        main(
            [
                "train",
                "--step",
                "pose",
                "--config",
                "tiny",
                "--out",
                str(tmp_path / "x"),
                "--seg-checkpoint",
                str(tmp_path / "missing.pth"),
            ]
        )
        == 2
    )
    assert "missing.pth" in capsys.readouterr().err
    assert (
        main(
            [
                "train",
                "--step",
                "pose",
                "--config",
                "tiny",
                "--out",
                str(tmp_path / "y"),
                "--set",
                "model.denoising_level=sideways",
            ]
        )
        == 2
    )
    assert "denoising_level" in capsys.readouterr().err


def test_torchrun_two_processes_train_step_2(tiny_data, tmp_path):
    """`torchrun --no-python uni6d train --step pose`: 2 gloo processes (DDP), rank 0 writes."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    uni6d = Path(sys.executable).parent / "uni6d"
    if not uni6d.exists():
        pytest.skip(f"the uni6d console script is not installed beside {sys.executable}")
    out = tmp_path / "ddp"
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    args = [a for o in SMALL + ["optim.max_iters=2", "train.checkpoint_every=0"] for a in ("--set", o)]
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "torch.distributed.run",
            "--standalone",
            "--nproc_per_node=2",
            "--no-python",
            str(uni6d),
            "train",
            "--step",
            "pose",
            "--config",
            "tiny",
            "--data",
            str(tiny_data),
            "--out",
            str(out),
            *args,
        ],
        capture_output=True,
        text=True,
        env=env,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert proc.stdout.count("trained 2 iterations") == 1
    ckpt = load_checkpoint(out / "final.pth")
    assert ckpt["world_size"] == 2 and ckpt["iteration"] == 2 and ckpt["extra_state"]["task"] == "pose"


def test_estimator_checks_its_inputs(cli_runs, tiny_data):
    import uni6d

    est = uni6d.PoseEstimator.from_checkpoints(None, cli_runs["uni6d"] / "final.pth", min_score=0.0)
    assert est.method == "uni6d" and est.obj_ids == tuple(range(1, 8))
    frame = open_dataset(tiny_data, split="test")[0]
    estimates = est.predict(frame.rgb, frame.depth_m, frame.K)  # its own detector
    assert estimates  # an untrained detector still keeps boxes above its 0.05 threshold
    assert all(e.mask is not None and e.mask.shape == frame.depth_m.shape for e in estimates)
    assert [e.score for e in estimates] == sorted((e.score for e in estimates), reverse=True)
    with pytest.raises(TypeError, match="rgb must be uint8"):
        est.predict(frame.rgb.astype(np.float32), frame.depth_m, frame.K)
    with pytest.raises(ValueError, match="millimetres"):
        est.predict(frame.rgb, frame.depth_m * 1000, frame.K)
    with pytest.raises(TypeError, match="divide by 1000"):
        est.predict(frame.rgb, (frame.depth_m * 1000).astype(np.uint16), frame.K)
    with pytest.raises(ValueError, match="depth_m must be an"):
        est.predict(frame.rgb, frame.depth_m[1:], frame.K)
    with pytest.raises(ValueError, match="K must be a"):
        est.predict(frame.rgb, frame.depth_m, np.eye(4))
    v2 = uni6d.PoseEstimator.from_checkpoints(None, cli_runs["uni6dv2"] / "final.pth")
    with pytest.raises(ValueError, match="no step-1 checkpoint"):
        v2.predict(frame.rgb, frame.depth_m, frame.K)
    with pytest.raises(FileNotFoundError, match="missing.pth"):
        uni6d.PoseEstimator.from_checkpoints(None, tiny_data / "missing.pth")
    with pytest.raises(ValueError, match="one network"):
        uni6d.PoseEstimator(est.pose, seg=object())


@pytest.fixture(scope="module")
def seg_run(tiny_runs):
    return tiny_runs["seg"] / "final.pth"


def test_cli_benchmark_times_both_methods_in_one_run(cli_runs, seg_run, tiny_data, tmp_path, capsys):
    report = tmp_path / "bench.md"
    assert (
        main(
            [
                "benchmark",
                "--checkpoint",
                str(cli_runs["uni6dv2"] / "final.pth"),
                "--seg-checkpoint",
                str(seg_run),
                "--uni6d-checkpoint",
                str(cli_runs["uni6d"] / "final.pth"),
                "--data",
                str(tiny_data),
                "--split",
                "test",
                "--frames",
                "2",
                "--warmup",
                "1",
                "--min-score",
                "0",
                "--size",
                "120",
                "160",
                "--write",
                str(report),
            ]
        )
        == 0
    )
    text = report.read_text()
    assert text.startswith("# Benchmarks") and "2 timed frames of 120x160" in text
    for row in (
        "| uni6dv2 | preprocess |",
        "| uni6dv2 | step1 |",
        "| uni6dv2 | crop_mask |",
        "| uni6dv2 | step2 |",
        "| uni6dv2 | total |",
        "| uni6d | network |",
        "| uni6d | total |",
    ):
        assert row in text, row
    assert "threads" in text and "fp32" in text and "**FPS**" in capsys.readouterr().out


@pytest.mark.training
def test_two_runs_of_one_config_start_and_end_with_the_same_weights(tiny_data, tmp_path):
    def final_weights(step: str, name: str, seed: int) -> dict:
        out = tmp_path / name
        assert (
            main(
                [
                    "train",
                    "--step",
                    step,
                    "--config",
                    "tiny",
                    "--data",
                    str(tiny_data),
                    "--out",
                    str(out),
                    "--set",
                    "optim.max_iters=1",
                    "--set",
                    f"train.seed={seed}",
                ]
            )
            == 0
        )
        return load_checkpoint(out / "final.pth")["model"]

    for step in ("seg", "pose"):
        a, b, c = (final_weights(step, f"{step}_{k}", seed) for k, seed in (("a", 0), ("b", 0), ("c", 1)))
        assert a.keys() == b.keys() == c.keys()
        tensors = [k for k in a if isinstance(a[k], torch.Tensor)]
        assert len(tensors) > 20 and all(torch.equal(a[k], b[k]) for k in tensors)  # the seed fixes the start too
        assert not all(torch.equal(a[k], c[k]) for k in tensors if a[k].is_floating_point())


def _relabelled(checkpoint: Path, obj_ids: list[int], out: Path) -> str:
    """A copy of a tiny checkpoint whose classes are the given objects (unused ids pad the rest):
    the networks are untrained for these objects, which is all these format tests need."""
    from uni6d.engine.checkpoint import save_checkpoint

    ckpt = load_checkpoint(checkpoint)
    n = len(ckpt["extra_state"]["class_ids"])
    ids = (list(obj_ids) + [900 + k for k in range(n)])[:n]
    ckpt["extra_state"] = {**ckpt["extra_state"], "class_ids": ids}
    save_checkpoint(out, ckpt)
    return str(out)


@pytest.mark.parametrize("name", ["bop_mini", "ycbv_orig_mini", "linemod_mini"])
def test_evaluate_predict_and_benchmark_read_the_reference_datasets(name, cli_runs, seg_run, tmp_path, capsys):
    from uni6d.data.bop import read_bop_results

    root = reference_path(name)
    # the instances evaluate scores: BOP keeps those visible enough (min_visib_fract 0.1)
    dataset = open_dataset(root, **({"min_visib_fract": 0.1} if name == "bop_mini" else {}))
    ids = sorted(dataset.models())
    pose = _relabelled(cli_runs["uni6dv2"] / "final.pth", ids, tmp_path / "pose.pth")
    seg = _relabelled(seg_run, ids, tmp_path / "seg.pth")
    # based on GT boxes: every annotated instance of the split is estimated once and scored
    out = tmp_path / "eval"
    assert (
        main(
            [
                "evaluate",
                "--step",
                "pose",
                "--checkpoint",
                pose,
                "--data",
                str(root),
                "--oracle",
                "masks",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    record = json.loads((out / "results.json").read_text())
    n_gt = sum(len(dataset.load_frame(f).instances) for f in dataset.frame_ids())
    assert record["pooled"]["n_instances"] == n_gt > 0 and record["pooled"]["n_missed"] == 0
    assert record["n_frames"] == len(dataset.frame_ids())
    table = (out / "tables.md").read_text()
    if name == "linemod_mini":  # the LineMOD layout: ACC ADD(S)-0.1d only
        assert "## Accuracy of ADD(S) < 0.1 d" in table and "AUC" not in table
    else:  # YCB-V (and BOP): the AUC table with the pooled row
        assert "## AUC (VOCap, 0-10 cm)" in table and "| ALL (pooled) |" in table
    rows = read_bop_results(out / record["bop_results"])
    assert len(rows) == n_gt and {r.obj_id for r in rows} <= set(ids)
    # step-1 detections: predictions for every frame, one overlay each
    pred = tmp_path / "pred"
    assert (
        main(
            [
                "predict",
                "--checkpoint",
                pose,
                "--seg-checkpoint",
                seg,
                "--data",
                str(root),
                "--min-score",
                "0",
                "--out",
                str(pred),
            ]
        )
        == 0
    )
    preds = json.loads((pred / "predictions.json").read_text())
    assert preds["n_frames"] == len(dataset.frame_ids()) == len(list((pred / "overlays").glob("*.png")))
    classes = set(load_checkpoint(seg)["extra_state"]["class_ids"])  # the objects and the padding ids
    assert all(p["obj_id"] in classes for f in preds["frames"] for p in f["poses"])
    # the speed protocol on the same frames
    report = tmp_path / "bench.md"
    assert (
        main(
            [
                "benchmark",
                "--checkpoint",
                pose,
                "--seg-checkpoint",
                seg,
                "--data",
                str(root),
                "--frames",
                "2",
                "--warmup",
                "1",
                "--min-score",
                "0",
                "--write",
                str(report),
            ]
        )
        == 0
    )
    assert "| uni6dv2 | total |" in report.read_text()
    assert "Traceback" not in capsys.readouterr().err


def test_export_keeps_what_inference_reads_and_drops_the_training_state(cli_runs, seg_run, tmp_path, capsys):
    from uni6d.engine.checkpoint import save_checkpoint

    src = cli_runs["uni6dv2"] / "final.pth"
    full, half = tmp_path / "full.pth", tmp_path / "half.pth"
    assert main(["export", "--checkpoint", str(src), "--out", str(full)]) == 0
    assert main(["export", "--checkpoint", str(src), "--out", str(half), "--half"]) == 0
    assert "wrote" in capsys.readouterr().out
    original, exported = load_checkpoint(src), load_checkpoint(full)
    assert not {"optimizer", "scheduler", "rng"} & set(exported)
    assert exported["config"] == original["config"]
    extra, objects = dict(exported["extra_state"]), exported["extra_state"]["objects"]
    assert {k: v for k, v in extra.items() if k != "objects"} == {
        k: v for k, v in original["extra_state"].items() if k != "objects"
    }
    assert len(objects) == 7 and all(
        torch.equal(a["points"], b["points"]) and a["diameter"] == b["diameter"]
        for a, b in zip(objects, original["extra_state"]["objects"])
    )
    assert src.stat().st_size > 1.9 * full.stat().st_size and full.stat().st_size > 1.9 * half.stat().st_size
    # the exported networks estimate the same poses: exactly (fp32), to fp16 rounding (half)
    records = {}
    for name, ckpt in (("src", src), ("full", full), ("half", half)):
        out = tmp_path / f"eval_{name}"
        assert (
            main(
                [
                    "evaluate",
                    "--step",
                    "pose",
                    "--checkpoint",
                    str(ckpt),
                    "--oracle",
                    "masks",
                    "--max-frames",
                    "2",
                    "--out",
                    str(out),
                ]
            )
            == 0
        )
        records[name] = json.loads((out / "results.json").read_text())["instances"]
    assert [i["add_m"] for i in records["full"]] == [i["add_m"] for i in records["src"]]
    np.testing.assert_allclose(
        [i["add_m"] for i in records["half"]], [i["add_m"] for i in records["src"]], rtol=0.02, atol=2e-4
    )
    # a step-1 checkpoint exports too and still loads as a detector
    from uni6d.inference.seg import load_seg_checkpoint

    assert main(["export", "--checkpoint", str(seg_run), "--out", str(tmp_path / "seg.pth"), "--half"]) == 0
    assert load_seg_checkpoint(tmp_path / "seg.pth").class_ids == load_seg_checkpoint(seg_run).class_ids
    # mistakes: not a training checkpoint, or the source itself as the destination
    save_checkpoint(tmp_path / "plain.pth", {"w": torch.zeros(2)})
    assert main(["export", "--checkpoint", str(tmp_path / "plain.pth"), "--out", str(tmp_path / "x.pth")]) == 2
    assert "not a uni6d training checkpoint" in capsys.readouterr().err and not (tmp_path / "x.pth").exists()
    assert main(["export", "--checkpoint", str(full), "--out", str(full)]) == 2
    assert "is the source checkpoint" in capsys.readouterr().err


def test_cli_evaluate_with_icp_refinement_records_and_times_it(cli_runs, tmp_path):
    ckpt = str(cli_runs["uni6dv2"] / "final.pth")
    records = {}
    for refine in ("none", "icp"):
        out = tmp_path / refine
        assert (
            main(
                [
                    "evaluate",
                    "--step",
                    "pose",
                    "--checkpoint",
                    ckpt,
                    "--oracle",
                    "masks",
                    "--refine",
                    refine,
                    "--out",
                    str(out),
                ]
            )
            == 0
        )
        records[refine] = json.loads((out / "results.json").read_text())
    plain, icp = records["none"], records["icp"]
    assert icp["refine"] == "icp" and plain["refine"] == "none"
    assert "refine" in icp["timings_ms"] and "refine" not in plain["timings_ms"]
    assert icp["pooled"]["n_instances"] == plain["pooled"]["n_instances"]
    # the tiny network's translations are centimetres off; ICP on the GT masks' depth pulls them in
    # (measured: ADD-S AUC 84.0 -> 92.6, median ADD-S 16 -> 5 mm)
    median = {k: np.median([i["add_s_m"] for i in r["instances"]]) for k, r in records.items()}
    assert median["icp"] < 0.5 * median["none"]
    assert icp["pooled"]["add_s_auc"] > plain["pooled"]["add_s_auc"] + 3
