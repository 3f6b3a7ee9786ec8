"""The import paths that moved in 0.2 (issue 22) keep working for one release, with a
DeprecationWarning that names the new path, and give the very same objects."""

import importlib
import subprocess
import sys

import pytest

MODULES = [
    ("uni6d.cli", "uni6d.apps.cli"),
    ("uni6d.pipeline_demo", "uni6d.apps.demo"),
    ("uni6d.demo", "uni6d.apps.geometry_demo"),
    ("uni6d.predict", "uni6d.apps.predict"),
    ("uni6d.streams", "uni6d.apps.streams"),
    ("uni6d.benchmark", "uni6d.apps.benchmark"),
    ("uni6d.estimator", "uni6d.inference.estimator"),
    ("uni6d.export_onnx", "uni6d.inference.onnx"),
]
NAMES = [
    ("uni6d.engine.pose_task", "estimate_frame", "uni6d.inference.pose"),
    ("uni6d.engine.pose_task", "load_pose_checkpoint", "uni6d.inference.pose"),
    ("uni6d.engine.pose_task", "PoseCheckpoint", "uni6d.inference.pose"),
    ("uni6d.engine.pose_task", "FramePoses", "uni6d.inference.pose"),
    ("uni6d.engine.pose_task", "gt_detections", "uni6d.evaluation.oracle"),
    ("uni6d.engine.pose_task", "match_estimates", "uni6d.evaluation.oracle"),
    ("uni6d.engine.pose_task", "ORACLE_MODES", "uni6d.evaluation.oracle"),
    ("uni6d.engine.pose_task", "build_pose_network", "uni6d.models.build"),
    ("uni6d.engine.seg_task", "load_seg_checkpoint", "uni6d.inference.seg"),
    ("uni6d.engine.seg_task", "detect_frame", "uni6d.inference.seg"),
    ("uni6d.engine.seg_task", "evaluate_seg_checkpoint", "uni6d.evaluation.seg"),
    ("uni6d.engine.seg_task", "prepare_run", "uni6d.engine.run"),
    ("uni6d.engine.seg_task", "seg_training_frames", "uni6d.engine.run"),
    ("uni6d.losses", "decode_translation", "uni6d.models.pose.output"),
    ("uni6d.losses.pose", "masked_centroid", "uni6d.models.pose.output"),
    ("uni6d.losses.pose", "TRANSLATION_MODES", "uni6d.models.pose.output"),
    ("uni6d.losses.pose", "rt_loss", "uni6d.losses.rt"),
    ("uni6d.losses.pose", "depth_loss", "uni6d.losses.depth"),
    ("uni6d.losses.pose", "total_loss", "uni6d.losses.total"),
    ("uni6d.models.segmentation", "resnet_fpn", "uni6d.models.backbones"),
    ("uni6d.models.segmentation.maskrcnn", "load_pretrained_state", "uni6d.models.backbones"),
    ("uni6d.models.build", "norm_layer", "uni6d.models.backbones"),
    ("uni6d.models.pose.heads", "DepthDenoiser", "uni6d.models.pose.denoiser"),
]


@pytest.mark.parametrize("old, new", MODULES)
def test_an_old_module_path_is_the_new_module(old, new):
    sys.modules.pop(old, None)
    with pytest.warns(DeprecationWarning, match=f"{old} moved to {new}"):
        module = importlib.import_module(old)
    assert module is importlib.import_module(new)


@pytest.mark.parametrize("old, name, new", NAMES)
def test_a_moved_name_is_found_at_its_old_path(old, name, new):
    with pytest.warns(DeprecationWarning, match=f"{old}.{name} moved to {new}.{name}"):
        found = getattr(importlib.import_module(old), name)
    assert found is getattr(importlib.import_module(new), name)


def test_an_unknown_name_is_still_an_attribute_error():
    module = importlib.import_module("uni6d.engine.pose_task")
    with pytest.raises(AttributeError, match="has no attribute 'no_such_name'"):
        module.no_such_name  # noqa: B018


def test_python_m_the_old_cli_path_still_runs_the_command():
    run = subprocess.run(
        [sys.executable, "-W", "default::DeprecationWarning", "-m", "uni6d.cli", "--help"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert run.returncode == 0 and "usage: uni6d" in run.stdout
    assert "uni6d.cli moved to uni6d.apps.cli" in run.stderr
