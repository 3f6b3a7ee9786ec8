import math

import cv2
import numpy as np
import pytest
import torch
import torchvision

from uni6d.config import InputConfig, SegConfig, SegModelConfig
from uni6d.data.base import DatasetInfo, PoseDataset
from uni6d.data.seg_dataset import SegTrainingSet, collate_fn
from uni6d.geometry import IMAGENET_MEAN, IMAGENET_STD
from uni6d.models import (
    LOSS_KEYS,
    UNIFORM_MEAN,
    UNIFORM_STD,
    RGBDMaskRCNN,
    RGBDTransform,
    adapt_first_conv,
    build_roi_heads,
    build_rpn,
    build_seg_model,
    channel_normalisation,
    load_pretrained,
    load_pretrained_state,
    norm_layer,
    resnet_fpn,
)
from uni6d.structures import Instance, RGBDFrame

RGBD = ("r", "g", "b", "d")
SLIM = dict(
    backbone="resnet18",
    rpn_batch_size=32,
    box_batch_size=32,
    representation_size=32,
    mask_head_layers=1,
    mask_head_channels=16,
    box_detections_per_img=20,
)


def seg_cfg(input_cfg: InputConfig | None = None, **model) -> SegConfig:
    return SegConfig(input=input_cfg or InputConfig(fill="none"), model=SegModelConfig(**{**SLIM, **model}))


@pytest.fixture(autouse=True)
def _seeded_and_fast():
    """Seeded, and denormals flushed: on CPU, Adam / mask-loss gradients reach denormal floats
    after a few iterations, which makes every op several times slower."""
    torch.manual_seed(0)
    flushed = torch.set_flush_denormal(True)
    yield
    if flushed:
        torch.set_flush_denormal(False)


# --------------------------------------------------------------------------------------------
# synthetic frames: ellipses (obj 1) and rectangles (obj 2) with their own depth
# --------------------------------------------------------------------------------------------
def shapes_frame(index: int, h: int = 96, w: int = 128) -> RGBDFrame:
    rng = np.random.default_rng(index)
    v = np.mgrid[0:h, 0:w][0]
    rgb = rng.integers(90, 140, (h, w, 3)).astype(np.uint8)
    depth = (0.9 + 0.1 * v / h).astype(np.float32)
    cells = [(0, 0), (1, 1), (0, 1), (1, 0)]
    masks, ids = [], []
    for k in range(2):
        obj_id = 1 + (index + k) % 2
        row, col = cells[(index + k) % 4]
        cy = int((row + 0.5) * h / 2 + rng.integers(-6, 7))
        cx = int((col + 0.5) * w / 2 + rng.integers(-8, 9))
        ry, rx = int(rng.integers(10, 18)), int(rng.integers(12, 22))
        mask = np.zeros((h, w), np.uint8)
        if obj_id == 1:
            cv2.ellipse(mask, (cx, cy), (rx, ry), 0, 0, 360, 1, -1)
        else:
            cv2.rectangle(mask, (cx - rx, cy - ry), (cx + rx, cy + ry), 1, -1)
        m = mask.astype(bool)
        rgb[m] = (200, 40, 40) if obj_id == 1 else (40, 60, 200)
        depth[m] = 0.6 + 0.05 * k
        masks = [prev & ~m for prev in masks] + [m]
        ids.append(obj_id)
    instances = [
        Instance(obj_id=i, R_m2c=np.eye(3), t_m2c=[0, 0, 0.6], mask_visib=m, visib_fract=1.0)
        for i, m in zip(ids, masks)
    ]
    K = np.array([[100.0, 0, w / 2 - 0.5], [0, 100.0, h / 2 - 0.5], [0, 0, 1]])
    return RGBDFrame(rgb=rgb, depth_m=depth, K=K, instances=instances, frame_id=f"000000/{index:06d}", im_id=index)


class ShapesDataset(PoseDataset):
    def __init__(self, n: int, h: int = 96, w: int = 128) -> None:
        self.root, self.split = "/mem/shapes", "train"
        self.info = DatasetInfo(name="shapes", obj_ids=(1, 2))
        self.n, self.h, self.w = n, h, w

    def frame_ids(self):
        return [f"000000/{i:06d}" for i in range(self.n)]

    def load_frame(self, frame_id):
        return shapes_frame(int(frame_id[-6:]), self.h, self.w)

    def _load_models(self):
        return {}


