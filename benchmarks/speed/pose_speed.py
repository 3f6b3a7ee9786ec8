"""Step-2 (pose network) inference latency on this machine, beside the Uni6D baseline's one network.

Uni6Dv2 step 2: the pose network on B instance crops of the default test size (short side 224,
square crops, all 27 input channels), per backbone with the paper's heads (FPN 256, RT head
256/1024), B = 1 (per instance) and B = 6 (one frame's instances batched), fp32 and bf16 autocast +
channels_last; and the ``lite`` CPU preset's network at its own crop size. Only the pose path runs
(backbone, RoIAlign, denoiser, RT head): the auxiliary and abc heads are training-only.

Uni6D baseline: the one network on a full 480x640 frame (27 channels): Mask R-CNN detection plus
the RT head on the detected boxes, per frame. With random weights the detector keeps
``box_detections_per_img`` low-score boxes; the count is capped at 6 here so that its pose heads
see as many RoIs as the Uni6Dv2 rows.

Medians of ``--runs`` calls after 3 warm-up calls; random weights (latency does not depend on them
apart from the detection count).

    python benchmarks/speed/pose_speed.py --write docs/benchmarks.md
"""

from __future__ import annotations

import argparse
import datetime as dt
import os
import platform
import statistics
import sys

import numpy as np
import torch

from uni6d.apps.benchmark import append_section, cpu_name, time_calls
from uni6d.config import PoseConfig, apply_overrides, load_config, to_dict
from uni6d.models.build import build_pose_network

BACKBONES = ("resnet18", "resnet34", "resnet50", "mobilenet_v3_large")
N_CLASSES = 7


def _crops(n: int, channels: int, side: int) -> torch.Tensor:
    g = torch.Generator().manual_seed(0)
    return torch.rand((n, channels, side, side), generator=g)


def time_pose_net(model, n: int, side: int, runs: int, bf16: bool) -> float:
    """Median ms of the pose path on ``n`` square crops of ``side`` px (one box per crop)."""
    model.eval()
    if bf16:
        model = model.to(memory_format=torch.channels_last)
    images = _crops(n, model.in_channels, side)
    if bf16:
        images = images.contiguous(memory_format=torch.channels_last)
    margin = 0.5 * side / 1.3 * 0.3  # the 0.3 box expansion of the crop
    boxes = [torch.tensor([[margin, margin, side - margin, side - margin]]) for _ in range(n)]
    labels = torch.arange(n, dtype=torch.int64) % N_CLASSES + 1

    def call(_):
        with torch.inference_mode(), torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            model(images, boxes, labels, with_aux=False)

    return statistics.median(time_calls(call, [None], runs, warmup=3))


def time_uni6d(model, runs: int, bf16: bool, h: int = 480, w: int = 640) -> float:
    """Median ms of the Uni6D network's ``detect`` (detection + pose heads) on one frame."""
    model.eval()
    if bf16:
        model = model.to(memory_format=torch.channels_last)
    rng = np.random.default_rng(0)
    image = torch.from_numpy(rng.random((model.in_channels, h, w), dtype=np.float32))

    def call(_):
        with torch.inference_mode(), torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            model.detect([image])

    return statistics.median(time_calls(call, [None], runs, warmup=3))


def main(argv=None) -> str:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--runs", type=int, default=10, help="timed calls per configuration (default 10)")
    parser.add_argument("--instances", type=int, default=6, help="instances of the batched row (default 6)")
    parser.add_argument("--no-bf16", action="store_true", help="skip the bf16 autocast rows")
    parser.add_argument("--write", help="append the results to this Markdown file")
    args = parser.parse_args(argv)
    torch.set_flush_denormal(True)
    precisions = (False,) if args.no_bf16 else (False, True)
    n = args.instances
    rows = []

    def row(name: str, side: str, bf16: bool, one: float, batched: float | None) -> None:
        prec = "bf16 + channels_last" if bf16 else "fp32"
        per = f"{batched:.0f} ({batched / n:.0f} per instance)" if batched is not None else "-"
        rows.append(f"| {name} | {side} | {prec} | {one:.0f} | {per} |")
        print(rows[-1], flush=True)

    paper = PoseConfig()
    for backbone in BACKBONES:
        cfg = apply_overrides(PoseConfig, to_dict(paper), [f"model.backbone={backbone}"])
        model = build_pose_network(cfg, N_CLASSES)
        for bf16 in precisions:
            one = time_pose_net(model, 1, 224, args.runs, bf16)
            row(
                f"Uni6Dv2 step 2, {backbone}, paper heads (FPN 256)",
                "224x224 crop",
                bf16,
                one,
                time_pose_net(model, n, 224, args.runs, bf16),
            )
    lite = load_config(PoseConfig, "pose", "lite")
    model = build_pose_network(lite, N_CLASSES)
    side = lite.instance.test_short_side
    for bf16 in precisions:
        row(
            "Uni6Dv2 step 2, lite preset (resnet18, FPN 64)",
            f"{side}x{side} crop",
            bf16,
            time_pose_net(model, 1, side, args.runs, bf16),
            time_pose_net(model, n, side, args.runs, bf16),
        )
    for name, base in (("paper heads (R50-FPN 256)", paper), ("lite preset (R18-FPN 64)", lite)):
        cfg = apply_overrides(
            PoseConfig,
            to_dict(base),
            ["method=uni6d", f"detector.box_detections_per_img={n}", "detector.box_score_thresh=0.0"],
        )
        model = build_pose_network(cfg, N_CLASSES)
        for bf16 in precisions:
            row(
                f"Uni6D one network (detection + pose), {name}",
                "480x640 frame",
                bf16,
                time_uni6d(model, args.runs, bf16),
                None,
            )

    command = "python benchmarks/speed/pose_speed.py " + " ".join(sys.argv[1:] if argv is None else argv)
    lines = [
        f"## Step 2 (pose network) and Uni6D speed on CPU ({dt.date.today().isoformat()})",
        "",
        f"- Command: `{command.strip()}`.",
        f"- Machine: {cpu_name()}, {os.cpu_count()} cores, torch {torch.__version__} with "
        f"{torch.get_num_threads()} threads; Python {platform.python_version()}. No GPU in this session.",
        f"- Median of {args.runs} calls after 3 warm-up calls, random weights, {N_CLASSES} classes. Uni6Dv2 rows: "
        "the pose path only (backbone over all 27 channels, RoIAlign, denoiser, RT head); the crops are the "
        "step-1 boxes cropped and masked beforehand (step 1 is timed in its own table). Uni6D rows: its whole "
        f"single network on a frame with {n} detections (step 1 and step 2 in one).",
        "",
        f"| network | input | precision | B = 1, ms | B = {n}, ms |",
        "|---|---|---|---:|---:|",
        *rows,
        "",
    ]
    text = "\n".join(lines)
    if args.write:
        from pathlib import Path

        append_section(Path(args.write), text)
    print(text)
    return text


if __name__ == "__main__":
    main()
