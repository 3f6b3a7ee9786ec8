import math

import pytest
import torch
import torchvision
from torchvision.ops import roi_align

from uni6d.config import InputConfig, PoseModelConfig, SegModelConfig
from uni6d.geometry import IMAGENET_MEAN, IMAGENET_STD, InputSpec
from uni6d.geometry.rotations import rotation_6d_to_matrix
from uni6d.models.build import build_uni6d_model
from uni6d.models.pose.heads import AbcHead, RTHead
from uni6d.models.pose.network import MultiLevelRoIAlign, pose_channel_normalisation
from uni6d.models.pose.output import PoseOutput
from uni6d.models.pose.uni6d_net import Uni6DNet
from uni6d.models.segmentation.maskrcnn import LOSS_KEYS

CHANNELS = ("r", "g", "b", "d", "x", "y")
H, W = 64, 80
# tiny widths: resnet18, FPN 16, small detector and pose heads
DET = dict(
    backbone="resnet18",
    fpn_channels=16,
    rpn_batch_size=32,
    box_batch_size=32,
    representation_size=32,
    mask_head_layers=1,
    mask_head_channels=16,
    box_detections_per_img=10,
)
# canonical scale 32: the boxes of side 8, 16, 32, 64 px go to P2, P3, P4, P5
POSE = dict(rt_conv_channels=16, rt_fc_channels=32, abc_head_layers=1, abc_head_channels=16, roi_canonical_scale=32)
BOXES = [torch.tensor([[0.0, 0, 8, 8], [10, 10, 26, 26]]), torch.tensor([[20.0, 20, 52, 52], [8, 0, 72, 64]])]
LABELS = [torch.tensor([1, 2]), torch.tensor([2, 1])]


def tiny_net(channels=CHANNELS, num_classes: int = 2, det: dict | None = None, pose: dict | None = None) -> Uni6DNet:
    return build_uni6d_model(
        SegModelConfig(**{**DET, **(det or {})}), PoseModelConfig(**{**POSE, **(pose or {})}), channels, num_classes
    )


def targets_of(boxes: list[torch.Tensor], labels: list[torch.Tensor], h: int = H, w: int = W) -> list[dict]:
    """Rectangle masks filling each (integer) box."""
    out = []
    for b, lab in zip(boxes, labels):
        masks = torch.zeros(len(b), h, w, dtype=torch.uint8)
        for m, (x0, y0, x1, y1) in zip(masks, b.int().tolist()):
            m[y0:y1, x0:x1] = 1
        out.append({"boxes": b, "labels": lab, "masks": masks})
    return out


def images_of(n: int = 2, c: int = len(CHANNELS)) -> list[torch.Tensor]:
    return [torch.rand(c, H, W) for _ in range(n)]


def count_calls(module: torch.nn.Module) -> list[int]:
    calls = [0]
    module.register_forward_hook(lambda *_: calls.__setitem__(0, calls[0] + 1))
    return calls


@pytest.fixture(autouse=True)
def _seeded_one_thread():
    torch.manual_seed(0)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


# --------------------------------------------------------------------------------------------
# training: Mask R-CNN losses + poses of the GT boxes
# --------------------------------------------------------------------------------------------
def test_losses_give_the_mask_rcnn_losses_and_one_pose_per_gt_instance():
    net = tiny_net().train()
    calls = count_calls(net.detector.backbone)
    losses, pose = net(images_of(), targets_of(BOXES, LABELS))  # forward == losses
    assert calls == [1]  # one backbone pass for the detector and the pose heads
    assert set(losses) == set(LOSS_KEYS)
    assert all(v.ndim == 0 and bool(torch.isfinite(v)) for v in losses.values())
    assert losses["loss_mask"] > 0 and losses["loss_box_reg"] > 0
    assert isinstance(pose, PoseOutput) and len(pose) == 4
    assert pose.rot6d.shape == (4, 6) and pose.R.shape == (4, 3, 3) and pose.t_out.shape == (4, 3)
    assert pose.abc.shape == (4, 3, 28, 28) and pose.features.shape == (4, 16, 14, 14)
    assert pose.aux is None and pose.aux_channels == () == net.aux_channels
    assert pose.translation_mode == "absolute" == net.translation_mode
    torch.testing.assert_close(pose.R, rotation_6d_to_matrix(pose.rot6d))
    # the RT predictor starts at the identity and t = 0 (weights N(0, 1e-3))
    torch.testing.assert_close(pose.R, torch.eye(3).expand(4, 3, 3), atol=0.05, rtol=0)
    assert pose.t_out.abs().max() < 0.05
    assert net.channels == CHANNELS and net.in_channels == 6 and net.num_classes == 2