def batch(n: int = 2, h: int = 64, w: int = 80, cfg: SegConfig | None = None):
    ds = SegTrainingSet(ShapesDataset(n, h, w), cfg or seg_cfg(), train=False)
    return collate_fn([ds[i] for i in range(n)])


def mask_iou(a: torch.Tensor, b: torch.Tensor) -> float:
    return float((a & b).sum()) / max(float((a | b).sum()), 1.0)


# --------------------------------------------------------------------------------------------
# first conv and pretrained weights
# --------------------------------------------------------------------------------------------
def test_adapt_first_conv_copies_rgb_and_fills_the_rest_kaiming_uniform():
    conv = torchvision.models.resnet18(weights=None).conv1
    rgb = torch.randn(64, 3, 7, 7)
    new = adapt_first_conv(conv, 6, rgb)
    assert new.weight.shape == (64, 6, 7, 7) and new.bias is None
    assert (new.stride, new.padding, new.kernel_size) == (conv.stride, conv.padding, conv.kernel_size)
    assert torch.equal(new.weight[:, :3], rgb)
    extra = new.weight[:, 3:].detach()
    bound = math.sqrt(6.0 / (6 * 7 * 7))  # kaiming-uniform (ReLU gain) over the new fan-in
    assert extra.abs().max() <= bound and (extra != 0).all()
    assert extra.std().item() == pytest.approx(bound / math.sqrt(3.0), rel=0.05)  # uniform on [-b, b]
    assert new(torch.zeros(2, 6, 32, 40)).shape == (2, 64, 16, 20)

    plain = adapt_first_conv(conv, 4)  # no pretrained weights: every channel kaiming-uniform
    assert plain.weight.abs().max() <= math.sqrt(6.0 / (4 * 49)) and not torch.equal(plain.weight[:, :3], conv.weight)


def test_adapt_first_conv_errors_name_the_argument():
    conv = torch.nn.Conv2d(3, 8, 3)
    with pytest.raises(ValueError, match="in_channels"):
        adapt_first_conv(conv, 0)
    with pytest.raises(ValueError, match="rgb_weight"):
        adapt_first_conv(conv, 4, torch.zeros(8, 4, 3, 3))
    with pytest.raises(ValueError, match="in_channels >= 3"):
        adapt_first_conv(conv, 2, torch.zeros(8, 3, 3, 3))
    with pytest.raises(TypeError, match="conv"):
        adapt_first_conv(torch.nn.Linear(3, 3), 4)


def test_load_pretrained_imagenet_resnet_into_the_backbone(tmp_path):
    imagenet = torchvision.models.resnet18(weights=None).state_dict()
    path = tmp_path / "resnet18_imagenet.pth"
    torch.save(imagenet, path)
    model = build_seg_model(seg_cfg(), 2)
    depth_slice = model.backbone.body.conv1.weight[:, 3].detach().clone()
    report = load_pretrained(model, path)
    body = model.backbone.body
    assert torch.equal(body.layer3[1].conv2.weight, imagenet["layer3.1.conv2.weight"])
    assert torch.equal(body.bn1.running_var, imagenet["bn1.running_var"])
    assert torch.equal(body.conv1.weight[:, :3], imagenet["conv1.weight"])  # RGB slices copied
    assert torch.equal(body.conv1.weight[:, 3], depth_slice)  # the depth slice keeps its kaiming start
    assert report.adapted == ("backbone.body.conv1.weight",)
    assert {k for k, _ in report.skipped} == {"fc.weight", "fc.bias"}
    assert len(report.loaded) == len(imagenet) - 3  # all but conv1 (adapted) and fc
    assert any(k.startswith("rpn.") for k in report.missing) and str(path) in report.summary()

    built = build_seg_model(seg_cfg(pretrained=str(path)), 2)  # the config route
    assert torch.equal(built.backbone.body.layer1[0].conv1.weight, imagenet["layer1.0.conv1.weight"])


