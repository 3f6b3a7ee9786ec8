"""Step 1 as a task of the engine: data, model, loss, checkpoint loading, evaluation.

``run_seg_training`` is what ``uni6d train --step seg`` runs; ``evaluate_seg_checkpoint`` is
``uni6d evaluate --step seg``. The checkpoint's ``extra`` holds what inference needs besides the
weights: the object ids of the labels, the input channels and their normalisation, so a
checkpoint alone rebuilds the detector (``load_seg_checkpoint``).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from uni6d.config import SegConfig, from_dict, save_config, to_dict
from uni6d.data.base import PoseDataset
from uni6d.data.compose import MixedDataset
from uni6d.data.detect import detect_format, open_dataset
from uni6d.data.seg_dataset import SegTrainingSet, collate_fn, frame_to_input
from uni6d.engine.checkpoint import load_checkpoint, load_model_weights
from uni6d.engine.distributed import barrier, init_distributed
from uni6d.engine.train import StepContext, TrainResult, train
from uni6d.files import write_json_atomic, write_text_atomic
from uni6d.metrics.segmentation import SegEvaluator
from uni6d.models.build import build_seg_model
from uni6d.models.segmentation.maskrcnn import RGBDMaskRCNN
from uni6d.structures import Detections

__all__ = [
    "SegCheckpoint",
    "prepare_run",
    "seg_training_frames",
    "seg_loss",
    "run_seg_training",
    "load_seg_checkpoint",
    "to_detections",
    "detect_frame",
    "evaluate_seg",
    "evaluate_seg_checkpoint",
]

TASK = "seg"


def _generated_tiny_data(out_dir: Path, seed: int) -> Path:
    """The ``tiny`` presets train on frames they generate themselves (``uni6d synth --preset tiny``)."""
    from uni6d.synth.generate import generate_dataset, synth_preset

    root = out_dir / "data"
    generate_dataset(root, synth_preset("tiny", seed=seed), workers=1, progress=False)
    return root


def prepare_run(cfg, out_dir: Path, data_path: str | None):
    """The process set-up of a training run (both steps), and ``cfg`` with its resolved data path.

    Sets flush-denormal on CPU (denormals slow CPU training 2-10x after a few steps) and the
    thread count, and seeds torch's global RNG with ``cfg.train.seed`` so that the network built
    next starts from the same weights in every run of the config (the engine reseeds for the
    training itself); an empty data path generates the ``tiny`` frames into ``out_dir/data``
    (under torchrun rank 0 generates them while the others wait).
    """
    torch.manual_seed(cfg.train.seed)
    if cfg.train.device != "cuda":
        torch.set_flush_denormal(True)
    if cfg.train.threads > 0:
        torch.set_num_threads(cfg.train.threads)
    path = data_path or cfg.data.path
    if not path:
        info = init_distributed(cfg.train.device)
        if info.is_main:
            _generated_tiny_data(out_dir, cfg.train.seed)
        barrier()
        path = str(out_dir / "data")
    return from_dict(type(cfg), {**to_dict(cfg), "data": {**to_dict(cfg.data), "path": str(path)}})


def seg_training_frames(cfg, data_path: str | Path) -> PoseDataset:
    """The training frames of a config (either step): ``train_split``, mixed with ``real_split``
    by ``real_share``."""
    synthetic = open_dataset(data_path, split=cfg.data.train_split)
    if not cfg.data.real_split:
        return synthetic
    real = open_dataset(data_path, split=cfg.data.real_split)
    return MixedDataset(synthetic, real, real_share=cfg.data.real_share, seed=cfg.train.seed)


def seg_loss(model, batch, ctx: StepContext) -> dict[str, torch.Tensor]:
    """The engine's loss function for step 1: the Mask R-CNN loss terms (their sum is optimised)."""
    images, targets = batch
    targets = [{k: v for k, v in t.items() if k in ("boxes", "labels", "masks")} for t in targets]
    return model(images, targets)


def run_seg_training(
    cfg: SegConfig, out_dir: str | Path, data_path: str | None = None, resume: bool = False, progress: bool = True
) -> TrainResult:
    """Train step 1 (SPEC §2.2, §2.4) into ``out_dir``: checkpoints, logs, resolved config.

    Args:
        cfg: the step-1 config; ``data_path`` (or ``cfg.data.path``) names the dataset, and an
            empty path generates the ``tiny`` synthetic frames into ``out_dir/data``.
        out_dir: run folder (``last.pth``, ``final.pth``, ``log.jsonl``, ``tb/``, ``config.yaml``).
        resume: continue the run in ``out_dir`` exactly.
    """
    out_dir = Path(out_dir)
    cfg = prepare_run(cfg, out_dir, data_path)
    frames = seg_training_frames(cfg, cfg.data.path)
    train_set = SegTrainingSet(frames, cfg, train=True)
    model = build_seg_model(cfg, num_classes=len(train_set.class_ids))
    if init_distributed(cfg.train.device).is_main:
        out_dir.mkdir(parents=True, exist_ok=True)
        save_config(cfg, out_dir / "config.yaml")
    extra = {
        "task": TASK,
        "class_ids": list(train_set.class_ids),
        "channels": list(model.channels),
        "image_mean": model.transform.image_mean.tolist(),
        "image_std": model.transform.image_std.tolist(),
        "dataset": frames.info.name,
    }
    return train(
        model,
        train_set,
        collate_fn,
        seg_loss,
        cfg.optim,
        cfg.train,
        out_dir,
        to_dict(cfg),
        extra_state=extra,
        resume=resume,
        progress=progress,
        num_workers=cfg.data.num_workers,
    )


@dataclass(frozen=True)
class SegCheckpoint:
    """A loaded step-1 detector: the model (eval mode), its config and the obj_id of each label."""

    model: RGBDMaskRCNN
    cfg: SegConfig
    class_ids: tuple[int, ...]


