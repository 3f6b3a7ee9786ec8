"""The RT-head diagnostics of benchmarks/: the activation probe tells a head that ignores its
input from one that does not, the rotation readout finds a rotation that is linearly in the
features and none where there is none, and so does an RT head trained on frozen features."""

import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from uni6d.apps.cli import main
from uni6d.geometry.rotations import axis_angle_to_matrix

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks" / "diagnostics"
SMALL = [
    "model.fpn_channels=16",
    "model.rt_conv_channels=16",
    "model.rt_fc_channels=32",
    "model.abc_head_channels=16",
    "instance.short_sides=[64]",
    "instance.test_short_side=64",
    "instance.max_long=96",
    "loss.n_points=100",
]


@pytest.fixture(scope="module")
def probes():
    sys.path.insert(0, str(BENCHMARKS))
    try:
        import probe_head_on_features
        import probe_rotation_readout
        import probe_rt_head

        yield probe_rt_head, probe_rotation_readout, probe_head_on_features
    finally:
        sys.path.remove(str(BENCHMARKS))


@pytest.fixture(scope="module")
def tiny_run(tiny_data, tmp_path_factory):
    data = tiny_data
    out = tmp_path_factory.mktemp("probe_run")
    args = [
        "train",
        "--step",
        "pose",
        "--config",
        "tiny",
        "--data",
        str(data),
        "--out",
        str(out),
        "--set",
        "optim.max_iters=1",
        *(a for o in SMALL for a in ("--set", o)),
    ]
    assert main(args) == 0
    return data, out / "final.pth"


@pytest.mark.training
def test_activation_probe_sees_a_head_that_ignores_its_input(probes, tiny_run, tmp_path):
    probe_rt_head, _, _ = probes
    data, ckpt = tiny_run
    stats = probe_rt_head.probe(ckpt, data, frames=2)
    assert stats["crops"] > 2 and stats["layers"]["fc2"]["units"] == 32
    assert stats["layers"]["conv1"]["crop_sd"] > 0.01  # a fresh network's head varies with the crop
    # the same checkpoint with the head's first conv made blind (zero weights, bias 1): every
    # later output is the same for every crop
    state = torch.load(ckpt, map_location="cpu", weights_only=True)
    conv = "rt_head.convs.0.0."
    state["model"][conv + "weight"].zero_()
    state["model"][conv + "bias"].fill_(1.0)
    blind = tmp_path / "blind.pth"
    torch.save(state, blind)
    stats = probe_rt_head.probe(blind, data, frames=2)
    assert all(s["crop_sd"] < 1e-6 for s in stats["layers"].values())
    assert stats["layers"]["conv1"]["zero"] == 0.0 and stats["layers"]["conv1"]["live"] == 16
    assert stats["spread_deg"] and all(v < 0.01 for v in stats["spread_deg"].values())
    # a fresh head on the blind checkpoint's (unchanged) features sees the crops again
    assert probe_rt_head.probe(blind, data, frames=2, fresh_head=True)["layers"]["conv1"]["crop_sd"] > 0.01


def test_rotation_readout_finds_a_linear_rotation_and_no_other(probes):
    _, readout_mod, _ = probes
    rng = np.random.default_rng(0)

    def crops(n: int, informative: bool):
        R = np.stack([axis_angle_to_matrix(rng.normal(size=3) * 1.5) for _ in range(n)])
        noise = rng.normal(size=(n, 30))
        X = np.concatenate([R.reshape(n, 9), noise], axis=1) if informative else rng.normal(size=(n, 39))
        return X, R.reshape(n, 9), np.full(n, 2)

    rows = readout_mod.readout(crops(300, True), crops(60, True), symmetric={1})
    assert set(rows) == {2} and rows[2]["mean_rotation"] > 60
    assert rows[2]["ridge_1"] < 5  # the rotation is linearly in the features
    rows = readout_mod.readout(crops(300, False), crops(60, False), symmetric=set())
    assert min(rows[2][f"ridge_{a:g}"] for a in readout_mod.ALPHAS) > 0.8 * rows[2]["mean_rotation"]


@pytest.mark.training
@pytest.mark.parametrize("loss", ["gs", "mse"])
def test_a_head_on_frozen_features_learns_a_rotation_that_is_in_them(probes, loss):
    *_, head_probe = probes
    from uni6d.engine.pose_task import PoseObjects

    rng = np.random.default_rng(0)

    def crops(n: int, informative: bool):
        R = torch.as_tensor(
            np.stack([axis_angle_to_matrix(rng.normal(size=3) * 1.5) for _ in range(n)]), dtype=torch.float32
        )
        x = torch.randn(n, 12, 14, 14) * 0.1
        if informative:  # the 9 entries of R, constant over the RoI, in the first 9 channels
            x[:, :9] += R.reshape(n, 9, 1, 1)
        return head_probe.Crops(x, torch.ones(n, dtype=torch.long), R, np.full(n, 2))

    points = torch.as_tensor(rng.normal(size=(1, 100, 3)) * 0.05, dtype=torch.float32)
    objects = PoseObjects(
        points=points,
        sym_R=torch.eye(3)[None, None],
        sym_t=torch.zeros(1, 1, 3),
        use_nearest=torch.zeros(1, dtype=torch.bool),
    )
    dims = {"classes": 1, "conv": 16, "fc": 32}
    errors = {}
    for informative in (True, False):
        head, history = head_probe.train_head(
            crops(200, informative), objects, loss, False, dims, steps=300, batch=20, lr=1e-3
        )
        errors[informative] = head_probe.evaluate(head, crops(50, informative), symmetric=set())[2]["median_deg"]
        assert history[-1] < history[0]
    # held-out crops: well below the ~125 degrees of a rotation that ignores its input where the
    # input holds it (1500 steps bring both losses to ~5 degrees), near them where it does not
    assert errors[True] < 70 and errors[False] > 100
