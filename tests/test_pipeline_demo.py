"""`uni6d demo --quick`: the whole pipeline end to end on generated tiny frames (the CI demo), and
the demo's modes, flags and errors."""

import json
import math

import cv2
import numpy as np
import pytest
import torch

from uni6d.apps.cli import main
from uni6d.engine.checkpoint import load_checkpoint


def test_quick_demo_trains_evaluates_and_draws(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["demo", "--quick", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "uni6d demo (quick" in printed and "ADD-S AUC" in printed and "mask AP" in printed
    for name in (
        "seg/final.pth",
        "pose/final.pth",
        "report/tables.md",
        "report/results.json",
        "report/curves.png",
        "report/predictions.json",
        "report/overlays_grid.png",
        "report/seg/seg_results.md",
        "report/summary.md",
        "report/summary.json",
    ):
        assert (out / name).stat().st_size > 0, name
    # only what the report needs: one checkpoint per step, without optimiser state (was 700 MB)
    for step in ("seg", "pose"):
        assert sorted(p.name for p in (out / step).glob("*.pth")) == ["final.pth"]
        assert "optimizer" not in load_checkpoint(out / step / "final.pth")
    assert sum(p.stat().st_size for p in out.rglob("*") if p.is_file()) < 150e6
    record = json.loads((out / "report" / "results.json").read_text())
    assert record["method"] == "uni6dv2" and record["oracle"] == "none" and record["pooled"]["n_instances"] > 0
    summary = json.loads((out / "report" / "summary.json").read_text())
    # the summary repeats the evaluation's numbers, and times every stage it ran
    assert summary["pooled"] == record["pooled"] and summary["presets"] == {
        "synth": "tiny",
        "seg": "tiny",
        "pose": "tiny",
    }
    assert summary["weights"] == "trained"
    assert "step 1 trained with preset `seg_tiny`" in (out / "report" / "summary.md").read_text()
    seg = json.loads((out / "report" / "seg" / "seg_results.json").read_text())["summary"]
    assert summary["step1"]["mask_ap"] == seg["mask_ap"] and seg["n_images"] == 3
    assert all(summary["seconds"][k] > 0 for k in ("generate", "train_seg", "train_pose", "evaluate_pose", "total"))
    assert f"{record['pooled']['add_s_auc']:.1f}" in (out / "report" / "summary.md").read_text()
    grid = cv2.imread(str(out / "report" / "overlays_grid.png"))
    assert grid.shape[0] >= 480 and grid.shape[1] >= 3 * 640  # 320x240 frames drawn at 2x, 3 per row
    # the depth fit: its own labelled run beside the network's, never in place of it
    fit_record = json.loads((out / "report" / "depth_fit" / "results.json").read_text())
    assert fit_record["method_label"] == "uni6dv2 + depth fit" and fit_record["refine"] == "fit"
    assert record["method_label"] == "uni6dv2" and record["refine"] == "none"
    assert (out / "report" / "depth_fit" / "tables.md").read_text().startswith("# uni6dv2 + depth fit on")
    runs = summary["runs"]
    assert (runs["network"]["label"], runs["network"]["refine"]) == ("uni6dv2", "none")
    assert (runs["depth_fit"]["label"], runs["depth_fit"]["refine"]) == ("uni6dv2 + depth fit", "fit")
    assert runs["network"]["pooled"] == record["pooled"] and runs["depth_fit"]["pooled"] == fit_record["pooled"]
    assert summary["seconds"]["evaluate_pose_depth_fit"] > 0 and summary["seconds"]["overlays_depth_fit"] > 0
    assert 0 < runs["depth_fit"]["fit_seconds"] < summary["seconds"]["evaluate_pose_depth_fit"]
    assert runs["depth_fit"]["fit_ms_per_instance"] > 0
    finite = []
    for run, rec in ((runs["network"], record), (runs["depth_fit"], fit_record)):
        # one row per test object, with the evaluation's own numbers beside the rotation errors
        assert [r["obj_id"] for r in run["per_object"]] == [r["obj_id"] for r in rec["per_object"]]
        for row, ev in zip(run["per_object"], rec["per_object"]):
            for key in ("n_instances", "n_missed", "symmetric", "add_s_auc", "add_or_add_s_auc", "add_or_add_s_acc"):
                assert row[key] == ev[key], key
            plain, sym = row["median_rotation_error_deg"], row["median_rotation_error_sym_deg"]
            if row["n_missed"] == row["n_instances"]:  # nothing matched: no median
                assert plain is None and sym is None
                continue
            assert math.isfinite(plain) and 0.0 <= sym <= plain <= 180.0
            if not row["symmetric"]:
                assert sym == plain  # no symmetric equivalent but the identity
            finite.append((run["label"], row["name"], plain, sym))
    assert any(label == "uni6dv2 + depth fit" for label, *_ in finite), finite
    # the same detections in both runs: the fit changes poses, never which instance is missed
    assert [r["n_missed"] for r in runs["network"]["per_object"]] == [
        r["n_missed"] for r in runs["depth_fit"]["per_object"]
    ]
    # printed: both runs' labels and, per object, the rotation error the printed table says it shows
    assert "uni6dv2 + depth fit (post-processing, its own run)" in printed and "RE deg" in printed
    for label, name, plain, sym in finite:
        row = next(r for r in runs["network" if label == "uni6dv2" else "depth_fit"]["per_object"] if r["name"] == name)
        shown = f"{sym if row['symmetric'] else plain:.1f}"
        line = next(ln for ln in printed.splitlines() if ln.split() and ln.split()[0] == name + "*" * row["symmetric"])
        column = line.split("|")[1 if label == "uni6dv2" else 2]  # object N miss | network | depth fit
        assert column.split()[0] == shown, (shown, line)
    text = (out / "report" / "summary.md").read_text()
    assert "![overlays with the depth fit](overlays_grid_depth_fit.png)" in text and "RE mod sym" in text
    assert "overlays_grid_depth_fit.png" in printed
    fit_grid = cv2.imread(str(out / "report" / "overlays_grid_depth_fit.png"))
    assert fit_grid.shape == grid.shape and not np.array_equal(fit_grid, grid)  # the same frames, other poses
    # a second run with --skip-train reuses the trained steps and the report agrees
    assert main(["demo", "--quick", "--skip-train", "--out", str(out)]) == 0
    assert "(reused)" in capsys.readouterr().out
    again = json.loads((out / "report" / "summary.json").read_text())
    assert again["pooled"] == record["pooled"] and again["seconds"]["train_seg"] is None
    assert again["runs"]["depth_fit"]["per_object"] == runs["depth_fit"]["per_object"]  # deterministic
    # and --checkpoints evaluates named weights into another folder (the data is generated there)
    other = tmp_path / "other"
    assert (
        main(
            [
                "demo",
                "--quick",
                "--out",
                str(other),
                "--checkpoints",
                str(out / "seg" / "final.pth"),
                str(out / "pose" / "final.pth"),
            ]
        )
        == 0
    )
    assert json.loads((other / "report" / "results.json").read_text())["pooled"] == record["pooled"]
    assert not (other / "seg").exists()
    text = (other / "report" / "summary.md").read_text()
    assert "evaluated the given checkpoints" in text and "trained with preset" not in text
    assert f"--checkpoints {out / 'seg' / 'final.pth'} {out / 'pose' / 'final.pth'}" in text
    # --xyz-branch grafts a branch onto the trained step 2 and evaluates that; the trained file stays
    branch = tmp_path / "xyz"
    small = ["model.rotation=xyz_branch", "model.xyz_size=16", "model.xyz_channels=[8,16]", "model.xyz_fc_channels=32"]
    small += ["xyz_pretrain.max_iters=2", "xyz_pretrain.batch_size=8", "xyz_pretrain.views_per_epoch=16"]
    small += [
        "xyz_pretrain.eval_views=7",
        "xyz_pretrain.warmup=1",
        "xyz_pretrain.num_workers=0",
        "render.sensor_noise=false",
    ]
    sets = [a for o in small for a in ("--set", o)]
    assert (
        main(["train", "--step", "xyz", "--config", "tiny", "--data", str(out / "data"), *sets, "--out", str(branch)])
        == 0
    )
    trained = load_checkpoint(out / "pose" / "final.pth")["model"]
    args = ["demo", "--quick", "--skip-train", "--out", str(out)]
    assert main([*args, "--xyz-branch", str(branch / "final.pth")]) == 0
    printed = capsys.readouterr().out
    grafted = json.loads((out / "report" / "summary.json").read_text())
    assert grafted["xyz_branch"] == str(branch / "final.pth") and grafted["xyz_branch_source"] == "given"
    assert (
        grafted["pose_checkpoint"] == str(out / "pose" / "with_xyz_branch.pth")
        and grafted["seconds"]["graft_xyz_branch"] > 0
    )
    assert grafted["pose_checkpoint_trained"] == str(out / "pose" / "final.pth")
    assert f"rotation from the XYZ branch {branch / 'final.pth'}" in printed
    assert f"--xyz-branch {branch / 'final.pth'}" in (out / "report" / "summary.md").read_text()
    joined = load_checkpoint(out / "pose" / "with_xyz_branch.pth")
    assert joined["config"]["model"]["rotation"] == "xyz_branch"
    assert all(torch.equal(joined["model"][k], v) for k, v in trained.items() if isinstance(v, torch.Tensor))
    assert load_checkpoint(out / "pose" / "final.pth")["model"].keys() == trained.keys()  # left as trained
    # the same detections and translations, another rotation: ADD(S) moves, the misses do not
    assert grafted["pooled"]["n_missed"] == record["pooled"]["n_missed"]
    assert grafted["pooled"]["add_or_add_s_auc"] != record["pooled"]["add_or_add_s_auc"]
    # and --xyz-branch none evaluates the trained file again (the grafted one is removed)
    assert main([*args, "--xyz-branch", "none"]) == 0
    plain = json.loads((out / "report" / "summary.json").read_text())
    assert plain["pooled"] == record["pooled"] and plain["xyz_branch_source"] == "off"
    assert not (out / "pose" / "with_xyz_branch.pth").exists()
    assert "--xyz-branch none" in (out / "report" / "summary.md").read_text()


def test_demo_flag_errors(tmp_path, capsys):
    assert main(["demo", "--checkpoints", "a.pth", "b.pth", "--out", str(tmp_path)]) == 2
    assert "--checkpoints: a.pth is not a file" in capsys.readouterr().err
    assert main(["demo", "--quick", "--skip-train", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "--skip-train" in err and "final.pth does not exist" in err and "Traceback" not in err
    assert main(["demo", "--size", "240", "320", "--out", str(tmp_path)]) == 2
    assert "--size goes with --geometry" in capsys.readouterr().err
    assert main(["demo", "--geometry", "--quick", "--out", str(tmp_path)]) == 2
    assert "--geometry runs no network" in capsys.readouterr().err
    assert main(["demo", "--quick", "--xyz-branch", str(tmp_path / "none.pth"), "--out", str(tmp_path)]) == 2
    assert "--xyz-branch: " in capsys.readouterr().err
    assert not any(tmp_path.iterdir())  # no error left anything behind


def test_demo_presets_are_the_lite_networks_for_a_shorter_run():
    from uni6d.apps.demo import DEMO_MODES
    from uni6d.config import PoseConfig, SegConfig, load_config, to_dict

    full = DEMO_MODES["full"]
    for cls, kind, preset in ((SegConfig, "seg", full.seg_preset), (PoseConfig, "pose", full.pose_preset)):
        demo, lite = to_dict(load_config(cls, kind, preset)), to_dict(load_config(cls, kind, "lite"))
        assert demo["model"] == lite["model"] and demo["input"] == lite["input"] and demo["data"] == lite["data"]
        assert demo["train"]["cpu_bf16"] == "auto" and not lite["train"]["cpu_bf16"]
        assert demo["optim"]["max_iters"] == 480 < lite["optim"]["max_iters"]
        assert max(demo["optim"]["milestones"]) < 480
    pose = load_config(PoseConfig, "pose", full.pose_preset)
    assert pose.loss.lambda0_milestones[-1] < pose.optim.max_iters and pose.method == "uni6dv2"


def test_skip_train_on_a_fresh_folder_takes_the_published_weights(tmp_path, monkeypatch):
    from uni6d.apps import demo as pipeline_demo

    weights = tmp_path / "weights"
    monkeypatch.setattr(pipeline_demo, "PUBLISHED_WEIGHTS", weights)
    out = tmp_path / "demo"
    assert pipeline_demo.published_checkpoints() is None  # none published: --skip-train is an error
    with pytest.raises(ValueError, match="--skip-train: .*final.pth does not exist"):
        pipeline_demo._checkpoints(out, None, skip_train=True, published=True)
    weights.mkdir()
    for name in pipeline_demo.PUBLISHED:
        (weights / name).write_bytes(b"x")
    seg, pose, may_train, source = pipeline_demo._checkpoints(out, None, skip_train=True, published=True)
    assert (seg, pose, may_train) == (weights / "seg_lite.pth", weights / "uni6dv2_lite.pth", False)
    assert source == "published"
    # the quick mode never takes them (they are lite models), and trained weights in OUT come first
    with pytest.raises(ValueError, match="--skip-train"):
        pipeline_demo._checkpoints(out, None, skip_train=True, published=False)
    for step in ("seg", "pose"):
        (out / step).mkdir(parents=True)
        (out / step / "final.pth").write_bytes(b"x")
    assert pipeline_demo._checkpoints(out, None, skip_train=True, published=True) == (
        out / "seg" / "final.pth",
        out / "pose" / "final.pth",
        False,
        "trained",
    )


def _run(label: str, refine: str, re_deg: float, re_sym_deg: float) -> dict:
    row = {"n_instances": 4, "n_missed": 1, "add_s_auc": 50.0, "add_or_add_s_auc": 40.0, "add_or_add_s_acc": 25.0}
    rows = [
        {"obj_id": 3, "name": "mug", "symmetric": False, **row, "median_rotation_error_deg": re_deg},
        {"obj_id": 6, "name": "ring", "symmetric": True, **row, "median_rotation_error_deg": 150.0},
        {"obj_id": 2, "name": "duck", "symmetric": False, **row, "n_missed": 4, "median_rotation_error_deg": None},
    ]
    rows[0]["median_rotation_error_sym_deg"] = re_deg
    rows[1]["median_rotation_error_sym_deg"] = re_sym_deg
    rows[2]["median_rotation_error_sym_deg"] = None
    pooled = {
        "add_s_auc": 83.0 if refine == "none" else 91.5,
        "add_or_add_s_auc": 65.3,
        "n_instances": 12,
        "n_missed": 6,
    }
    run = {"label": label, "refine": refine, "pooled": pooled, "mean_of_objects": {"add_or_add_s_acc": 1.0}}
    run["per_object"] = rows
    if refine == "fit":
        run.update(fit_ms_per_instance=21.0, fit_seconds=12.5)
    return run


def _summary(weights: str) -> dict:
    seconds = {
        "generate": 1.0,
        "train_seg": None,
        "train_pose": None,
        "evaluate_seg": 1.0,
        "evaluate_pose": 1.0,
        "overlays": 1.0,
        "evaluate_pose_depth_fit": 30.0,
        "overlays_depth_fit": 2.0,
        "total": 5.0,
    }
    pooled = {"add_s_auc": 83.0, "add_or_add_s_auc": 65.3, "n_instances": 10, "n_missed": 1}
    return {
        "mode": "full",
        "out": "o",
        "presets": {"synth": "demo", "seg": "demo", "pose": "demo"},
        "weights": weights,
        "data": "o/data",
        "seg_checkpoint": "weights/seg_lite.pth",
        "pose_checkpoint": "weights/uni6dv2_lite.pth",
        "report": "o/report",
        "min_score": 0.3,
        "pooled": pooled,
        "mean_of_objects": {"add_or_add_s_acc": 1.0},
        "step1": {"mask_ap": 1.0, "box_ap": 2.0, "mask_ap50": 3.0, "n_images": 100},
        "timings_ms": {},
        "runs": {
            "network": _run("uni6dv2", "none", 123.4, 117.2),
            "depth_fit": _run("uni6dv2 + depth fit", "fit", 1.8, 4.7),
        },
        "seconds": seconds,
    }


def test_the_summary_says_which_weights_it_evaluated():
    from uni6d.apps.demo import _summary_markdown, format_summary

    published = _summary_markdown(_summary("published"))
    assert (
        "evaluated the published weights `weights/seg_lite.pth` (step 1) and `weights/uni6dv2_lite.pth` (step 2, "
        "Uni6Dv2 with the XYZ rotation branch)"
    ) in published
    assert "trained with preset" not in published and "seg_demo" not in published
    assert "the published lite weights of weights/ (no training)" in format_summary(_summary("published"))
    assert "training presets" not in format_summary(_summary("published"))
    trained = _summary_markdown(_summary("trained"))
    assert "step 1 trained with preset `seg_demo`, step 2 (Uni6Dv2) with `pose_demo`" in trained
    assert "`uni6d demo --skip-train --out o`" in trained


def test_the_summary_gives_the_rotation_error_per_object_for_both_runs():
    from uni6d.apps.demo import _summary_markdown, format_summary

    printed = format_summary(_summary("published")).splitlines()
    rows = {line.split()[0]: line for line in printed if line.startswith("    ") and "|" in line}
    # network | depth fit: a plain object shows its plain angle, a symmetric one (*) its symmetry-aware one
    assert [c.split() for c in rows["mug"].split("|")[1:]] == [
        ["123.4", "50.0", "40.0", "25.0"],
        ["1.8", "50.0", "40.0", "25.0"],
    ]
    assert [c.split()[0] for c in rows["ring*"].split("|")[1:]] == ["117.2", "4.7"]
    assert [c.split()[0] for c in rows["duck"].split("|")[1:]] == ["-", "-"]  # no instance matched
    assert rows["mug"].split("|")[0].split() == ["mug", "4", "1"]
    head = next(line for line in printed if line.strip().startswith("object"))
    assert head.index("uni6dv2 + depth fit") > head.index("uni6dv2 ")
    fit_line = next(line for line in printed if line.startswith("  uni6dv2 + depth fit"))
    assert "ADD-S AUC 91.5" in fit_line and "21 ms per instance" in fit_line and "evaluation 30 s" in fit_line
    assert any("ADD-S AUC 83.0" in line for line in printed if line.startswith("  pipeline"))  # the headline
    md = _summary_markdown(_summary("published"))
    assert "| mug | 4 | 1 | uni6dv2 | 123.4 | 123.4 | 50.0 | 40.0 | 25.0 |" in md
    assert "| | | | uni6dv2 + depth fit | 1.8 | 1.8 | 50.0 | 40.0 | 25.0 |" in md
    assert "| **ring** | 4 | 1 | uni6dv2 | 150.0 | 117.2 |" in md  # symmetric in bold, both angles
    assert "| evaluate_pose_depth_fit | 30.0 |" in md and "12.5 s of it in the fit, a median of 21 ms" in md
    assert (
        "![overlays](overlays_grid.png)" in md and "![overlays with the depth fit](overlays_grid_depth_fit.png)" in md
    )


def _object_model(obj_id: int, **symmetries):
    from uni6d.models3d import ObjectModel

    points = np.array([[0.05, 0, 0], [-0.05, 0, 0], [0, 0.05, 0], [0, -0.05, 0], [0, 0, 0.05], [0, 0, -0.05]])
    return ObjectModel(
        obj_id=obj_id,
        name=f"obj_{obj_id}",
        vertices=points,
        faces=None,
        points=points,
        diameter=0.1,
        bbox_min=np.full(3, -0.05),
        bbox_size=np.full(3, 0.1),
        **symmetries,
    )


def _rot(axis: str, deg: float) -> np.ndarray:
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    if axis == "x":
        return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def test_the_summary_takes_the_rotation_errors_of_the_evaluation(tmp_path):
    from types import SimpleNamespace

    from uni6d.apps.demo import _fit_ms_per_instance, _fit_seconds, _per_object
    from uni6d.evaluation.pose import evaluate_split
    from uni6d.structures import Instance, PoseEstimate, RGBDFrame

    box_a, box_b = np.array([10.0, 10, 50, 50]), np.array([100.0, 100, 150, 150])
    t = np.array([0.0, 0.0, 0.6])
    gt = [
        Instance(obj_id=1, R_m2c=np.eye(3), t_m2c=t, box=box_a, gt_id=0),  # a can: symmetric about z
        Instance(obj_id=2, R_m2c=np.eye(3), t_m2c=t, box=box_a, gt_id=1),
        Instance(obj_id=2, R_m2c=np.eye(3), t_m2c=t, box=box_b, gt_id=2),  # no estimate overlaps it: missed
        Instance(obj_id=9, R_m2c=np.eye(3), t_m2c=t, box=box_b, gt_id=3),  # an object the network does not know
        Instance(obj_id=4, R_m2c=np.eye(3), t_m2c=t, box=box_b, gt_id=4),  # known, never estimated
    ]
    K = np.array([[300.0, 0, 80], [0, 300.0, 60], [0, 0, 1]])
    frame = RGBDFrame(
        rgb=np.zeros((120, 160, 3), np.uint8),
        depth_m=np.zeros((120, 160), np.float32),
        K=K,
        instances=gt,
        frame_id="000000/000000",
    )
    can = {"symmetries_continuous": [{"axis": [0.0, 0.0, 1.0], "offset": [0.0, 0.0, 0.0]}]}
    models = {1: _object_model(1, **can), 2: _object_model(2), 4: _object_model(4), 9: _object_model(9)}
    names = {1: "can", 2: "duck", 4: "mug", 9: "bowl"}
    info = SimpleNamespace(
        name="synth",
        symmetric_ids=(1,),
        default_protocol="synth",
        symmetric=lambda protocol: (1,),
        name_of=lambda obj_id: names[obj_id],
    )
    dataset = SimpleNamespace(
        info=info, split="test", frame_ids=lambda: [frame.frame_id], models=lambda: models, load_frame=lambda f: frame
    )
    timings = {"refine": 6.0, "total": 90.0}  # the frame's, shared by its estimates
    estimates = [
        # turned 90 deg about its axis (nothing, for a can) and tilted 30 deg
        PoseEstimate(obj_id=1, R_m2c=_rot("z", 90) @ _rot("x", 30), t_m2c=t, score=0.9, box=box_a, timings_ms=timings),
        PoseEstimate(obj_id=2, R_m2c=_rot("x", 45), t_m2c=t, score=0.8, box=box_a + 2, timings_ms=timings),
    ]
    network = SimpleNamespace(
        obj_ids=(1, 2, 4),
        method="uni6dv2",
        device="cpu",
        precision="fp32",
        pose=SimpleNamespace(cfg={}),
        predict=lambda rgb, depth_m, K, detections=None: estimates,
    )
    record = evaluate_split(network, dataset, tmp_path, progress=False)
    assert [(i["obj_id"], i["missed"]) for i in record["instances"]] == [(1, False), (2, False), (2, True), (4, True)]
    assert _fit_ms_per_instance(record) == 3.0  # 6 ms for the frame's two estimates
    assert _fit_seconds(record) == 0.0  # 6 ms, to a tenth of a second
    rows = _per_object(record)
    assert [(r["name"], r["median_rotation_error_deg"] is None) for r in rows] == [
        ("can", False),
        ("duck", False),
        ("mug", True),
    ]
    # arccos((tr(Rz90 Rx30) - 1) / 2), tr = cos 30; modulo the can's turns only the 30 deg tilt is left
    can_plain = math.degrees(math.acos((math.cos(math.radians(30)) - 1) / 2))
    assert rows[0]["median_rotation_error_deg"] == pytest.approx(can_plain)
    assert rows[0]["median_rotation_error_sym_deg"] == pytest.approx(30.0, abs=0.6)  # 315 turns: 1.14 deg apart
    assert rows[1]["median_rotation_error_deg"] == pytest.approx(45.0)  # the missed duck is left out
    assert rows[1]["median_rotation_error_sym_deg"] == rows[1]["median_rotation_error_deg"]
    assert rows[2]["median_rotation_error_sym_deg"] is None
    assert [r["n_missed"] for r in rows] == [0, 1, 1] and rows[1]["add_or_add_s_acc"] == 0.0  # 45 deg: far off
    assert rows == [
        {k: r[k] for k in rows[0] if not k.startswith("median_")}
        | {"median_rotation_error_deg": r["median_re_deg"], "median_rotation_error_sym_deg": r["median_re_sym_deg"]}
        for r in record["per_object"]
    ]


def test_a_finished_demo_run_keeps_only_its_final_checkpoint(tmp_path):
    import torch

    from uni6d.apps.demo import _prune_run
    from uni6d.engine.checkpoint import save_checkpoint

    run = tmp_path / "seg"
    state = {"format": "uni6d-checkpoint", "model": {"w": torch.ones(3)}, "optimizer": {"state": {}}, "config": {}}
    for name in ("last.pth", "iter_0000006.pth", "iter_0000012.pth"):
        save_checkpoint(run / name, state)
    (run / ".last.pth.abcd1234.tmp").write_bytes(b"killed mid-write")
    (run / "log.jsonl").write_text("{}\n")
    _prune_run(run)  # not finished: it may still resume
    assert len(list(run.glob("*.pth"))) == 3
    save_checkpoint(run / "final.pth", state)
    _prune_run(run, export=True)
    assert sorted(p.name for p in run.iterdir()) == ["final.pth", "log.jsonl"]
    final = load_checkpoint(run / "final.pth")
    assert "optimizer" not in final and torch.equal(final["model"]["w"], torch.ones(3))
