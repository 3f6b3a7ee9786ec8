import math

import pytest
import torch
from torch import nn
from torchvision.ops import roi_align

from uni6d.config.core import ConfigError, from_dict
from uni6d.config.pose import AUX_TARGETS, PoseModelConfig
from uni6d.data.instance_inputs import TARGET_GROUPS
from uni6d.geometry import IMAGENET_MEAN, IMAGENET_STD, InputSpec
from uni6d.geometry.rotations import rotation_6d_to_matrix
from uni6d.models import build_pose_model
from uni6d.models.pose import (
    AUX_TARGET_CHANNELS,
    AbcHead,
    AuxReconstructionHead,
    DepthDenoiser,
    MultiLevelRoIAlign,
    PoseNet,
    PoseOutput,
    RTHead,
    aux_channel_names,
    pose_channel_normalisation,
)

RGBD = ("r", "g", "b", "d")
H, W = 64, 80
# tiny widths: resnet18, FPN 32, denoiser 32, RT 32 / 64, abc 1 x 16
TINY = dict(
    backbone="resnet18",
    fpn_channels=32,
    rt_conv_channels=32,
    rt_fc_channels=64,
    abc_head_layers=1,
    abc_head_channels=16,
)
# boxes of side 8, 16, 32, 64 px: with canonical scale 32 they go to P2, P3, P4, P5
ALL_LEVEL_BOXES = torch.tensor([[0.0, 0, 8, 8], [10, 10, 26, 26], [20, 20, 52, 52], [8, 0, 72, 64]])


def tiny_cfg(**kw) -> PoseModelConfig:
    return PoseModelConfig(**{**TINY, **kw})


def tiny_net(channels=RGBD, num_classes: int = 3, **kw) -> PoseNet:
    return build_pose_model(tiny_cfg(**kw), channels, num_classes)


def crops(n: int = 2, c: int = len(RGBD)) -> tuple[torch.Tensor, list[torch.Tensor]]:
    """n instance crops with one box each (image level)."""
    images = torch.rand(n, c, H, W)
    boxes = [torch.tensor([[6.0 + 3 * i, 5.0 + 2 * i, 70.0 - i, 58.0 - 2 * i]]) for i in range(n)]
    return images, boxes


@pytest.fixture(autouse=True)
def _seeded():
    torch.manual_seed(0)


# --------------------------------------------------------------------------------------------
# shapes, dtypes, the rotation
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "aux, abc",
    [((), True), (("depth",), False), (("depth", "xy"), True), (("depth", "nrm"), True), (AUX_TARGETS, True)],
)
def test_output_shapes_and_dtypes(aux, abc):
    net = tiny_net(aux_targets=aux, abc=abc)
    images, boxes = crops()
    out = net(images, boxes, torch.tensor([1, 3]))
    assert isinstance(out, PoseOutput) and len(out) == 2
    assert out.rot6d.shape == (2, 6) and out.R.shape == (2, 3, 3) and out.t_out.shape == (2, 3)
    assert out.features.shape == (2, 32, 14, 14)
    names = sum((AUX_TARGET_CHANNELS[t] for t in aux), ())
    assert out.aux_channels == names == net.aux_channels
    if aux:
        assert out.aux.shape == (2, len(names), 28, 28)
    else:
        assert out.aux is None and net.aux_head is None
    assert (out.abc.shape == (2, 3, 28, 28)) if abc else (out.abc is None and net.abc_head is None)
    for t in (out.rot6d, out.R, out.t_out, out.features, out.aux, out.abc):
        if t is not None:
            assert t.dtype == torch.float32 and bool(torch.isfinite(t).all())
    assert out.translation_mode == "absolute"


def test_aux_channel_order_is_canonical():
    assert aux_channel_names(("nrm", "depth")) == ("d", "nx", "ny", "nz")
    assert aux_channel_names(AUX_TARGETS) == ("d", "x", "y", "nx", "ny", "nz")
    assert tuple(AUX_TARGET_CHANNELS) == AUX_TARGETS == tuple(g for g in TARGET_GROUPS if g != "abc")
    assert PoseModelConfig(aux_targets=("nrm", "depth")).aux_targets == ("depth", "nrm")


