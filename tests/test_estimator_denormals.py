"""PoseEstimator turns on flushing denormal floats to zero (issue 21): denormals make CPU
arithmetic several times slower. The flag is process-wide CPU state; the test restores it."""

import numpy as np
import pytest
import torch
from torch import nn

from uni6d.config import PoseConfig
from uni6d.data.instance_inputs import InstanceCropConfig
from uni6d.inference.estimator import PoseEstimator
from uni6d.inference.pose import PoseCheckpoint
from uni6d.structures import Detections


def flushing() -> bool:
    """Whether this thread flushes denormals: the smallest float64 denormal then reads as 0."""
    return float(torch.tensor([1e-323], dtype=torch.float64) * 1.0) == 0.0


@pytest.fixture
def denormals_kept():
    """Flushing off for the test (skipped on a CPU without the mode), the old state afterwards."""
    was = flushing()
    if not torch.set_flush_denormal(False):
        pytest.skip("this CPU has no flush-denormal mode (x86 SSE3 FTZ / DAZ)")
    assert not flushing()
    yield
    torch.set_flush_denormal(was)


def test_building_and_using_an_estimator_flushes_denormals(denormals_kept):
    pose = PoseCheckpoint(model=nn.Identity(), cfg=PoseConfig(), class_ids=(1,), crop_cfg=InstanceCropConfig())
    estimator = PoseEstimator(pose)
    assert estimator.flush_denormal and flushing()

    torch.set_flush_denormal(False)  # e.g. set back by other code, or predict called from another thread
    h, w = 24, 32
    none = Detections(
        obj_ids=np.zeros(0, np.int64), scores=np.zeros(0), boxes=np.zeros((0, 4)), masks=np.zeros((0, h, w), bool)
    )
    K = np.array([[30.0, 0, 15.5], [0, 30.0, 11.5], [0, 0, 1]])
    out = estimator.predict(np.zeros((h, w, 3), np.uint8), np.full((h, w), 0.8, np.float32), K, detections=none)
    assert out == [] and flushing()
