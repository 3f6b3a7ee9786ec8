"""The step-2 protocol: both networks are a PoseNetwork, the method is chosen in build_pose_network
only, and estimate() gives what the networks' own forward / detect give."""

import pytest
import torch

from uni6d.config import PoseConfig, load_config
from uni6d.models.build import build_pose_network
from uni6d.models.pose.network import PoseNet
from uni6d.models.pose.protocol import PoseNetwork
from uni6d.models.pose.uni6d_net import Uni6DNet

from conftest import SMALL_POSE


def _cfg(method: str, *extra: str) -> PoseConfig:
    return load_config(PoseConfig, "pose", "tiny", [f"method={method}", *SMALL_POSE, *extra])


@pytest.mark.parametrize("method, cls, needs_detections", [("uni6dv2", PoseNet, True), ("uni6d", Uni6DNet, False)])
def test_the_method_picks_the_network_and_both_are_pose_networks(method, cls, needs_detections):
    cfg = _cfg(method)
    torch.manual_seed(0)
    net = build_pose_network(cfg, 3)
    assert type(net) is cls and isinstance(net, PoseNetwork)
    assert cfg.needs_detections is needs_detections
    assert net.num_classes == 3 and net.channels == cfg.input.spec().channels
    assert net.translation_mode == cfg.model.translation


def test_posenet_estimate_needs_the_instances():
    net = build_pose_network(_cfg("uni6dv2"), 3).eval()
    with pytest.raises(ValueError, match="PoseNet.estimate needs the frame's instances"):
        net.estimate(torch.zeros(len(net.channels), 48, 64), None, None)


def test_uni6d_estimate_without_instances_is_its_own_detection():
    torch.manual_seed(0)
    cfg = _cfg("uni6d", "detector.box_score_thresh=0.0")  # an untrained detector: keep every box
    net = build_pose_network(cfg, 3).eval()
    image = torch.rand(len(net.channels), 96, 128)
    with torch.no_grad():
        out = net.estimate(image, None, None)
        det = net.detect([image])[0]
    assert len(out) == len(det["labels"]) > 0
    torch.testing.assert_close(out.labels, det["labels"])
    torch.testing.assert_close(out.scores, det["scores"])
    torch.testing.assert_close(out.boxes, det["boxes"])
    torch.testing.assert_close(out.R, det["R"])
    torch.testing.assert_close(out.t_out, det["t_out"])
    assert out.masks.shape[0] == len(out) and out.R.shape == (len(out), 3, 3)
