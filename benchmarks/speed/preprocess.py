"""Per-frame preprocessing time at 480x640 on one CPU core (issue 2, SPEC §2.5 / §5).

Stages: hole completion (ip_basic ``fill_in_fast`` and the YCB-V ``fill_in_multiscale``), normals
(normalSpeed algorithm), the full input stack without the fill (RGB, D, UV, XY, NRM, PE), and
the whole preprocessing (multiscale fill + stack) as the pose pipeline runs it.

Inputs: the six 480x640 maps of ``shared/reference/depth_fill.npz`` when the reference folder is
beside the checkout (real hole patterns), else the analytic tabletop of ``uni6d.synth.analytic``.

    python benchmarks/speed/preprocess.py                       # print the table
    python benchmarks/speed/preprocess.py --write docs/benchmarks.md   # and append it there
"""

from __future__ import annotations

import argparse
import datetime as dt
import os
import platform
import statistics
from pathlib import Path

import cv2
import numpy as np

from uni6d.apps.benchmark import append_section, cpu_name, time_calls
from uni6d.geometry import (
    InputSpec,
    build_input_stack,
    depth_normals,
    fill_depth_fast,
    fill_depth_multiscale,
    preprocess_frame,
)
from uni6d.synth.analytic import default_scene, punch_holes, render_scene

REF = Path(__file__).resolve().parents[2].parent / "shared" / "reference"
YCB_K1 = np.array([[1066.778, 0.0, 312.9869], [0.0, 1067.487, 241.3109], [0.0, 0.0, 1.0]])


def load_frames() -> tuple[list[tuple[np.ndarray, np.ndarray, np.ndarray]], str]:
    """(rgb, depth_m, K) frames at 480x640 and a description of where they came from."""
    render = render_scene(default_scene(480, 640))
    path = REF / "depth_fill.npz"
    if path.exists():
        data = np.load(path)
        keys = sorted(k for k in data.files if k.startswith("depth_m_"))
        return [
            (render.rgb, data[k], YCB_K1) for k in keys
        ], f"{len(keys)} maps of shared/reference/depth_fill.npz (YCB K1)"
    frames = [(render.rgb, punch_holes(render.depth_m, render.labels, seed=s), render.K) for s in range(6)]
    return frames, "6 analytic tabletop frames with punched holes (uni6d.synth.analytic)"


def main(argv=None) -> str:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=60, help="timed runs per stage (default 60)")
    parser.add_argument("--write", type=Path, help="append the results table to this Markdown file")
    args = parser.parse_args(argv)

    cv2.setNumThreads(1)  # one core, as the target says
    frames, source = load_frames()
    spec = InputSpec()
    filled = [(rgb, fill_depth_multiscale(d), K) for rgb, d, K in frames]
    stages = [
        ("hole completion, fill_depth_fast (ip_basic fill_in_fast)", lambda f: fill_depth_fast(f[1]), frames),
        ("hole completion, fill_depth_multiscale (YCB-V variant)", lambda f: fill_depth_multiscale(f[1]), frames),
        ("normals, depth_normals (normalSpeed algorithm)", lambda f: depth_normals(f[1], f[2]), filled),
        (
            f"input stack, {spec.num_channels} ch (RGB, D, UV, XY, NRM, PE L={spec.pe_levels})",
            lambda f: build_input_stack(*f, spec),
            filled,
        ),
        (
            "**whole preprocessing** (multiscale fill + input stack)",
            lambda f: preprocess_frame(*f, spec, fill="multiscale"),
            frames,
        ),
    ]
    rows = []
    for name, fn, data in stages:
        times = time_calls(fn, data, args.repeats, warmup=3)
        q = statistics.quantiles(times, n=10)
        rows.append(f"| {name} | {statistics.median(times):.1f} | {q[0]:.1f} | {q[-1]:.1f} |")
        print(rows[-1], flush=True)

    cmd = "python benchmarks/speed/preprocess.py" + (f" --write {args.write}" if args.write else "")
    text = "\n".join(
        [
            f"## Preprocessing per 480x640 frame, one core ({dt.date.today().isoformat()})",
            "",
            f"- Command: `{cmd}` (`make bench`), {args.repeats} timed runs per stage after 3 warm-up runs.",
            f"- Machine: {cpu_name()}, {os.cpu_count()} cores visible, `cv2.setNumThreads(1)`; "
            f"Python {platform.python_version()}, numpy {np.__version__}, OpenCV {cv2.__version__}.",
            f"- Input: {source}.",
            "- Target (issue 2): whole preprocessing under 40 ms.",
            "- Reference implementations are not timed beside ours: their code cannot be fetched onto this",
            "  machine (normalSpeed is a C++ extension; ip_basic/FFB6D run the same OpenCV filter sequence",
            "  as ours plus per-column Python loops that ours vectorises), so our figures stand alone.",
            "",
            "| stage | median ms | p10 ms | p90 ms |",
            "|---|---:|---:|---:|",
            *rows,
            "",
        ]
    )
    if args.write:
        append_section(args.write, text)
    print(text)
    return text


if __name__ == "__main__":
    main()