def test_load_pretrained_detector_skips_class_specific_heads_and_renames_legacy_keys(tmp_path):
    source = build_seg_model(seg_cfg(input_cfg=InputConfig(depth=False, fill="none")), 5)  # an RGB "COCO" model
    state = source.state_dict()
    state["rpn.head.conv.weight"] = state.pop("rpn.head.conv.0.0.weight")  # torchvision < 0.13 names
    state["roi_heads.mask_head.mask_fcn1.weight"] = state.pop("roi_heads.mask_head.0.0.weight")
    target = build_seg_model(seg_cfg(), 2)
    report = load_pretrained_state(target, state, source="coco.pth")
    assert torch.equal(target.rpn.head.conv[0][0].weight, source.rpn.head.conv[0][0].weight)
    assert torch.equal(target.roi_heads.mask_head[0][0].weight, source.roi_heads.mask_head[0][0].weight)
    assert torch.equal(target.roi_heads.box_head.fc6.weight, source.roi_heads.box_head.fc6.weight)
    assert torch.equal(target.backbone.body.conv1.weight[:, :3], source.backbone.body.conv1.weight)
    skipped = dict(report.skipped)
    for key in (
        "roi_heads.box_predictor.cls_score.weight",
        "roi_heads.box_predictor.bbox_pred.bias",
        "roi_heads.mask_predictor.mask_fcn_logits.weight",
    ):
        assert "class-specific" in skipped[key]
    assert not torch.equal(
        target.roi_heads.box_predictor.cls_score.weight[:3], source.roi_heads.box_predictor.cls_score.weight[:3]
    )

    backbone_only = resnet_fpn(torchvision.models.resnet18(weights=None), 4)  # a backbone as the target
    report = load_pretrained_state(backbone_only, state)
    assert torch.equal(backbone_only.fpn.inner_blocks[0][0].weight, source.backbone.fpn.inner_blocks[0][0].weight)
    assert dict(report.skipped)["rpn.head.cls_logits.weight"] == "not part of this module"


def test_load_pretrained_imagenet_mobilenet_adapts_its_first_conv():
    imagenet = torchvision.models.mobilenet_v3_large(weights=None).state_dict()
    model = build_seg_model(seg_cfg(backbone="mobilenet_v3_large", input_cfg=InputConfig(uv=True, fill="none")), 2)
    report = load_pretrained_state(model, {"module." + k: v for k, v in imagenet.items()})  # a DDP-saved dict
    body = model.backbone.body
    assert report.adapted == ("backbone.body.0.0.weight",)
    assert torch.equal(body["0"][0].weight[:, :3], imagenet["features.0.0.weight"])
    assert torch.equal(body["16"][1].running_mean, imagenet["features.16.1.running_mean"])
    assert {k.split(".")[0] for k, _ in report.skipped} == {"classifier"}


def test_load_pretrained_errors_name_the_file(tmp_path):
    model = build_seg_model(seg_cfg(), 2)
    missing = tmp_path / "nope.pth"
    with pytest.raises(FileNotFoundError, match="nope.pth"):
        load_pretrained(model, missing)
    with pytest.raises(FileNotFoundError, match="nope.pth"):
        build_seg_model(seg_cfg(pretrained=str(missing)), 2)
    garbage = tmp_path / "garbage.pth"
    garbage.write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="garbage.pth"):
        load_pretrained(model, garbage)
    unrelated = tmp_path / "unrelated.pth"
    torch.save({"encoder.weight": torch.zeros(3)}, unrelated)
    with pytest.raises(ValueError, match="unrelated.pth.*no tensor matches"):
        load_pretrained(model, unrelated)


# --------------------------------------------------------------------------------------------
# building
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "input_cfg, channels",
    [(InputConfig(), RGBD), (InputConfig(uv=True), RGBD + ("u", "v")), (InputConfig(depth=False), ("r", "g", "b"))],
)
def test_build_takes_its_channels_from_the_input_config(input_cfg, channels):
    model = build_seg_model(seg_cfg(input_cfg=input_cfg), 3)
    assert model.channels == channels and model.num_classes == 3
    assert model.backbone.body.conv1.weight.shape[1] == len(channels)
    mean, std = channel_normalisation(channels)
    assert model.transform.image_mean.tolist() == pytest.approx(mean)
    assert model.transform.image_std.tolist() == pytest.approx(std)


@pytest.mark.parametrize("backbone, norm", [("resnet50", "frozen"), ("mobilenet_v3_large", "group")])
def test_other_backbones_give_the_fpn_levels_at_strides_4_to_64(backbone, norm):
    model = build_seg_model(seg_cfg(backbone=backbone, norm=norm), 2)
    features = model.backbone(torch.zeros(1, 4, 64, 64))
    assert {k: tuple(v.shape[-2:]) for k, v in features.items()} == {
        "0": (16, 16),
        "1": (8, 8),
        "2": (4, 4),
        "3": (2, 2),
        "pool": (1, 1),
    }
    kinds = {type(m).__name__ for m in model.backbone.body.modules()}
    assert ("FrozenBatchNorm2d" if norm == "frozen" else "GroupNorm") in kinds and "BatchNorm2d" not in kinds


