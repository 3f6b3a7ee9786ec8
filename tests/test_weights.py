"""The published weights (``weights/*.pth``) travel: no machine path in them, the step-1 file
found beside the step-2 ones, and the objects' summaries for the overlays inside."""

import dataclasses
import json
import os
from pathlib import Path, PurePosixPath, PureWindowsPath

import cv2
import numpy as np
import pytest
import torch

from uni6d.apps.cli import main

WEIGHTS = Path(__file__).resolve().parents[1] / "weights"
FILES = sorted(WEIGHTS.rglob("*.pth"))  # the defaults and the study's own in weights/study/


def _strings(obj, where=""):
    """Every string in a checkpoint's plain data (tensors skipped), with where it sits."""
    if isinstance(obj, str):
        yield where, obj
    elif isinstance(obj, dict):
        for k, v in obj.items():
            yield from _strings(v, f"{where}.{k}")
    elif isinstance(obj, (list, tuple)):
        for i, v in enumerate(obj):
            yield from _strings(v, f"{where}[{i}]")


def _machine_path(value: str) -> bool:
    parts = PurePosixPath(value.replace("\\", "/")).parts
    return (
        value.startswith(("/", "~"))
        or PureWindowsPath(value).drive != ""
        or ".." in parts
        or any(p in value for p in ("/root", "/work", "/home", "outputs/"))
    )


@pytest.fixture(scope="module")
def published():
    return {p.relative_to(WEIGHTS).as_posix(): torch.load(p, map_location="cpu", weights_only=True) for p in FILES}


def test_published_weights_hold_no_machine_path(published):
    assert sorted(published) == [
        "seg_lite.pth",
        "study/seg_lite.pth",
        "study/uni6d_lite.pth",
        "study/uni6dv2_lite.pth",
        "uni6d_lite.pth",
        "uni6dv2_lite.pth",
        "xyz_lite.pth",
    ]
    for name, ckpt in published.items():
        assert not {"optimizer", "scheduler", "rng"} & set(ckpt), name
        found = [(w, v) for w, v in _strings({k: v for k, v in ckpt.items() if k != "model"}) if _machine_path(v)]
        assert found == [], f"{name} records machine paths: {found}"
        assert ckpt["config"]["data"]["path"] == ""
    for name in ("uni6dv2_lite.pth", "uni6d_lite.pth", "study/uni6dv2_lite.pth", "study/uni6d_lite.pth"):
        ckpt = published[name]
        assert ckpt["config"]["seg_checkpoint"] == ckpt["extra_state"]["seg_checkpoint"] == "seg_lite.pth"
        objects = ckpt["extra_state"]["objects"]
        assert [o["obj_id"] for o in objects] == ckpt["extra_state"]["class_ids"] == [1, 2, 3, 4, 5, 6, 7]
        assert [o["name"] for o in objects] == ["can", "duck", "mug", "brick", "bunny", "ring", "wedge"]
        for o in objects:  # metres: 10-15 cm objects, points within their box
            assert 0.09 < o["diameter"] < 0.16 and 100 <= len(o["points"]) <= 300
            lo, size = np.array(o["bbox_min"]), np.array(o["bbox_size"])
            assert (o["points"].numpy() >= lo - 1e-4).all() and (o["points"].numpy() <= lo + size + 1e-4).all()


def test_the_published_xyz_branch_rotates_with_its_views(published, tiny_data):
    """weights/xyz_lite.pth, the XYZ branch pre-trained with lite_xyz (docs/benchmarks.md): it loads
    into the preset's branch, and on fresh views (another seed than its held-out ones) of the
    non-symmetric objects its rotations follow the GT, far from any one rotation per class."""
    from uni6d.apps.demo import sensor_depth_noise
    from uni6d.config import PoseConfig, load_config
    from uni6d.data import open_dataset
    from uni6d.data.rotation_views import RotationViewSet, RotationViewSource, rotation_collate
    from uni6d.engine.xyz_task import view_config
    from uni6d.geometry.rotations import rotation_6d_to_matrix
    from uni6d.metrics import rotation_error_deg
    from uni6d.models.build import build_xyz_branch, load_xyz_branch
    from uni6d.models.pose.xyz_branch import XYZ_CHANNELS

    ckpt = published["xyz_lite.pth"]
    assert ckpt["extra_state"]["task"] == "xyz" and ckpt["extra_state"]["class_ids"] == [1, 2, 3, 4, 5, 6, 7]
    cfg = load_config(PoseConfig, "pose", "lite_xyz")
    branch = build_xyz_branch(cfg.model, XYZ_CHANNELS, cfg.input.depth_divisor, 7)
    load_xyz_branch(branch, WEIGHTS / "xyz_lite.pth")
    frames = open_dataset(tiny_data, split="train_pbr")  # the tiny set has the lite objects and camera
    first = frames.load_frame(frames.frame_ids()[0])
    hard = [2, 3, 5]  # duck, mug, bunny
    uniform = dataclasses.replace(view_config(cfg), tabletop_p=0.0)  # general rotations, as in the scenes
    source = RotationViewSource(
        frames.models(), hard, first.K, first.width, first.height, uniform, sensor_depth_noise(cfg)
    )
    views = RotationViewSet(source, list(range(1, 8)), 60, seed=424242, fixed=True)
    batch = rotation_collate([views[i] for i in range(len(views))])
    with torch.no_grad():
        R = rotation_6d_to_matrix(branch.eval()(batch["images"], batch["boxes"], batch["labels"]).double())
    errors = np.array([rotation_error_deg(r.numpy(), g.double().numpy()) for r, g in zip(R, batch["R"])])
    # one rotation per class scores ~120 deg on these uniform draws; the branch must be far below
    # (measured for the file of 2026-12-21, 1.05M views: median 23.9 deg, 63 % under 30 deg)
    assert np.median(errors) < 40.0, np.median(errors)
    assert (errors < 30.0).mean() > 0.45  # a rotation at random: 0.75 % under 30 deg


