"""uni6d train / evaluate --step seg end to end on generated tiny frames."""

import json

import numpy as np
import pytest
import torch

from uni6d.apps.cli import main
from uni6d.engine.checkpoint import load_checkpoint
from uni6d.inference.seg import load_seg_checkpoint, to_detections

from conftest import SMALL_SEG, sets  # tests/conftest.py


def test_to_detections_maps_labels_to_obj_ids_and_thresholds_masks():
    out = {
        "labels": torch.tensor([2, 1]),
        "scores": torch.tensor([0.9, 0.4]),
        "boxes": torch.tensor([[0.0, 0.0, 4.0, 4.0], [1.0, 1.0, 3.0, 3.0]]),
        "masks": torch.tensor([[[[0.6, 0.2], [0.5, 0.51]]], [[[0.0, 1.0], [0.49, 0.7]]]]),
    }
    det = to_detections(out, class_ids=(5, 9))
    assert det.obj_ids.tolist() == [9, 5]
    np.testing.assert_array_equal(det.masks[0], [[True, False], [False, True]])
    np.testing.assert_array_equal(det.masks[1], [[False, True], [False, True]])


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("seg_tiny")
    assert (
        main(
            [
                "train",
                "--step",
                "seg",
                "--config",
                "tiny",
                "--out",
                str(out),
                "--set",
                "optim.max_iters=6",
                "--set",
                "train.checkpoint_every=3",
                *sets(SMALL_SEG),
            ]
        )
        == 0
    )
    return out


def test_train_writes_checkpoints_config_and_logs(tiny_run):
    for name in ("final.pth", "last.pth", "config.yaml", "log.jsonl"):
        assert (tiny_run / name).stat().st_size > 0
    ckpt = load_checkpoint(tiny_run / "final.pth")
    assert ckpt["extra_state"]["task"] == "seg"
    assert ckpt["extra_state"]["class_ids"] == [1, 2, 3, 4, 5, 6, 7]  # the default synthetic objects
    assert ckpt["extra_state"]["channels"] == ["r", "g", "b", "d"]  # RGB-D, SPEC §2.2
    assert ckpt["config"]["data"]["path"].endswith("data")  # tiny generated its own frames
    steps = [
        json.loads(line)["iteration"]
        for line in (tiny_run / "log.jsonl").read_text().splitlines()
        if json.loads(line).get("event") == "train"
    ]
    assert steps and max(steps) == 5


def test_checkpoint_alone_rebuilds_the_detector(tiny_run):
    seg = load_seg_checkpoint(tiny_run / "final.pth")
    assert not seg.model.training and seg.model.in_channels == 4 and seg.class_ids == tuple(range(1, 8))
    ckpt = load_checkpoint(tiny_run / "final.pth")
    own = seg.model.state_dict()
    tensors = {k: v for k, v in ckpt["model"].items() if isinstance(v, torch.Tensor)}
    assert len(tensors) > 50  # every parameter and buffer of the detector, not a handful
    for name, tensor in tensors.items():
        torch.testing.assert_close(own[name], tensor)


def test_evaluate_writes_tables(tiny_run, tmp_path, capsys):
    assert (
        main(
            [
                "evaluate",
                "--step",
                "seg",
                "--checkpoint",
                str(tiny_run / "final.pth"),
                "--out",
                str(tmp_path),
                "--max-frames",
                "2",
            ]
        )
        == 0
    )
    assert "mask AP" in capsys.readouterr().out
    record = json.loads((tmp_path / "seg_results.json").read_text())
    assert record["summary"]["n_images"] == 2 and record["summary"]["n_gt"] > 0
    table = (tmp_path / "seg_results.md").read_text()
    assert "mask AP" in table and "MEAN (per object)" in table


def test_resume_continues_to_more_iterations(tiny_run, tmp_path):
    import shutil

    run = tmp_path / "run"
    shutil.copytree(tiny_run, run)
    (run / "final.pth").unlink()
    assert (
        main(
            [
                "train",
                "--step",
                "seg",
                "--config",
                str(run / "config.yaml"),
                "--out",
                str(run),
                "--resume",
                "--set",
                "optim.max_iters=8",
            ]
        )
        == 0
    )
    assert load_checkpoint(run / "final.pth")["iteration"] == 8