def test_trainable_layers_freezes_the_first_stages():
    model = build_seg_model(seg_cfg(trainable_layers=3), 2)
    body = model.backbone.body
    assert not any(p.requires_grad for m in (body.conv1, body.bn1, body.layer1) for p in m.parameters())
    assert all(p.requires_grad for m in (body.layer2, body.layer4, model.backbone.fpn) for p in m.parameters())


def test_build_errors():
    with pytest.raises(ValueError, match="backbone"):
        build_seg_model(seg_cfg(backbone="vgg16"), 2)
    with pytest.raises(ValueError, match="norm"):
        build_seg_model(seg_cfg(norm="layer"), 2)
    with pytest.raises(ValueError, match="xy, nrm"):
        build_seg_model(seg_cfg(input_cfg=InputConfig(xy=True, nrm=True)), 2)
    with pytest.raises(ValueError, match="num_classes"):
        build_seg_model(seg_cfg(), 0)
    with pytest.raises(ValueError, match="trainable_layers"):
        build_seg_model(seg_cfg(trainable_layers=6), 2)
    with pytest.raises(ValueError, match="channels"):
        channel_normalisation(("r", "g", "b", "x"))
    with pytest.raises(TypeError, match="cfg"):
        build_seg_model(SegModelConfig(), 2)


# --------------------------------------------------------------------------------------------
# losses, gradients, inference
# --------------------------------------------------------------------------------------------
def test_every_parameter_receives_a_gradient():
    model = build_seg_model(seg_cfg(), 2).train()  # BatchNorm in training mode, all stages trained
    images, targets = batch(2)
    assert sorted({int(l) for t in targets for l in t["labels"]}) == [1, 2]
    losses = model.losses(images, targets)
    assert set(losses) == set(LOSS_KEYS)
    sum(losses.values()).backward()
    params = dict(model.named_parameters())
    assert len(params) > 90 and all(p.requires_grad for p in params.values())
    no_grad = [k for k, p in params.items() if p.grad is None or not torch.isfinite(p.grad).all()]
    zero = [k for k, p in params.items() if p.grad is not None and not p.grad.abs().sum() > 0]
    assert not no_grad and not zero


def test_frames_without_instances_give_finite_losses():
    model = build_seg_model(seg_cfg(), 2).train()
    images = [torch.rand(4, 64, 80), torch.rand(4, 48, 64)]
    targets = [
        {
            "boxes": torch.zeros(0, 4),
            "labels": torch.zeros(0, dtype=torch.int64),
            "masks": torch.zeros(0, *img.shape[-2:], dtype=torch.uint8),
        }
        for img in images
    ]
    losses = model(images, targets)  # forward == losses
    assert set(losses) == set(LOSS_KEYS) and all(torch.isfinite(v) for v in losses.values())
    assert losses["loss_box_reg"] == 0 and losses["loss_mask"] == 0 and losses["loss_objectness"] > 0
    sum(losses.values()).backward()


def test_native_resolution_keeps_the_input_pixels():
    model = build_seg_model(seg_cfg(box_score_thresh=0.0), 2).eval()
    image = torch.rand(4, 120, 160)
    image_list, _ = model.transform([image])
    assert image_list.image_sizes == [(120, 160)] and tuple(image_list.tensors.shape) == (1, 4, 128, 160)  # padded only
    (out,) = model.detect([image])
    assert set(out) == {"boxes", "labels", "scores", "masks"} and len(out["boxes"]) > 0
    assert out["masks"].shape == (len(out["boxes"]), 120, 160) and out["masks"].dtype == torch.float32
    assert out["boxes"][:, [0, 2]].max() <= 160 and out["boxes"][:, [1, 3]].max() <= 120 and out["boxes"].min() >= 0
    assert 0 <= out["masks"].min() and out["masks"].max() <= 1

    resized = build_seg_model(seg_cfg(min_size=240, max_size=1000), 2).eval()  # min_size > 0: torchvision's resize
    image_list, _ = resized.transform([image])
    assert image_list.image_sizes == [(240, 320)]
    (out,) = resized.detect([image])
    assert out["masks"].shape[1:] == (120, 160)


