"""Step-2 latency on this CPU: PyTorch (fp32, and bf16 autocast) against the exported ONNX graph
run by onnxruntime (fp32), for the ``lite`` network at its test crop size and the paper-sized
ResNet-50 network at 224, with B = 1 and B = 6 instances per call.

Random weights (latency does not depend on them); medians of ``--runs`` calls after 3 warm-up
calls; torch and onnxruntime both use the same number of intra-op threads.

    python benchmarks/speed/onnx_speed.py --write docs/benchmarks.md
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import tempfile
from pathlib import Path

import torch

from uni6d.apps.benchmark import cpu_name, table_section, time_calls
from uni6d.config import PoseConfig, load_config
from uni6d.inference.onnx import OnnxPoseNet, PoseCropGraph, export_pose_onnx
from uni6d.models.build import build_pose_network

N_CLASSES = 7


def _inputs(net, n: int, side: int):
    g = torch.Generator().manual_seed(0)
    images = torch.rand((n, net.in_channels, side, side), generator=g)
    margin = side * 0.12
    boxes = torch.tensor([[margin, margin, side - margin, side - margin]]).repeat(n, 1)
    labels = torch.arange(n) % N_CLASSES + 1
    return images, boxes, labels


def main(argv=None) -> str:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--runs", type=int, default=20, help="timed calls per configuration (default 20)")
    parser.add_argument("--threads", type=int, default=torch.get_num_threads(), help="intra-op threads")
    parser.add_argument("--write", help="append the results to this Markdown file")
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    torch.set_flush_denormal(True)
    rows = []
    lite = load_config(PoseConfig, "pose", "lite")
    for name, cfg, side in (
        ("lite preset (resnet18, FPN 64)", lite, lite.instance.test_short_side),
        ("paper heads (resnet50, FPN 256)", PoseConfig(), 224),
    ):
        net = build_pose_network(cfg, N_CLASSES).eval()
        graph = PoseCropGraph(net).eval()
        with tempfile.TemporaryDirectory() as tmp:
            session = OnnxPoseNet(export_pose_onnx(net, Path(tmp) / "pose.onnx", side), threads=args.threads)
            for n in (1, 6):
                images, boxes, labels = _inputs(net, n, side)
                arrays = (images.numpy(), boxes.numpy(), labels.numpy())

                def torch_call(_, bf16=False):
                    with torch.inference_mode(), torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
                        graph(images, boxes, labels)

                ms = {
                    "torch fp32": statistics.median(time_calls(torch_call, [None], args.runs, 3)),
                    "torch bf16": statistics.median(time_calls(lambda x: torch_call(x, True), [None], args.runs, 3)),
                    "onnxruntime fp32": statistics.median(
                        time_calls(lambda _: session.run(*arrays), [None], args.runs, 3)
                    ),
                }
                rows.append(
                    f"| Uni6Dv2 step 2, {name} | {side}x{side} | {n} | {ms['torch fp32']:.1f} | "
                    f"{ms['torch bf16']:.1f} | {ms['onnxruntime fp32']:.1f} |"
                )
                print(rows[-1], flush=True)
    import onnxruntime

    bullets = [
        f"- Machine: {cpu_name()}, {os.cpu_count()} cores; torch {torch.__version__}, onnxruntime "
        f"{onnxruntime.__version__}, {args.threads} intra-op threads each; Python {platform.python_version()}.",
        f"- The pose path of `PoseCropGraph` (the exported graph: backbone, RoIAlign on every level, denoiser, "
        f"RT head, Gram-Schmidt), random weights, {N_CLASSES} classes; median ms of {args.runs} calls after 3 "
        "warm-up calls.",
    ]
    columns = ["network", "crop", "B", "torch fp32 ms", "torch bf16 ms", "onnxruntime fp32 ms"]
    return table_section(
        "Step 2 on CPU: PyTorch against onnxruntime",
        "speed/onnx_speed.py",
        argv,
        bullets,
        columns,
        "llrrrr",
        rows,
        args.write,
    )


if __name__ == "__main__":
    main()