def test_config_mistakes_are_clean_errors(tmp_path, capsys):
    assert main(["train", "--step", "seg", "--config", "tiny", "--out", str(tmp_path), "--set", "optim.lrr=1"]) == 2
    err = capsys.readouterr().err
    assert "did you mean 'optim.lr'" in err and "Traceback" not in err
    assert main(["train", "--step", "seg", "--config", "nope", "--out", str(tmp_path)]) == 2
    assert "shipped presets" in capsys.readouterr().err


def test_torchrun_two_processes_through_the_cli(tiny_data, tmp_path):
    """`torchrun --no-python uni6d train ...`: 2 gloo processes, rank 0 alone writes and reports."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    uni6d = Path(sys.executable).parent / "uni6d"
    if not uni6d.exists():
        pytest.skip(f"the uni6d console script is not installed beside {sys.executable}")
    out = tmp_path / "ddp"
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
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
            "seg",
            "--config",
            "tiny",
            "--data",
            str(tiny_data),
            "--out",
            str(out),
            "--set",
            "optim.max_iters=2",
            "--set",
            "train.checkpoint_every=0",
            *sets(SMALL_SEG),
        ],
        capture_output=True,
        text=True,
        env=env,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert proc.stdout.count("trained 2 iterations") == 1
    ckpt = load_checkpoint(out / "final.pth")
    assert ckpt["world_size"] == 2 and ckpt["iteration"] == 2


def test_the_engine_trains_only_on_a_dataset_it_is_given(tmp_path):
    from uni6d.config import SegConfig, load_config
    from uni6d.engine.seg_task import run_seg_training

    cfg = load_config(SegConfig, "seg", "tiny", SMALL_SEG)
    with pytest.raises(ValueError, match=r"has no dataset: cfg\.data\.path is empty and no data_path was given"):
        run_seg_training(cfg, tmp_path / "run")
    assert not (tmp_path / "run").exists()  # refused before anything is written


def test_the_loader_checks_the_task_and_resolves_the_recorded_paths(tmp_path):
    from uni6d.config import SegConfig, load_config, to_dict
    from uni6d.engine.checkpoint import save_checkpoint
    from uni6d.models.build import build_seg_model

    cfg = load_config(SegConfig, "seg", "tiny", SMALL_SEG)
    recorded = {**to_dict(cfg), "data": {**to_dict(cfg.data), "path": "frames"}}
    recorded["model"] = {**recorded["model"], "pretrained": "/gone/imagenet.pth"}
    model = build_seg_model(cfg, num_classes=2)
    extra = {"task": "seg", "class_ids": [3, 7]}
    path = save_checkpoint(
        tmp_path / "seg.pth", {"model": model.state_dict(), "config": recorded, "extra_state": extra}
    )
    (tmp_path / "frames").mkdir()
    seg = load_seg_checkpoint(path)
    # a relative data path is found beside the file; the weights come from it, not from pretrained
    assert seg.cfg.data.path == str(tmp_path / "frames") and seg.cfg.model.pretrained == ""
    assert seg.class_ids == (3, 7) and not seg.model.training
    tensors = {k: v for k, v in model.state_dict().items() if isinstance(v, torch.Tensor)}
    assert len(tensors) > 50
    for key, value in tensors.items():
        torch.testing.assert_close(seg.model.state_dict()[key], value)
    save_checkpoint(tmp_path / "pose.pth", {"config": recorded, "extra_state": {"task": "pose", "class_ids": [3]}})
    with pytest.raises(ValueError, match=r"pose\.pth is not a step-1 \(seg\) checkpoint \(task 'pose'\)$"):
        load_seg_checkpoint(tmp_path / "pose.pth")
    save_checkpoint(tmp_path / "bare.pth", {"extra_state": {"task": "seg"}})
    with pytest.raises(ValueError, match=r"bare\.pth is not a complete uni6d step-1 checkpoint \(no config or class"):
        load_seg_checkpoint(tmp_path / "bare.pth")
