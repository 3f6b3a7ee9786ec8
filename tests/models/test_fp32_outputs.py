"""Under bf16 autocast the networks' heads compute in bf16, but box decoding, NMS, the mask paste
and the returned boxes, scores, masks, rotations and translations stay fp32 (issue 21).

The tests do not depend on how a CPU computes bf16: where values are compared, the bf16 parts
are stand-ins that return preset bf16-representable values (as bf16 under autocast, as fp32
outside it), so every difference comes from the fp32 decoding alone.
"""

import pytest
import torch
from torch import nn

from uni6d.config import InputConfig, PoseModelConfig, SegConfig, SegModelConfig
from uni6d.models import RGBDMaskRCNN, RGBDTransform, build_roi_heads, build_rpn, build_seg_model, channel_normalisation
from uni6d.models.build import build_pose_model, build_uni6d_model
from uni6d.models.pose import MultiLevelRoIAlign, RTHead

RGBD = ("r", "g", "b", "d")
BF16 = torch.bfloat16
SLIM = dict(backbone="resnet18", fpn_channels=16, representation_size=32, mask_head_layers=1, mask_head_channels=16)


@pytest.fixture(autouse=True)
def _seeded():
    torch.manual_seed(0)


def seg_cfg(**model) -> SegConfig:
    return SegConfig(input=InputConfig(fill="none"), model=SegModelConfig(**{**SLIM, **model}))


def bf16_autocast():
    return torch.autocast("cpu", dtype=BF16)


def as_layer_output(t: torch.Tensor) -> torch.Tensor:
    """A preset fp32 tensor of bf16 values in the dtype a layer gives: bf16 under autocast."""
    return t.to(BF16) if torch.is_autocast_enabled("cpu") else t


def bf16_values(t: torch.Tensor) -> torch.Tensor:
    return t.to(BF16).float()


# --------------------------------------------------------------------------------------------
# step 1
# --------------------------------------------------------------------------------------------
class PresetPyramid(nn.Module):
    """A backbone stand-in: fixed FPN maps of bf16 values for a (1, C, 64, 704) batch."""

    def __init__(self, maps: dict[str, torch.Tensor]) -> None:
        super().__init__()
        self.maps = maps
        self.out_channels = next(iter(maps.values())).shape[1]

    def forward(self, x: torch.Tensor) -> dict[str, torch.Tensor]:
        return {k: as_layer_output(v) for k, v in self.maps.items()}


class PresetRPNHead(nn.Module):
    """Objectness and box deltas fixed per level (bf16 values)."""

    def __init__(self, logits: list[torch.Tensor], deltas: list[torch.Tensor]) -> None:
        super().__init__()
        self.logits, self.deltas = logits, deltas

    def forward(self, features):
        return [as_layer_output(t) for t in self.logits], [as_layer_output(t) for t in self.deltas]


class PresetBoxPredictor(nn.Module):
    """Class logits and box deltas drawn from a generator seeded by the number of RoIs."""

    def __init__(self, num_classes: int) -> None:
        super().__init__()
        self.cls_score = nn.Linear(1, num_classes + 1)  # RGBDMaskRCNN.num_classes reads its width

    def forward(self, x: torch.Tensor):
        g = torch.Generator().manual_seed(int(x.shape[0]))
        k = self.cls_score.out_features
        logits = bf16_values(3 * torch.randn(x.shape[0], k, generator=g))
        deltas = bf16_values(0.3 * torch.randn(x.shape[0], 4 * k, generator=g))
        return as_layer_output(logits), as_layer_output(deltas)


class PresetMaskPredictor(nn.Module):
    def forward(self, x: torch.Tensor) -> torch.Tensor:
        g = torch.Generator().manual_seed(int(x.shape[0]))
        return as_layer_output(bf16_values(4 * torch.randn(x.shape[0], 3, 28, 28, generator=g)))


def preset_detector() -> tuple[RGBDMaskRCNN, torch.Tensor]:
    """A 2-class detector whose bf16 parts are stand-ins, and a (4, 64, 704) image."""
    image = torch.rand(4, 64, 704)
    real = build_seg_model(seg_cfg(), 2).eval()
    with torch.no_grad():
        x = real.transform([image])[0].tensors
        maps = {k: bf16_values(v) for k, v in real.backbone(x).items()}
        logits, deltas = real.rpn.head(list(maps.values()))
    mean, std = channel_normalisation(RGBD)
    rpn = build_rpn(16, pre_nms_top_n=(300, 300), post_nms_top_n=(200, 200))
    rpn.head = PresetRPNHead([bf16_values(t) for t in logits], [bf16_values(t) for t in deltas])
    heads = build_roi_heads(
        16,
        2,
        representation_size=32,
        mask_head_layers=1,
        mask_head_channels=16,
        score_thresh=0.0,
        detections_per_img=50,
    )
    heads.box_predictor, heads.mask_predictor = PresetBoxPredictor(2), PresetMaskPredictor()
    model = RGBDMaskRCNN(RGBDTransform(mean, std), PresetPyramid(maps), rpn, heads, RGBD).eval()
    return model, image


