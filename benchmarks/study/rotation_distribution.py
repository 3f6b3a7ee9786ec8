"""Which rotations do the scenes hold, and how well does an XYZ branch do on each kind of view?

Two measurements behind docs/benchmarks.md's "Where the scene rotations lie" (issue 23):

1. **The scenes' tilts.** For every GT instance of the first ``--scenes`` scenes of each split
   (``--frames-per-scene`` frames each), the angle between the model's +z and the support's
   normal (world +z; ``scene_camera.json``'s ``cam_R_w2c``): 0 deg is upright, 180 upside down.
   The synthetic scenes drop the objects in a pile with random orientations
   (:mod:`uni6d.synth.scene`), so few come to rest upright.
2. **The branch on three kinds of rendered views** of the same objects, drawn by
   :class:`~uni6d.data.rotation_views.RotationViewSource` with the branch's own config except for
   the rotations: uniform over SO(3); upright tabletop ones
   (:func:`~uni6d.data.render_source.tabletop_rotations`); the same without occluders. The
   median symmetry-aware rotation error per object.

::

    python benchmarks/study/rotation_distribution.py --data /tmp/lite --xyz weights/xyz_lite.pth \\
        --objects duck mug bunny --views 120
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

import numpy as np
import torch

from uni6d.apps.demo import sensor_depth_noise
from uni6d.config import PoseConfig, from_dict
from uni6d.data.detect import open_dataset
from uni6d.data.rotation_views import RotationViewSet, RotationViewSource, rotation_collate
from uni6d.engine.checkpoint import load_checkpoint
from uni6d.engine.xyz_task import view_config
from uni6d.geometry.rotations import rotation_6d_to_matrix
from uni6d.metrics import rotation_error_sym_deg
from uni6d.models.build import build_xyz_branch
from uni6d.models.pose.xyz_branch import XYZ_CHANNELS

TILT_BINS = (0, 15, 45, 75, 105, 135, 165, 180)


def scene_tilts(split_dir: Path, scenes: int, frames_per_scene: int) -> dict[int, np.ndarray]:
    """obj_id -> (n,) degrees between the model's +z and world +z, over the GT instances read."""
    tilts: dict[int, list[float]] = {}
    for scene in sorted(p for p in split_dir.iterdir() if p.is_dir())[:scenes]:
        cams = json.loads((scene / "scene_camera.json").read_text())
        gts = json.loads((scene / "scene_gt.json").read_text())
        for im in list(gts)[:frames_per_scene]:
            R_w2c = np.asarray(cams[im]["cam_R_w2c"], np.float64).reshape(3, 3)
            for g in gts[im]:
                R_m2c = np.asarray(g["cam_R_m2c"], np.float64).reshape(3, 3)
                z_world = (R_w2c.T @ R_m2c)[2, 2]  # world z of the model's +z
                tilts.setdefault(int(g["obj_id"]), []).append(float(np.degrees(np.arccos(np.clip(z_world, -1, 1)))))
    return {k: np.asarray(v) for k, v in sorted(tilts.items())}


@torch.no_grad()
def branch_errors(xyz: str, data: str, objects: list[str], views: int, seed: int) -> dict[str, dict[str, float]]:
    """View kind -> object name -> median rotation error (deg) of the branch in ``xyz``."""
    ckpt = load_checkpoint(xyz)
    cfg = from_dict(PoseConfig, ckpt["config"])
    frames = open_dataset(data, split=cfg.data.train_split)
    models, class_ids, names = frames.models(), list(frames.info.obj_ids), frames.info.obj_names
    wanted = [c for c in class_ids if names.get(c) in objects]
    if len(wanted) != len(objects):
        raise SystemExit(f"--objects: {objects} are not all among {sorted(names.values())}")
    first = frames.load_frame(frames.frame_ids()[0])
    branch = build_xyz_branch(cfg.model, XYZ_CHANNELS, cfg.input.depth_divisor, len(class_ids)).eval()
    branch.load_state_dict(ckpt["model"])
    weights = [1.0 if c in wanted else 1e-9 for c in class_ids]  # the wanted objects only
    out: dict[str, dict[str, float]] = {}
    kinds = {
        "uniform SO(3)": {"tabletop_p": 0.0},
        "upright tabletop": {"tabletop_p": 1.0},
        "upright tabletop, no occluders": {"tabletop_p": 1.0, "occluder_p": 0.0},
    }
    for kind, changes in kinds.items():
        vc = dataclasses.replace(view_config(cfg), **changes)
        source = RotationViewSource(
            models, class_ids, first.K, first.width, first.height, vc, sensor_depth_noise(cfg), obj_weights=weights
        )
        batch = rotation_collate([*RotationViewSet(source, class_ids, views * len(wanted), seed=seed, fixed=True)])
        source.close()
        R = rotation_6d_to_matrix(branch(batch["images"], batch["boxes"], batch["labels"]).float()).numpy()
        labels, R_gt = batch["labels"].numpy(), batch["R"].numpy().astype(np.float64)
        out[kind] = {}
        for c in wanted:
            sel = labels == class_ids.index(c) + 1
            err = rotation_error_sym_deg(R[sel].astype(np.float64), R_gt[sel], models[c].symmetry_transformations())
            out[kind][names[c]] = float(np.median(err))
        print(f"{kind}: " + ", ".join(f"{n} {e:.1f}" for n, e in out[kind].items()), file=sys.stderr)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", required=True, help="a synthetic dataset (uni6d synth)")
    ap.add_argument("--splits", nargs="+", default=["train_pbr", "test"])
    ap.add_argument("--scenes", type=int, default=40, help="scenes read per split")
    ap.add_argument("--frames-per-scene", type=int, default=3)
    ap.add_argument("--xyz", help="an XYZ branch (uni6d train --step xyz checkpoint or weights/xyz_lite.pth)")
    ap.add_argument("--objects", nargs="+", default=["duck", "mug", "bunny"])
    ap.add_argument("--views", type=int, default=120, help="rendered views per object and kind")
    ap.add_argument("--seed", type=int, default=123)
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    names = open_dataset(args.data, split=args.splits[0]).info.obj_names
    lines = ["| split | object | n | " + " | ".join(f"{a}-{b} deg" for a, b in zip(TILT_BINS, TILT_BINS[1:])) + " |"]
    lines.append("|---|---|---:|" + "---:|" * (len(TILT_BINS) - 1))
    for split in args.splits:
        for obj, t in scene_tilts(Path(args.data) / split, args.scenes, args.frames_per_scene).items():
            share = np.histogram(t, bins=TILT_BINS)[0] / len(t)
            lines.append(
                f"| {split} | {names.get(obj, obj)} | {len(t)} | " + " | ".join(f"{s:.0%}" for s in share) + " |"
            )
    print("Tilt of the model's +z from the support normal (share of GT instances):\n\n" + "\n".join(lines))
    if args.xyz:
        errors = branch_errors(args.xyz, args.data, args.objects, args.views, args.seed)
        print(f"\nMedian rotation error (deg) of {args.xyz}, {args.views} rendered views per object:\n")
        print("| views | " + " | ".join(args.objects) + " |")
        print("|---|" + "---:|" * len(args.objects))
        for kind, row in errors.items():
            print(f"| {kind} | " + " | ".join(f"{row[o]:.1f}" for o in args.objects) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
