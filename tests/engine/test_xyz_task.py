"""The XYZ rotation branch's pre-training (uni6d.engine.xyz_task)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from uni6d.config import PoseConfig, apply_overrides, load_config, to_dict
from uni6d.engine.checkpoint import load_checkpoint
from uni6d.engine.xyz_task import run_xyz_training, xyz_curve

from conftest import SMALL_XYZ  # tests/conftest.py


def _cfg(tiny_data, *extra) -> PoseConfig:
    data = to_dict(load_config(PoseConfig, "pose", "tiny"))
    data["data"]["path"] = str(tiny_data)
    return apply_overrides(PoseConfig, data, SMALL_XYZ + list(extra))


def test_rotation_loss_per_class_equals_the_padded_l_rt_and_is_zero_on_equivalents(tiny_data):
    from uni6d.data import open_dataset
    from uni6d.engine.pose_task import PoseObjects
    from uni6d.engine.xyz_task import RotationObjects, rotation_loss
    from uni6d.losses import rt_loss

    frames = open_dataset(tiny_data, split="train_pbr")
    models = frames.models()
    ids = sorted(models)
    objects = RotationObjects.from_models(models, ids, 60, frames.info.symmetric())
    rng = np.random.default_rng(0)
    labels = torch.tensor([1, 2, 4, 6, 2, 7, 1, 5], dtype=torch.int64)
    R_gt = torch.as_tensor(
        np.linalg.qr(rng.standard_normal((8, 3, 3)))[0] * np.array([1, 1, -1.0])[None, None], dtype=torch.float32
    )
    R_gt = R_gt * torch.sign(torch.det(R_gt))[:, None, None]  # proper rotations
    R = torch.as_tensor(np.linalg.qr(rng.standard_normal((8, 3, 3)))[0], dtype=torch.float32)
    R = R * torch.sign(torch.det(R))[:, None, None]
    # the old way: every item against the identity-padded sets of all classes (L_rt with t = 0)
    padded = PoseObjects.from_models(models, ids, 60, frames.info.symmetric())
    d = torch.tensor([models[c].diameter for c in ids], dtype=torch.float32)[labels - 1]
    k = labels - 1
    zero = torch.zeros(8, 3)
    ref = rt_loss(
        padded.points[k] / d[:, None, None],
        R,
        zero,
        R_gt,
        zero,
        padded.sym_R[k],
        padded.sym_t[k] * 0,
        padded.use_nearest[k],
        reduction="none",
    )
    assert torch.allclose(rotation_loss(objects, R, R_gt, labels), ref, atol=1e-5)
    # an equivalent of the GT under a listed symmetry costs nothing; the plain GT too
    sym = objects.sym_R[3][len(objects.sym_R[3]) // 2]  # a non-identity symmetry of object 4
    four = torch.tensor([4])
    assert float(rotation_loss(objects, (R_gt[2] @ sym)[None], R_gt[2][None], four)) < 1e-5
    assert float(rotation_loss(objects, R_gt[:1], R_gt[:1], labels[:1])) < 1e-6


def test_a_run_writes_the_curve_and_a_branch_checkpoint_and_resumes(tiny_data, tmp_path):
    cfg = _cfg(tiny_data)
    run_xyz_training(cfg, tmp_path / "run", progress=False)
    curve = xyz_curve(tmp_path / "run")
    assert [r["metrics"]["views_seen"] for r in curve] == [24.0, 48.0]
    names = [k.split("/", 1)[1] for k in curve[-1]["metrics"] if k.startswith("re_median/") and k != "re_median/all"]
    assert names and all(0.0 <= curve[-1]["metrics"][f"re_median/{n}"] <= 180.0 for n in names)
    ckpt = load_checkpoint(tmp_path / "run" / "final.pth")
    assert ckpt["extra_state"]["task"] == "xyz" and "rot.weight" in ckpt["model"]
    # resuming a finished run with more iterations continues from its last checkpoint
    cfg2 = _cfg(tiny_data, "xyz_pretrain.max_iters=9")
    run_xyz_training(cfg2, tmp_path / "run", resume=True, progress=False)
    assert load_checkpoint(tmp_path / "run" / "final.pth")["iteration"] == 9
    # a warm start from the branch (a new run, e.g. on a machine that lost the folder): its weights
    # at step 0, and its curve counts the 9 x 8 views the branch had seen
    from uni6d.engine.checkpoint import export_weights

    weights = export_weights(tmp_path / "run" / "final.pth", tmp_path / "xyz.pth")
    warm = _cfg(tiny_data, "xyz_pretrain.max_iters=3", "xyz_pretrain.lr=1e-9", f"model.xyz_init={weights}")
    run_xyz_training(warm, tmp_path / "warm", progress=False)
    before, after = load_checkpoint(weights)["model"], load_checkpoint(tmp_path / "warm" / "final.pth")
    # lr 1e-9: still the loaded weights (a cold start from seed 0 is ~1e-3 away after 9 AdamW steps)
    assert all(torch.allclose(before[k], after["model"][k], atol=1e-7, rtol=0) for k in before)
    assert after["extra_state"]["views_before"] == 72
    assert [r["metrics"]["views_seen"] for r in xyz_curve(tmp_path / "warm")] == [72.0 + 24.0]


def test_scene_share_trains_on_crops_of_the_training_frames(tiny_data, tmp_path, monkeypatch):
    # with xyz_pretrain.scene_share the training views include crops of train_pbr / train_real
    # (counted where they are made); the held-out views stay renders (the same curve keys)
    from uni6d.data import rotation_views

    made = []
    view = rotation_views.SceneRotationViews.view
    monkeypatch.setattr(rotation_views.SceneRotationViews, "view", lambda self, rng: made.append(1) or view(self, rng))
    cfg = _cfg(tiny_data, "xyz_pretrain.scene_share=1.0", "xyz_pretrain.max_iters=3")
    run_xyz_training(cfg, tmp_path / "run", progress=False)
    assert len(made) == 3 * 8  # every training view (num_workers 0: made in this process)
    ckpt = load_checkpoint(tmp_path / "run" / "final.pth")
    assert ckpt["config"]["xyz_pretrain"]["scene_share"] == 1.0 and ckpt["iteration"] == 3
    assert "re_median/all" in xyz_curve(tmp_path / "run")[-1]["metrics"]

    # scene_from_epoch=1: the first epoch (3 steps of 8 views) renders only, the second all scenes
    made.clear()
    cfg = _cfg(tiny_data, "xyz_pretrain.scene_share=1.0", "xyz_pretrain.scene_from_epoch=1")
    run_xyz_training(cfg, tmp_path / "later", progress=False)
    assert len(made) == 3 * 8


def test_the_branch_learns_the_rotations_of_fixed_views(tiny_data):
    # judge learning, not wiring: 80 steps on 16 fixed views must fit their rotations
    from uni6d.data import open_dataset
    from uni6d.data.rotation_views import RotationViewSet, RotationViewSource, rotation_collate
    from uni6d.engine.xyz_task import view_config
    from uni6d.geometry.rotations import rotation_6d_to_matrix
    from uni6d.models.build import build_xyz_branch
    from uni6d.models.pose.xyz_branch import XYZ_CHANNELS

    cfg = _cfg(tiny_data, "render.occluder_p=0")
    frames = open_dataset(tiny_data, split="train_pbr")
    first = frames.load_frame(frames.frame_ids()[0])
    models = frames.models()
    ids = [2]  # the duck: no symmetry, so every view has one rotation
    source = RotationViewSource(models, ids, first.K, first.width, first.height, view_config(cfg))
    views = RotationViewSet(source, ids, 16, seed=0, fixed=True)
    batch = rotation_collate([views[i] for i in range(16)])
    torch.manual_seed(0)
    branch = build_xyz_branch(cfg.model, XYZ_CHANNELS, cfg.input.depth_divisor, 1)
    opt = torch.optim.AdamW(branch.parameters(), lr=3e-3)

    def error() -> float:
        with torch.no_grad():
            R = rotation_6d_to_matrix(branch(batch["images"], batch["boxes"], batch["labels"]))
        cos = ((R.transpose(1, 2) @ batch["R"]).diagonal(dim1=1, dim2=2).sum(-1) - 1) / 2
        return float(torch.rad2deg(torch.arccos(cos.clamp(-1, 1))).median())

    before = error()
    for _ in range(80):
        R = rotation_6d_to_matrix(branch(batch["images"], batch["boxes"], batch["labels"]))
        loss = (R - batch["R"]).abs().mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    after = error()
    assert before > 60.0 and after < 0.3 * before, (before, after)


def test_attach_xyz_branch_gives_a_step2_checkpoint_whose_rotation_is_the_branch(tiny_data, tiny_runs, tmp_path):
    from uni6d.engine.xyz_task import attach_xyz_branch
    from uni6d.inference.pose import load_pose_checkpoint

    cfg = _cfg(tiny_data, "xyz_pretrain.max_iters=3", "xyz_pretrain.views_per_epoch=24")
    run_xyz_training(cfg, tmp_path / "xyz", progress=False)
    dst = attach_xyz_branch(tiny_runs["uni6dv2"] / "final.pth", tmp_path / "xyz" / "final.pth", tmp_path / "v2_xyz.pth")
    pose = load_pose_checkpoint(dst)
    assert pose.model.rotation_source == "xyz_branch" and pose.cfg.model.rotation == "xyz_branch"
    branch = load_checkpoint(tmp_path / "xyz" / "final.pth")["model"]
    for k, v in branch.items():
        assert torch.equal(pose.model.xyz_branch.state_dict()[k], v)
    # the rest of the network is the step-2 checkpoint's
    plain = load_pose_checkpoint(tiny_runs["uni6dv2"] / "final.pth")
    assert torch.equal(pose.model.rt_head.fcs[1].weight, plain.model.rt_head.fcs[1].weight)
    with pytest.raises(ValueError, match="not a checkpoint of uni6d train --step xyz"):
        attach_xyz_branch(tiny_runs["uni6dv2"] / "final.pth", tiny_runs["uni6dv2"] / "final.pth", tmp_path / "x.pth")
    # the Uni6D baseline takes the branch too (on its masked frames), a feature-level network does not
    base = attach_xyz_branch(tiny_runs["uni6d"] / "final.pth", tmp_path / "xyz" / "final.pth", tmp_path / "u_xyz.pth")
    uni6d = load_pose_checkpoint(base)
    assert uni6d.model.rotation_source == "xyz_branch" and uni6d.cfg.method == "uni6d"
    assert all(torch.equal(uni6d.model.xyz_branch.state_dict()[k], v) for k, v in branch.items())
    from uni6d.apps.cli import main

    for oracle in ("masks", "none"):  # given boxes with their masks; its own detections and masks
        out = tmp_path / f"eval_{oracle}"
        args = ["evaluate", "--step", "pose", "--checkpoint", str(base), "--data", str(tiny_data)]
        assert main([*args, "--oracle", oracle, "--max-frames", "2", "--out", str(out)]) == 0
        record = json.loads((out / "results.json").read_text())
        assert record["instances"] and (oracle == "none" or not any(i["missed"] for i in record["instances"]))
    feature = load_checkpoint(tiny_runs["uni6dv2"] / "final.pth")
    feature["config"]["model"]["denoising_level"] = "feature"
    torch.save(feature, tmp_path / "feature.pth")
    with pytest.raises(ValueError, match="image-level uni6dv2 and uni6d networks only"):
        attach_xyz_branch(tmp_path / "feature.pth", tmp_path / "xyz" / "final.pth", tmp_path / "x.pth")


def test_cli_trains_the_branch_and_refuses_a_config_without_it(tiny_data, tmp_path, capsys):
    from uni6d.apps.cli import main

    sets = [a for o in SMALL_XYZ if not o.startswith("train.device") for a in ("--set", o)]
    args = ["train", "--step", "xyz", "--config", "tiny", "--data", str(tiny_data)]
    assert main([*args, *sets, "--out", str(tmp_path / "run")]) == 0
    assert "checkpoint:" in capsys.readouterr().out
    assert load_checkpoint(tmp_path / "run" / "final.pth")["extra_state"]["task"] == "xyz"
    code = main([*args, "--out", str(tmp_path / "plain")])
    err = capsys.readouterr().err
    assert code != 0 and "model.rotation: xyz_branch" in err and "Traceback" not in err
    assert not (tmp_path / "plain").exists()


def test_sensor_noise_without_a_noise_model_is_refused(tiny_data, tmp_path):
    cfg = _cfg(tiny_data, "render.sensor_noise=true")
    with pytest.raises(ValueError, match="render.sensor_noise needs depth_noise"):
        run_xyz_training(cfg, tmp_path / "run", progress=False)
    assert not (tmp_path / "run").exists()
