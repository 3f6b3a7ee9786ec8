"""The XYZ rotation branch (uni6d.models.pose.xyz_branch) and its place in PoseNet."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from uni6d.config import PoseConfig, load_config
from uni6d.models.build import build_pose_model, build_xyz_branch, load_xyz_branch
from uni6d.models.pose.xyz_branch import XYZ_CHANNELS, XYZRotationBranch

from conftest import SMALL_POSE  # noqa: F401  (tests/conftest.py: the small step-2 sizes)


def _crop(h=40, w=48, offset=(0, 0), z=0.6) -> tuple[torch.Tensor, torch.Tensor]:
    """(3, h, w) d, x, y of a tilted square patch at depth ~z, and its (4,) box."""
    img = torch.zeros(3, h, w)
    y0, x0 = 8 + offset[0], 10 + offset[1]
    ys, xs = torch.meshgrid(torch.arange(20.0), torch.arange(24.0), indexing="ij")
    depth = z + 0.002 * xs + 0.001 * ys
    img[0, y0 : y0 + 20, x0 : x0 + 24] = depth / 2.0
    img[1, y0 : y0 + 20, x0 : x0 + 24] = (xs - 12) * 0.003
    img[2, y0 : y0 + 20, x0 : x0 + 24] = (ys - 10) * 0.003
    return img, torch.tensor([x0, y0, x0 + 24, y0 + 20], dtype=torch.float32)


def test_geometry_is_centred_masked_and_independent_of_crop_placement_and_padding():
    branch = XYZRotationBranch(2, XYZ_CHANNELS, 2.0, size=16, channels=(8, 8))
    a, box_a = _crop()
    b, box_b = _crop(h=56, w=70, offset=(5, 9))  # the same patch elsewhere in a bigger crop
    g = branch.geometry(torch.stack([a, a]), torch.stack([box_a, box_a]))
    g2 = branch.geometry(b[None], box_b[None])
    assert torch.allclose(g[0], g2[0], atol=1e-5)
    assert torch.allclose(g[0], g[1])
    mask = g[0, 3]
    assert mask.max() == 1.0 and mask.min() >= 0.0
    # centred: the masked mean of X, Y, Z is ~0, and the values are in units of scale_m (0.1 m)
    inner = mask > 0.99
    assert g[0, :3][:, inner].mean(1).abs().max() < 0.05
    assert 0.2 < g[0, 0][inner].max() < 0.5  # X reaches ~0.035 m = 0.35 x 0.1 m
    # moving the patch 10 cm further shifts nothing (centred), and stretching it changes it
    far, _ = _crop(z=0.7)
    assert torch.allclose(branch.geometry(far[None], box_a[None]), g[:1], atol=1e-4)
    wide = a.clone()
    wide[1] *= 2
    assert not torch.allclose(branch.geometry(wide[None], box_a[None]), g[:1], atol=1e-2)


def test_the_depth_band_drops_what_a_bleeding_mask_adds_behind_the_object():
    plain = XYZRotationBranch(2, XYZ_CHANNELS, 2.0, size=16, channels=(8, 8))
    banded = XYZRotationBranch(2, XYZ_CHANNELS, 2.0, size=16, channels=(8, 8), depth_band_m=0.1)
    a, box = _crop()
    bled = a.clone()  # the mask ran onto the table 30 cm behind, along two sides of the patch
    bled[0, 8:28, 4:10] = 0.9 / 2.0
    bled[0, 28:34, 4:34] = 0.9 / 2.0
    bled[1, bled[0] == 0.45] = -0.04
    bled[2, bled[0] == 0.45] = 0.04
    clean = plain.geometry(a[None], box[None])
    assert torch.allclose(banded.geometry(a[None], box[None]), clean)  # nothing far: nothing dropped
    assert not torch.allclose(plain.geometry(bled[None], box[None]), clean, atol=0.05)  # the centroid moved
    assert torch.allclose(banded.geometry(bled[None], box[None]), clean, atol=1e-5)
    with pytest.raises(ValueError, match="depth_band_m >= 0"):
        XYZRotationBranch(2, XYZ_CHANNELS, 2.0, depth_band_m=-0.1)


def test_label_picks_its_class_and_bad_configs_are_refused():
    torch.manual_seed(0)
    branch = XYZRotationBranch(3, ("r", "d", "x", "y"), 2.0, size=16, channels=(8, 8)).eval()
    a, box = _crop()
    x = torch.cat([torch.zeros(1, 40, 48), a])[None].expand(3, -1, -1, -1)
    out = branch(x, box[None].expand(3, 4), torch.tensor([1, 2, 3]))
    full = branch.rot(branch.fc(branch.convs(branch.geometry(x[:1], box[None])))).reshape(3, 6)
    assert torch.allclose(out, full, atol=1e-6)
    with pytest.raises(ValueError, match=r"no \['x', 'y'\]"):
        XYZRotationBranch(2, ("r", "g", "b", "d"), 2.0)
    with pytest.raises(ValueError, match="divisible"):
        XYZRotationBranch(2, XYZ_CHANNELS, 2.0, size=20, channels=(8, 8, 8))


def _cfg(**model) -> PoseConfig:
    cfg = load_config(PoseConfig, "pose", "tiny")
    return dataclasses.replace(
        cfg,
        model=dataclasses.replace(
            cfg.model, rotation="xyz_branch", xyz_size=16, xyz_channels=(8, 8), xyz_fc_channels=16, **model
        ),
    )


def test_posenet_takes_its_rotation_from_the_branch_and_its_translation_from_the_rt_head():
    cfg = _cfg()
    torch.manual_seed(0)
    net = build_pose_model(cfg.model, cfg.input, 2).eval()
    assert net.rotation_source == "xyz_branch"
    c = len(net.channels)
    x = torch.zeros(2, c, 48, 48)
    a, box = _crop(48, 48)
    for i, name in enumerate(XYZ_CHANNELS):
        x[:, net.channels.index(name)] = a[i]
    boxes = [box[None], box[None]]
    labels = torch.tensor([1, 2])
    out = net(x, boxes, labels, with_aux=False)
    assert torch.allclose(out.rot6d, net.xyz_branch(x, torch.cat(boxes), labels))
    with torch.no_grad():
        net.xyz_branch.rot.bias += 1.0
    out2 = net(x, boxes, labels, with_aux=False)
    assert not torch.allclose(out2.rot6d, out.rot6d)
    assert torch.equal(out2.t_out, out.t_out)
    # the state dict carries the branch; a network without one refuses it
    plain = build_pose_model(dataclasses.replace(cfg.model, rotation="rt_head"), cfg.input, 2)
    with pytest.raises((RuntimeError, ValueError)):
        plain.load_state_dict(net.state_dict())


def test_xyz_init_loads_a_pretrained_branch_and_refuses_other_files(tmp_path):
    cfg = _cfg()
    torch.manual_seed(1)
    branch = build_xyz_branch(cfg.model, XYZ_CHANNELS, cfg.input.depth_divisor, 2)
    torch.save({"model": branch.state_dict(), "extra_state": {"task": "xyz"}}, tmp_path / "final.pth")
    net = build_pose_model(dataclasses.replace(cfg.model, xyz_init=str(tmp_path / "final.pth")), cfg.input, 2)
    for k, v in branch.state_dict().items():
        assert torch.equal(net.xyz_branch.state_dict()[k], v)
    torch.save({"model": {}, "extra_state": {"task": "pose"}}, tmp_path / "pose.pth")
    with pytest.raises(ValueError, match="not a checkpoint of uni6d train --step xyz"):
        load_xyz_branch(net.xyz_branch, tmp_path / "pose.pth")
    with pytest.raises(ValueError, match="no checkpoint at"):
        load_xyz_branch(net.xyz_branch, tmp_path / "missing.pth")
    small = XYZRotationBranch(2, XYZ_CHANNELS, 2.0, size=16, channels=(4, 4))
    torch.save({"model": small.state_dict(), "extra_state": {"task": "xyz"}}, tmp_path / "small.pth")
    with pytest.raises(ValueError, match="another shape"):
        load_xyz_branch(net.xyz_branch, tmp_path / "small.pth")


def test_config_refuses_the_branch_without_its_channels_or_at_feature_level():
    base = load_config(PoseConfig, "pose", "tiny")
    with pytest.raises(ValueError, match="image-level uni6dv2"):
        dataclasses.replace(
            base, model=dataclasses.replace(base.model, rotation="xyz_branch", denoising_level="feature")
        )
    with pytest.raises(ValueError, match="input.depth and input.xy"):
        dataclasses.replace(
            base,
            model=dataclasses.replace(base.model, rotation="xyz_branch"),
            input=dataclasses.replace(base.input, xy=False),
        )


def test_a_posenet_with_the_branch_exports_to_onnx_with_a_dynamic_instance_count(tmp_path):
    from uni6d.inference.onnx import OnnxPoseNet, export_pose_onnx

    cfg = _cfg(xyz_depth_band_m=0.05)  # the band's masking passes export too
    torch.manual_seed(0)
    net = build_pose_model(cfg.model, cfg.input, 2).eval()
    assert net.xyz_branch.depth_band_m == 0.05
    path = export_pose_onnx(net, tmp_path / "pose.onnx", 48)  # checks 3 random crops against PyTorch
    x = torch.zeros(2, len(net.channels), 48, 56)
    a, box = _crop(48, 56)
    for i, name in enumerate(XYZ_CHANNELS):
        x[:, net.channels.index(name)] = a[i]
    x[1, net.channels.index("x")] *= 1.5
    boxes, labels = torch.stack([box, box]), torch.tensor([2, 1])
    R, _ = OnnxPoseNet(path).run(x.numpy(), boxes.numpy(), labels.numpy())
    with torch.no_grad():
        ref = net(x, [b[None] for b in boxes], labels, with_aux=False)
    assert abs(R - ref.R.numpy()).max() < 1e-4