def test_rotation_is_gram_schmidt_of_rot6d_and_starts_near_identity():
    net = tiny_net()
    images, boxes = crops()
    out = net(images, boxes, torch.tensor([2, 2]))
    R = out.R.detach()
    eye = torch.eye(3).expand(2, 3, 3)
    torch.testing.assert_close(R.transpose(1, 2) @ R, eye, atol=1e-5, rtol=0)
    torch.testing.assert_close(torch.linalg.det(R), torch.ones(2), atol=1e-5, rtol=0)
    torch.testing.assert_close(R, rotation_6d_to_matrix(out.rot6d.detach()))
    # the predictor's bias is the identity's 6D (1, 0, 0, 0, 1, 0) and its weights are N(0, 1e-3)
    assert float((R - eye).abs().max()) < 0.05
    assert float(out.t_out.detach().abs().max()) < 0.05


def test_translation_decoding():
    net = tiny_net(translation="centroid_residual")
    images, boxes = crops()
    out = net(images, boxes, torch.tensor([1, 2]))
    centroids = torch.tensor([[0.1, -0.2, 0.9], [0.0, 0.05, 1.3]])
    assert out.translation_mode == "centroid_residual"
    torch.testing.assert_close(out.translation(centroids), centroids + out.t_out)
    with pytest.raises(ValueError, match="centroid"):
        out.translation()
    absolute = tiny_net()(images, boxes, torch.tensor([1, 2]))
    assert absolute.translation(centroids) is absolute.t_out


# --------------------------------------------------------------------------------------------
# class-specific outputs
# --------------------------------------------------------------------------------------------
def test_rt_head_picks_the_slice_of_the_label():
    head = RTHead(8, num_classes=3, roi_size=14, conv_channels=8, fc_channels=16)
    with torch.no_grad():
        head.predictor.weight.zero_()
        head.predictor.bias.copy_(torch.arange(27.0))  # class c (1..3) -> 9 (c - 1) ... 9 c - 1
    rot6d, t = head(torch.rand(4, 8, 14, 14), torch.tensor([3, 1, 2, 3]))
    expected = torch.stack([torch.arange(9.0) + 9 * (c - 1) for c in (3, 1, 2, 3)])
    torch.testing.assert_close(rot6d, expected[:, :6])
    torch.testing.assert_close(t, expected[:, 6:])


def _fc_outputs(head: RTHead, x: torch.Tensor) -> torch.Tensor:
    """The last FC layer's ReLU output."""
    return head.fcs(head.convs(x))


def test_normalised_rt_head_keeps_its_fc_activations_at_unit_scale():
    torch.manual_seed(0)
    plain = RTHead(32, num_classes=2, conv_channels=32, fc_channels=64)
    normed = RTHead(32, num_classes=2, conv_channels=32, fc_channels=64, norm=True)
    assert sum(isinstance(m, nn.LayerNorm) for m in normed.fcs) == 2
    assert all(isinstance(block[1], nn.GroupNorm) for block in normed.convs)
    x = torch.rand(16, 32, 14, 14) * 0.3  # RoI features of the scale seen in training
    with torch.no_grad():
        plain_fc, normed_fc = _fc_outputs(plain, x), _fc_outputs(normed, x)
    # the plain head shrinks its input layer by layer; the normalised one holds ReLU(N(0, 1)):
    # sd sqrt(1/2 - 1/(2 pi)) = 0.58, half the units on for every crop
    assert float(plain_fc.std()) < 0.05
    assert float(normed_fc.std()) == pytest.approx(0.58, abs=0.08)
    assert float((normed_fc > 0).float().mean(dim=1).min()) > 0.3
    # and the outputs still depend on the input: two crops give different features
    assert float((normed_fc[0] - normed_fc[1]).abs().max()) > 0.1


def test_abc_head_picks_the_channels_of_the_label():
    head = AbcHead(8, num_classes=3, num_layers=1, channels=8)
    logits = head.predictor.mask_fcn_logits
    with torch.no_grad():
        logits.weight.zero_()
        logits.bias.copy_(torch.arange(9.0))
    out = head(torch.rand(3, 8, 14, 14), torch.tensor([2, 3, 1]))
    assert out.shape == (3, 3, 28, 28)
    for i, c in enumerate((2, 3, 1)):
        torch.testing.assert_close(out[i], torch.arange(3.0 * (c - 1), 3.0 * c)[:, None, None].expand(3, 28, 28))


