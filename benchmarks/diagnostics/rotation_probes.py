"""What the RT-head diagnostics of this folder share, on uni6d's public API.

- :func:`rt_head_layers`: the outputs of an RT head that the probes watch (``probe_rt_head``,
  ``overfit_pose``);
- :func:`untrained`: the network a step-2 checkpoint's config starts training from;
- :func:`readout`: the ridge readout of the rotation from features, against the class's mean
  rotation (``probe_rotation_readout``, ``probe_head_on_features``);
- :func:`angle_deg`: the angle between rotations in degrees;

Not part of uni6d: a script of this folder run as ``python benchmarks/diagnostics/SCRIPT.py``
finds it beside itself (``tests/test_probes.py`` puts the folder on ``sys.path``).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import torch

from uni6d.engine.checkpoint import load_checkpoint
from uni6d.geometry import geodesic_angle, project_to_so3
from uni6d.inference.pose import PoseCheckpoint
from uni6d.models.build import build_pose_network

__all__ = ["LAYERS", "ALPHAS", "rt_head_layers", "untrained", "angle_deg", "readout"]

LAYERS = ("conv1", "conv2", "fc1", "fc2")
ALPHAS = (1.0, 10.0, 100.0, 1000.0)


def rt_head_layers(head: torch.nn.Module) -> dict[str, torch.nn.Module]:
    """The outputs probed (:data:`LAYERS`): the RT head's two conv blocks (after their ReLU) and
    the ReLUs of its FC layers."""
    relus = [m for m in head.fcs if isinstance(m, torch.nn.ReLU)]
    return dict(zip(LAYERS, [head.convs[0], head.convs[1], *relus]))


def untrained(checkpoint: str | Path, pose: PoseCheckpoint) -> PoseCheckpoint:
    """The network of the checkpoint's config as it starts training (seed 0): random weights,
    the backbone from the config's ``model.pretrained`` when it names one (a file that must
    still exist; :func:`uni6d.inference.pose.load_pose_checkpoint` drops that path)."""
    pretrained = load_checkpoint(checkpoint, map_location="cpu")["config"].get("model", {}).get("pretrained", "")
    if pretrained and not Path(pretrained).is_file():
        raise SystemExit(f"{checkpoint}: its config's model.pretrained {pretrained} is gone; cannot rebuild its start")
    cfg = dataclasses.replace(pose.cfg, model=dataclasses.replace(pose.cfg.model, pretrained=pretrained))
    torch.manual_seed(0)
    return dataclasses.replace(pose, model=build_pose_network(cfg, len(pose.class_ids)).eval())


def angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The angle between rotations ``a`` and ``b`` ((*, 3, 3), broadcast), degrees."""
    return np.degrees(geodesic_angle(np.asarray(a, float), np.asarray(b, float)))


def readout(train, test, symmetric: set[int]) -> dict[int, dict]:
    """Per non-symmetric object: crop counts, the mean-rotation baseline and the ridge errors (deg).

    Args:
        train, test: ``(features (n, F), GT rotations (n, 9) row-major, obj_ids (n,))``; the
            ridge is fitted on ``train`` (features standardised on it) and scored on ``test``.
        symmetric: obj_ids left out (their rotation is not unique).

    Returns:
        ``{obj_id: {"train", "test" (crop counts), "mean_rotation", "ridge_<alpha>" ...}}``: the
        median angle (deg, 0.1) of the test rotations from the class's mean training rotation and
        from the ridge readout projected to SO(3), at each strength of :data:`ALPHAS`; objects
        with fewer than 10 training or 3 test crops are left out.
    """
    (Xtr, Ytr, Ctr), (Xte, Yte, Cte) = train, test
    out = {}
    for obj in sorted(set(Ctr.tolist()) - symmetric):
        tr, te = Ctr == obj, Cte == obj
        if tr.sum() < 10 or te.sum() < 3:
            continue
        mu, sd = Xtr[tr].mean(0), Xtr[tr].std(0) + 1e-6
        A, B = (Xtr[tr] - mu) / sd, (Xte[te] - mu) / sd
        y_mean = Ytr[tr].mean(0)
        gt = Yte[te].reshape(-1, 3, 3)
        row = {
            "train": int(tr.sum()),
            "test": int(te.sum()),
            "mean_rotation": round(float(np.median(angle_deg(project_to_so3(y_mean.reshape(3, 3)), gt))), 1),
        }
        for alpha in ALPHAS:
            W = np.linalg.solve(A.T @ A + alpha * np.eye(A.shape[1]), A.T @ (Ytr[tr] - y_mean))
            pred = B @ W + y_mean
            row[f"ridge_{alpha:g}"] = round(float(np.median(angle_deg(project_to_so3(pred.reshape(-1, 3, 3)), gt))), 1)
        out[obj] = row
    return out
