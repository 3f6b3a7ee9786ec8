"""The XYZ rotation branch's pre-training as a task of the engine ([ours], issue 23).

``uni6d train --step xyz --config CONFIG --data DATA --out RUN`` trains
:class:`~uni6d.models.pose.xyz_branch.XYZRotationBranch` alone on fresh rendered views
(:class:`~uni6d.data.rotation_views.RotationViewSource`, crop resolution: ~100+ views a second
per core); ``model.xyz_init: RUN/final.pth`` then starts step 2's branch from it (``uni6d train
--step pose``). The data set gives only the objects and the camera: every view is new.

Loss: the rotation part of L_rt, normalised by the object's diameter,
``min_s 1/m sum_x ||R x - R* R_s x|| / diameter`` over the symmetries of the model (SPEC §2.4;
:func:`uni6d.losses.rt_loss` with both translations 0 and the points in diameters), so every
object weighs alike and the value reads as a fraction of its size.

The learning curve: at every epoch's end (``xyz_pretrain.views_per_epoch`` views) the branch
scores a fixed set of ``eval_views`` held-out views (another seed) and ``log.jsonl`` gets an
"eval" record per object: the median and p90 symmetry-aware rotation error (degrees,
:func:`uni6d.metrics.rotation_error_sym_deg`: the smallest angle to any symmetric equivalent of the
GT, continuous symmetries in BOP's steps), and the share of views whose rotation-only point
distance (the loss) is under 0.1 of the diameter. :func:`xyz_curve` reads them back.

Scene crops: ``xyz_pretrain.scene_share`` > 0 replaces that share of the rendered views by crops
of the training frames (``data.train_split`` and ``data.real_split``,
:class:`~uni6d.data.rotation_views.SceneRotationViews`), cropped as step 2's training crops; the
held-out views stay renders, so the curve measures the renders' rotations; the scene crops'
own score is ``benchmarks/study/rotation_curve.py``'s. ``xyz_pretrain.scene_from_epoch`` keeps
the first epochs renders only (the ``lite_xyz`` preset: renders until 1.3M views, then half scene
crops, as the published branch was trained).

Warm start: ``--set model.xyz_init=BRANCH.pth`` (a ``--step xyz`` checkpoint or its published
weights, e.g. ``weights/xyz_lite.pth``) starts a new run from that branch, with a new optimiser and
schedule; its curve counts the views the branch had already seen (``views_seen``). That carries a
long pre-training across machines that lose their run folders; ``--resume`` continues a run exactly.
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

from uni6d.config import OptimConfig, PoseConfig, save_config, to_dict
from uni6d.data.detect import open_dataset
from uni6d.data.pose_dataset import instance_crop_config
from uni6d.data.render_source import DepthNoise
from uni6d.data.rotation_views import (
    MixedViewSource,
    RotationViewConfig,
    RotationViewSet,
    RotationViewSource,
    SceneRotationViews,
    rotation_collate,
)
from uni6d.engine import run as run_setup
from uni6d.engine.distributed import init_distributed
from uni6d.engine.pose_task import PoseObjects
from uni6d.engine.train import StepContext, TrainResult, read_log, train
from uni6d.geometry.rotations import rotation_6d_to_matrix
from uni6d.losses import rt_loss
from uni6d.metrics import rotation_error_sym_deg
from uni6d.models.build import build_xyz_branch, load_xyz_branch
from uni6d.models.pose.xyz_branch import XYZ_CHANNELS, XYZRotationBranch

__all__ = [
    "TASK",
    "RotationObjects",
    "view_config",
    "rotation_loss",
    "xyz_loss",
    "run_xyz_training",
    "xyz_curve",
    "views_seen",
    "attach_xyz_branch",
]

TASK = "xyz"
_EVAL_SEED_OFFSET = 7919  # the held-out views' seed: seed + this


def view_config(cfg: PoseConfig) -> RotationViewConfig:
    """The rotation views of a step-2 config: ``render`` draws, ``instance`` crops, ``input`` filling."""
    r, i = cfg.render, cfg.instance
    return RotationViewConfig(
        tabletop_p=r.tabletop_p,
        tilt_deg=r.tilt_deg,
        elevation_deg=tuple(r.elevation_deg),
        distance_m=tuple(r.distance_m),
        occluder_p=r.occluder_p,
        min_visib_fract=r.min_visib_fract,
        short_sides=tuple(i.short_sides),
        max_long=i.max_long,
        expand=i.expand,
        mask_jitter_p=i.mask_jitter_p,
        mask_jitter_kernels=tuple(i.mask_jitter_kernels),
        fill=cfg.input.fill,
        depth_divisor=cfg.input.depth_divisor,
    )


@dataclass(frozen=True)
class RotationObjects:
    """Per class (label k - 1) what the rotation-only loss needs, in diameters.

    Attributes:
        points: K tensors (N, 3) model points / diameter (farthest-point sample, model frame).
        sym_R: K tensors (S_k, 3, 3) the class's own symmetry rotations, identity first
            (continuous symmetries discretised as L_rt's, SPEC §2.4); not padded to one S, so an
            object without symmetries costs one equivalent, not the largest set's hundreds.
        use_nearest: K bools, ADD-S-style nearest points (symmetric, but no symmetry listed).
    """

    points: list[torch.Tensor]
    sym_R: list[torch.Tensor]
    use_nearest: list[bool]

    @classmethod
    def from_models(cls, models, class_ids: Sequence[int], n_points: int, symmetric_ids=()) -> "RotationObjects":
        objects = PoseObjects.from_models(models, class_ids, n_points, symmetric_ids)
        points, sym_R = [], []
        for k, obj_id in enumerate(class_ids):
            points.append(objects.points[k] / float(models[obj_id].diameter))
            R_s, _ = models[obj_id].symmetry_transformations()
            sym_R.append(torch.as_tensor(R_s, dtype=torch.float32))
        return cls(points=points, sym_R=sym_R, use_nearest=[bool(u) for u in objects.use_nearest])


def rotation_loss(objects: RotationObjects, R: torch.Tensor, R_gt: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
    """(B,) the rotation-only L_rt of each item in diameters: ``min_s 1/m sum_x ||R x - R* R_s x||``
    over its class's symmetries (:func:`uni6d.losses.rt_loss` with both translations 0), one call
    per class present."""
    out = R.new_zeros(len(labels))
    for k in labels.unique().tolist():
        sel = torch.nonzero(labels == k).flatten()
        pts, syms = objects.points[k - 1].to(R), objects.sym_R[k - 1].to(R)
        zero = R.new_zeros((len(sel), 3))
        n = len(sel)
        per = rt_loss(
            pts[None].expand(n, -1, -1),
            R[sel],
            zero,
            R_gt[sel],
            zero,
            syms[None].expand(n, -1, -1, -1),
            R.new_zeros((n, len(syms), 3)),
            objects.use_nearest[k - 1],
            reduction="none",
        )
        out = out.index_put((sel,), per)
    return out


def xyz_loss(model: nn.Module, batch: Mapping, ctx: StepContext, objects: RotationObjects) -> dict[str, torch.Tensor]:
    """The rotation-only L_rt in diameters, mean over the batch (module docstring)."""
    rot6d = model(batch["images"], batch["boxes"], batch["labels"])  # the DDP wrapper under torchrun
    R = rotation_6d_to_matrix(rot6d.float())
    return {"loss": rotation_loss(objects, R, batch["R"].float(), batch["labels"]).mean()}


def _evaluate(model: nn.Module, views: list[dict], objects: RotationObjects, names: Sequence[str]) -> dict[str, float]:
    device = next(model.parameters()).device
    R_est, R_gt, labels, close = [], [], [], []
    for start in range(0, len(views), 64):
        batch = rotation_collate(views[start : start + 64])
        rot6d = model(batch["images"].to(device), batch["boxes"].to(device), batch["labels"].to(device))
        R = rotation_6d_to_matrix(rot6d.float()).cpu()
        close.append((rotation_loss(objects, R, batch["R"], batch["labels"]) < 0.1).numpy())
        R_est.append(R.numpy())
        R_gt.append(batch["R"].numpy())
        labels.append(batch["labels"].numpy())
    R_est, R_gt, labels, close = map(np.concatenate, (R_est, R_gt, labels, close))
    err = np.zeros(len(labels))
    out: dict[str, float] = {}
    for k, name in enumerate(names, start=1):
        sel = labels == k
        if sel.any():
            syms = (objects.sym_R[k - 1].numpy().astype(np.float64), np.zeros((len(objects.sym_R[k - 1]), 3)))
            err[sel] = rotation_error_sym_deg(R_est[sel].astype(np.float64), R_gt[sel].astype(np.float64), syms)
            out[f"re_median/{name}"] = float(np.median(err[sel]))
            out[f"re_p90/{name}"] = float(np.percentile(err[sel], 90))
            out[f"add01/{name}"] = float(close[sel].mean())
    out["re_median/all"] = float(np.median(err))
    out["add01/all"] = float(close.mean())
    return out


def run_xyz_training(
    cfg: PoseConfig,
    out_dir: str | Path,
    data_path: str | None = None,
    resume: bool = False,
    progress: bool = True,
    depth_noise: DepthNoise | None = None,
) -> TrainResult:
    """Pre-train the XYZ rotation branch of ``cfg`` into ``out_dir`` (module docstring).

    Args:
        cfg: a step-2 config (its ``model.xyz_*``, ``xyz_pretrain``, ``render``, ``instance``,
            ``input`` and ``train`` sections); ``data_path`` (or ``cfg.data.path``) names the
            dataset whose models and camera the views use.
        out_dir: run folder (``last.pth``, ``final.pth``, ``log.jsonl``, ``config.yaml``).
        resume: continue the run in ``out_dir``.
        depth_noise: the sensor model of the views, needed with ``render.sensor_noise`` (e.g.
            :func:`uni6d.apps.demo.sensor_depth_noise`).
    """
    if cfg.model.rotation != "xyz_branch":
        raise ValueError(f"the XYZ branch's pre-training needs model.rotation: xyz_branch, got {cfg.model.rotation!r}")
    if cfg.render.sensor_noise and depth_noise is None:
        raise ValueError(
            "render.sensor_noise needs depth_noise, the sensor model (uni6d.apps.demo.sensor_depth_noise(cfg), "
            "or functools.partial(uni6d.synth.noise.apply_depth_noise, config=SensorNoiseConfig())); "
            "or set render.sensor_noise=false"
        )
    out_dir = Path(out_dir)
    cfg = run_setup.prepare_run(cfg, out_dir, data_path)
    frames = run_setup.seg_training_frames(cfg, cfg.data.path)
    models = frames.models()
    class_ids = tuple(int(c) for c in (cfg.data.obj_ids or frames.info.obj_ids))
    first = frames.load_frame(frames.frame_ids()[0])
    p = cfg.xyz_pretrain
    symmetric = frames.info.symmetric() if frames.info.symmetric_ids else ()

    def source(weights: list[float] | None) -> RotationViewSource:
        noise = depth_noise if cfg.render.sensor_noise else None
        return RotationViewSource(
            models, class_ids, first.K, first.width, first.height, view_config(cfg), noise, obj_weights=weights
        )

    weights = None
    if p.symmetric_weight != 1.0:
        weights = [p.symmetric_weight if c in set(symmetric) else 1.0 for c in class_ids]
    train_source: RotationViewSource | MixedViewSource = source(weights)
    if p.scene_share > 0:  # crops of the training frames in place of some renders (xyz_pretrain.scene_share)
        splits = [cfg.data.train_split] + ([cfg.data.real_split] if cfg.data.real_split else [])
        scenes = SceneRotationViews(
            [open_dataset(cfg.data.path, split=s) for s in splits],
            class_ids,
            instance_crop_config(cfg, frames.info.name),
            cfg.input.fill,
            cfg.input.depth_divisor,
            cfg.data.min_visib_fract,
        )
        train_source = MixedViewSource(train_source, scenes, p.scene_share, p.scene_from_epoch)
    train_set = RotationViewSet(train_source, class_ids, p.views_per_epoch, seed=cfg.train.seed)
    held_out = RotationViewSet(
        source(None), class_ids, p.eval_views, seed=cfg.train.seed + _EVAL_SEED_OFFSET, fixed=True
    )
    views = [held_out[i] for i in range(len(held_out))]  # every object alike, whatever the training draws
    held_out.source.close()
    objects = RotationObjects.from_models(models, class_ids, p.n_points, symmetric)
    names = [frames.info.obj_names.get(c) or models[c].name for c in class_ids]
    torch.manual_seed(cfg.train.seed)
    model: XYZRotationBranch = build_xyz_branch(cfg.model, XYZ_CHANNELS, cfg.input.depth_divisor, len(class_ids))
    views_before = 0
    if cfg.model.xyz_init:
        # a warm start from an earlier branch (e.g. weights/xyz_lite.pth, or a run lost with its
        # machine): its weights, a new optimiser and schedule; --resume continues a run exactly
        # (its own weights replace these), and the curve counts the views of both
        views_before = views_seen(load_xyz_branch(model, cfg.model.xyz_init))
    epochs = -(-p.max_iters * p.batch_size // p.views_per_epoch)
    optim = OptimConfig(
        optimizer="adamw",
        lr=p.lr,
        weight_decay=p.weight_decay,
        batch_size=p.batch_size,
        epochs=max(epochs, 1),
        max_iters=p.max_iters,
        warmup=p.warmup,
        milestones=tuple(p.milestones),
        gamma=p.gamma,
        grad_clip_norm=10.0,
    )
    run_cfg = dataclasses.replace(cfg, optim=optim)
    extra = {
        "task": TASK,
        "class_ids": list(class_ids),
        "channels": list(XYZ_CHANNELS),
        "dataset": frames.info.name,
        "names": names,
        "views_before": views_before,
    }

    def evaluate(model: nn.Module, ctx: StepContext) -> dict[str, float]:
        out = _evaluate(model, views, objects, names)
        out["views_seen"] = float(views_before + ctx.iteration * p.batch_size)
        return out

    if init_distributed(cfg.train.device).is_main:
        out_dir.mkdir(parents=True, exist_ok=True)
        save_config(run_cfg, out_dir / "config.yaml")
    return train(
        model,
        train_set,
        rotation_collate,
        functools.partial(xyz_loss, objects=objects),
        optim,
        # a checkpoint (iter_*.pth) per epoch, beside its curve point (checkpoint_every is step 2's cadence)
        dataclasses.replace(cfg.train, checkpoint_every=max(p.views_per_epoch // p.batch_size, 1)),
        out_dir,
        to_dict(run_cfg),
        extra_state=extra,
        resume=resume,
        progress=progress,
        evaluate_fn=evaluate,
        eval_every_epochs=1,
        num_workers=p.num_workers,
    )


def views_seen(ckpt: Mapping) -> int:
    """How many views the branch of ``ckpt`` (a ``--step xyz`` checkpoint, as
    :func:`~uni6d.models.build.load_xyz_branch` read it) was trained on, its warm starts' included."""
    batch = ((ckpt.get("config") or {}).get("xyz_pretrain") or {}).get("batch_size", 0)
    return int(ckpt["extra_state"].get("views_before", 0)) + int(ckpt.get("iteration", 0)) * int(batch)


def xyz_curve(run_dir: str | Path) -> list[dict]:
    """The learning curve of a ``--step xyz`` run: its "eval" records of ``log.jsonl``, each with
    ``views_seen`` and the per-object ``re_median/<name>``, ``re_p90/<name>``, ``add01/<name>``."""
    return read_log(Path(run_dir) / "log.jsonl", "eval")


def attach_xyz_branch(pose_checkpoint: str | Path, xyz_checkpoint: str | Path, dst: str | Path) -> Path:
    """A step-2 checkpoint whose rotation is a pre-trained XYZ branch's: ``pose_checkpoint``'s
    network (its RT head keeps the translation) with ``xyz_checkpoint``'s branch, no further
    training; written to ``dst`` (``model.rotation: xyz_branch``, the branch's ``model.xyz_*``
    sizes, ``exported.xyz_branch_from`` naming the branch's run). Fine-tuning the whole network
    from it is ``uni6d train --step pose --set model.xyz_init=XYZ_CHECKPOINT``.

    Raises:
        ValueError: either file is not of its step, the step-2 network is neither an image-level
            Uni6Dv2 one nor a Uni6D one, or the two disagree on the classes or the depth divisor.
    """
    from uni6d.engine.checkpoint import load_checkpoint  # noqa: PLC0415 (kept local: a tool, not the loop)

    pose = load_checkpoint(pose_checkpoint)
    xyz = load_checkpoint(xyz_checkpoint)
    if (pose.get("extra_state") or {}).get("task") != "pose":
        raise ValueError(f"{pose_checkpoint} is not a step-2 checkpoint (uni6d train --step pose)")
    if (xyz.get("extra_state") or {}).get("task") != TASK:
        raise ValueError(f"{xyz_checkpoint} is not a checkpoint of uni6d train --step xyz")
    if list(pose["extra_state"]["class_ids"]) != list(xyz["extra_state"]["class_ids"]):
        raise ValueError(
            f"the two checkpoints have other classes: {pose['extra_state']['class_ids']} (pose) vs "
            f"{xyz['extra_state']['class_ids']} (xyz)"
        )
    model = dict(pose["config"]["model"])
    if pose["config"].get("method") not in ("uni6dv2", "uni6d") or model.get("denoising_level", "image") != "image":
        raise ValueError(f"{pose_checkpoint}: the XYZ branch joins image-level uni6dv2 and uni6d networks only")
    divisors = (pose["config"]["input"]["depth_divisor"], xyz["config"]["input"]["depth_divisor"])
    if divisors[0] != divisors[1]:
        raise ValueError(
            f"the two checkpoints read depth with other divisors: {divisors[0]} (pose) vs {divisors[1]} (xyz)"
        )
    model.update({k: v for k, v in xyz["config"]["model"].items() if k.startswith("xyz_")})
    model.update(rotation="xyz_branch", xyz_init="")
    state = {k: v for k, v in pose["model"].items() if not k.startswith("xyz_branch.")}
    dtype = next(v.dtype for v in state.values() if isinstance(v, torch.Tensor) and v.is_floating_point())
    state.update({f"xyz_branch.{k}": v.to(dtype) if v.is_floating_point() else v for k, v in xyz["model"].items()})
    extra = dict(state.get("_extra_state") or {})
    if extra:
        state["_extra_state"] = {**extra, "rotation_source": "xyz_branch"}
    out = dict(pose)
    out.update(config={**pose["config"], "model": model}, model=state)
    out["exported"] = {
        **(pose.get("exported") or {}),
        "xyz_branch_from": f"{Path(xyz_checkpoint).parent.name}/{Path(xyz_checkpoint).name}",
    }
    dst = Path(dst)
    dst.parent.mkdir(parents=True, exist_ok=True)
    torch.save(out, dst)
    return dst