def test_modes_and_inputs_are_checked():
    model = build_seg_model(seg_cfg(), 2)
    images, targets = batch(1)
    with pytest.raises(RuntimeError, match="eval"):
        model.train().detect(images)
    with pytest.raises(RuntimeError, match="train"):
        model.eval().losses(images, targets)
    model.train()
    with pytest.raises(ValueError, match=r"images\[0\].*\(4, H, W\)"):
        model.losses([torch.rand(3, 64, 80)], targets)
    with pytest.raises(ValueError, match=r"labels.*1\.\.2"):
        model.losses(images, [{**targets[0], "labels": torch.full_like(targets[0]["labels"], 3)}])
    with pytest.raises(ValueError, match="x_max > x_min"):
        model.losses(images, [{**targets[0], "boxes": targets[0]["boxes"][:, [2, 1, 0, 3]]}])
    with pytest.raises(ValueError, match="masks"):
        model.losses(images, [{**targets[0], "masks": targets[0]["masks"][:, :10]}])


def test_normalisation_and_channels_travel_in_the_state_dict():
    model = build_seg_model(seg_cfg(input_cfg=InputConfig(uv=True)), 2)
    state = model.state_dict()
    assert state["transform.image_mean"].tolist() == pytest.approx(list(IMAGENET_MEAN) + [UNIFORM_MEAN] * 3)
    assert state["transform.image_std"].tolist() == pytest.approx(list(IMAGENET_STD) + [UNIFORM_STD] * 3)
    assert state["_extra_state"] == {"channels": list(RGBD + ("u", "v")), "num_classes": 2}

    other = build_seg_model(seg_cfg(input_cfg=InputConfig(uv=True)), 2)
    other.transform.image_mean.zero_()
    other.load_state_dict(state)
    assert torch.equal(other.transform.image_mean, model.transform.image_mean)
    with pytest.raises(ValueError, match="input channels"):
        other.set_extra_state({"channels": ["r", "g", "b", "d", "v", "u"], "num_classes": 2})


# --------------------------------------------------------------------------------------------
# overfitting a handful of frames
# --------------------------------------------------------------------------------------------
@pytest.mark.training
def test_a_tiny_model_overfits_two_frames():
    """resnet18 + a 64-channel FPN + slim heads on two 96x128 frames (two objects each): 100 Adam
    iterations at 1e-3, the last 30 at 1e-4, about 25 s on 2 free CPU cores.

    The schedule is what makes the outcome hold on every machine of ours: 50 iterations at a
    constant 2e-3 ended anywhere from mask IoU 0.63 to 0.95 on the same instance depending on the
    CPU's kernels and the thread count (training from scratch amplifies float rounding). Measured
    with this schedule on an AMD EPYC under 1 and 2 threads, with its AVX-512 kernels, PyTorch's
    AVX2 ones and the default ones (ATEN_CPU_CAPABILITY), every instance: mask IoU 0.90-0.96 with
    the AVX-512 and AVX2 kernels, 0.77-0.96 with the default ones; the loss fell 22-28x."""
    images, targets = batch(2, 96, 128)
    mean, std = channel_normalisation(RGBD)
    fpn = 64
    model = RGBDMaskRCNN(
        RGBDTransform(mean, std),
        resnet_fpn(torchvision.models.resnet18(weights=None, norm_layer=norm_layer("group")), 4, out_channels=fpn),
        build_rpn(fpn, batch_size_per_image=64, pre_nms_top_n=(300, 150), post_nms_top_n=(150, 50)),
        build_roi_heads(
            fpn,
            2,
            representation_size=128,
            mask_head_layers=1,
            mask_head_channels=fpn,
            batch_size_per_image=64,
            detections_per_img=20,
        ),
        RGBD,
    ).train()
    optimiser = torch.optim.Adam(model.parameters(), lr=1e-3)
    schedule = torch.optim.lr_scheduler.MultiStepLR(optimiser, milestones=[70], gamma=0.1)
    history = []
    for _ in range(100):
        loss = sum(model.losses(images, targets).values())
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
        schedule.step()
        history.append(loss.item())
    assert np.mean(history[-5:]) < np.mean(history[:5]) / 5

    outputs = model.eval().detect(images)
    for out, target in zip(outputs, targets):
        for gt_mask, gt_box, label in zip(target["masks"].bool(), target["boxes"], target["labels"]):
            keep = (out["labels"] == label) & (out["scores"] > 0.5)
            assert keep.any(), f"no confident detection of label {int(label)}"
            ious = [mask_iou(m > 0.5, gt_mask) for m in out["masks"][keep]]
            best = int(np.argmax(ious))
            assert ious[best] > 0.7
            # the box is in the input's own pixels (native resolution, no resize)
            assert torchvision.ops.box_iou(out["boxes"][keep][best : best + 1], gt_box[None]).item() > 0.5
