"""Speed of the synthetic generator (frames/s with 1 and 2 workers) and the picture grid of docs/synthetic.md.

Generates a preset (or, with ``--sample-scenes N``, its first N scenes of every split, timed
and extrapolated to the whole preset at the measured frames/s) into a temporary folder, once
per worker count. The time is the whole ``generate_dataset`` call: worker start-up (spawn,
imports, mesh registration), physics, rendering, noise and PNG writing.

    python benchmarks/speed/synth_speed.py --preset tiny                          # print the table
    python benchmarks/speed/synth_speed.py --preset tiny --write docs/synthetic.md \\
        --picture docs/images/synthetic_grid.png                          # update the docs
    python benchmarks/speed/synth_speed.py --preset lite --sample-scenes 2 --write docs/synthetic.md
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime as dt
import os
import platform
import re
import shutil
import tempfile
from importlib import metadata
from pathlib import Path

import numpy as np

from uni6d.apps.benchmark import cpu_name
from uni6d.data import select_frames
from uni6d.data.bop import BopDataset
from uni6d.synth.generate import SynthConfig, SynthSummary, generate_dataset, synth_preset
from uni6d.synth.objects import default_object_set


def sampled(config: SynthConfig, n_scenes: int | None) -> SynthConfig:
    """The config with at most ``n_scenes`` scenes per split (None: unchanged)."""
    if n_scenes is None:
        return config
    splits = tuple(dataclasses.replace(s, n_scenes=min(s.n_scenes, n_scenes)) for s in config.splits)
    return dataclasses.replace(config, splits=splits)


def machine() -> str:
    cpu = cpu_name()
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    load = (
        f", load average {os.getloadavg()[0]:.1f} at the start (the cores are shared)"
        if hasattr(os, "getloadavg")
        else ""
    )
    return (
        f"{cpu}, {cores} cores visible{load}; Python {platform.python_version()}, numpy {np.__version__}, "
        f"pybullet {metadata.version('pybullet')} TinyRenderer (CPU)"
    )


def picture(root: Path, path: Path, n_frames: int = 2) -> None:
    """RGB, depth and visible masks (one colour per instance) of clean and sensor frames."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = []
    for split, label in (("train_pbr", "clean (train_pbr)"), ("test", "sensor (test)")):
        ds = BopDataset(root, split=split)
        for frame_id in select_frames(ds.frame_ids(), n_frames):
            rows.append((label, frame_id, ds.load_frame(frame_id)))
    colours = np.array(
        [
            [230, 25, 75],
            [60, 180, 75],
            [255, 225, 25],
            [0, 130, 200],
            [245, 130, 48],
            [145, 30, 180],
            [70, 240, 240],
            [240, 50, 230],
            [210, 245, 60],
            [0, 128, 128],
        ],
        np.uint8,
    )
    fig, axes = plt.subplots(len(rows), 3, figsize=(9.6, 2.5 * len(rows)))
    for r, (label, fid, frame) in enumerate(rows):
        masks = np.zeros_like(frame.rgb)
        for i, inst in enumerate(frame.instances):
            masks[inst.mask_visib] = colours[i % len(colours)]
        depth = np.ma.masked_equal(frame.depth_m, 0)
        lo, hi = np.percentile(frame.depth_m[frame.depth_m > 0], [1, 99])
        axes[r, 0].imshow(frame.rgb)
        axes[r, 1].imshow(depth, cmap="viridis", vmin=lo, vmax=hi)
        axes[r, 1].text(3, 12, f"{lo:.2f}-{hi:.2f} m", color="white", fontsize=7)
        axes[r, 2].imshow(masks)
        axes[r, 0].set_ylabel(f"{label}\n{fid}", fontsize=8)
        for c, title in enumerate(("RGB", "depth (white = missing)", "visible masks, one colour per instance")):
            axes[r, c].set_xticks([])
            axes[r, c].set_yticks([])
            if r == 0:
                axes[r, c].set_title(title, fontsize=9)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)


def section(
    preset: str, config: SynthConfig, sample: int | None, runs: list[tuple[int, SynthSummary]], command: str
) -> str:
    total_frames = sum(s.n_frames for s in config.splits)
    lines = [
        f"<!-- synth-speed:{preset}:begin -->",
        f"### Preset `{preset}` ({dt.date.today().isoformat()})",
        "",
        f"- Command: `{command}`",
        f"- Machine: {machine()}.",
        f"- Preset: {total_frames} frames of {config.camera.width}x{config.camera.height} "
        f"({', '.join(f'{s.name} {s.n_frames}' for s in config.splits)}).",
    ]
    if sample is not None:
        lines.append(
            f"- Timed on a sample: the first {sample} scene(s) of every split "
            f"({runs[0][1].frames_generated} frames); the full preset's time is extrapolated at the "
            f"sample's frames/s, start-up included (so slightly pessimistic)."
        )
    lines += [
        "",
        "| workers | frames | instances | seconds | frames/s | whole preset, min |",
        "|---:|---:|---:|---:|---:|---:|",
    ]
    for workers, s in runs:
        instances = sum(x.instances for x in s.splits)
        full_min = total_frames / s.frames_per_s / 60 if s.frames_per_s > 0 else float("nan")
        lines.append(
            f"| {workers} | {s.frames_generated} | {instances} | {s.seconds:.1f} | {s.frames_per_s:.2f} | "
            f"{full_min:.1f}{' (extrapolated)' if sample is not None else ''} |"
        )
    lines.append(f"<!-- synth-speed:{preset}:end -->")
    return "\n".join(lines)


def update_doc(path: Path, preset: str, text: str) -> None:
    """Replace the preset's block between its markers, or append it to the file."""
    doc = path.read_text(encoding="utf-8") if path.exists() else ""
    pattern = re.compile(rf"<!-- synth-speed:{preset}:begin -->.*?<!-- synth-speed:{preset}:end -->", re.S)
    doc = pattern.sub(lambda _: text, doc) if pattern.search(doc) else doc.rstrip("\n") + "\n\n" + text + "\n"
    path.write_text(doc, encoding="utf-8")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--preset", choices=("tiny", "lite"), default="tiny")
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--sample-scenes", type=int, help="time only the first N scenes of every split")
    parser.add_argument("--write", type=Path, help="update this markdown file (docs/synthetic.md)")
    parser.add_argument("--picture", type=Path, help="write the picture grid here (from the first run)")
    args = parser.parse_args()

    preset = synth_preset(args.preset)
    config = sampled(preset, args.sample_scenes)
    objects = default_object_set()  # loaded once, outside the timings
    command = "python benchmarks/speed/synth_speed.py " + " ".join(
        [f"--preset {args.preset}"]
        + ([f"--sample-scenes {args.sample_scenes}"] if args.sample_scenes else [])
        + [f"--workers {' '.join(map(str, args.workers))}"]
    )
    runs = []
    tmp = Path(tempfile.mkdtemp(prefix="uni6d_synth_speed_"))
    try:
        for k, workers in enumerate(args.workers):
            root = tmp / f"w{workers}_{k}"
            summary = generate_dataset(root, config, objects=objects, workers=workers, progress=False)
            print(summary.format())
            runs.append((workers, summary))
            if k == 0 and args.picture is not None:
                picture(root, args.picture)
                print(f"wrote {args.picture}")
            shutil.rmtree(root)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    text = section(args.preset, preset, args.sample_scenes, runs, command)
    print(text)
    if args.write is not None:
        update_doc(args.write, args.preset, text)
        print(f"updated {args.write}")


if __name__ == "__main__":
    main()