@pytest.mark.parametrize("resize", [False, True])
def test_pose_heads_read_the_backbone_features_of_the_gt_boxes(resize):
    det = dict(norm="group", min_size=96, max_size=200) if resize else dict(norm="group")
    net = tiny_net(det=det).train()
    images = images_of()
    _, pose = net.losses(images, targets_of(BOXES, LABELS))

    image_list, _ = net.detector.transform(images)
    assert image_list.image_sizes == ([(96, 120)] * 2 if resize else [(H, W)] * 2)
    pyramid = net.detector.backbone(image_list.tensors)
    scale = 1.5 if resize else 1.0  # 96 / 64 = 120 / 80
    boxes = [b * scale for b in BOXES]
    expected = MultiLevelRoIAlign(output_size=14, canonical_scale=round(32 * scale))(pyramid, boxes)
    torch.testing.assert_close(pose.features, expected)
    # the 32 px box of image 1 (boxes[2]) is pooled from P4 (stride 16), aligned=True
    p4 = roi_align(pyramid["2"], [torch.zeros(0, 4), boxes[1][:1]], 14, 1 / 16, 2, aligned=True)
    torch.testing.assert_close(pose.features[2:3], p4)
    # the heads read those features with the targets' labels, image 0's first
    labels = torch.cat(LABELS)
    rot6d, t_out = net.rt_head(expected, labels)
    torch.testing.assert_close(pose.rot6d, rot6d)
    torch.testing.assert_close(pose.t_out, t_out)
    torch.testing.assert_close(pose.abc, net.abc_head(expected, labels))


def test_every_parameter_receives_a_gradient():
    net = tiny_net().train()  # BatchNorm in training mode, all stages trained
    losses, pose = net.losses(images_of(), targets_of(BOXES, LABELS))
    abc_term = (pose.abc - torch.rand_like(pose.abc)).abs().mean()
    rt_term = (pose.R * torch.randn(4, 3, 3)).sum() + (pose.t_out * torch.randn(4, 3)).sum()
    # each pose term alone reaches the shared backbone (not only the RPN / RoI heads do)
    conv1 = net.detector.backbone.body.conv1.weight
    for term in (abc_term, rt_term):
        (grad,) = torch.autograd.grad(term, conv1, retain_graph=True)
        assert grad.abs().sum() > 0
    (sum(losses.values()) + abc_term + rt_term).backward()
    params = dict(net.named_parameters())
    assert len(params) > 100 and all(p.requires_grad for p in params.values())
    assert any(k.startswith("rt_head.") for k in params) and any(k.startswith("abc_head.") for k in params)
    missing = [
        k for k, p in params.items() if p.grad is None or not torch.isfinite(p.grad).all() or not p.grad.abs().sum() > 0
    ]
    assert not missing, missing


def test_pose_of_boxes_equals_the_training_poses():
    net = tiny_net(det=dict(norm="group")).train()
    images = images_of()
    _, pose = net.losses(images, targets_of(BOXES, LABELS))
    labels = torch.cat(LABELS)
    for mode in (True, False):  # GroupNorm: the same in either mode
        net.train(mode)
        same = net.pose_of_boxes(images, BOXES, labels)
        for a, b in (
            (same.rot6d, pose.rot6d),
            (same.t_out, pose.t_out),
            (same.abc, pose.abc),
            (same.features, pose.features),
            (same.R, pose.R),
        ):
            torch.testing.assert_close(a, b)
    # image order: the last two rows are image 1's boxes
    alone = net.pose_of_boxes(images[1:], BOXES[1:], LABELS[1])
    torch.testing.assert_close(alone.rot6d, pose.rot6d[2:])
    assert alone.rot6d.grad_fn is not None  # training mode keeps the graph (no detector heads run)