def test_decoding_under_autocast_equals_fp32_decoding_of_the_same_head_outputs():
    model, image = preset_detector()
    with torch.no_grad():
        image_list, _ = model.transform([image])
        with bf16_autocast():
            maps = model.backbone(image_list.tensors)
            proposals_bf16, _ = model.rpn(image_list, maps)
            (out_bf16,) = model.detect([image])
        assert maps["0"].dtype == BF16  # the stand-ins act as bf16 layers
        proposals_fp32, _ = model.rpn(image_list, model.backbone(image_list.tensors))
        (out_fp32,) = model.detect([image])
    # the same proposals kept (a bf16 decode keeps 10-25 % fewer, on a 4-px grid at x >= 512)
    assert proposals_bf16[0].dtype == torch.float32 and len(proposals_fp32[0]) == 200
    assert torch.equal(proposals_bf16[0], proposals_fp32[0])
    assert len(out_fp32["boxes"]) == 50 and float(out_fp32["boxes"][:, 2].max()) > 512
    for key in ("boxes", "scores", "masks"):
        assert out_bf16[key].dtype == torch.float32, key
        assert torch.equal(out_bf16[key], out_fp32[key]), key
    assert torch.equal(out_bf16["labels"], out_fp32["labels"])


def test_detect_under_bf16_autocast_returns_fp32_boxes_off_the_bf16_grid():
    model = build_seg_model(seg_cfg(box_score_thresh=0.0, box_detections_per_img=100), 2).eval()
    image = torch.rand(4, 32, 704)
    with bf16_autocast():
        (out,) = model.detect([image])
    assert {k: v.dtype for k, v in out.items()} == {
        "boxes": torch.float32,
        "labels": torch.int64,
        "scores": torch.float32,
        "masks": torch.float32,
    }
    x = out["boxes"][:, [0, 2]].flatten()
    far = x[(x >= 512) & (x < 703)]  # right of 512 px, not clipped to the border
    assert len(far) >= 10
    # bf16 has 8 significant bits: every value in [512, 1024) would be a multiple of 4
    assert float((far % 4 != 0).float().mean()) > 0.9


# --------------------------------------------------------------------------------------------
# step 2 and Uni6D
# --------------------------------------------------------------------------------------------
def test_roi_align_keeps_fp32_boxes_over_bf16_maps():
    pool = MultiLevelRoIAlign(("0", "1"), (4, 8), output_size=7, canonical_scale=32, canonical_level=3)
    maps = {"0": bf16_values(torch.randn(1, 8, 96, 96)), "1": bf16_values(torch.randn(1, 8, 48, 48))}
    # coordinates a bf16 cannot hold (its step is 2 px at 256..512 px)
    boxes = [torch.tensor([[257.3, 261.7, 301.1, 309.9], [300.6, 290.2, 331.4, 339.8]])]
    with bf16_autocast():
        got = pool({k: v.to(BF16) for k, v in maps.items()}, boxes)
    expect = pool(maps, boxes)  # fp32 maps of the same values
    assert got.dtype == BF16 and not torch.equal(expect, pool(maps, [boxes[0].to(BF16).float()]))
    assert torch.equal(got, expect.to(BF16))


def test_rt_head_last_layer_runs_in_fp32_under_autocast():
    head = RTHead(16, 2, roi_size=14, conv_channels=8, fc_channels=16)
    with torch.no_grad():
        head.predictor.bias.copy_(torch.linspace(-1.2345678, 1.2345678, 18))  # ~1 m: a bf16 step of 8 mm
    hidden = []
    head.fcs.register_forward_hook(lambda m, i, o: hidden.append(o))
    x, labels = torch.randn(3, 16, 14, 14), torch.tensor([2, 1, 2])
    with bf16_autocast():
        rot6d, t_out = head(x, labels)
    assert hidden[0].dtype == BF16  # the rest of the head ran in bf16
    assert rot6d.dtype == t_out.dtype == torch.float32
    expect = nn.functional.linear(hidden[0].float(), head.predictor.weight, head.predictor.bias).view(3, 2, 9)
    expect = expect[torch.arange(3), labels - 1]
    assert torch.equal(rot6d, expect[:, :6]) and torch.equal(t_out, expect[:, 6:])


def test_pose_net_under_autocast_gives_fp32_rotation_and_translation():
    cfg = PoseModelConfig(
        backbone="resnet18",
        fpn_channels=32,
        rt_conv_channels=32,
        rt_fc_channels=64,
        abc=False,
        aux_targets=(),
        translation="centroid_residual",
    )
    net = build_pose_model(cfg, RGBD, 3).eval()
    images = torch.rand(2, 4, 64, 80)
    boxes = [torch.tensor([[6.3, 5.1, 70.2, 58.7]]), torch.tensor([[9.0, 7.5, 67.4, 55.2]])]
    with torch.no_grad(), bf16_autocast():
        out = net(images, boxes, torch.tensor([1, 3]), with_aux=False)
        t = out.translation(torch.tensor([[0.1, -0.2, 1.2345678], [0.0, 0.1, 0.8]]))
    assert out.features.dtype == BF16
    assert out.rot6d.dtype == out.R.dtype == out.t_out.dtype == t.dtype == torch.float32


def test_uni6d_detect_under_autocast_gives_fp32_results():
    det = SegModelConfig(**SLIM, box_score_thresh=0.0, box_detections_per_img=10)
    pose = PoseModelConfig(rt_conv_channels=16, rt_fc_channels=32, abc_head_layers=1, abc_head_channels=16)
    net = build_uni6d_model(det, pose, ("r", "g", "b", "d", "x", "y"), 2).eval()
    with bf16_autocast():
        (out,) = net.detect([torch.rand(6, 64, 80)])
    assert len(out["boxes"]) > 0
    for key in ("boxes", "scores", "masks", "rot6d", "R", "t_out"):
        assert out[key].dtype == torch.float32, key
