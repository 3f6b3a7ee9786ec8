"""Time of the re-projected training targets (SPEC §2.3) per frame and per instance, one CPU core.

Frames: the five 640x480 images of ``shared/reference/bop_mini`` (5 instances each, YCB K1),
and the same frames at 320x240 (K scaled with the pixel-centre convention). Each is timed
with ``compute_targets`` (pybullet TinyRenderer), in three settings: the frame carries no full
masks (one scene render + one alone render per instance), the frame carries them (scene render
only), and ``normals="mesh"`` (scene render with face ids). The renderer calls alone are timed
too. A warm renderer is used (meshes registered, body pool filled), as in a training run.

    python benchmarks/speed/render_targets.py                              # print the table
    python benchmarks/speed/render_targets.py --write docs/benchmarks.md   # and append it there
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import platform
import statistics
from importlib import metadata
from pathlib import Path

import cv2
import numpy as np
import torch

from uni6d.apps.benchmark import append_section, cpu_name, time_calls
from uni6d.data.targets import compute_targets
from uni6d.geometry import scale_intrinsics
from uni6d.models3d import load_bop_models
from uni6d.render import PybulletRenderer
from uni6d.structures import Instance, RGBDFrame

REF = Path(__file__).resolve().parents[2].parent / "shared" / "reference"
BOP = REF / "bop_mini"
SCENE = BOP / "test" / "000001"


def load_frames(scale: float, with_full: bool) -> list[RGBDFrame]:
    """The bop_mini test frames, resized by ``scale`` (masks only at scale 1)."""
    cams = json.loads((SCENE / "scene_camera.json").read_text())
    gts = json.loads((SCENE / "scene_gt.json").read_text())
    frames = []
    for im in sorted(gts, key=int):
        i = int(im)
        rgb = cv2.cvtColor(cv2.imread(str(SCENE / "rgb" / f"{i:06d}.png")), cv2.COLOR_BGR2RGB)
        raw = cv2.imread(str(SCENE / "depth" / f"{i:06d}.png"), cv2.IMREAD_UNCHANGED)
        depth = (raw.astype(np.float64) * cams[im]["depth_scale"] / 1000.0).astype(np.float32)
        K = np.array(cams[im]["cam_K"], float).reshape(3, 3)
        if scale != 1.0:
            size = (round(rgb.shape[1] * scale), round(rgb.shape[0] * scale))
            rgb = cv2.resize(rgb, size, interpolation=cv2.INTER_AREA)
            depth = cv2.resize(depth, size, interpolation=cv2.INTER_NEAREST)
            K = scale_intrinsics(K, scale)
        read = lambda g: cv2.imread(str(SCENE / "mask" / f"{i:06d}_{g:06d}.png"), cv2.IMREAD_GRAYSCALE) > 0
        instances = [
            Instance(
                a["obj_id"],
                np.array(a["cam_R_m2c"]).reshape(3, 3),
                np.array(a["cam_t_m2c"]) / 1000.0,
                mask_full=read(g) if with_full else None,
                gt_id=g,
            )
            for g, a in enumerate(gts[im])
        ]
        frames.append(RGBDFrame(rgb, depth, K, instances, frame_id=f"000001/{i:06d}", scene_id=1, im_id=i))
    return frames


def main(argv=None) -> str:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=10, help="timed passes over the 5 frames (default 10)")
    parser.add_argument("--write", type=Path, help="append the results table to this Markdown file")
    args = parser.parse_args(argv)
    if not SCENE.exists():
        raise SystemExit(f"bop_mini not found at {BOP} (expected shared/reference beside the checkout)")

    cv2.setNumThreads(1)  # one core
    torch.set_num_threads(1)
    models = load_bop_models(BOP / "models", n_points=10)
    renderer = PybulletRenderer()
    rows = []
    for scale in (1.0, 0.5):
        bare, full = load_frames(scale, with_full=False), load_frames(scale, with_full=scale == 1.0)
        h, w = bare[0].height, bare[0].width
        n_inst = statistics.mean(len(f.instances) for f in bare)
        objs = lambda f: [(i.obj_id, i.R_m2c, i.t_m2c) for i in f.instances]
        stages = [
            ("`compute_targets`, no full masks in the frame", lambda f: compute_targets(f, models, renderer), bare),
            ("`compute_targets`, full masks from the frame", lambda f: compute_targets(f, models, renderer), full),
            (
                '`compute_targets`, no full masks, `normals="mesh"`',
                lambda f: compute_targets(f, models, renderer, normals="mesh"),
                bare,
            ),
            (
                "renderer: scene render (all instances)",
                lambda f: renderer.render(f.K, f.width, f.height, objs(f)),
                bare,
            ),
            (
                "renderer: `render_each` (every instance alone)",
                lambda f: renderer.render_each(f.K, f.width, f.height, objs(f)),
                bare,
            ),
        ]
        if scale != 1.0:  # the dataset's masks exist at 640x480 only
            stages.pop(1)
        for name, fn, frames in stages:
            times = time_calls(fn, frames, args.repeats * len(frames), warmup=len(frames))
            med = statistics.median(times)
            rows.append(
                f"| {w}x{h} | {name} | {med:.1f} | {med / n_inst:.1f} | {statistics.quantiles(times, n=10)[-1]:.1f} |"
            )
            print(rows[-1], flush=True)
    renderer.close()

    cmd = "python benchmarks/speed/render_targets.py" + (f" --write {args.write}" if args.write else "")
    text = "\n".join(
        [
            f"## Re-projected training targets per frame and per instance, one core ({dt.date.today().isoformat()})",
            "",
            f"- Command: `{cmd}`, {args.repeats} timed passes over the 5 bop_mini frames after one warm-up pass.",
            f"- Machine: {cpu_name()}, {os.cpu_count()} cores visible, `cv2.setNumThreads(1)`, `torch.set_num_threads(1)`; "
            f"Python {platform.python_version()}, numpy {np.__version__}, OpenCV {cv2.__version__}, "
            f"pybullet {metadata.version('pybullet')} TinyRenderer (CPU, `p.DIRECT`).",
            "- Input: `shared/reference/bop_mini` test frames (5 instances each, 864-4212 faces per model, YCB K1), and the same",
            "  frames at 320x240. Warm renderer (meshes registered once). Per instance = per frame / 5.",
            "- `compute_targets` = scene render + alone renders (when needed) + normals (depth_normals of D*) + lifting to xyz/abc.",
            "",
            "| size | stage | median ms / frame | median ms / instance | p90 ms / frame |",
            "|---|---|---:|---:|---:|",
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
