"""Can step 2 memorise one fixed batch? The wiring check behind the RT-head diagnosis.

Trains a fresh step-2 network (the ``lite`` preset plus ``--set`` overrides) on the same batch of
the first ``--frames`` training frames for ``--iters`` optimiser steps at the preset's full
learning rate (no warm-up or schedule), no augmentation, and logs every 10 steps the L_rt
(metres) and L_abc terms and the live units of the RT head's two FC layers (units non-zero for
at least one crop of the batch). If the losses fall towards 0, the inputs,
targets, losses and gradients are wired right and a network that stays at the mean pose on the
full training set lacks data or steps, not a connection (docs/benchmarks.md, 2026-12-17).

    python benchmarks/diagnostics/overfit_pose.py --data outputs/repro/data --frames 2 --iters 200 \\
        --set instance.apply_mask=false --set model.denoiser=false --set model.aux_targets=[]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import torch
from rotation_probes import rt_head_layers

from uni6d.config import PoseConfig, load_config
from uni6d.data.pose_dataset import PoseTrainingSet, pose_collate
from uni6d.engine.pose_task import PoseObjects, pose_loss
from uni6d.engine.run import prepare_run, seg_training_frames
from uni6d.engine.schedule import build_optimizer
from uni6d.engine.train import StepContext
from uni6d.models.build import build_pose_network


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--data", required=True, help="the dataset folder (e.g. the lite frames)")
    parser.add_argument("--frames", type=int, default=2, help="training frames in the fixed batch (2)")
    parser.add_argument("--iters", type=int, default=200, help="optimiser steps (200)")
    parser.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a lite-preset value (repeatable)",
    )
    parser.add_argument("--json", help="also write the log here (one object per logged step)")
    args = parser.parse_args(argv)
    if not (Path(args.data) / "train_pbr").is_dir():
        raise SystemExit(f"--data {args.data}: no train_pbr split there")
    if args.frames < 1 or args.iters < 1:
        raise SystemExit(f"--frames and --iters must be >= 1, got {args.frames} and {args.iters}")
    base = ["aug.depth_holes_p=0", "aug.photometric_p=0"]
    cfg = prepare_run(load_config(PoseConfig, "pose", "lite", [*base, *args.overrides]), Path("."), args.data)
    frames = seg_training_frames(cfg, cfg.data.path)
    train_set = PoseTrainingSet(frames, cfg, train=True)
    batch = pose_collate([train_set[i] for i in range(args.frames)])
    objects = PoseObjects.from_models(train_set.models, train_set.class_ids, cfg.loss.n_points)
    model = build_pose_network(cfg, len(train_set.class_ids)).train()
    optimizer = build_optimizer(model, cfg.optim)
    outputs: dict[str, torch.Tensor] = {}
    for name, layer in rt_head_layers(model.rt_head).items():
        layer.register_forward_hook(lambda m, i, o, name=name: outputs.__setitem__(name, o.detach()))
    print(f"{len(batch)} instances of {args.frames} frames, labels {batch.labels.tolist()}")
    log = []
    for it in range(args.iters):
        ctx = StepContext(
            epoch=0, iteration=it, iters_per_epoch=args.iters, total_iters=args.iters, device=torch.device("cpu")
        )
        start = time.perf_counter()
        losses = pose_loss(model, batch, ctx, cfg=cfg, objects=objects)
        optimizer.zero_grad()
        losses["loss"].backward()
        if cfg.optim.grad_clip_norm > 0:
            torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.optim.grad_clip_norm)
        optimizer.step()
        if it % 10 == 0 or it == args.iters - 1:
            row = {
                "iteration": it,
                "rt_m": round(float(losses["rt"]), 4),
                "abc": round(float(losses["abc"]), 3) if "abc" in losses else None,
                **{f"live_{k}": int((outputs[k] > 0).any(0).sum()) for k in ("fc1", "fc2")},
                "seconds": round(time.perf_counter() - start, 2),
            }
            log.append(row)
            print(json.dumps(row), flush=True)
    if args.json:
        tmp = Path(args.json).with_suffix(".tmp")
        tmp.write_text("\n".join(json.dumps(r) for r in log) + "\n")
        tmp.replace(args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