def test_outputs_of_a_label_ignore_the_other_classes_weights():
    net = tiny_net().eval()
    images, boxes = crops()
    labels = torch.tensor([2, 2])
    before = net(images, boxes, labels)
    with torch.no_grad():  # zero classes 1 and 3 in both class-specific predictors
        for c in (0, 2):
            net.rt_head.predictor.weight[9 * c : 9 * c + 9] = 0
            net.rt_head.predictor.bias[9 * c : 9 * c + 9] = 0
            logits = net.abc_head.predictor.mask_fcn_logits
            logits.weight[3 * c : 3 * c + 3] = 0
            logits.bias[3 * c : 3 * c + 3] = 0
        after = net(images, boxes, labels)
        torch.testing.assert_close(after.rot6d, before.rot6d)
        torch.testing.assert_close(after.t_out, before.t_out)
        torch.testing.assert_close(after.abc, before.abc)
        # ... while zeroing the label's own slice does change them
        net.rt_head.predictor.weight[9:18] = 0
        net.abc_head.predictor.mask_fcn_logits.bias[3:6] = 7.0
        changed = net(images, boxes, labels)
    assert not torch.allclose(changed.t_out, before.t_out)
    assert not torch.allclose(changed.abc, before.abc)


# --------------------------------------------------------------------------------------------
# gradients, the optional denoiser
# --------------------------------------------------------------------------------------------
def test_every_parameter_receives_a_gradient():
    net = tiny_net(denoising_level="feature", roi_canonical_scale=32)
    levels = net.roi_pool.map_levels([ALL_LEVEL_BOXES])
    assert levels.tolist() == [0, 1, 2, 3]  # every FPN output conv is used
    images = torch.rand(2, len(RGBD), H, W)
    boxes = [ALL_LEVEL_BOXES[:2], ALL_LEVEL_BOXES[2:]]
    out = net(images, boxes, torch.tensor([1, 2, 3, 1]))
    loss = sum((t * torch.randn_like(t)).sum() for t in (out.rot6d, out.R, out.t_out, out.aux, out.abc))
    loss.backward()
    missing = [n for n, p in net.named_parameters() if p.requires_grad and (p.grad is None or not p.grad.any())]
    assert not missing, missing
    assert any(n.startswith("denoiser.blocks.") for n, _ in net.named_parameters())


def test_denoiser_off_is_identity_with_fewer_parameters():
    on, off = tiny_net(), tiny_net(denoiser=False)
    assert isinstance(on.denoiser, DepthDenoiser) and isinstance(off.denoiser, nn.Identity)
    count = lambda m: sum(p.numel() for p in m.parameters())  # noqa: E731
    # 2 blocks of a 3x3 conv 32 -> 32 (no bias) + GroupNorm (weight, bias)
    assert count(on) - count(off) == count(on.denoiser) == 2 * (32 * 32 * 9 + 2 * 32)
    images, boxes = crops()
    out = off(images, boxes, torch.tensor([1, 1]))
    assert out.features.shape == (2, 32, 14, 14)


def test_denoiser_with_its_own_width_projects_first():
    denoiser = DepthDenoiser(32, num_blocks=3, channels=48)
    assert denoiser.out_channels == 48 and len(denoiser.blocks) == 3
    assert denoiser(torch.rand(2, 32, 14, 14)).shape == (2, 48, 14, 14)
    net = tiny_net(denoiser_channels=48, denoiser_blocks=1)
    out = net(*crops(), torch.tensor([1, 2]))
    assert out.features.shape == (2, 48, 14, 14) and out.aux.shape == (2, 6, 28, 28)


# --------------------------------------------------------------------------------------------
# RoIAlign, feature-level use
# --------------------------------------------------------------------------------------------
def test_roi_pool_is_aligned_roi_align_on_the_fpn_level():
    pool = MultiLevelRoIAlign(canonical_scale=32)
    maps = {name: torch.rand(2, 5, math.ceil(H / s), math.ceil(W / s)) for name, s in zip("0123", (4, 8, 16, 32))}
    boxes = [ALL_LEVEL_BOXES[:3], ALL_LEVEL_BOXES[3:]]
    out = pool(maps, boxes)
    assert out.shape == (4, 5, 14, 14)
    for r, (image, level) in enumerate([(0, 0), (0, 1), (0, 2), (1, 3)]):
        stride = 4 * 2**level
        rois = torch.cat([torch.tensor([[float(image)]]), ALL_LEVEL_BOXES[r : r + 1]], dim=1)
        expected = roi_align(maps[str(level)], rois, 14, spatial_scale=1 / stride, sampling_ratio=2, aligned=True)
        torch.testing.assert_close(out[r : r + 1], expected)
    # a 224 px box goes to P4 with the default canonical scale (FPN paper, Eq. 1)
    assert MultiLevelRoIAlign().map_levels([torch.tensor([[0.0, 0, 224, 224]])]).tolist() == [2]


