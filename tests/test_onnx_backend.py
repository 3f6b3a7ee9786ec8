"""PoseEstimator(backend="onnxruntime"): step 1, step 2 and the Uni6D network exported to ONNX
reproduce the PyTorch poses on tiny trained checkpoints (rotation within 0.5 deg, translation
within 1 mm), and `uni6d export --format onnx` writes every network."""

import numpy as np
import onnx
import pytest

from uni6d.apps.cli import main
from uni6d.data.detect import open_dataset
from uni6d.evaluation.oracle import gt_detections
from uni6d.inference.estimator import PoseEstimator
from uni6d.inference.pose import load_pose_checkpoint

pytest.importorskip("onnxruntime")


@pytest.fixture(scope="module")
def tiny(tiny_data, tiny_runs):
    """Tiny frames; step 1, Uni6Dv2 step 2 and Uni6D trained on them for a few steps (the
    session's runs of conftest.py: ``root / "seg" | "uni6dv2" | "uni6d" / "final.pth"``)."""
    return tiny_data, tiny_runs["seg"].parent


def _angle_deg(Ra, Rb):
    cos = (np.trace(Ra.T @ Rb) - 1) / 2
    return float(np.degrees(np.arccos(np.clip(cos, -1, 1))))


def _assert_same_poses(ref, got):
    assert len(got) == len(ref) > 0
    for a, b in zip(ref, got):  # both sorted by score; the detections agree to float rounding
        assert a.obj_id == b.obj_id
        assert abs(a.score - b.score) < 1e-4
        np.testing.assert_allclose(b.box, a.box, atol=1e-2)
        assert _angle_deg(a.R_m2c, b.R_m2c) < 0.5
        assert np.abs(a.t_m2c - b.t_m2c).max() < 1e-3  # metres
        if a.mask is not None:
            assert (a.mask != b.mask).mean() < 1e-3


@pytest.mark.training
@pytest.mark.parametrize("method", ["uni6dv2", "uni6d"])
def test_onnxruntime_backend_reproduces_the_pytorch_poses(tiny, tmp_path, method):
    data, root = tiny
    seg = root / "seg" / "final.pth" if method == "uni6dv2" else None
    pose = root / method / "final.pth"
    torch_est = PoseEstimator.from_checkpoints(seg, pose, min_score=0.0)
    ort_est = PoseEstimator.from_checkpoints(seg, pose, min_score=0.0, backend="onnxruntime", onnx_dir=tmp_path)
    assert ort_est.backend == "onnxruntime" and type(ort_est.pose.model).__name__ != type(torch_est.pose.model).__name__
    test = open_dataset(data, split="test")
    for frame_id in test.frame_ids()[:2]:
        frame = test.load_frame(frame_id)
        ref = torch_est.predict(frame.rgb, frame.depth_m, frame.K)
        got = ort_est.predict(frame.rgb, frame.depth_m, frame.K)
        _assert_same_poses(ref, got)
        if method == "uni6dv2":  # step 2 alone, on the GT boxes and masks
            dets = gt_detections(frame)
            _assert_same_poses(
                torch_est.predict(frame.rgb, frame.depth_m, frame.K, detections=dets),
                ort_est.predict(frame.rgb, frame.depth_m, frame.K, detections=dets),
            )
    # one graph per network (and per image size for the detectors), reused for every frame
    h, w = frame.rgb.shape[:2]
    names = {"uni6dv2": {"pose.onnx", f"seg_{h}x{w}.onnx"}, "uni6d": {f"uni6d_{h}x{w}.onnx"}}[method]
    assert {p.name for p in tmp_path.glob("*.onnx")} == names


