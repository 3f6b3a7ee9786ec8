"""Step 2 (and the Uni6D baseline) as a task of the engine: the training set, the loss's objects,
the loss and the training run.

``run_pose_training`` is what ``uni6d train --step pose`` runs (the run set-up both steps share is
:mod:`uni6d.engine.run`). A checkpoint's ``extra`` holds what inference needs besides the weights
(method, object ids of the labels, input channels, crop settings), so a checkpoint alone rebuilds
the network (:func:`uni6d.inference.pose.load_pose_checkpoint`).

Loss (Uni6Dv2 Eq. 5, :mod:`uni6d.losses`): ``λ0 L_rt + λ1 L_abc + λ2 L_depth`` with λ0 from the
schedule of ``cfg.loss`` (0-based epochs; iterations in an iteration-based run), plus the
network's own losses: the Uni6D baseline adds its Mask R-CNN losses (it has no auxiliary head).
:func:`pose_loss` is one path for both networks: each gives its outputs through the step-2
protocol (:class:`uni6d.models.pose.protocol.PoseNetwork`), and the pose terms are computed from
them the same way.

Step 1 is not run while step 2 trains: step 2 learns from the GT boxes and masks with the mask
noise of SPEC §2.4 (which stands in for step 1's errors), so a frozen step 1 is only needed at
test time (``uni6d evaluate --step pose --seg-checkpoint``), and one step-1 model serves every
step-2 variant.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn

from uni6d._compat import moved_names
from uni6d.config import PoseConfig
from uni6d.data.pose_dataset import PoseBatch, PoseTrainingSet, pose_collate
from uni6d.data.render_source import DepthNoise
from uni6d.engine import run as run_setup
from uni6d.engine.checkpoint import object_records
from uni6d.engine.distributed import unwrap_model
from uni6d.engine.train import StepContext, TrainResult
from uni6d.losses import abc_loss, depth_loss, lambda0_schedule, normals_valid, pad_symmetries, rt_loss, total_loss
from uni6d.models import build as model_build
from uni6d.models.pose.output import PoseOutput
from uni6d.models3d import ObjectModel, farthest_point_sampling, symmetry_transformations

__all__ = ["PoseObjects", "pose_loss", "run_pose_training"]

TASK = "pose"


# --------------------------------------------------------------------------------------------
# the objects of the loss
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class PoseObjects:
    """Per-class constants of L_rt, indexed by ``label - 1``.

    Attributes:
        points: (K, N, 3) float32 model points (farthest-point sample), metres, model frame.
        sym_R: (K, S, 3, 3), sym_t: (K, S, 3) the BOP symmetry transformations of each class,
            padded with the identity (continuous symmetries discretised, SPEC §2.4).
        use_nearest: (K,) bool, ADD-S-style nearest points: objects the protocol lists as
            symmetric but whose model lists no symmetry.
    """

    points: torch.Tensor
    sym_R: torch.Tensor
    sym_t: torch.Tensor
    use_nearest: torch.Tensor

    @classmethod
    def from_models(
        cls,
        models: Mapping[int, ObjectModel],
        class_ids: Sequence[int],
        n_points: int,
        symmetric_ids: Sequence[int] = (),
    ) -> "PoseObjects":
        points, sym_R, sym_t, nearest = [], [], [], []
        for obj_id in class_ids:
            model = models[obj_id]
            pts = np.asarray(model.points, np.float64)
            points.append(pts[farthest_point_sampling(pts, n_points)] if len(pts) > n_points else pts)
            R_s, t_s = symmetry_transformations(
                {
                    "diameter": model.diameter,
                    "symmetries_discrete": [np.asarray(T) for T in model.symmetries_discrete],
                    "symmetries_continuous": [dict(c) for c in model.symmetries_continuous],
                }
            )
            sym_R.append(torch.as_tensor(R_s, dtype=torch.float32))
            sym_t.append(torch.as_tensor(t_s, dtype=torch.float32))
            nearest.append(obj_id in set(symmetric_ids) and len(R_s) == 1)
        n = min(len(p) for p in points)
        R, t = pad_symmetries(sym_R, sym_t)
        return cls(
            points=torch.as_tensor(np.stack([p[:n] for p in points]), dtype=torch.float32),
            sym_R=R,
            sym_t=t,
            use_nearest=torch.tensor(nearest, dtype=torch.bool),
        )

    def to(self, device: torch.device | str) -> "PoseObjects":
        return PoseObjects(*(getattr(self, f.name).to(device) for f in dataclasses.fields(self)))


# --------------------------------------------------------------------------------------------
# the loss
# --------------------------------------------------------------------------------------------
def _lambda0(cfg: PoseConfig, ctx: StepContext) -> float:
    step = ctx.iteration if cfg.optim.max_iters > 0 else ctx.epoch
    return lambda0_schedule(step, cfg.loss.lambda0_milestones, cfg.loss.lambda0_values)


def _zero_loss(model: nn.Module) -> torch.Tensor:
    """0 attached to every trainable parameter (a batch without instances still steps under DDP)."""
    return sum((p.sum() * 0.0 for p in model.parameters() if p.requires_grad), torch.zeros(()))


def _aux_target(out_channels: Sequence[str], targets: Mapping[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
    """The aux head's target maps in its channel order, and their validity (normals: not 0)."""
    maps, valid = [], []
    for group, names in (("depth", ("d",)), ("xy", ("x", "y")), ("nrm", ("nx", "ny", "nz"))):
        if names[0] not in out_channels:
            continue
        t = targets[group]
        maps.append(t)
        valid.append(normals_valid(t) if group == "nrm" else torch.ones_like(t, dtype=torch.bool))
    return torch.cat(maps, dim=1), torch.cat(valid, dim=1)


