"""benchmarks/study/rotation_curve.py: issue 23's learning curve on held-out scene crops."""

from __future__ import annotations

import json

import numpy as np
import pytest

from uni6d.geometry import axis_angle_to_matrix

from conftest import SMALL_XYZ, study_script  # tests/conftest.py


@pytest.fixture(scope="module")
def curve():
    with study_script("rotation_curve") as module:
        yield module


def _rot_z(deg: float) -> np.ndarray:
    return axis_angle_to_matrix(np.deg2rad(deg) * np.array([0.0, 0.0, 1.0]))


def test_scene_crops_and_their_errors_per_object(curve, tiny_data):
    # the crops are the GT instances of the chosen frames, and the error of the GT rotation is 0,
    # of the GT turned 30 deg about the model's z 30 deg on every non-symmetric object
    from uni6d.config import PoseConfig, load_config
    from uni6d.data import open_dataset

    cfg = load_config(PoseConfig, "pose", "tiny")
    crops = curve.scene_crops(str(tiny_data), ["test"], 2, cfg, cfg.input.spec())
    ds = open_dataset(tiny_data, split="test")
    frame_ids = ds.frame_ids()
    chosen = [frame_ids[0], frame_ids[-1]] if len(frame_ids) > 1 else frame_ids
    shown = [
        i.obj_id for f in chosen for i in ds.load_frame(f).instances if i.mask_visib is not None and i.mask_visib.any()
    ]
    assert sorted(crops["obj_ids"].tolist()) == sorted(shown)
    assert crops["inputs"].shape[0] == len(shown) and crops["inputs"].shape[1] == len(crops["channels"])
    models, class_ids = ds.models(), list(ds.info.obj_ids)
    names = {c: ds.info.obj_names.get(c, str(c)) for c in class_ids}
    exact = curve.errors_by_object(crops["R_gt"], crops, models, class_ids, names)
    assert all(v["median"] < 1e-3 and v["under_10"] == 1.0 for v in exact.values())
    assert sum(v["n"] for v in exact.values()) == len(shown)
    turned = curve.errors_by_object(crops["R_gt"] @ _rot_z(30.0), crops, models, class_ids, names)
    symmetric = set(ds.info.symmetric())
    plain = [names[c] for c in class_ids if c not in symmetric and names[c] in turned]
    assert plain, "the tiny test frames show no non-symmetric object"
    for n in plain:
        assert turned[n]["median"] == pytest.approx(30.0, abs=1e-3) and turned[n]["under_10"] == 0.0


def test_main_scores_every_checkpoint_of_a_run_and_writes_the_record(curve, tiny_data, tmp_path):
    from uni6d.config import PoseConfig, apply_overrides, load_config, to_dict
    from uni6d.engine.xyz_task import run_xyz_training

    data = to_dict(load_config(PoseConfig, "pose", "tiny"))
    data["data"]["path"] = str(tiny_data)
    run_xyz_training(apply_overrides(PoseConfig, data, SMALL_XYZ), tmp_path / "run", progress=False)
    out = tmp_path / "curve"
    assert (
        curve.main(
            [
                "--data",
                str(tiny_data),
                "--splits",
                "test",
                "--frames",
                "2",
                "--xyz",
                str(tmp_path / "run"),
                "--out",
                str(out),
            ]
        )
        == 0
    )
    record = json.loads(out.with_suffix(".json").read_text())
    run = record["runs"][str(tmp_path / "run")]
    # 6 steps of 8 views, a checkpoint per epoch of 24 views; the run's own held-out renders beside them
    assert [p["views"] for p in run["scene"]] == [24, 48]
    assert [p["views"] for p in run["renders"]] == [24.0, 48.0]
    for p in run["scene"]:
        assert all(0.0 <= v["median"] <= 180.0 and v["n"] >= 1 for v in p["objects"].values())
    assert out.with_suffix(".png").stat().st_size > 10_000
    assert "| XYZ branch (run) | 24 |" in out.with_suffix(".md").read_text()
