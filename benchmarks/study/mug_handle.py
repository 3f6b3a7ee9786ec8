"""Is the mug's turn about its axis in the frame? Rotation error against the handle's visible pixels.

The ``lite`` mug (obj 3) is a cylinder with a handle. Its listed symmetries are none, so ADD(S)
scores it with ADD, but once the handle is hidden (behind the body, another object, or out of the
mask) its turn about its own axis is in neither the depth nor the colours. This script counts,
for every GT mug instance of the evaluated frames, the visible pixels of the handle, and splits
the rotation error and ADD < 0.1 d of evaluations by that count (issue 23's mug shortfall).

A pixel counts as handle when it lies in the instance's visible mask, has depth, and its
back-projected point, mapped into the model frame by the GT pose, lies within 4 mm of the
handle's surface: the mesh's surface farther than ``--handle-mm`` from the body's axis (the
model's z through the body centre; the body's radius is ~41 mm, the handle reaches ~80 mm), so
sensor noise on the body and flying pixels off it do not count. The body axis is read off the
model (:func:`body_axis`).

::

    python benchmarks/study/mug_handle.py --data /tmp/lite [NAME=]EVAL_DIR ...   # dirs of uni6d evaluate --out

Each EVAL_DIR's ``results.json`` names its split and frames; per instance it holds the rotation
error and ADD. Prints one markdown table: per evaluation and handle bin, the instances, the
median rotation error and the share within 0.1 d.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import trimesh
from scipy.spatial import cKDTree

from uni6d.data.detect import open_dataset

MUG = 3
BINS = ((0, 0, "hidden (0 px)"), (1, 19, "1-19 px"), (20, 10**9, ">= 20 px"))


def body_axis(points_m: np.ndarray) -> tuple[np.ndarray, float]:
    """The body's axis point (x, y) in the model frame (m) and its radius, from points spread
    evenly over the surface (not the mesh vertices, which crowd on the handle's curves): the
    body spans the x range, and its centre is the end of the y range that leaves the fewest points
    outside the radius (the handle's)."""
    x0, x1 = points_m[:, 0].min(), points_m[:, 0].max()
    radius = (x1 - x0) / 2.0
    y0, y1 = points_m[:, 1].min(), points_m[:, 1].max()
    centres = [np.array([(x0 + x1) / 2.0, y0 + radius]), np.array([(x0 + x1) / 2.0, y1 - radius])]
    outside = [(np.linalg.norm(points_m[:, :2] - c, axis=1) > radius + 1e-3).mean() for c in centres]
    return centres[int(np.argmin(outside))], float(radius)


def handle_surface(model, handle_m: float) -> cKDTree:
    """A dense sample of the handle's surface (surface points farther than ``handle_m`` from the
    body's axis, :func:`body_axis`)."""
    mesh = trimesh.Trimesh(model.vertices, model.faces, process=False)
    pts, _ = trimesh.sample.sample_surface(mesh, 100_000, seed=0)
    centre, _ = body_axis(pts)
    return cKDTree(pts[np.linalg.norm(pts[:, :2] - centre, axis=1) > handle_m])


def handle_pixels(frame, inst, handle: cKDTree, tol_m: float = 0.004) -> int:
    """Visible handle pixels of one GT instance: pixels of its visible mask with depth whose
    back-projected point, in the model frame under the GT pose, lies within ``tol_m`` of the
    handle's surface (sensor noise and flying pixels off the object do not count)."""
    ys, xs = np.nonzero(inst.mask_visib & (frame.depth_m > 0))
    if not len(xs):
        return 0
    z = frame.depth_m[ys, xs].astype(np.float64)
    K = frame.K
    cam = np.stack([(xs - K[0, 2]) * z / K[0, 0], (ys - K[1, 2]) * z / K[1, 1], z], axis=1)
    model = (cam - inst.t_m2c.reshape(1, 3)) @ inst.R_m2c  # x_m = R^T (x_c - t)
    return int((handle.query(model)[0] < tol_m).sum())


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", required=True)
    ap.add_argument("--handle-mm", type=float, default=48.0, help="distance from the body axis that is handle")
    ap.add_argument("evals", nargs="+", help="folders of uni6d evaluate --out, each as DIR or NAME=DIR")
    args = ap.parse_args(argv)
    counts: dict[tuple[str, str, int], int] = {}  # (split, frame_id, gt_id) -> handle px
    datasets: dict[str, object] = {}
    model = handle = None  # the mug and its handle's surface, the same in every split: built once
    rows = []
    for arg in args.evals:
        name, _, ev = arg.rpartition("=")
        r = json.loads((Path(ev) / "results.json").read_text())
        split = r["split"]
        mugs = [i for i in r["instances"] if i["obj_id"] == MUG]
        if split not in datasets:
            datasets[split] = open_dataset(args.data, split=split)
        ds = datasets[split]
        if handle is None:
            model = ds.models()[MUG]
            handle = handle_surface(model, args.handle_mm / 1000.0)
        for m in mugs:
            key = (split, m["frame_id"], int(m["gt_id"]))
            if key not in counts:
                frame = ds.load_frame(m["frame_id"])
                counts[key] = handle_pixels(frame, frame.instances[key[2]], handle)
        diameter = model.diameter
        label = f"{name or Path(ev).name} ({split}, {r['oracle'] or 'step-1 detections'}, refine {r['refine']})"
        for lo, hi, shown in BINS:
            sel = [m for m in mugs if lo <= counts[(split, m["frame_id"], int(m["gt_id"]))] <= hi]
            if not sel:
                continue
            re = np.array([180.0 if m["missed"] else m["re_deg"] for m in sel])
            within = np.mean([not m["missed"] and m["add_m"] < 0.1 * diameter for m in sel])
            rows.append(f"| {label} | {shown} | {len(sel)} | {np.median(re):.1f} | {100 * within:.1f} % |")
    print("| evaluation | handle visible | mug instances | median RE (deg) | ADD < 0.1 d |\n|---|---|---:|---:|---:|")
    print("\n".join(rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
