"""The published weights give the poses they were recorded to give.

``reference/published_poses.json`` was recorded with the code of a09f3bc (before any module
moved in issue 22) on an AMD EPYC (AVX-512 BF16), fp32, one thread, from the study's two step-2
networks, which were the defaults of ``weights/`` until 2026-12-21 and now live unchanged in
``weights/study/``. ``reference/published_poses_default.json`` records the default
``weights/uni6dv2_lite.pth`` and ``weights/uni6d_lite.pth`` of today (the study's networks with the
XYZ rotation branch grafted on, issue 23) the same way (``python tests/test_published_poses.py`` writes it; only when the
published file changes). Each network runs on an exact analytic frame (320x240), once on given
boxes and masks (objects 1-4 assigned to the frame's four objects, an oracle input that does not
depend on step 1) and once on the network's own detections (step 1 for Uni6Dv2, Uni6D's own
detector). A wrong decode, a state-dict key that no longer loads or a changed crop moves a pose
by centimetres; the tolerances (0.2 mm, 1e-3 in the rotation matrix) are far above the fp32
differences between CPUs' kernels.
"""

import json
from pathlib import Path

import numpy as np
import pytest

from uni6d import PoseEstimator
from uni6d.structures import Detections
from uni6d.synth.analytic import default_scene, render_scene

WEIGHTS = Path(__file__).resolve().parents[1] / "weights"
REFERENCE = Path(__file__).parent / "reference"
# (folder of the weights, network, record)
CASES = [
    ("study", "uni6dv2_lite", "published_poses.json"),
    ("study", "uni6d_lite", "published_poses.json"),
    (".", "uni6dv2_lite", "published_poses_default.json"),
    (".", "uni6d_lite", "published_poses_default.json"),
]
# own detections: only those clear of the 0.3 score threshold are compared (a score near it may
# fall either side of it with another CPU's kernels)
MARGIN = 0.4


def _frame_and_oracle(h: int = 240, w: int = 320):
    scene = default_scene(h, w)
    r = render_scene(scene)
    masks = np.stack([r.labels == i for i in range(1, int(r.labels.max()) + 1)])
    masks = masks[masks.reshape(len(masks), -1).any(1)]
    boxes = []
    for m in masks:
        ys, xs = np.nonzero(m)
        boxes.append([xs.min(), ys.min(), xs.max() + 1, ys.max() + 1])
    k = len(masks)
    dets = Detections(
        obj_ids=np.arange(k) % 7 + 1, scores=np.linspace(1.0, 0.5, k), boxes=np.array(boxes, float), masks=masks
    )
    return r, np.asarray(scene.K, float), dets


def _estimator(folder: str, name: str) -> PoseEstimator:
    seg = WEIGHTS / folder / "seg_lite.pth" if name == "uni6dv2_lite" else None
    return PoseEstimator.from_checkpoints(seg, WEIGHTS / folder / f"{name}.pth")


@pytest.mark.parametrize("folder,name,record", CASES)
def test_the_published_weights_give_the_recorded_poses(folder, name, record):
    rendered, K, oracle = _frame_and_oracle()
    recorded = json.loads((REFERENCE / record).read_text())
    estimator = _estimator(folder, name)
    for mode, detections in (("oracle", oracle), ("own", None)):
        got = estimator.predict(rendered.rgb, rendered.depth_m, K, detections=detections)
        want = recorded[f"{name}/240x320/{mode}"]
        if mode == "own":
            got = [p for p in got if p.score >= MARGIN]
            want = [p for p in want if p["score"] >= MARGIN]
        assert [p.obj_id for p in got] == [p["obj_id"] for p in want], (name, mode)
        assert len(want) >= 4, (name, mode)  # the frame gives every path something to compare
        for p, q in zip(got, want):
            assert abs(p.score - q["score"]) < 1e-3, (name, mode, p.obj_id)
            np.testing.assert_allclose(p.R_m2c, q["R"], atol=1e-3, err_msg=f"{name} {mode} {p.obj_id}")
            np.testing.assert_allclose(p.t_m2c, q["t"], atol=2e-4, err_msg=f"{name} {mode} {p.obj_id}")


@pytest.mark.parametrize("name", ["uni6dv2_lite", "uni6d_lite"])
def test_the_default_rotation_is_not_the_studys(name):
    """The default networks' rotations are their XYZ branch's, not the study's RT head's (same
    translation head): on the oracle inputs the two disagree in rotation and agree in translation."""
    default = json.loads((REFERENCE / "published_poses_default.json").read_text())[f"{name}/240x320/oracle"]
    study = json.loads((REFERENCE / "published_poses.json").read_text())[f"{name}/240x320/oracle"]
    assert [p["obj_id"] for p in default] == [p["obj_id"] for p in study]
    for a, b in zip(default, study):
        cos = (np.trace(np.asarray(a["R"]).T @ np.asarray(b["R"])) - 1) / 2
        assert np.degrees(np.arccos(np.clip(cos, -1, 1))) > 5.0, a["obj_id"]
        np.testing.assert_allclose(a["t"], b["t"], atol=2e-4)


def _record(folder: str, name: str) -> dict:
    rendered, K, oracle = _frame_and_oracle()
    estimator = _estimator(folder, name)
    out = {}
    for mode, detections in (("oracle", oracle), ("own", None)):
        out[f"{name}/240x320/{mode}"] = [
            {
                "obj_id": int(p.obj_id),
                "score": round(float(p.score), 6),
                "R": np.round(p.R_m2c, 6).tolist(),
                "t": np.round(p.t_m2c, 7).tolist(),
            }
            for p in estimator.predict(rendered.rgb, rendered.depth_m, K, detections=detections)
        ]
    return out


if __name__ == "__main__":  # record the default's poses (fp32, one thread)
    import torch

    torch.set_num_threads(1)
    record = {**_record(".", "uni6dv2_lite"), **_record(".", "uni6d_lite")}
    (REFERENCE / "published_poses_default.json").write_text(json.dumps(record, indent=1) + "\n")
    print("wrote", REFERENCE / "published_poses_default.json")
