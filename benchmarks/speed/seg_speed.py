"""Step-1 (RGB-D Mask R-CNN) inference latency at 480x640 and training throughput on this machine.

Latency: batch 1, a 480x640 RGB-D frame of the synthetic benchmark (or a random one), median over
``--frames`` runs after 3 warm-up runs, per backbone with the paper's heads (FPN 256, 1000 test
proposals) and with the slim CPU heads of the ``lite`` preset; fp32, and bf16 autocast +
channels_last (the CPU inference option). Random weights unless ``--checkpoint`` is given (then
that model is timed too): with random weights the number of detections, hence the mask head's
share, is not that of a trained model.

Training throughput: images/s of a finished run's ``log.jsonl`` (``--run DIR``).

    python benchmarks/speed/seg_speed.py --run outputs/seg_lite --checkpoint outputs/seg_lite/final.pth \
        --write docs/benchmarks.md
"""

from __future__ import annotations

import argparse
import datetime as dt
import os
import platform
import statistics
import time
from pathlib import Path

import numpy as np
import torch
import yaml

from uni6d.apps.benchmark import append_section, cpu_name
from uni6d.config import SegConfig, apply_overrides, load_config, to_dict
from uni6d.engine import read_log
from uni6d.inference.seg import load_seg_checkpoint
from uni6d.models.build import build_seg_model

BACKBONES = ("resnet18", "resnet34", "resnet50", "mobilenet_v3_large")


def _image(h: int = 480, w: int = 640) -> torch.Tensor:
    rng = np.random.default_rng(0)
    rgb = torch.from_numpy(rng.random((3, h, w), dtype=np.float32))
    depth = torch.from_numpy(0.4 + 0.1 * rng.random((1, h, w), dtype=np.float32))
    return torch.cat([rgb, depth])


def time_model(model, image: torch.Tensor, frames: int, bf16: bool) -> tuple[float, float, float]:
    """(median, p10, p90) ms of ``model.detect([image])``."""
    model.eval()
    if bf16:
        model = model.to(memory_format=torch.channels_last)
    times = []
    for i in range(frames + 3):
        t0 = time.perf_counter()
        with torch.inference_mode(), torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            model.detect([image])
        if i >= 3:
            times.append((time.perf_counter() - t0) * 1e3)
    q = statistics.quantiles(times, n=10)
    return statistics.median(times), q[0], q[-1]


def main(argv=None) -> str:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=int, default=20, help="timed frames per configuration (default 20)")
    parser.add_argument("--checkpoint", type=Path, help="also time this trained step-1 checkpoint")
    parser.add_argument("--run", type=Path, help="a training run folder: report its images/s")
    parser.add_argument("--no-bf16", action="store_true", help="skip the bf16 autocast rows")
    parser.add_argument("--write", type=Path, help="append the results to this Markdown file")
    args = parser.parse_args(argv)
    torch.set_flush_denormal(True)
    image = _image()
    lite = load_config(SegConfig, "seg", "lite")
    rows = []
    configs = [
        (f"{b}, paper heads (FPN 256)", apply_overrides(SegConfig, {}, [f"model.backbone={b}"])) for b in BACKBONES
    ]
    configs += [
        (f"{b}, lite heads (FPN 64)", apply_overrides(SegConfig, to_dict(lite), [f"model.backbone={b}"]))
        for b in ("resnet18", "mobilenet_v3_large")
    ]
    models = [(name, build_seg_model(cfg, num_classes=7)) for name, cfg in configs]
    if args.checkpoint:
        models.append(
            (f"trained lite checkpoint ({args.checkpoint.parent.name})", load_seg_checkpoint(args.checkpoint).model)
        )
    for name, model in models:
        for bf16 in (False,) if args.no_bf16 else (False, True):
            med, p10, p90 = time_model(model, image, args.frames, bf16)
            rows.append(
                f"| {name} | {'bf16 + channels_last' if bf16 else 'fp32'} | {med:.0f} | {p10:.0f} | {p90:.0f} |"
            )
            print(rows[-1], flush=True)

    lines = [
        f"## Step 1 (RGB-D Mask R-CNN) speed on CPU ({dt.date.today().isoformat()})",
        "",
        f"- Command: `python benchmarks/speed/seg_speed.py{' --run ' + str(args.run) if args.run else ''}"
        f"{' --checkpoint ' + str(args.checkpoint) if args.checkpoint else ''}{' --write ' + str(args.write) if args.write else ''}`.",
        f"- Machine: {cpu_name()}, {os.cpu_count()} cores, torch {torch.__version__} with "
        f"{torch.get_num_threads()} threads; Python {platform.python_version()}. No GPU in this session.",
        f"- Inference: batch 1, 480x640 RGB-D, native resolution, median of {args.frames} frames after 3 warm-up "
        "runs. Untrained models have random weights (their detection count, and so the mask head's time, differs "
        "from a trained model's).",
        "",
        "| model | precision | median ms | p10 ms | p90 ms |",
        "|---|---|---:|---:|---:|",
        *rows,
        "",
    ]
    if args.run:
        try:
            ips = [r["images_per_s"] for r in read_log(args.run, "train") if "images_per_s" in r]
        except FileNotFoundError as error:
            raise SystemExit(str(error)) from None
        if not ips:
            raise SystemExit(f"{args.run / 'log.jsonl'} has no training records with images/s")
        cfg = yaml.safe_load((args.run / "config.yaml").read_text()) if (args.run / "config.yaml").exists() else {}
        lines += [
            f"Training throughput of `{args.run}` (log.jsonl): median {statistics.median(ips):.2f} images/s over "
            f"{len(ips)} logged windows (batch {cfg.get('optim', {}).get('batch_size', '?')}, 2 CPU cores).",
            "",
        ]
    text = "\n".join(lines)
    if args.write:
        append_section(args.write, text)
    print(text)
    return text


if __name__ == "__main__":
    main()
