"""The GPU check (benchmarks/gpu/gpu_check.sh) end to end in its tiny CPU mode: every stage runs,
the outputs the device tool brings back are there and hold what they say, and a stage that fails
or finds no time left stops the script with the report still written."""

from __future__ import annotations

import json
import math
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from uni6d.engine.checkpoint import load_checkpoint
from uni6d.inference.pose import load_pose_checkpoint

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "benchmarks" / "gpu" / "gpu_check.sh"
STAGES = ("install", "synth", "fps", "train", "curve", "eval", "export")


def _run(out: Path, work: Path, *args: str, **env: str) -> subprocess.CompletedProcess:
    environ = {
        **os.environ,
        "OUT": str(out),
        "WORK": str(work),
        "PY": sys.executable,
        "OMP_NUM_THREADS": "1",
        **env,
    }
    environ.pop("_GPU_CHECK_INNER", None)
    return subprocess.run(
        ["bash", str(SCRIPT), "--tiny", *args], cwd=ROOT, env=environ, capture_output=True, text=True, timeout=900
    )


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory) -> tuple[subprocess.CompletedProcess, Path, Path]:
    base = tmp_path_factory.mktemp("gpu_check")
    out, work = base / "out", base / "work"
    return _run(out, work), out, work


@pytest.mark.training
def test_every_stage_runs_and_is_timed(tiny_run):
    proc, out, _ = tiny_run
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    report = (out / "report.md").read_text()
    for stage in STAGES:
        assert re.search(rf"^\| {stage} \| \d+ \| ok \|$", report, re.M), f"{stage} missing from\n{report}"
        assert f"== {stage}: done in " in proc.stdout
    # the log under $OUT is the whole output, not only what came after a stage
    assert (out / "gpu_check.log").read_text() == proc.stdout
    # what the device tool brings back: at most 8 files, each at most 16 MiB, plain names
    files = sorted(p.name for p in out.iterdir())
    assert len(files) <= 8 and all(re.fullmatch(r"[A-Za-z0-9._-]+", f) for f in files), files
    assert all((out / f).stat().st_size <= 16 * 2**20 for f in files)


@pytest.mark.training
def test_learning_curve_has_a_rotation_error_per_object_and_checkpoint(tiny_run):
    proc, out, work = tiny_run
    curve = json.loads((out / "curve.json").read_text())
    points = curve["points"]
    assert len(points) >= 2
    iterations = [p["iteration"] for p in points]
    assert iterations == sorted(set(iterations)) and iterations[0] >= 1
    objects = {int(o) for o in points[0]["median_rot_deg"]}
    assert len(objects) >= 3 and objects <= set(curve["obj_ids"])
    # the curve scores the same frames as the evaluation stage (3 test frames in both): all their instances
    n_gt = int(re.search(r"(\d+) GT instances", (out / "eval_tables.md").read_text()).group(1))
    for p in points:
        assert {int(o) for o in p["median_rot_deg"]} == objects
        assert sum(p["n_instances"].values()) == n_gt
        assert all(0.0 <= e <= 180.0 for e in p["median_rot_deg"].values())
        assert all(0.0 <= s <= 180.0 for s in p["rot_spread_deg"].values())
        assert math.isfinite(float(p["loss"]))
    # the last point is the run's end, and the loss fell from the first logged window to it
    log = [json.loads(line) for line in (work / "train" / "run" / "log.jsonl").read_text().splitlines()]
    train = [r for r in log if r["event"] == "train"]
    assert iterations[-1] == train[-1]["iteration"] + 1
    assert train[-1]["losses"]["loss"] < train[0]["losses"]["loss"]
    assert "Median rotation error" in (out / "report.md").read_text()


@pytest.mark.training
def test_training_was_sized_from_the_probe(tiny_run):
    proc, _, work = tiny_run
    probe = re.search(r"probe: ([\d.]+) s per step .* -> (\d+) iterations", proc.stdout)
    assert probe, proc.stdout[-3000:]
    sized = (work / "train" / "sized_config.yaml").read_text()
    assert f"max_iters: {probe.group(2)}" in sized


@pytest.mark.training
def test_exported_checkpoint_reassembles_to_an_fp16_inference_copy(tiny_run, tmp_path):
    _, out, _ = tiny_run
    parts = sorted(out.glob("pose_direct_fp16.pth*"))
    assert parts
    whole = tmp_path / "pose.pth"
    whole.write_bytes(b"".join(p.read_bytes() for p in parts))
    ckpt = load_checkpoint(whole)
    assert ckpt["exported"]["half"] is True and "optimizer" not in ckpt
    floats = [v for v in ckpt["model"].values() if isinstance(v, torch.Tensor) and v.is_floating_point()]
    assert floats and all(v.dtype == torch.float16 for v in floats)
    pose = load_pose_checkpoint(whole)
    assert pose.cfg.name == "pose_tiny" and pose.cfg.data.path == ""


@pytest.mark.training
def test_fps_and_evaluation_tables(tiny_run):
    _, out, _ = tiny_run
    fps = (out / "fps.md").read_text()
    row = re.search(r"\| \*\*FPS\*\* \(1 / median total\) \| ([\d.]+) \|", fps)
    assert row and float(row.group(1)) > 0
    assert "480x640" in fps and "(6.0 poses per frame)" in fps
    assert "Inputs: GT boxes and masks" in (out / "eval_tables.md").read_text()


def test_a_failed_stage_stops_the_script_and_the_report_says_so(tmp_path):
    # no training run to take a curve of: the curve stage fails
    proc = _run(tmp_path / "out", tmp_path / "work", STAGES="install curve")
    assert proc.returncode == 1, proc.stdout[-2000:]
    report = (tmp_path / "out" / "report.md").read_text()
    assert re.search(r"^\| curve \| \d+ \| failed \(exit 1\) \|$", report, re.M), report
    assert "holds no checkpoint" in (tmp_path / "out" / "gpu_check.log").read_text()


def test_no_time_left_stops_before_the_stage(tmp_path):
    proc = _run(tmp_path / "out", tmp_path / "work", STAGES="install synth", BUDGET_S="1")
    assert proc.returncode == 124, proc.stdout[-2000:]
    assert "| synth | - | no time left |" in (tmp_path / "out" / "report.md").read_text()
    assert not (tmp_path / "work" / "data_tiny").exists()