def test_the_machine_path_check_catches_what_the_old_weights_held():
    assert _machine_path("/work/main/weights/seg_lite.pth") and _machine_path("../outputs/repro/data")
    assert _machine_path("C:\\Users\\me\\seg.pth") and _machine_path("runs/../x.pth")
    assert not _machine_path("seg_lite.pth") and not _machine_path("v2/final.pth") and not _machine_path("resnet18")


def _frame_files(root: Path, n: int = 1, size=(48, 64)) -> tuple[Path, Path, Path]:
    (root / "rgb").mkdir(parents=True)
    (root / "depth").mkdir()
    for k in range(n):
        cv2.imwrite(str(root / "rgb" / f"{k:06d}.png"), np.full((*size, 3), 90, np.uint8))
        cv2.imwrite(str(root / "depth" / f"{k:06d}.png"), np.full(size, 700, np.uint16))
    cam = root / "camera.json"
    cam.write_text(json.dumps({"fx": 60.0, "fy": 60.0, "cx": 31.5, "cy": 23.5}))
    return root / "rgb", root / "depth", cam


def test_a_copy_of_the_step2_weights_finds_its_step1_beside_it_or_says_where_it_looked(tmp_path, capsys):
    from uni6d.inference.pose import load_pose_checkpoint

    alone, paired = tmp_path / "alone", tmp_path / "paired"
    for folder in (alone, paired):
        folder.mkdir()
        os.symlink(WEIGHTS / "uni6dv2_lite.pth", folder / "uni6dv2_lite.pth")
    os.symlink(WEIGHTS / "seg_lite.pth", paired / "seg_lite.pth")
    assert load_pose_checkpoint(paired / "uni6dv2_lite.pth").cfg.seg_checkpoint == str(paired / "seg_lite.pth")
    rgb, depth, cam = _frame_files(tmp_path / "frames")
    out = tmp_path / "pred"
    assert (
        main(
            [
                "predict",
                "--checkpoint",
                str(alone / "uni6dv2_lite.pth"),
                "--rgb",
                str(rgb),
                "--depth",
                str(depth),
                "--camera",
                str(cam),
                "--out",
                str(out),
            ]
        )
        == 2
    )
    err = capsys.readouterr().err.strip()
    assert err == (
        f"uni6d predict: error: {alone / 'uni6dv2_lite.pth'}: its config's seg_checkpoint 'seg_lite.pth' "
        "does not exist; pass --seg-checkpoint"
    )
    assert not out.exists()


def test_the_published_weights_draw_full_overlays_on_their_own(published, tmp_path):
    from uni6d.engine.checkpoint import read_checkpoint_objects
    from uni6d.structures import PoseEstimate
    from uni6d.viz import draw_poses, object_colour

    models = read_checkpoint_objects(WEIGHTS / "uni6dv2_lite.pth")
    assert sorted(models) == [1, 2, 3, 4, 5, 6, 7] and models[3].name == "mug"
    K = np.array([[500.0, 0, 159.5], [0, 500.0, 119.5], [0, 0, 1]])
    rgb = np.zeros((240, 320, 3), np.uint8)
    est = PoseEstimate(obj_id=3, R_m2c=np.eye(3), t_m2c=np.array([0.0, 0.0, 0.6]), score=0.9)
    drawn = draw_poses(rgb, K, [est], models, min_side=0)
    bare = draw_poses(rgb, K, [est], {}, min_side=0)
    assert bare.sum() == 0  # no model and no box: nothing to draw at all
    # the mug (12 cm at 0.6 m, f = 500 px) covers ~100 px around the principal point: points, box, axes
    near = np.abs(drawn.astype(int) - object_colour(3)).sum(2) < 60
    assert near[70:170, 110:210].sum() > 200 and near[:40].sum() == 0
    # the x (red, to the right) and y (green, down) axes, 0.5 x 12 cm long = 50 px; z faces away
    red = (drawn[..., 0] > 200) & (drawn[..., 1] < 30) & (drawn[..., 2] < 30)
    green = (drawn[..., 1] > 185) & (drawn[..., 0] < 30) & (drawn[..., 2] < 30)
    assert red[117:123, 160:212].sum() > 100 and red.sum() == red[117:123, 160:212].sum()
    assert green[120:172, 157:163].sum() > 100 and green.sum() == green[120:172, 157:163].sum()