def test_frames_without_instances_train():
    net = tiny_net().train()
    images = images_of()
    empty = {
        "boxes": torch.zeros(0, 4),
        "labels": torch.zeros(0, dtype=torch.int64),
        "masks": torch.zeros(0, H, W, dtype=torch.uint8),
    }
    losses, pose = net.losses(images, [empty, targets_of(BOXES[1:], LABELS[1:])[0]])
    assert len(pose) == 2 and all(torch.isfinite(v) for v in losses.values())
    losses, pose = net.losses(images, [empty, empty])
    assert all(torch.isfinite(v) for v in losses.values())
    assert losses["loss_box_reg"] == 0 and losses["loss_mask"] == 0 and losses["loss_objectness"] > 0
    assert len(pose) == 0 and pose.rot6d.shape == (0, 6) and pose.R.shape == (0, 3, 3)
    assert pose.abc.shape == (0, 3, 28, 28) and pose.features.shape == (0, 16, 14, 14)
    (sum(losses.values()) + pose.abc.abs().sum() + pose.t_out.sum() + pose.R.sum()).backward()
    body = net.detector.backbone.body.conv1.weight
    assert body.grad is not None and body.grad.abs().sum() > 0
    assert net.rt_head.predictor.weight.grad is not None and not net.rt_head.predictor.weight.grad.any()


# --------------------------------------------------------------------------------------------
# inference
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("resize", [False, True])
def test_detect_gives_poses_of_the_detections_from_one_backbone_pass(resize):
    det = dict(norm="group", box_score_thresh=0.0) | (dict(min_size=96, max_size=200) if resize else {})
    net = tiny_net(det=det).eval()
    images = images_of()
    calls = count_calls(net.detector.backbone)
    out = net.detect(images)
    assert calls == [1]
    assert len(out) == 2
    for d in out:
        n = len(d["boxes"])
        assert 0 < n <= 10
        assert set(d) == {"boxes", "labels", "scores", "masks", "rot6d", "R", "t_out"}
        assert d["masks"].shape == (n, H, W) and 0 <= d["masks"].min() and d["masks"].max() <= 1
        assert d["boxes"][:, [0, 2]].max() <= W and d["boxes"][:, [1, 3]].max() <= H and d["boxes"].min() >= 0
        assert d["rot6d"].shape == (n, 6) and d["R"].shape == (n, 3, 3) and d["t_out"].shape == (n, 3)
        assert not d["R"].requires_grad
        torch.testing.assert_close(d["R"] @ d["R"].transpose(1, 2), torch.eye(3).expand(n, 3, 3), atol=1e-5, rtol=0)
    # the same poses as the pose heads on the returned boxes (input pixels; rescaled inside)
    with torch.no_grad():
        pose = net.pose_of_boxes(images, [d["boxes"] for d in out], torch.cat([d["labels"] for d in out]))
    torch.testing.assert_close(torch.cat([d["rot6d"] for d in out]), pose.rot6d, atol=1e-5, rtol=1e-4)
    torch.testing.assert_close(torch.cat([d["t_out"] for d in out]), pose.t_out, atol=1e-5, rtol=1e-4)
    # the detector part is RGBDMaskRCNN.detect itself
    plain = net.detector.detect(images)
    for a, b in zip(out, plain):
        for key in ("boxes", "labels", "scores", "masks"):
            torch.testing.assert_close(a[key], b[key])


def test_modes_and_inputs_are_checked():
    net = tiny_net()
    images, targets = images_of(), targets_of(BOXES, LABELS)
    with pytest.raises(RuntimeError, match="eval"):
        net.train().detect(images)
    with pytest.raises(RuntimeError, match="train"):
        net.eval().losses(images, targets)
    net.train()
    with pytest.raises(ValueError, match=r"images\[0\].*\(6, H, W\)"):
        net.losses([torch.rand(4, H, W)] * 2, targets)
    with pytest.raises(ValueError, match="targets must be a list of 2"):
        net.losses(images, targets[:1])
    with pytest.raises(ValueError, match=r"labels.*1\.\.2"):
        net.losses(images, [targets[0], {**targets[1], "labels": torch.tensor([3, 1])}])
    labels = torch.cat(LABELS)
    with pytest.raises(ValueError, match="boxes must be a list of 2"):
        net.pose_of_boxes(images, BOXES[:1], labels)
    with pytest.raises(ValueError, match=r"boxes\[1\] must be a \(k, 4\) float"):
        net.pose_of_boxes(images, [BOXES[0], BOXES[1].long()], labels)
    with pytest.raises(ValueError, match=r"labels must be an \(4,\) int64"):
        net.pose_of_boxes(images, BOXES, labels[:3])
    with pytest.raises(ValueError, match=r"labels must lie in 1\.\.2"):
        net.pose_of_boxes(images, BOXES, torch.tensor([0, 1, 2, 1]))
    with pytest.raises(ValueError, match="x_max > x_min"):
        net.pose_of_boxes(images, [BOXES[0][:, [2, 1, 0, 3]], BOXES[1]], labels)