def load_seg_checkpoint(path: str | Path, device: str | torch.device = "cpu") -> SegCheckpoint:
    """Rebuild the detector of a step-1 checkpoint (``weights_only`` loading) in eval mode
    (a relative ``data.path`` is looked up beside the checkpoint first, as for step 2)."""
    from uni6d.engine.checkpoint import resolve_recorded_path

    ckpt = load_checkpoint(path, map_location="cpu")
    extra = ckpt.get("extra_state") or {}
    if extra.get("task") != TASK:
        raise ValueError(f"{path} is not a step-1 (seg) checkpoint (task {extra.get('task')!r})")
    if not isinstance(ckpt.get("config"), dict) or not isinstance(extra.get("class_ids"), list):
        raise ValueError(f"{path} is not a complete uni6d step-1 checkpoint (no config or class ids)")
    cfg = from_dict(SegConfig, ckpt["config"])
    cfg = from_dict(
        SegConfig,
        {
            **to_dict(cfg),
            "model": {**to_dict(cfg.model), "pretrained": ""},
            "data": {**to_dict(cfg.data), "path": resolve_recorded_path(path, cfg.data.path)},
        },
    )
    class_ids = tuple(int(c) for c in extra["class_ids"])
    model = build_seg_model(cfg, num_classes=len(class_ids))
    load_model_weights(model, ckpt["model"])
    return SegCheckpoint(model=model.to(device).eval(), cfg=cfg, class_ids=class_ids)


def to_detections(
    output: dict[str, torch.Tensor], class_ids: tuple[int, ...], mask_threshold: float = 0.5
) -> Detections:
    """One image's ``RGBDMaskRCNN.detect`` output as :class:`~uni6d.structures.Detections`
    (labels 1..K mapped to obj_ids, mask probabilities thresholded)."""
    labels = output["labels"].cpu().numpy()
    lookup = np.asarray(class_ids, dtype=np.int64)
    return Detections(
        obj_ids=lookup[labels - 1],
        scores=output["scores"].float().cpu().numpy(),  # float(): bf16 under autocast
        boxes=output["boxes"].float().cpu().numpy(),
        masks=(output["masks"].float().cpu().numpy() > mask_threshold).reshape(
            len(labels), *output["masks"].shape[-2:]
        ),
    )


def detect_frame(
    seg: SegCheckpoint, frame, device: str | torch.device = "cpu", filled_depth_m: np.ndarray | None = None
) -> Detections:
    """Step 1 on one :class:`~uni6d.structures.RGBDFrame` at its native resolution
    (``filled_depth_m``: its depth already hole-completed with the step-1 config's method)."""
    image = frame_to_input(frame, seg.cfg, filled_depth_m).to(device)
    with torch.inference_mode():
        out = seg.model.detect([image])[0]
    return to_detections(out, seg.class_ids)


def evaluate_seg(
    seg: SegCheckpoint,
    dataset: PoseDataset,
    max_frames: int = 0,
    progress: bool = True,
    device: str | torch.device = "cpu",
) -> SegEvaluator:
    """COCO box/mask AP and matched-instance mIoU of the detector on a split."""
    evaluator = SegEvaluator(obj_ids=seg.class_ids, names=dict(dataset.info.obj_names))
    ids = dataset.frame_ids()
    if max_frames and len(ids) > max_frames:
        ids = [ids[i] for i in np.linspace(0, len(ids) - 1, max_frames).round().astype(int)]
    for frame_id in tqdm(ids, desc="evaluate seg", disable=not progress):
        frame = dataset.load_frame(frame_id)
        frame.instances = [i for i in frame.instances if i.obj_id in seg.class_ids]
        evaluator.add(frame, detect_frame(seg, frame, device))
    return evaluator


def evaluate_seg_checkpoint(
    checkpoint: str | Path,
    out_dir: str | Path,
    data_path: str | None = None,
    split: str | None = None,
    max_frames: int = 0,
    progress: bool = True,
) -> dict:
    """``uni6d evaluate --step seg``: writes ``seg_results.md`` and ``seg_results.json`` to ``out_dir``."""
    torch.set_flush_denormal(True)
    seg = load_seg_checkpoint(checkpoint)
    path = data_path or seg.cfg.data.path
    # the training data's val split; another dataset's own default split (keyframe for YCB-V)
    split = split or (seg.cfg.data.val_split if Path(path) == Path(seg.cfg.data.path) else None)
    # the evaluated instances: those visible enough to be training targets (BOP stores visib_fract)
    fmt = detect_format(path)[0]
    kwargs = {"min_visib_fract": seg.cfg.data.min_visib_fract} if fmt == "bop" else {}
    dataset = open_dataset(path, split=split, **kwargs)
    evaluator = evaluate_seg(seg, dataset, max_frames=max_frames, progress=progress)
    summary = evaluator.summary()
    out_dir = Path(out_dir)
    header = (
        f"# Step-1 segmentation: {Path(checkpoint).name} on {path} [{split}]\n\n"
        f"{summary['n_images']} images, {summary['n_gt']} GT instances, {summary['n_det']} detections. "
        f"AP in percent (COCO 0.50:0.95), mIoU of matched instances in percent.\n\n"
    )
    write_text_atomic(out_dir / "seg_results.md", header + evaluator.to_markdown())
    record = {
        "checkpoint": str(checkpoint),
        "data": str(path),
        "split": split,
        "max_frames": max_frames,
        "summary": summary,
        "per_object": evaluator.per_object_rows(),
        "config": to_dict(seg.cfg),
    }
    write_json_atomic(out_dir / "seg_results.json", json.loads(json.dumps(record, default=float)))
    return record