def _pose_terms(out: PoseOutput, batch: PoseBatch, objects: PoseObjects) -> dict[str, torch.Tensor]:
    k = batch.labels - 1
    t_pred = out.translation(batch.batch.centroids)
    terms = {
        "rt": rt_loss(
            objects.points[k],
            out.R,
            t_pred,
            batch.R_gt,
            batch.t_gt,
            objects.sym_R[k],
            objects.sym_t[k],
            use_nearest=objects.use_nearest[k],
        )
    }
    if out.abc is not None:
        terms["abc"] = abc_loss(out.abc, batch.targets["abc"], batch.targets["mask"])
    if out.aux is not None:
        target, valid = _aux_target(out.aux_channels, batch.targets)
        terms["depth"] = depth_loss(out.aux, target, batch.targets["mask"], valid=valid)
    return terms


def pose_loss(
    model: nn.Module, batch: PoseBatch, ctx: StepContext, *, cfg: PoseConfig, objects: PoseObjects
) -> dict[str, torch.Tensor]:
    """The engine's loss function of step 2 (bind ``cfg`` and ``objects`` with functools.partial).

    ``model`` is the network or its DDP wrapper; its outputs come from
    :meth:`~uni6d.models.pose.protocol.PoseNetwork.training_outputs`. A batch without instances
    gives the pose terms 0, attached to every trainable parameter (it still steps under DDP).
    """
    lambdas = {"rt": _lambda0(cfg, ctx), "abc": cfg.loss.lambda_abc, "depth": cfg.loss.lambda_depth}
    objects = objects.to(ctx.device)
    pose, own_losses = unwrap_model(model).training_outputs(batch, model)
    if len(batch) == 0:
        zero = _zero_loss(model)
        names = ["rt"] + (["abc"] if cfg.model.abc else []) + (["depth"] if cfg.aux_targets else [])
        terms = {name: zero for name in names}
    else:
        terms = _pose_terms(pose, batch, objects)
    pose_total, logged = total_loss(terms, lambdas)
    own = {k: v.detach() for k, v in own_losses.items()}
    return {**logged, **own, "loss": sum(own_losses.values()) + pose_total}


# --------------------------------------------------------------------------------------------
# training
# --------------------------------------------------------------------------------------------
def run_pose_training(
    cfg: PoseConfig,
    out_dir: str | Path,
    data_path: str | None = None,
    resume: bool = False,
    progress: bool = True,
    depth_noise: DepthNoise | None = None,
) -> TrainResult:
    """Train step 2 (or the Uni6D baseline, ``cfg.method``) into ``out_dir``.

    Args:
        cfg: the step-2 config; ``data_path`` (or ``cfg.data.path``) names the dataset (a
            ValueError when neither does: :func:`uni6d.engine.run.prepare_run`).
        out_dir: run folder (``last.pth``, ``final.pth``, ``log.jsonl``, ``tb/``, ``config.yaml``).
        resume: continue the run in ``out_dir`` exactly.
        depth_noise: the sensor noise of the rendered training crops (``render.share > 0`` with
            ``render.sensor_noise``; :func:`uni6d.apps.demo.render_depth_noise` gives the synthetic
            benchmark's): the engine imports no data generator, so the caller passes it.
    """
    out_dir = Path(out_dir)
    cfg = run_setup.prepare_run(cfg, out_dir, data_path)
    frames = run_setup.seg_training_frames(cfg, cfg.data.path)
    train_set = PoseTrainingSet(frames, cfg, train=True, depth_noise=depth_noise)
    symmetric = frames.info.symmetric() if frames.info.symmetric_ids else ()
    objects = PoseObjects.from_models(train_set.models, train_set.class_ids, cfg.loss.n_points, symmetric)
    model = model_build.build_pose_network(cfg, len(train_set.class_ids))
    extra = {
        "task": TASK,
        "method": cfg.method,
        "class_ids": list(train_set.class_ids),
        "channels": list(model.channels),
        "dataset": frames.info.name,
        "seg_checkpoint": cfg.seg_checkpoint,
        # name, diameter, box and a few points per object: what the overlays of predict / live
        # draw without --models (about 4 KB per object)
        "objects": object_records(train_set.models),
    }
    loss_fn = functools.partial(pose_loss, cfg=cfg, objects=objects)
    # at image level the FPN rule pools every crop box from one or two levels, and a frame
    # without instances has no pose term: some parameters may get no gradient in a step
    return run_setup.train_run(
        cfg,
        out_dir,
        model,
        train_set,
        pose_collate,
        loss_fn,
        extra,
        resume=resume,
        progress=progress,
        find_unused_parameters=True,
    )


# names that moved in 0.2 (issue 22); the old paths go in the next release (the network is built
# as model_build.* above so that build_pose_network is not a module global here and still warns)
__getattr__ = moved_names(
    __name__,
    {
        "build_pose_network": "uni6d.models.build",
        "PoseCheckpoint": "uni6d.inference.pose",
        "recorded_seg_checkpoint": "uni6d.inference.pose",
        "load_pose_checkpoint": "uni6d.inference.pose",
        "FramePoses": "uni6d.inference.pose",
        "estimate_frame": "uni6d.inference.pose",
        "ORACLE_MODES": "uni6d.evaluation.oracle",
        "gt_detections": "uni6d.evaluation.oracle",
        "match_estimates": "uni6d.evaluation.oracle",
        "oracle_depth": "uni6d.evaluation.oracle",
    },
)