def test_feature_level_boxes_match_single_box_calls():
    net = tiny_net(denoising_level="feature").eval()
    image = torch.rand(1, len(RGBD), H, W)
    boxes = torch.tensor([[4.0, 6, 40, 50], [30, 10, 76, 60], [12, 20, 30, 34]])
    labels = torch.tensor([3, 1, 2])
    with torch.no_grad():
        joint = net(image, [boxes], labels)
        singles = [net(image, [boxes[i : i + 1]], labels[i : i + 1]) for i in range(3)]
    assert len(joint) == 3
    for name in ("rot6d", "R", "t_out", "aux", "abc", "features"):
        # batched convolutions sum in another order: float32 rounding only
        expected = torch.cat([getattr(s, name) for s in singles])
        torch.testing.assert_close(getattr(joint, name), expected, atol=1e-4, rtol=1e-4)
    # an image without boxes is allowed at feature level
    with torch.no_grad():
        two = net(torch.cat([image, image]), [boxes, boxes[:0]], labels)
    torch.testing.assert_close(two.t_out, joint.t_out, atol=1e-5, rtol=0)
    empty = net(image, [boxes[:0]], labels[:0])
    assert empty.R.shape == (0, 3, 3) and empty.aux.shape == (0, 6, 28, 28) and empty.abc.shape == (0, 3, 28, 28)


def test_image_level_takes_one_box_per_image():
    net = tiny_net()
    images, _ = crops(1)
    with pytest.raises(ValueError, match="image-level denoising"):
        net(images, [torch.tensor([[0.0, 0, 10, 10], [5, 5, 20, 20]])], torch.tensor([1, 1]))


# --------------------------------------------------------------------------------------------
# input checks, config errors, the builder
# --------------------------------------------------------------------------------------------
def test_forward_input_errors():
    net = tiny_net()
    images, boxes = crops()
    with pytest.raises(ValueError, match=r"images must be an \(N, 4, H, W\)"):
        net(images[:, :3], boxes, torch.tensor([1, 1]))
    with pytest.raises(TypeError, match="float"):
        net(images.to(torch.uint8), boxes, torch.tensor([1, 1]))
    with pytest.raises(ValueError, match="boxes must be a list of 2"):
        net(images, boxes[:1], torch.tensor([1]))
    with pytest.raises(ValueError, match=r"labels must be an \(2,\) int64"):
        net(images, boxes, torch.tensor([1.0, 1.0]))
    with pytest.raises(ValueError, match=r"labels must lie in 1..3"):
        net(images, boxes, torch.tensor([0, 1]))
    with pytest.raises(ValueError, match="x_max > x_min"):
        net(images, [boxes[0], torch.tensor([[10.0, 10, 5, 20]])], torch.tensor([1, 1]))


def test_config_errors():
    with pytest.raises(ValueError, match="aux_targets.*unknown \\['uv'\\]"):
        PoseModelConfig(aux_targets=("depth", "uv"))
    with pytest.raises(ValueError, match="repeat"):
        PoseModelConfig(aux_targets=("depth", "depth"))
    for bad in (0, 1, -14, 14.0, True):
        with pytest.raises(ValueError, match="roi_size"):
            PoseModelConfig(roi_size=bad)
    with pytest.raises(ValueError, match="denoiser_blocks"):
        PoseModelConfig(denoiser_blocks=0)
    with pytest.raises(ValueError, match="translation"):
        PoseModelConfig(translation="relative")
    with pytest.raises(ConfigError, match="did you mean 'nrm'"):
        from_dict(PoseModelConfig, {"aux_targets": ["depth", "nrml"]})
    assert from_dict(PoseModelConfig, {"aux_targets": []}).aux_targets == ()
    for bad in (0, -1, True):
        with pytest.raises(ValueError, match="num_classes"):
            build_pose_model(tiny_cfg(), RGBD, bad)
    with pytest.raises(ValueError, match="num_classes"):
        RTHead(8, 0)
    with pytest.raises(ValueError, match="at least one aux target"):
        AuxReconstructionHead(8, ())
    with pytest.raises(ValueError, match="unknown"):
        build_pose_model(tiny_cfg(), ("r", "g", "b", "depth"), 2)
    with pytest.raises(ValueError, match="pretrained needs an input starting with r, g, b"):
        build_pose_model(tiny_cfg(pretrained="weights.pth"), ("d", "u", "v"), 2)


