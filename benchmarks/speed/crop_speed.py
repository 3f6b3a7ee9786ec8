"""Per-frame time of the step-2 instance inputs, ``crop_mask`` (issue 21): ``build_instance_batch``.

What ``estimate_frame`` times as ``crop_mask`` at test time: every detection of a frame cropped
(box expanded by 0.3, short side 224, long side <= 360), all input groups warped (27 channels:
RGB, D, UV, XY, NRM, PE L=4) and masked. Frames: the analytic tabletop of
``uni6d.synth.analytic`` at 480x640 and 240x320 with 6 detections (its 4 objects plus two
shifted copies of the first), one core.

    python benchmarks/speed/crop_speed.py                              # print the table
    python benchmarks/speed/crop_speed.py --write docs/benchmarks.md   # and append it there
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics

import cv2
import numpy as np
import torch

from uni6d.apps.benchmark import cpu_name, table_section, time_calls
from uni6d.data.instance_inputs import InstanceCropConfig, build_instance_batch
from uni6d.geometry import InputSpec, build_input_stack
from uni6d.structures import Detections, RGBDFrame, box_from_mask
from uni6d.synth.analytic import default_scene, render_scene

SIZES = ((480, 640), (240, 320))


def make_frame(height: int, width: int, n_instances: int = 6):
    """(stack, frame, detections) of the analytic tabletop with ``n_instances`` >= 4 detections."""
    render = render_scene(default_scene(height, width))
    stack = build_input_stack(render.rgb, render.depth_m, render.K, InputSpec(depth_divisor=2.0))
    masks = [render.labels == label for label in range(1, 5)]
    shifts = [(k // 2 + 1) * width // 8 * (1 if k % 2 == 0 else -1) for k in range(n_instances - 4)]
    masks += [np.roll(masks[0], s, axis=1) for s in shifts]
    masks = np.stack(masks)
    detections = Detections(
        obj_ids=np.arange(1, n_instances + 1),
        scores=np.linspace(0.9, 0.4, n_instances),
        boxes=np.stack([box_from_mask(m) for m in masks]),
        masks=masks,
    )
    return stack, RGBDFrame(rgb=render.rgb, depth_m=render.depth_m, K=render.K), detections


def main(argv=None) -> str:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=40, help="timed frames per size (default 40)")
    parser.add_argument("--write", help="append the results table to this Markdown file")
    args = parser.parse_args(argv)

    cv2.setNumThreads(1)  # one core
    torch.set_num_threads(1)
    cfg = InstanceCropConfig()
    rows = []
    for height, width in SIZES:
        stack, frame, dets = make_frame(height, width)
        batch = build_instance_batch(stack, frame, cfg, detections=dets)
        times = time_calls(lambda _: build_instance_batch(stack, frame, cfg, detections=dets), [None], args.repeats, 3)
        q = statistics.quantiles(times, n=10)
        b, c, h, w = batch.inputs.shape
        rows.append(
            f"| {height}x{width} | {b} | {c} x {h} x {w} | {statistics.median(times):.1f} | {min(times):.1f} "
            f"| {q[0]:.1f} | {q[-1]:.1f} |"
        )
        print(rows[-1], flush=True)
    bullets = [
        f"- {args.repeats} timed frames per size after 3 warm-up frames, `build_instance_batch` at test time.",
        f"- Machine: {cpu_name()}, {os.cpu_count()} cores visible, one thread (OpenCV, torch); Python "
        f"{platform.python_version()}, numpy {np.__version__}, OpenCV {cv2.__version__}.",
    ]
    text = table_section(
        "Step-2 instance inputs (crop_mask) per frame",
        "speed/crop_speed.py",
        argv,
        bullets,
        ["frame", "instances", "crop (C x h x w)", "median ms", "min ms", "p10 ms", "p90 ms"],
        "lrlrrrr",
        rows,
        args.write,
    )
    print(text)
    return text


if __name__ == "__main__":
    main()