@pytest.mark.training
def test_a_uni6d_network_with_the_xyz_branch_runs_and_exports_with_onnxruntime(tiny, tmp_path, capsys):
    # the branch reads the masks the detector pastes into the frame: a second graph, fed the
    # masked windows between the two, reproduces the PyTorch poses, and they are the branch's
    from uni6d.config import PoseConfig, apply_overrides, load_config, to_dict
    from uni6d.engine.xyz_task import attach_xyz_branch, run_xyz_training

    from conftest import SMALL_XYZ  # tests/conftest.py

    data, root = tiny
    cfg = to_dict(load_config(PoseConfig, "pose", "tiny"))
    cfg["data"]["path"] = str(data)
    run_xyz_training(apply_overrides(PoseConfig, cfg, SMALL_XYZ), tmp_path / "xyz", progress=False)
    plain = root / "uni6d" / "final.pth"
    grafted = attach_xyz_branch(plain, tmp_path / "xyz" / "final.pth", tmp_path / "uni6d_xyz.pth")
    torch_est = PoseEstimator.from_checkpoints(None, grafted, min_score=0.0)
    ort_est = PoseEstimator.from_checkpoints(
        None, grafted, min_score=0.0, backend="onnxruntime", onnx_dir=tmp_path / "ort"
    )
    rt_est = PoseEstimator.from_checkpoints(None, plain, min_score=0.0, backend="onnxruntime", onnx_dir=tmp_path / "rt")
    frame = open_dataset(data, split="test").load_frame(open_dataset(data, split="test").frame_ids()[0])
    got = ort_est.predict(frame.rgb, frame.depth_m, frame.K)
    _assert_same_poses(torch_est.predict(frame.rgb, frame.depth_m, frame.K), got)
    rt = rt_est.predict(frame.rgb, frame.depth_m, frame.K)  # the same detections, the RT head's rotations
    assert [a.obj_id for a in rt] == [b.obj_id for b in got]
    assert max(_angle_deg(a.R_m2c, b.R_m2c) for a, b in zip(rt, got)) > 1.0
    h, w = frame.rgb.shape[:2]
    assert {p.name for p in (tmp_path / "ort").glob("*.onnx")} == {f"uni6d_{h}x{w}.onnx", "uni6d_xyz_branch.onnx"}
    # uni6d export writes both graphs, each with its task
    out = tmp_path / "u.onnx"
    args = ["export", "--format", "onnx", "--checkpoint", str(grafted), "--out", str(out), "--size", "240", "320"]
    assert main(args) == 0
    branch = onnx.load(str(tmp_path / "u_xyz_branch.onnx"))
    assert {p.key: p.value for p in branch.metadata_props}["uni6d.task"] == "uni6d_xyz_branch"
    assert [i.name for i in branch.graph.input] == ["dxy", "boxes", "labels"]
    assert "u_xyz_branch.onnx (its XYZ rotation branch" in capsys.readouterr().out


def test_onnxruntime_backend_errors(tiny):
    data, root = tiny
    with pytest.raises(ValueError, match="backend must be one of"):
        PoseEstimator.from_checkpoints(None, root / "uni6d" / "final.pth", backend="tensorrt")
    with pytest.raises(ValueError, match="fp32 on the CPU"):
        PoseEstimator.from_checkpoints(None, root / "uni6d" / "final.pth", backend="onnxruntime", precision="bf16")
    est = PoseEstimator.from_checkpoints(None, root / "uni6d" / "final.pth", backend="onnxruntime")
    frame = open_dataset(data, split="test").load_frame(open_dataset(data, split="test").frame_ids()[0])
    with pytest.raises(ValueError, match="own detections"):
        est.predict(frame.rgb, frame.depth_m, frame.K, detections=gt_detections(frame))


def test_export_onnx_writes_each_network(tiny, tmp_path, capsys):
    data, root = tiny
    for name, ckpt in (
        ("seg", root / "seg" / "final.pth"),
        ("uni6d", root / "uni6d" / "final.pth"),
        ("pose", root / "uni6dv2" / "final.pth"),
    ):
        out = tmp_path / f"{name}.onnx"
        args = ["export", "--format", "onnx", "--checkpoint", str(ckpt), "--out", str(out)]
        assert main([*args, *(["--size", "240", "320"] if name != "pose" else [])]) == 0
        model = onnx.load(str(out))
        meta = {p.key: p.value for p in model.metadata_props}
        assert meta["uni6d.task"] == name and meta["uni6d.class_ids"] == "[1, 2, 3, 4, 5, 6, 7]"
        inputs = [i.name for i in model.graph.input]
        assert inputs == (["image"] if name != "pose" else ["images", "boxes", "labels"])
        if name != "pose":
            dims = [d.dim_value for d in model.graph.input[0].type.tensor_type.shape.dim]
            channels = (
                4 if name == "seg" else load_pose_checkpoint(ckpt).model.detector.in_channels
            )  # RGB-D; Uni6D's stack
            assert dims == [1, channels, 240, 320]
    assert "checked against PyTorch" in capsys.readouterr().out
    assert (
        main(
            [
                "export",
                "--format",
                "onnx",
                "--checkpoint",
                str(root / "seg" / "final.pth"),
                "--out",
                str(tmp_path / "x.onnx"),
            ]
        )
        == 2
    )  # a detector needs --size
    assert "--size H W" in capsys.readouterr().err and not (tmp_path / "x.onnx").exists()


