"""ONNX export of the step-2 network: onnxruntime reproduces PyTorch's poses for any number of
instances and boxes on every FPN level."""

import numpy as np
import pytest
import torch

from uni6d.config import PoseConfig, load_config
from uni6d.inference.onnx import OnnxPoseNet, PoseCropGraph, export_pose_onnx
from uni6d.models.build import build_pose_network

pytest.importorskip("onnxruntime")


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    torch.manual_seed(0)
    net = build_pose_network(load_config(PoseConfig, "pose", "tiny"), 4).eval()
    path = export_pose_onnx(net, tmp_path_factory.mktemp("onnx") / "pose.onnx", crop_side=64)
    return net, OnnxPoseNet(path, threads=1)


@pytest.mark.training
def test_onnxruntime_matches_pytorch_for_any_instance_count_and_level(exported):
    net, session = exported
    g = torch.Generator().manual_seed(1)
    for n in (1, 6):
        side = 160  # boxes from 12 to 150 px: pooled from P2 up to P5
        images = torch.rand((n, net.in_channels, side, side), generator=g)
        sizes = torch.linspace(12, 150, n)
        boxes = torch.stack([torch.full((n,), 4.0), torch.full((n,), 3.0), 4 + sizes, 3 + sizes * 0.9], 1)
        labels = torch.arange(n) % 4 + 1
        if n > 1:
            assert len(set(net.roi_pool.map_levels([boxes]).tolist())) >= 3
        with torch.no_grad():
            ref = net(images, [b[None] for b in boxes], labels, with_aux=False)
        R, t = session.run(images.numpy(), boxes.numpy(), labels.numpy())
        assert R.shape == (n, 3, 3) and t.shape == (n, 3)
        np.testing.assert_allclose(R, ref.R.numpy(), atol=1e-5)
        np.testing.assert_allclose(t, ref.t_out.numpy(), atol=1e-6)
        np.testing.assert_allclose(R @ R.transpose(0, 2, 1), np.broadcast_to(np.eye(3), (n, 3, 3)), atol=1e-5)


def test_any_crop_size_runs(exported):
    net, session = exported
    images = torch.rand((2, net.in_channels, 90, 134))  # the lite crops: short side 96, long side up to 160
    boxes, labels = torch.tensor([[3.0, 4, 120, 85], [30, 20, 70, 60]]), torch.tensor([3, 1])
    with torch.no_grad():
        ref = net(images, [b[None] for b in boxes], labels, with_aux=False)
    R, t = session.run(images.numpy(), boxes.numpy(), labels.numpy())
    np.testing.assert_allclose(R, ref.R.numpy(), atol=1e-5)
    np.testing.assert_allclose(t, ref.t_out.numpy(), atol=1e-6)


def test_the_export_graph_is_the_network(exported):
    net, _ = exported
    images, boxes, labels = (
        torch.rand(2, net.in_channels, 64, 64),
        torch.tensor([[2.0, 2, 60, 60], [10, 5, 40, 50]]),
        torch.tensor([2, 4]),
    )
    with torch.no_grad():
        R, t = PoseCropGraph(net)(images, boxes, labels)
        ref = net(images, [b[None] for b in boxes], labels, with_aux=False)
    torch.testing.assert_close(R, ref.R)
    torch.testing.assert_close(t, ref.t_out)


def test_feature_level_networks_do_not_export():
    cfg = load_config(PoseConfig, "pose", "tiny", ["model.denoising_level=feature"])
    with pytest.raises(ValueError, match="image-level"):
        PoseCropGraph(build_pose_network(cfg, 2))


def test_cli_exports_a_step2_checkpoint_and_refuses_what_it_cannot(tiny_runs, tmp_path, capsys):
    from uni6d.apps.cli import main

    tiny = tiny_runs["uni6dv2"]
    out = tmp_path / "pose.onnx"
    assert main(["export", "--checkpoint", str(tiny / "final.pth"), "--format", "onnx", "--out", str(out)]) == 0
    assert "checked against PyTorch" in capsys.readouterr().out and out.stat().st_size > 1e5
    assert (
        main(
            [
                "export",
                "--checkpoint",
                str(tiny / "final.pth"),
                "--format",
                "onnx",
                "--half",
                "--out",
                str(tmp_path / "x.onnx"),
            ]
        )
        == 2
    )
    assert "--half goes with --format pth" in capsys.readouterr().err


@pytest.mark.training
def test_a_normalised_rt_head_exports(tmp_path):
    torch.manual_seed(0)
    net = build_pose_network(load_config(PoseConfig, "pose", "tiny", ["model.rt_head_norm=true"]), 2).eval()
    session = OnnxPoseNet(export_pose_onnx(net, tmp_path / "pose.onnx", crop_side=64), threads=1)
    images = torch.rand((3, net.in_channels, 64, 64), generator=torch.Generator().manual_seed(2))
    boxes = torch.tensor([[4.0, 4, 60, 60], [10, 8, 40, 50], [2, 2, 30, 30]])
    labels = torch.tensor([1, 2, 1])
    with torch.no_grad():
        ref = net(images, [b[None] for b in boxes], labels, with_aux=False)
    R, t = session.run(images.numpy(), boxes.numpy(), labels.numpy())
    np.testing.assert_allclose(R, ref.R.numpy(), atol=1e-5)
    np.testing.assert_allclose(t, ref.t_out.numpy(), atol=1e-6)
