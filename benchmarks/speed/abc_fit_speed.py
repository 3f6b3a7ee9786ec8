"""Time of the abc fit [ours] per instance on one CPU core (uni6d.inference.abc_fit).

    OMP_NUM_THREADS=1 python benchmarks/speed/abc_fit_speed.py [--instances 20] [--outliers 0.35]

Instances like the ``lite`` benchmark's: the default objects alone at 0.5-0.8 m before the
320x240 camera (fx = fy = 280), ray-cast exactly (pybullet), uniform random rotations. The abc
map is the training target (``compute_targets`` and ``build_target_batch`` over the mask's box,
28x28), with ``--outliers`` of its cells replaced by random points of the model box (what an
imperfect head might give). Timed: :func:`~uni6d.inference.abc_fit.fit_pose_abc` (cell points
from the depth, RANSAC, refits), wall time and CPU time (``time.process_time``: what the fit
itself costs where other processes share the core), with the median rotation error as a check
that the timed fit works.
"""

from __future__ import annotations

import argparse
import platform
import subprocess
import time

import numpy as np
import torch

from uni6d.data.instance_inputs import InstanceCropConfig, build_instance_batch, build_target_batch
from uni6d.data.targets import compute_targets
from uni6d.geometry import InputStack, geodesic_angle, quaternion_to_matrix
from uni6d.inference.abc_fit import AbcFitConfig, fit_pose_abc
from uni6d.render import PybulletRenderer
from uni6d.structures import Detections, Instance, RGBDFrame
from uni6d.synth.objects import default_object_set

K = np.array([[280.0, 0.0, 159.5], [0.0, 280.0, 119.5], [0.0, 0.0, 1.0]])


def _cpu() -> str:
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True, check=True).stdout
        return next(line.split(":", 1)[1].strip() for line in out.splitlines() if line.startswith("Model name"))
    except (OSError, subprocess.CalledProcessError, StopIteration):
        return platform.processor() or "unknown CPU"


def _instance(renderer, obj, R, t):
    """depth, mask, the map's box and the exact 28x28 abc map of ``obj`` alone at (R, t); None if unseen."""
    out = renderer.render(K, 320, 240, [(obj.obj_id, R, t)])
    depth, mask = out.depth_m.astype(np.float32), out.instance == 0
    if mask.sum() < 50:
        return None
    frame = RGBDFrame(np.full((240, 320, 3), 128, np.uint8), depth, K, [Instance(obj.obj_id, R, t, mask)])
    targets = compute_targets(frame, {obj.obj_id: obj.model}, renderer)
    ys, xs = np.nonzero(mask)
    box = np.array([[xs.min(), ys.min(), xs.max() + 1, ys.max() + 1]], np.float64)
    dets = Detections(obj_ids=np.array([obj.obj_id]), scores=np.ones(1), boxes=box, masks=mask[None])
    batch = build_instance_batch(InputStack(depth[None], ("d",)), frame, InstanceCropConfig(), detections=dets)
    maps = build_target_batch(targets, batch, out_size=28, groups=("abc",), models={obj.obj_id: obj.model})
    return depth, mask, batch.boxes_image[0].numpy().astype(np.float64), maps["abc"][0].numpy(), maps["mask"][0].numpy()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--instances", type=int, default=20, help="timed instances per object (default 20)")
    parser.add_argument("--outliers", type=float, default=0.35, help="fraction of cells made random (default 0.35)")
    parser.add_argument("--objects", nargs="+", default=["duck", "mug", "bunny", "brick", "wedge", "ring"])
    args = parser.parse_args()
    torch.set_num_threads(1)
    objects = {o.name: o for o in default_object_set()}
    rng = np.random.default_rng(0)
    cfg = AbcFitConfig()
    print(
        f"abc fit, one core of {_cpu()}, {cfg.iterations} hypotheses, {args.instances} instances per object, "
        f"{args.outliers:.0%} of the cells random"
    )
    print("| object | median (ms) | p90 (ms) | CPU median (ms) | cells | median rotation error (deg) | accepted |")
    print("|---|---:|---:|---:|---:|---:|---:|")
    all_ms, all_cpu = [], []
    with PybulletRenderer() as renderer:
        for name in args.objects:
            obj = objects[name]
            renderer.add_mesh(obj.obj_id, obj.model.vertices, obj.model.faces)
            ms, cpu_ms, errors, cells, accepted = [], [], [], [], 0
            while len(ms) < args.instances:
                q = rng.normal(size=4)
                R = quaternion_to_matrix(q / np.linalg.norm(q))
                t = np.array([rng.uniform(-0.08, 0.08), rng.uniform(-0.06, 0.06), rng.uniform(0.5, 0.8)])
                made = _instance(renderer, obj, R, t)
                if made is None:
                    continue
                depth, mask, box, abc, on = made
                ii, jj = np.nonzero(on)
                bad = rng.choice(len(ii), int(args.outliers * len(ii)), replace=False)
                abc[:, ii[bad], jj[bad]] = rng.uniform(0.0, 1.0, (3, len(bad)))
                start, cpu = time.perf_counter(), time.process_time()
                res = fit_pose_abc(abc, box, depth, mask, K, obj.model, np.eye(3), t, cfg)
                ms.append((time.perf_counter() - start) * 1e3)
                cpu_ms.append((time.process_time() - cpu) * 1e3)
                errors.append(float(np.degrees(geodesic_angle(res.R, R))))
                cells.append(res.cells)
                accepted += int(res.accepted)
            all_ms += ms
            all_cpu += cpu_ms
            print(
                f"| {name} | {np.median(ms):.1f} | {np.percentile(ms, 90):.1f} | {np.median(cpu_ms):.1f} | "
                f"{int(np.median(cells))} | {np.median(errors):.2f} | {accepted}/{len(ms)} |",
                flush=True,
            )
    print(
        f"all objects: median {np.median(all_ms):.1f} ms, p90 {np.percentile(all_ms, 90):.1f} ms per instance "
        f"(CPU time of this process: median {np.median(all_cpu):.1f} ms; on a shared machine the wall time "
        "includes waiting for the core)"
    )


if __name__ == "__main__":
    main()