# --------------------------------------------------------------------------------------------
# building, state
# --------------------------------------------------------------------------------------------
def test_build_over_all_input_groups_with_their_normalisation():
    spec = InputSpec()  # rgb, d, uv, xy, nrm and 16 PE channels
    net = build_uni6d_model(SegModelConfig(**DET), PoseModelConfig(**POSE, denoiser=True), spec, 3)
    assert net.channels == spec.channels and net.in_channels == 27
    assert net.detector.backbone.body.conv1.in_channels == 27
    mean, std = pose_channel_normalisation(spec.channels)
    assert net.detector.transform.image_mean.tolist() == pytest.approx(mean)
    assert net.detector.transform.image_std.tolist() == pytest.approx(std)
    x = spec.channels.index("x")
    assert mean[:3] == pytest.approx(IMAGENET_MEAN) and std[:3] == pytest.approx(IMAGENET_STD)
    assert (mean[3], std[3]) == pytest.approx((0.5, math.sqrt(1 / 12))) and (mean[x], std[x]) == (0.0, 0.5)
    # no denoiser, no aux head: Uni6D has neither, whatever pose_cfg says
    names = {n.split(".")[0] for n, _ in net.named_modules() if n}
    assert names == {"detector", "roi_pool", "rt_head", "abc_head"}
    assert net.roi_pool.canonical_scale == 32 and net.roi_pool.output_size == 14 and net.num_classes == 3
    groups = InputConfig(xy=True, nrm=True, fill="none")
    assert build_uni6d_model(SegModelConfig(**DET), PoseModelConfig(**POSE), groups, 3).channels == (
        "r",
        "g",
        "b",
        "d",
        "x",
        "y",
        "nx",
        "ny",
        "nz",
    )
    no_abc = tiny_net(pose=dict(abc=False, translation="centroid_residual")).train()
    _, pose = no_abc.losses(images_of(), targets_of(BOXES, LABELS))
    assert no_abc.abc_head is None and pose.abc is None and pose.translation_mode == "centroid_residual"


def test_build_errors():
    seg, pose = SegModelConfig(**DET), PoseModelConfig(**POSE)
    for bad in (0, True, 2.0):
        with pytest.raises(ValueError, match="num_classes must be an int >= 1"):
            build_uni6d_model(seg, pose, CHANNELS, bad)
    with pytest.raises(TypeError, match="detector_cfg must be a SegModelConfig"):
        build_uni6d_model(pose, pose, CHANNELS, 2)
    with pytest.raises(TypeError, match="pose_cfg must be a PoseModelConfig"):
        build_uni6d_model(seg, seg, CHANNELS, 2)
    with pytest.raises(TypeError, match="input_spec_or_channels"):
        build_uni6d_model(seg, pose, "rgbd", 2)
    with pytest.raises(ValueError, match=r"unknown \['q'\]"):
        build_uni6d_model(seg, pose, ("r", "g", "b", "q"), 2)
    with pytest.raises(ValueError, match="detector_cfg.backbone must be one of"):
        build_uni6d_model(SegModelConfig(**{**DET, "backbone": "vgg16"}), pose, CHANNELS, 2)
    with pytest.raises(ValueError, match="norm must be one of"):
        build_uni6d_model(SegModelConfig(**{**DET, "norm": "layer"}), pose, CHANNELS, 2)

    net = tiny_net()
    parts = dict(detector=net.detector, roi_pool=net.roi_pool, rt_head=net.rt_head, abc_head=net.abc_head)
    with pytest.raises(ValueError, match="rt_head has 3 classes, the detector 2"):
        Uni6DNet(**{**parts, "rt_head": RTHead(16, 3, 14, 16, 32)})
    with pytest.raises(ValueError, match="abc_head has 1 classes, the detector 2"):
        Uni6DNet(**{**parts, "abc_head": AbcHead(16, 1, 1, 16)})
    with pytest.raises(ValueError, match="abc_head takes 32-channel RoI features, the detector's FPN gives 16"):
        Uni6DNet(**{**parts, "abc_head": AbcHead(32, 2, 1, 16)})
    with pytest.raises(ValueError, match="rt_head takes 8-channel"):
        Uni6DNet(**{**parts, "rt_head": RTHead(8, 2, 14, 16, 32)})
    with pytest.raises(ValueError, match="rt_head expects 14x14 RoIs, roi_pool gives 7x7"):
        Uni6DNet(**{**parts, "roi_pool": MultiLevelRoIAlign(output_size=7)})
    with pytest.raises(ValueError, match="translation_mode must be one of"):
        Uni6DNet(**parts, translation_mode="relative")
    with pytest.raises(TypeError, match="detector must be a RGBDMaskRCNN"):
        Uni6DNet(**{**parts, "detector": net.rt_head})
    assert Uni6DNet(**{**parts, "abc_head": None}).abc_head is None


