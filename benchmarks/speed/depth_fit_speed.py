"""Time of the depth fit [ours] per instance on one CPU core (uni6d.inference.depth_fit).

    OMP_NUM_THREADS=1 python benchmarks/speed/depth_fit_speed.py [--instances 20]

Instances like the ``lite`` benchmark's: the default objects alone at 0.5-0.8 m before the
320x240 camera (fx = fy = 280), ray-cast exactly (pybullet), uniform random rotations, the
network's translation stood in for by the truth plus ~1 cm of noise. Prints, per object, the
per-object set-up (once) and the median / p90 wall time of one fit and its median CPU time
(``time.process_time``: what the fit itself costs where other processes share the core), with
the median rotation error
(symmetry-aware) as a check that the timed fit works.
"""

from __future__ import annotations

import argparse
import platform
import subprocess
import time

import numpy as np
import torch

from uni6d.geometry import geodesic_angle, quaternion_to_matrix
from uni6d.inference.depth_fit import DepthFitConfig, FitModel, fit_pose_depth
from uni6d.refine import observed_points
from uni6d.render import PybulletRenderer
from uni6d.synth.objects import default_object_set

K = np.array([[280.0, 0.0, 159.5], [0.0, 280.0, 119.5], [0.0, 0.0, 1.0]])


def _cpu() -> str:
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True, check=True).stdout
        return next(line.split(":", 1)[1].strip() for line in out.splitlines() if line.startswith("Model name"))
    except (OSError, subprocess.CalledProcessError, StopIteration):
        return platform.processor() or "unknown CPU"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--instances", type=int, default=20, help="timed instances per object (default 20)")
    parser.add_argument("--objects", nargs="+", default=["duck", "mug", "bunny", "brick", "wedge", "ring"])
    parser.add_argument(
        "--set",
        nargs="*",
        default=[],
        metavar="FIELD=INT",
        help="DepthFitConfig integer fields other than the defaults, e.g. prerefine_iterations=0",
    )
    args = parser.parse_args()
    torch.set_num_threads(1)
    objects = {o.name: o for o in default_object_set()}
    rng = np.random.default_rng(0)
    try:
        cfg = DepthFitConfig(**{k: int(v) for k, v in (kv.split("=", 1) for kv in args.set)})
    except (TypeError, ValueError) as err:
        parser.error(f"--set: {err}")
    print(
        f"depth fit, one core of {_cpu()}, grid {cfg.grid_size}, prerefine_iterations {cfg.prerefine_iterations}, "
        f"{args.instances} instances per object"
    )
    print(
        "| object | set-up (s) | median (ms) | p90 (ms) | CPU median (ms) | masked pixels | median rotation error (deg) |"
    )
    print("|---|---:|---:|---:|---:|---:|---:|")
    all_ms, all_cpu = [], []
    with PybulletRenderer() as renderer:
        for name in args.objects:
            obj = objects[name]
            renderer.add_mesh(obj.obj_id, obj.model.vertices, obj.model.faces)
            start = time.perf_counter()
            fit_model = FitModel(obj.model, cfg)
            setup_s = time.perf_counter() - start
            R_s, _ = obj.model.symmetry_transformations()
            ms, cpu_ms, errors, pixels = [], [], [], []
            for _ in range(args.instances):
                q = rng.normal(size=4)
                R = quaternion_to_matrix(q / np.linalg.norm(q))
                t = np.array([rng.uniform(-0.08, 0.08), rng.uniform(-0.06, 0.06), rng.uniform(0.5, 0.8)])
                out = renderer.render(K, 320, 240, [(obj.obj_id, R, t)])
                mask = out.instance == 0
                observed = observed_points(out.depth_m, mask, K)
                t_net = t + rng.normal(0.0, 0.006, 3)
                start, cpu = time.perf_counter(), time.process_time()
                res = fit_pose_depth(observed, out.depth_m, K, np.eye(3), t_net, fit_model)
                ms.append((time.perf_counter() - start) * 1e3)
                cpu_ms.append((time.process_time() - cpu) * 1e3)
                errors.append(float(np.degrees(geodesic_angle(res.R[None], R @ R_s)).min()))
                pixels.append(int(mask.sum()))
            all_ms += ms
            all_cpu += cpu_ms
            print(
                f"| {name} | {setup_s:.1f} | {np.median(ms):.1f} | {np.percentile(ms, 90):.1f} | {np.median(cpu_ms):.1f} | "
                f"{int(np.median(pixels))} | {np.median(errors):.1f} |",
                flush=True,
            )
    print(
        f"all objects: median {np.median(all_ms):.1f} ms, p90 {np.percentile(all_ms, 90):.1f} ms per instance "
        f"(CPU time of this process: median {np.median(all_cpu):.1f} ms; on a shared machine the wall time "
        "includes waiting for the core)"
    )


if __name__ == "__main__":
    main()
