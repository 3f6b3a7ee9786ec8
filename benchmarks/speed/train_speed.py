"""Training-step time on this CPU, fp32 against bf16 autocast (``train.cpu_bf16``), per network.

For the step-1 ``lite`` Mask R-CNN, the step-2 ``lite`` Uni6Dv2 network and the ``lite`` Uni6D
network: the forward pass with its losses, the backward pass and an AdamW step on batches of
4 training samples of a synthetic dataset, exactly as the training engine feeds them. The
batches are built beforehand, so the times exclude data loading, which the table gives on its
own (median ms to build one batch).

Medians of ``--steps`` steps after 2 warm-up steps, alternating fp32 and bf16 rounds twice so
that a slow phase of the machine does not favour one precision.

    python benchmarks/speed/train_speed.py --data outputs/datasets/lite --write docs/benchmarks.md
"""

from __future__ import annotations

import argparse
import functools
import os
import platform
import statistics
import time

import torch

from uni6d.apps.benchmark import cpu_name, table_section
from uni6d.config import PoseConfig, SegConfig, load_config
from uni6d.data.pose_dataset import PoseTrainingSet, pose_collate
from uni6d.data.seg_dataset import SegTrainingSet, collate_fn
from uni6d.engine.pose_task import PoseObjects, pose_loss
from uni6d.engine.run import seg_training_frames
from uni6d.engine.seg_task import seg_loss
from uni6d.engine.train import StepContext, resolve_cpu_bf16
from uni6d.models.build import build_pose_network, build_seg_model

BATCH = 4


def _network(name: str, data: str):
    """(model, dataset, collate, loss_fn) of one lite network."""
    if name == "step 1 (seg_lite)":
        cfg = load_config(SegConfig, "seg", "lite", [f"data.path={data}"])
        ds = SegTrainingSet(seg_training_frames(cfg, data), cfg, train=True)
        return build_seg_model(cfg, num_classes=len(ds.class_ids)), ds, collate_fn, seg_loss
    method = "uni6d" if "Uni6D " in name else "uni6dv2"
    cfg = load_config(PoseConfig, "pose", "lite", [f"data.path={data}", f"method={method}"])
    frames = seg_training_frames(cfg, data)
    ds = PoseTrainingSet(frames, cfg, train=True)
    objects = PoseObjects.from_models(ds.models, ds.class_ids, cfg.loss.n_points, frames.info.symmetric())
    loss = functools.partial(pose_loss, cfg=cfg, objects=objects)
    return build_pose_network(cfg, len(ds.class_ids)), ds, pose_collate, loss


def _total(out) -> torch.Tensor:
    return out["loss"] if "loss" in out else sum(out.values())


def time_steps(name: str, data: str, steps: int) -> dict:
    model, ds, collate, loss_fn = _network(name, data)
    model.train()
    opt = torch.optim.AdamW(model.parameters(), lr=1e-4)
    n = steps + 2
    batches, load_ms = [], []
    for i in range(n):
        t = time.perf_counter()
        batches.append(collate([ds[(i * BATCH + j) * 7 % len(ds)] for j in range(BATCH)]))
        load_ms.append((time.perf_counter() - t) * 1e3)
    times: dict[str, list[float]] = {"fp32": [], "bf16": []}
    for mode in ("fp32", "bf16", "fp32", "bf16"):
        for k, batch in enumerate(batches):
            ctx = StepContext(epoch=0, iteration=k, iters_per_epoch=100, total_iters=1000, device=torch.device("cpu"))
            t = time.perf_counter()
            with torch.autocast("cpu", dtype=torch.bfloat16, enabled=mode == "bf16"):
                total = _total(loss_fn(model, batch, ctx))
            opt.zero_grad(set_to_none=True)
            total.float().backward()
            opt.step()
            if k >= 2:
                times[mode].append((time.perf_counter() - t) * 1e3)
    return {
        "fp32": statistics.median(times["fp32"]),
        "bf16": statistics.median(times["bf16"]),
        "load": statistics.median(load_ms[2:]),
    }


def main(argv=None) -> str:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--data", required=True, help="a uni6d synth dataset (train_pbr + train_real)")
    parser.add_argument("--steps", type=int, default=8, help="timed steps per precision and round (default 8)")
    parser.add_argument("--write", help="append the results to this Markdown file")
    args = parser.parse_args(argv)
    torch.set_flush_denormal(True)
    rows = []
    for name in ("step 1 (seg_lite)", "Uni6Dv2 step 2 (pose_lite)", "Uni6D network (pose_lite --method uni6d)"):
        r = time_steps(name, args.data, args.steps)
        rows.append(f"| {name} | {r['fp32']:.0f} | {r['bf16']:.0f} | {r['fp32'] / r['bf16']:.2f}x | {r['load']:.0f} |")
        print(rows[-1], flush=True)
    bullets = [
        f"- Machine: {cpu_name()}, {os.cpu_count()} cores (native bf16: {'yes' if resolve_cpu_bf16('auto') else 'no'}), "
        f"torch {torch.__version__} with {torch.get_num_threads()} threads; Python {platform.python_version()}.",
        f"- One step = forward with the losses, backward, AdamW step, on a batch of {BATCH} training samples "
        f"(320x240 frames; step 2: the instance crops of 4 frames); median of {2 * args.steps} steps per "
        "precision after 2 warm-up steps. Data loading (building one batch, one process) is timed apart.",
    ]
    columns = ["network", "fp32 ms / step", "bf16 ms / step", "speed-up", "batch loading ms"]
    return table_section(
        "Training-step time, fp32 and bf16 autocast, on CPU",
        "speed/train_speed.py",
        argv,
        bullets,
        columns,
        "lrrrr",
        rows,
        args.write,
    )


if __name__ == "__main__":
    main()