def test_state_dict_round_trip_and_mismatch_errors():
    net = tiny_net(det=dict(box_score_thresh=0.0)).eval()
    state = net.state_dict()
    assert state["_extra_state"] == {
        "channels": list(CHANNELS),
        "num_classes": 2,
        "translation_mode": "absolute",
        "rotation_source": "rt_head",
    }
    assert state["detector.transform.image_std"].tolist() == pytest.approx(pose_channel_normalisation(CHANNELS)[1])
    torch.manual_seed(1)
    other = tiny_net(det=dict(box_score_thresh=0.0)).eval()
    images = images_of()
    assert not torch.allclose(
        other.pose_of_boxes(images, BOXES, torch.cat(LABELS)).rot6d,
        net.pose_of_boxes(images, BOXES, torch.cat(LABELS)).rot6d,
    )
    other.load_state_dict(state)
    for a, b in zip(other.detect(images), net.detect(images)):
        assert set(a) == set(b)
        for key in a:
            torch.testing.assert_close(a[key], b[key])
    with pytest.raises(ValueError, match="channels"):
        tiny_net(("r", "g", "b", "d", "u", "v")).load_state_dict(state)
    with pytest.raises(ValueError, match="translation_mode 'absolute'"):
        tiny_net(pose=dict(translation="centroid_residual")).load_state_dict(state)
    with pytest.raises(ValueError, match="num_classes 2"):
        tiny_net(num_classes=3).load_state_dict(state)


def test_pretrained_rgb_weights_seed_the_shared_backbone(tmp_path):
    source = torchvision.models.resnet18(weights=None).state_dict()
    path = tmp_path / "resnet18.pth"
    torch.save(source, path)
    net = tiny_net(det=dict(pretrained=str(path)))
    conv1 = net.detector.backbone.body.conv1.weight
    assert conv1.shape == (64, 6, 7, 7)
    torch.testing.assert_close(conv1[:, :3], source["conv1.weight"])
    assert not torch.allclose(conv1[:, 3:].std(), source["conv1.weight"].std())  # d, x, y: kaiming-uniform
    torch.testing.assert_close(net.detector.backbone.body.layer4[1].conv2.weight, source["layer4.1.conv2.weight"])


def test_a_step1_checkpoint_seeds_the_whole_detector(tmp_path):
    step1 = tiny_net(("r", "g", "b", "d")).detector  # a step-1 Mask R-CNN over r, g, b, d
    source = step1.state_dict()
    path = tmp_path / "seg.pth"
    torch.save({"model": source}, path)
    net = tiny_net(det=dict(pretrained=str(path)))
    conv1 = net.detector.backbone.body.conv1.weight
    torch.testing.assert_close(conv1[:, :4], source["backbone.body.conv1.weight"])
    assert not torch.allclose(conv1[:, 4:], torch.zeros(())) and conv1.shape[1] == len(CHANNELS)  # x, y: kaiming
    for key in (
        "rpn.head.cls_logits.weight",
        "roi_heads.box_predictor.cls_score.weight",
        "roi_heads.mask_predictor.mask_fcn_logits.weight",
    ):
        torch.testing.assert_close(net.detector.state_dict()[key], source[key])