def test_channel_normalisation_constants():
    names = ("r", "b", "d", "u", "x", "y", "nx", "nz", "pe_sin0_u", "pe_cos3_v")
    mean, std = pose_channel_normalisation(names)
    assert mean == (IMAGENET_MEAN[0], IMAGENET_MEAN[2], 0.5, 0.5, 0, 0, 0, 0, 0, 0)
    assert std[:4] == pytest.approx((IMAGENET_STD[0], IMAGENET_STD[2], math.sqrt(1 / 12), math.sqrt(1 / 12)))
    assert std[4:] == (0.5, 0.5, 1, 1, 1, 1)
    with pytest.raises(ValueError, match="unknown \\['pe_tan0_u'\\]"):
        pose_channel_normalisation(("r", "pe_tan0_u"))
    net = tiny_net(("d", "x"))
    torch.testing.assert_close(
        net.normalise(torch.tensor([1.0, 0.25])[None, :, None, None]).flatten(),
        torch.tensor([0.5 / math.sqrt(1 / 12), 0.5]),
    )


def test_build_from_input_spec_with_all_groups_runs():
    spec = InputSpec()  # rgb, d, uv, xy, nrm and 16 PE channels
    assert spec.num_channels == 27
    net = build_pose_model(tiny_cfg(backbone="mobilenet_v3_large", norm="group"), spec, 2)
    assert net.channels == spec.channels and net.backbone.body["0"][0].in_channels == 27
    assert net.normalise.mean.shape == (27,) and "normalise.mean" in net.state_dict()
    images, boxes = crops(2, 27)
    out = net(images, boxes, torch.tensor([2, 1]))
    assert out.R.shape == (2, 3, 3) and out.aux.shape == (2, 6, 28, 28)


def test_state_dict_round_trip_and_channel_check():
    net = tiny_net().eval()
    images, boxes = crops()
    state = net.state_dict()
    assert state["_extra_state"]["channels"] == list(RGBD)
    other = tiny_net().eval()
    other.load_state_dict(state)
    labels = torch.tensor([1, 2])
    with torch.no_grad():
        torch.testing.assert_close(other(images, boxes, labels).R, net(images, boxes, labels).R)
    wrong = tiny_net(("r", "g", "b", "u"))
    with pytest.raises(ValueError, match="channels"):
        wrong.load_state_dict(state)


def test_pretrained_rgb_weights_seed_the_backbone(tmp_path):
    import torchvision

    source = torchvision.models.resnet18(weights=None).state_dict()
    path = tmp_path / "resnet18.pth"
    torch.save(source, path)
    net = build_pose_model(tiny_cfg(pretrained=str(path)), RGBD, 2)
    conv1 = net.backbone.body.conv1.weight
    assert conv1.shape == (64, 4, 7, 7)
    torch.testing.assert_close(conv1[:, :3], source["conv1.weight"])
    torch.testing.assert_close(net.backbone.body.layer4[1].conv2.weight, source["layer4.1.conv2.weight"])


def test_a_step1_checkpoint_seeds_the_backbone_channel_by_name(tmp_path):
    from uni6d.config import SegModelConfig
    from uni6d.models.build import build_uni6d_model

    # a step-1 Mask R-CNN over r, g, b, d, saved the way the engine nests it ({"model": ...})
    step1 = build_uni6d_model(SegModelConfig(backbone="resnet18", fpn_channels=32), tiny_cfg(), RGBD, 2).detector
    source = step1.state_dict()
    path = tmp_path / "seg.pth"
    torch.save({"model": source}, path)
    channels = ("r", "g", "b", "u", "v", "d")  # d moved behind u, v: the slices go by name, not position
    net = build_pose_model(tiny_cfg(pretrained=str(path)), channels, 2)
    conv1, src = net.backbone.body.conv1.weight, source["backbone.body.conv1.weight"]
    torch.testing.assert_close(conv1[:, :3], src[:, :3])
    torch.testing.assert_close(conv1[:, 5], src[:, 3])
    assert not torch.allclose(conv1[:, 3], src[:, 3])  # u: kaiming-uniform, not d's slice
    torch.testing.assert_close(
        net.backbone.fpn.layer_blocks[0][0].weight, source["backbone.fpn.layer_blocks.0.0.weight"]
    )
    torch.testing.assert_close(net.backbone.body.layer4[1].conv2.weight, source["backbone.body.layer4.1.conv2.weight"])
