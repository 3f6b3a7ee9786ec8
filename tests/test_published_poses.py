"""The published weights give the poses they gave before the restructure of issue 22.

``reference/published_poses.json`` was recorded with the code of a09f3bc (before any module
moved) on an AMD EPYC (AVX-512 BF16), fp32, one thread: both step-2 networks of ``weights/`` on
an exact analytic frame (320x240), once on given boxes and masks (objects 1-4 assigned to the
frame's four objects, an oracle input that does not depend on step 1) and once on the network's
own detections (step 1 for Uni6Dv2, Uni6D's own detector). A wrong decode, a state-dict key that
no longer loads or a changed crop moves a pose by centimetres; the tolerances (0.2 mm, 1e-3 in
the rotation matrix) are far above the fp32 differences between CPUs' kernels.
"""

import json
from pathlib import Path

import numpy as np
import pytest

from uni6d import PoseEstimator
from uni6d.structures import Detections
from uni6d.synth.analytic import default_scene, render_scene

WEIGHTS = Path(__file__).resolve().parents[1] / "weights"
RECORDED = json.loads((Path(__file__).parent / "reference" / "published_poses.json").read_text())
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


@pytest.mark.parametrize("name", ["uni6dv2_lite", "uni6d_lite"])
def test_the_published_weights_give_the_recorded_poses(name):
    rendered, K, oracle = _frame_and_oracle()
    seg = WEIGHTS / "seg_lite.pth" if name == "uni6dv2_lite" else None
    estimator = PoseEstimator.from_checkpoints(seg, WEIGHTS / f"{name}.pth")
    for mode, detections in (("oracle", oracle), ("own", None)):
        got = estimator.predict(rendered.rgb, rendered.depth_m, K, detections=detections)
        want = RECORDED[f"{name}/240x320/{mode}"]
        if mode == "own":
            got = [p for p in got if p.score >= MARGIN]
            want = [p for p in want if p["score"] >= MARGIN]
        assert [p.obj_id for p in got] == [p["obj_id"] for p in want], (name, mode)
        assert len(want) >= 4, (name, mode)  # the frame gives every path something to compare
        for p, q in zip(got, want):
            assert abs(p.score - q["score"]) < 1e-3, (name, mode, p.obj_id)
            np.testing.assert_allclose(p.R_m2c, q["R"], atol=1e-3, err_msg=f"{name} {mode} {p.obj_id}")
            np.testing.assert_allclose(p.t_m2c, q["t"], atol=2e-4, err_msg=f"{name} {mode} {p.obj_id}")