# --------------------------------------------------------------------------------------------
# the XYZ rotation branch [ours, issue 23]
# --------------------------------------------------------------------------------------------
XYZ = dict(rotation="xyz_branch", xyz_size=16, xyz_channels=(8, 8), xyz_fc_channels=16)


def _branch_on_frames(branch, images, boxes, masks, labels) -> torch.Tensor:
    """The branch on each instance's masked whole frame: what forward_frames must equal."""
    rows = []
    for img, b, m in zip(images, boxes, masks):
        dxy = img[list(branch.input_index)]
        for box, mask in zip(b, m):
            rows.append(branch.geometry_dxy((dxy * (mask.float() > 0.5))[None], box[None].float()))
    return branch.from_geometry(torch.cat(rows), labels)


def test_the_branch_gives_the_rotation_of_masked_instances_and_the_rt_head_the_translation():
    torch.manual_seed(0)
    plain = tiny_net(det=dict(norm="group")).train()
    torch.manual_seed(0)
    net = tiny_net(det=dict(norm="group"), pose=XYZ).train()  # the branch is built last: the rest is plain's
    assert net.rotation_source == "xyz_branch" and plain.rotation_source == "rt_head"
    images, targets, labels = images_of(), targets_of(BOXES, LABELS), torch.cat(LABELS)
    _, pose = net.losses(images, targets)
    _, ref = plain.losses(images, targets)
    masks = [t["masks"] for t in targets]
    torch.testing.assert_close(pose.rot6d, _branch_on_frames(net.xyz_branch, images, BOXES, masks, labels))
    torch.testing.assert_close(pose.t_out, ref.t_out)
    assert not torch.allclose(pose.rot6d, ref.rot6d, atol=1e-3)
    pose.R.sum().backward()
    assert net.xyz_branch.rot.weight.grad.abs().sum() > 0
    # given boxes need their masks; with them, the training poses
    with pytest.raises(ValueError, match="needs masks"):
        net.pose_of_boxes(images, BOXES, labels)
    with pytest.raises(ValueError, match=r"masks\[1\] must be \(2, 64, 80\)"):
        net.pose_of_boxes(images, BOXES, labels, masks=[masks[0], masks[1][:1]])
    same = net.pose_of_boxes(images, BOXES, labels, masks=masks)
    torch.testing.assert_close(same.rot6d, pose.rot6d)
    # the mask decides: another mask, another rotation
    halved = [m.clone() for m in masks]
    halved[1][1, :, :40] = 0
    other = net.pose_of_boxes(images, BOXES, labels, masks=halved).rot6d
    torch.testing.assert_close(other[:3], pose.rot6d[:3])
    assert not torch.allclose(other[3], pose.rot6d[3], atol=1e-4)


def test_detect_takes_the_branch_rotation_on_the_detected_masks():
    net = tiny_net(det=dict(norm="group", box_score_thresh=0.0), pose=XYZ).eval()
    images = images_of()
    out = net.detect(images)
    assert all(len(d["boxes"]) > 0 for d in out)
    boxes, labels = [d["boxes"] for d in out], torch.cat([d["labels"] for d in out])
    with torch.no_grad():
        pose = net.pose_of_boxes(images, boxes, labels, masks=[d["masks"] for d in out])
    torch.testing.assert_close(torch.cat([d["rot6d"] for d in out]), pose.rot6d, atol=1e-5, rtol=1e-4)
    torch.testing.assert_close(torch.cat([d["t_out"] for d in out]), pose.t_out, atol=1e-5, rtol=1e-4)
    # a network without the branch refuses its state
    with pytest.raises(ValueError, match="rotation_source 'xyz_branch'"):
        tiny_net(det=dict(norm="group")).load_state_dict(net.state_dict(), strict=False)
    # the ONNX path: the branch's graph on the masked windows gives the same rotations
    from uni6d.inference.onnx import XYZWindowGraph

    dxy, in_window = net.xyz_branch.frame_windows(images, boxes, [d["masks"] for d in out])
    assert dxy.shape[:2] == (len(labels), 3) and in_window.shape == (len(labels), 4)
    with torch.no_grad():
        R = XYZWindowGraph(net.xyz_branch)(dxy, in_window, labels)
    torch.testing.assert_close(R, rotation_6d_to_matrix(pose.rot6d), atol=1e-5, rtol=1e-4)
