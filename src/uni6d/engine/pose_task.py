"""Step 2 (and the Uni6D baseline) as a task of the engine: data, model, loss, checkpoints,
inference on a frame and evaluation.

``run_pose_training`` is what ``uni6d train --step pose`` runs; :func:`estimate_frame` is the
inference of one frame that :class:`uni6d.PoseEstimator` and ``uni6d evaluate --step pose``
(:mod:`uni6d.evaluation`) build on. A checkpoint's ``extra`` holds what inference needs besides the
weights (method, object ids of the labels, input channels, crop settings), so a checkpoint alone
rebuilds the network (:func:`load_pose_checkpoint`).

Loss (Uni6Dv2 Eq. 5, :mod:`uni6d.losses`): ``λ0 L_rt + λ1 L_abc + λ2 L_depth`` with λ0 from the
schedule of ``cfg.loss`` (0-based epochs; iterations in an iteration-based run). The Uni6D
baseline optimises the Mask R-CNN losses plus ``λ0 L_rt + λ1 L_abc`` (no auxiliary head).

Step 1 is not run while step 2 trains: step 2 learns from the GT boxes and masks with the mask
noise of SPEC §2.4 (which stands in for step 1's errors), so a frozen step 1 is only needed at
test time (``uni6d evaluate --step pose --seg-checkpoint``), and one step-1 model serves every
step-2 variant.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn
from torchvision.ops import box_iou

from uni6d.config import PoseConfig, from_dict, save_config, to_dict
from uni6d.data.instance_inputs import InstanceCropConfig, build_instance_batch
from uni6d.data.pose_dataset import PoseBatch, PoseTrainingSet, instance_crop_config, pose_collate
from uni6d.engine.checkpoint import load_checkpoint, load_model_weights, object_records
from uni6d.engine.distributed import init_distributed
from uni6d.engine.seg_task import prepare_run, seg_training_frames
from uni6d.engine.train import StepContext, TrainResult, train
from uni6d.geometry import InputStack, build_input_stack, fill_depth_holes
from uni6d.losses import abc_loss, depth_loss, lambda0_schedule, normals_valid, pad_symmetries, rt_loss, total_loss
from uni6d.models.build import build_pose_model, build_uni6d_model
from uni6d.models.pose.network import roi_masks
from uni6d.models3d import ObjectModel, farthest_point_sampling, symmetry_transformations
from uni6d.structures import Detections, RGBDFrame

__all__ = [
    "ORACLE_MODES",
    "PoseObjects",
    "PoseCheckpoint",
    "pose_loss",
    "run_pose_training",
    "load_pose_checkpoint",
    "gt_detections",
    "FramePoses",
    "build_pose_network",
    "estimate_frame",
    "match_estimates",
    "oracle_depth",
]

TASK = "pose"
ORACLE_MODES = ("none", "masks", "depth")
"""Test-time inputs: ``none`` = step-1 detections; ``masks`` = GT boxes and masks ("based on
GT", paper Table 5); ``depth`` = GT boxes and masks and the noiseless re-projected depth D* on
the objects."""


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


def _pose_terms(out, batch: PoseBatch, objects: PoseObjects, cfg: PoseConfig) -> dict[str, torch.Tensor]:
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
    """The engine's loss function of step 2 (bind ``cfg`` and ``objects`` with functools.partial)."""
    lambdas = {"rt": _lambda0(cfg, ctx), "abc": cfg.loss.lambda_abc, "depth": cfg.loss.lambda_depth}
    objects = objects.to(ctx.device)
    if cfg.method == "uni6d":
        return _uni6d_loss(model, batch, cfg, objects, lambdas)
    names = ["rt"] + (["abc"] if cfg.model.abc else []) + (["depth"] if cfg.model.aux_targets else [])
    if len(batch) == 0:
        zero = _zero_loss(model)
        return {"loss": zero, **{n: zero.detach() for n in names}}
    if batch.images:  # feature level: full images, all boxes of a frame pooled from it
        images = _pad_images(batch.images)
        masks = roi_masks(batch.masks_full, batch.boxes, cfg.model.roi_size) if cfg.instance.apply_mask else None
        out = model(images, batch.boxes, batch.labels, roi_masks=masks)
    else:
        out = model(batch.batch.inputs, batch.boxes, batch.labels)
    return total_loss(_pose_terms(out, batch, objects, cfg), lambdas)[1]


def _uni6d_loss(model, batch: PoseBatch, cfg: PoseConfig, objects: PoseObjects, lambdas) -> dict[str, torch.Tensor]:
    per_frame = torch.bincount(batch.frame_index, minlength=len(batch.images)).tolist()
    labels = torch.split(batch.labels, per_frame)
    targets = [{"boxes": b, "labels": lab, "masks": m} for b, lab, m in zip(batch.boxes, labels, batch.masks_full)]
    det_losses, out = model(batch.images, targets)
    det_total = sum(det_losses.values())
    if len(batch) == 0:
        terms = {"rt": _zero_loss(model)} | ({"abc": _zero_loss(model)} if cfg.model.abc else {})
    else:
        terms = _pose_terms(out, batch, objects, cfg)
    pose_total, logged = total_loss(terms, lambdas)
    return {**logged, **{k: v.detach() for k, v in det_losses.items()}, "loss": det_total + pose_total}


def _pad_images(images: Sequence[torch.Tensor]) -> torch.Tensor:
    """(C, H_i, W_i) images -> (N, C, H, W), zero padded right / bottom (coordinates unchanged)."""
    h = max(x.shape[-2] for x in images)
    w = max(x.shape[-1] for x in images)
    return torch.stack([nn.functional.pad(x, (0, w - x.shape[-1], 0, h - x.shape[-2])) for x in images])


# --------------------------------------------------------------------------------------------
# training
# --------------------------------------------------------------------------------------------
def build_pose_network(cfg: PoseConfig, num_classes: int) -> nn.Module:
    """The network of a step-2 config: a :class:`PoseNet` (uni6dv2) or a :class:`Uni6DNet`."""
    if cfg.method == "uni6d":
        return build_uni6d_model(cfg.detector, cfg.model, cfg.input, num_classes)
    return build_pose_model(cfg.model, cfg.input, num_classes)


def run_pose_training(
    cfg: PoseConfig, out_dir: str | Path, data_path: str | None = None, resume: bool = False, progress: bool = True
) -> TrainResult:
    """Train step 2 (or the Uni6D baseline, ``cfg.method``) into ``out_dir``.

    Args:
        cfg: the step-2 config; ``data_path`` (or ``cfg.data.path``) names the dataset, and an
            empty path generates the ``tiny`` synthetic frames into ``out_dir/data``.
        out_dir: run folder (``last.pth``, ``final.pth``, ``log.jsonl``, ``tb/``, ``config.yaml``).
        resume: continue the run in ``out_dir`` exactly.
    """
    import functools

    out_dir = Path(out_dir)
    cfg = prepare_run(cfg, out_dir, data_path)
    frames = seg_training_frames(cfg, cfg.data.path)
    train_set = PoseTrainingSet(frames, cfg, train=True)
    symmetric = frames.info.symmetric() if frames.info.symmetric_ids else ()
    objects = PoseObjects.from_models(train_set.models, train_set.class_ids, cfg.loss.n_points, symmetric)
    model = build_pose_network(cfg, len(train_set.class_ids))
    if init_distributed(cfg.train.device).is_main:
        out_dir.mkdir(parents=True, exist_ok=True)
        save_config(cfg, out_dir / "config.yaml")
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
    return train(
        model,
        train_set,
        pose_collate,
        loss_fn,
        cfg.optim,
        cfg.train,
        out_dir,
        to_dict(cfg),
        extra_state=extra,
        resume=resume,
        progress=progress,
        num_workers=cfg.data.num_workers,
        find_unused_parameters=True,
    )


# --------------------------------------------------------------------------------------------
# inference
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class PoseCheckpoint:
    """A loaded step-2 network (eval mode), its config, the obj_id of each label and the object
    summaries the file carries (``{obj_id: ObjectModel}`` point clouds for the overlays; empty
    when it carries none: :func:`uni6d.engine.checkpoint.read_checkpoint_objects`)."""

    model: nn.Module
    cfg: PoseConfig
    class_ids: tuple[int, ...]
    crop_cfg: InstanceCropConfig
    objects: dict = dataclasses.field(default_factory=dict)

    @property
    def method(self) -> str:
        return self.cfg.method


def recorded_seg_checkpoint(pose: PoseCheckpoint, checkpoint: str | Path, hint: str = "") -> str:
    """The step-1 checkpoint that the Uni6Dv2 checkpoint ``checkpoint`` records (already resolved
    beside it by :func:`load_pose_checkpoint`); a ValueError naming the file when it records none
    or the recorded file is gone. ``hint`` is added to the first message (e.g. another way out)."""
    path = pose.cfg.seg_checkpoint
    if not path:
        raise ValueError(
            f"{checkpoint} is a Uni6Dv2 step-2 checkpoint that records no step-1 checkpoint: give its "
            f"--seg-checkpoint{hint}"
        )
    if not Path(path).is_file():
        raise ValueError(f"{checkpoint}: its config's seg_checkpoint {path!r} does not exist; pass --seg-checkpoint")
    return path


def load_pose_checkpoint(path: str | Path, device: str | torch.device = "cpu") -> PoseCheckpoint:
    """Rebuild the network of a step-2 checkpoint (``weights_only`` loading) in eval mode.

    The config's ``seg_checkpoint`` and ``data.path``, when relative, are looked up beside the
    checkpoint first (:func:`uni6d.engine.checkpoint.resolve_recorded_path`)."""
    from uni6d.engine.checkpoint import read_checkpoint_objects, resolve_recorded_path

    ckpt = load_checkpoint(path, map_location="cpu")
    extra = ckpt.get("extra_state") or {}
    if extra.get("task") != TASK:
        raise ValueError(
            f"{path} is not a step-2 (pose) checkpoint (task {extra.get('task')!r}); "
            "a step-1 checkpoint goes to --seg-checkpoint"
        )
    if not isinstance(ckpt.get("config"), dict) or not isinstance(extra.get("class_ids"), list):
        raise ValueError(f"{path} is not a complete uni6d step-2 checkpoint (no config or class ids)")
    cfg = from_dict(PoseConfig, ckpt["config"])
    resolved = {
        "seg_checkpoint": resolve_recorded_path(path, cfg.seg_checkpoint),
        "data": {**to_dict(cfg.data), "path": resolve_recorded_path(path, cfg.data.path)},
        "model": {**to_dict(cfg.model), "pretrained": ""},
        "detector": {**to_dict(cfg.detector), "pretrained": ""},
    }
    cfg = from_dict(PoseConfig, {**to_dict(cfg), **resolved})
    class_ids = tuple(int(c) for c in extra["class_ids"])
    model = build_pose_network(cfg, len(class_ids))
    load_model_weights(model, ckpt["model"])
    return PoseCheckpoint(
        model=model.to(device).eval(),
        cfg=cfg,
        class_ids=class_ids,
        crop_cfg=instance_crop_config(cfg, str(extra.get("dataset", ""))),
        objects=read_checkpoint_objects(ckpt),
    )


def gt_detections(frame: RGBDFrame) -> Detections:
    """The frame's GT instances as detections (score 1): the "based on GT" oracle."""
    insts = [i for i in frame.instances if i.mask_visib is not None and i.mask_visib.any()]
    hw = (frame.height, frame.width)
    return Detections(
        obj_ids=np.array([i.obj_id for i in insts], np.int64),
        scores=np.ones(len(insts)),
        boxes=np.array([i.box for i in insts], np.float64).reshape(-1, 4),
        masks=np.array([i.mask_visib for i in insts], bool).reshape(-1, *hw),
    )


@dataclass
class FramePoses:
    """Step-2 output for one frame: one row per kept detection.

    ``det_index`` is the row of the given detections each pose comes from; ``masks`` (N, H, W)
    bool are set when the network detected the objects itself (Uni6D), else None.
    """

    obj_ids: np.ndarray
    scores: np.ndarray
    R: np.ndarray
    t: np.ndarray
    boxes: np.ndarray
    det_index: np.ndarray
    masks: np.ndarray | None = None

    def select(self, keep: np.ndarray) -> "FramePoses":
        """The rows where ``keep`` (bool (N,)) is True."""
        return FramePoses(
            *(None if getattr(self, f.name) is None else getattr(self, f.name)[keep] for f in dataclasses.fields(self))
        )


def _empty_poses() -> FramePoses:
    return FramePoses(
        np.zeros(0, np.int64),
        np.zeros(0),
        np.zeros((0, 3, 3)),
        np.zeros((0, 3)),
        np.zeros((0, 4)),
        np.zeros(0, np.int64),
    )


class _Stopwatch:
    """Wall time per stage in ms into ``timings`` (CUDA synchronised around each stage)."""

    def __init__(self, timings: dict[str, float] | None, device: str | torch.device) -> None:
        self.timings = timings
        self.cuda = torch.device(device).type == "cuda"
        self.t = time.perf_counter()

    def lap(self, stage: str) -> None:
        if self.timings is None:
            return
        if self.cuda:
            torch.cuda.synchronize()
        now = time.perf_counter()
        self.timings[stage] = self.timings.get(stage, 0.0) + (now - self.t) * 1e3
        self.t = now


@torch.inference_mode()
def estimate_frame(
    pose: PoseCheckpoint,
    frame: RGBDFrame,
    detections: Detections | None = None,
    device: str | torch.device = "cpu",
    timings: dict[str, float] | None = None,
    filled_depth_m: np.ndarray | None = None,
) -> FramePoses:
    """Poses of one frame: step 2 on ``detections`` (Uni6Dv2), or the Uni6D network's own.

    Args:
        pose: the loaded step-2 checkpoint.
        frame: the frame (raw depth; it is hole-completed with the config's method).
        detections: step-1 detections or :func:`gt_detections` (Uni6Dv2 needs them; for Uni6D
            None runs its own detector, given ones are pooled as oracle boxes).
        timings: when given, ms per stage are added to it: ``preprocess`` (hole completion and
            input stack), ``crop_mask`` (instance inputs), ``step2`` (the network; Uni6D with its
            own detector: ``network``, detection and pose in one).
        filled_depth_m: ``frame.depth_m`` already hole-completed with the config's method
            (shared with step 1); None = complete it here.
    """
    cfg = pose.cfg
    watch = _Stopwatch(timings, device)
    filled = fill_depth_holes(frame.depth_m, method=cfg.input.fill) if filled_depth_m is None else filled_depth_m
    frame = dataclasses.replace(frame, depth_m=filled)
    stack = build_input_stack(frame.rgb, filled, frame.K, cfg.input.spec())
    watch.lap("preprocess")
    label_of = {obj_id: k + 1 for k, obj_id in enumerate(pose.class_ids)}
    if cfg.method == "uni6d" and detections is None:
        image = torch.from_numpy(stack.data).to(device)
        out = pose.model.detect([image])[0]
        watch.lap("network")
        n = len(out["labels"])
        if n == 0:
            return _empty_poses()
        masks = (out["masks"].float() > 0.5).cpu().numpy()
        dets = Detections(
            obj_ids=np.asarray(pose.class_ids)[out["labels"].cpu().numpy() - 1],
            scores=out["scores"].float().cpu().numpy(),
            boxes=out["boxes"].float().cpu().numpy(),
            masks=masks,
        )
        R = out["R"].float().cpu().numpy()
        t_out = out["t_out"].float()
        if pose.model.translation_mode == "centroid_residual":
            batch = build_instance_batch(
                InputStack(stack.data[:1], stack.channels[:1]), frame, pose.crop_cfg, detections=dets
            )
            t_out = t_out + batch.centroids.to(t_out)  # every detection has a box: none is skipped
        return FramePoses(dets.obj_ids, dets.scores, R, t_out.cpu().numpy(), dets.boxes, np.arange(n), masks=masks)
    if detections is None:
        raise ValueError("Uni6Dv2 needs detections: pass step-1 detections (detect_frame) or gt_detections(frame)")
    keep = np.array([int(o) in label_of for o in detections.obj_ids], bool)
    dets = detections.select(keep)
    kept_index = np.flatnonzero(keep)
    full_image = not pose.crop_cfg.crop
    source = InputStack(stack.data[:1], stack.channels[:1]) if full_image else stack
    batch = build_instance_batch(source, frame, pose.crop_cfg, detections=dets)
    if len(batch) == 0:
        return _empty_poses()
    labels = torch.tensor([label_of[int(o)] for o in batch.obj_ids], dtype=torch.int64, device=device)
    batch = batch.to(device)
    watch.lap("crop_mask")
    if cfg.method == "uni6d":
        out = pose.model.pose_of_boxes(
            [torch.from_numpy(stack.data).to(device)], [batch.boxes_crop], labels, with_aux=False
        )
    elif full_image:
        masks = (
            roi_masks([batch.masks_crop], [batch.boxes_crop], cfg.model.roi_size) if cfg.instance.apply_mask else None
        )
        out = pose.model(
            torch.from_numpy(stack.data)[None].to(device), [batch.boxes_crop], labels, roi_masks=masks, with_aux=False
        )
    else:
        out = pose.model(batch.inputs, [batch.boxes_crop[i : i + 1] for i in range(len(batch))], labels, with_aux=False)
    t = out.translation(batch.centroids)
    watch.lap("step2")
    idx = batch.indices.cpu().numpy()
    return FramePoses(
        obj_ids=batch.obj_ids.cpu().numpy(),
        scores=batch.scores.float().cpu().numpy(),
        R=out.R.float().cpu().numpy(),
        t=t.float().cpu().numpy(),
        boxes=batch.boxes_image.cpu().numpy(),
        det_index=kept_index[idx],
    )


def match_estimates(frame: RGBDFrame, obj_ids: np.ndarray, scores: np.ndarray, boxes: np.ndarray) -> list[int | None]:
    """For each GT instance of ``frame``, the index of the estimate scored against it, or None (missed).

    Per object, estimates in decreasing score take the unmatched GT instance of that object
    whose box overlaps theirs most (YCB-V / LineMOD scenes hold one instance per object, where
    this is simply the best-scored estimate of the object).

    Args:
        frame: the frame with its GT instances.
        obj_ids, scores, boxes: (N,), (N,), (N, 4) of the N estimates (e.g. a :class:`FramePoses`'
            fields, or those of a list of ``PoseEstimate``).
    """
    obj_ids, scores = np.asarray(obj_ids), np.asarray(scores)
    boxes = np.asarray(boxes, np.float64).reshape(-1, 4)
    match: list[int | None] = [None] * len(frame.instances)
    for obj_id in sorted({i.obj_id for i in frame.instances}):
        gts = [k for k, i in enumerate(frame.instances) if i.obj_id == obj_id]
        rows = [r for r in np.argsort(-scores, kind="stable") if obj_ids[r] == obj_id]
        if not rows:
            continue
        gt_boxes = np.array([frame.instances[k].box for k in gts], np.float64)
        iou = box_iou(torch.from_numpy(boxes[rows]), torch.from_numpy(gt_boxes)).numpy()
        free = set(range(len(gts)))
        for j, row in enumerate(rows):
            if not free:
                break
            best = max(free, key=lambda g: iou[j, g])
            match[gts[best]] = int(row)
            free.discard(best)
    return match


def oracle_depth(frame: RGBDFrame, targets) -> RGBDFrame:
    """The frame with the noiseless re-projected depth D* on every instance's visible pixels."""
    depth = np.array(frame.depth_m, np.float32, copy=True)
    for t in targets:
        depth[t.mask_visib] = t.depth_m[t.mask_visib]
    return dataclasses.replace(frame, depth_m=depth)
