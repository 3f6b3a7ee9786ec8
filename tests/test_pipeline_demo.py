"""`uni6d demo --quick`: the whole pipeline end to end on generated tiny frames (the CI demo), and
the demo's modes, flags and errors."""

import json

import cv2
import pytest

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
    # a second run with --skip-train reuses the trained steps and the report agrees
    assert main(["demo", "--quick", "--skip-train", "--out", str(out)]) == 0
    assert "(reused)" in capsys.readouterr().out
    again = json.loads((out / "report" / "summary.json").read_text())
    assert again["pooled"] == record["pooled"] and again["seconds"]["train_seg"] is None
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


def _summary(weights: str) -> dict:
    seconds = {
        "generate": 1.0,
        "train_seg": None,
        "train_pose": None,
        "evaluate_seg": 1.0,
        "evaluate_pose": 1.0,
        "overlays": 1.0,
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
        "seconds": seconds,
    }


def test_the_summary_says_which_weights_it_evaluated():
    from uni6d.apps.demo import _summary_markdown, format_summary

    published = _summary_markdown(_summary("published"))
    assert (
        "evaluated the published study weights `weights/seg_lite.pth` (step 1) and `weights/uni6dv2_lite.pth`"
    ) in published
    assert "trained with preset" not in published and "seg_demo" not in published
    assert "the published lite weights of weights/ (no training)" in format_summary(_summary("published"))
    assert "training presets" not in format_summary(_summary("published"))
    trained = _summary_markdown(_summary("trained"))
    assert "step 1 trained with preset `seg_demo`, step 2 (Uni6Dv2) with `pose_demo`" in trained
    assert "`uni6d demo --skip-train --out o`" in trained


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