def test_cli_evaluate_and_benchmark_take_the_backend(tiny, tmp_path, capsys):
    import json

    data, root = tiny
    ckpt = str(root / "uni6dv2" / "final.pth")
    common = ["--seg-checkpoint", str(root / "seg" / "final.pth"), "--data", str(data), "--min-score", "0"]
    records = {}
    for backend in ("torch", "onnxruntime"):
        out = tmp_path / backend
        assert (
            main(
                [
                    "evaluate",
                    "--step",
                    "pose",
                    "--checkpoint",
                    ckpt,
                    *common,
                    "--max-frames",
                    "2",
                    "--backend",
                    backend,
                    "--out",
                    str(out),
                ]
            )
            == 0
        )
        records[backend] = json.loads((out / "results.json").read_text())
    assert records["onnxruntime"]["backend"] == "onnxruntime" and records["torch"]["backend"] == "torch"
    for key in ("add_s_auc", "add_or_add_s_auc", "n_instances"):  # the same poses: the same scores
        assert records["onnxruntime"]["pooled"][key] == pytest.approx(records["torch"]["pooled"][key], abs=0.05)
    capsys.readouterr()
    assert (
        main(
            [
                "benchmark",
                "--checkpoint",
                ckpt,
                *common,
                "--frames",
                "2",
                "--warmup",
                "1",
                "--backend",
                "torch",
                "onnxruntime",
            ]
        )
        == 0
    )
    report = capsys.readouterr().out
    assert "uni6dv2 (torch)" in report and "uni6dv2 (onnxruntime)" in report
    assert "uni6dv2 (onnxruntime): fp32, onnxruntime" in report
    assert (
        main(
            [
                "evaluate",
                "--step",
                "pose",
                "--checkpoint",
                str(root / "uni6d" / "final.pth"),
                "--data",
                str(data),
                "--oracle",
                "masks",
                "--backend",
                "onnxruntime",
                "--out",
                str(tmp_path / "x"),
            ]
        )
        == 2
    )
    assert "an --oracle needs --backend torch" in capsys.readouterr().err


@pytest.mark.parametrize("name", ["seg", "uni6d"])
def test_a_frame_with_no_detection_gives_empty_outputs(tiny, tmp_path, name):
    """A score threshold no detection passes: every output is empty, with its shape (the Uni6D
    graph once failed here in onnxruntime on its per-class reshape)."""
    from uni6d.inference.onnx import OnnxDetector, export_detector_onnx
    from uni6d.inference.seg import load_seg_checkpoint

    _, root = tiny
    if name == "seg":
        net = load_seg_checkpoint(root / "seg" / "final.pth").model
        detector = net
    else:
        net = load_pose_checkpoint(root / "uni6d" / "final.pth").model
        detector = net.detector
    detector.roi_heads.score_thresh = 1.01  # scores are probabilities: none passes
    path = export_detector_onnx(net, tmp_path / f"{name}.onnx", 64, 96)  # checks against PyTorch, too
    image = np.random.default_rng(0).random((1, detector.in_channels, 64, 96), dtype=np.float32)
    got = OnnxDetector(path).run(image)
    shapes = [(0, 4), (0,), (0,), (0, 1, 28, 28)] + ([(0, 3, 3), (0, 3)] if name == "uni6d" else [])
    assert [a.shape for a in got] == shapes
