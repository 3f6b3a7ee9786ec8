"""How many views until rotation is learned: the learning curve of issue 23 (Deliver 2).

Scores rotation on held-out **scene** crops (the ``lite`` test / test_far frames, GT boxes and
masks, the test-time crop of step 2: what the network meets in the pipeline, not the renders it
trained on) for

- every periodic checkpoint of ``uni6d train --step xyz`` runs (``--xyz RUN ...``): the XYZ
  rotation branch alone, against the views it has seen (iteration x batch);
- step-2 checkpoints (``--pose NAME=CKPT ...``): their rotation (the RT head's, or the branch's
  when the network has one) as single points at the crops they saw (``--pose-views``).

Per object: the median and p90 of the symmetry-aware rotation error (degrees,
:func:`uni6d.metrics.rotation_error_sym_deg`: the smallest angle to any symmetric equivalent of
the GT rotation, continuous symmetries in BOP's steps),
and the stage-A curve of the run's own held-out renders (its ``log.jsonl`` "eval" records) beside
it. Writes ``OUT.json``, ``OUT.md`` and ``OUT.png``::

    python benchmarks/study/rotation_curve.py --data /tmp/lite --splits test test_far --frames 40 \\
        --xyz /tmp/rot/xyz_lite --pose "lite PoseNet (RT head)=weights/study/uni6dv2_lite.pth" \\
        --pose-views 43000 --out docs/images/rotation_curve
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import re
import sys
import time
from pathlib import Path

import numpy as np
import torch

from uni6d.config import PoseConfig, from_dict
from uni6d.data.detect import open_dataset
from uni6d.data.instance_inputs import build_instance_batch
from uni6d.data.pose_dataset import instance_crop_config
from uni6d.data.subset import select_frames
from uni6d.engine.checkpoint import load_checkpoint
from uni6d.engine.xyz_task import views_seen, xyz_curve
from uni6d.geometry import InputSpec, preprocess_frame
from uni6d.geometry.rotations import rotation_6d_to_matrix
from uni6d.inference.pose import load_pose_checkpoint
from uni6d.metrics import rotation_error_sym_deg
from uni6d.models.build import build_xyz_branch
from uni6d.models.pose.xyz_branch import XYZ_CHANNELS

_ITER = re.compile(r"iter_(\d+)\.pth$")


def scene_crops(data: str, splits: list[str], frames: int, cfg: PoseConfig, spec: InputSpec) -> dict:
    """The test-time crops (GT boxes and masks) of ``frames`` evenly spread frames per split."""
    inputs, boxes, obj_ids, R_gt = [], [], [], []
    crop_cfg = None
    for split in splits:
        ds = open_dataset(data, split=split)
        crop_cfg = crop_cfg or instance_crop_config(cfg, ds.info.name)
        for frame_id in select_frames(ds.frame_ids(), frames):
            frame = ds.load_frame(frame_id)
            shown = [i for i in frame.instances if i.mask_visib is not None and i.mask_visib.any()]
            filled, stack = preprocess_frame(frame.rgb, frame.depth_m, frame.K, spec)
            frame = dataclasses.replace(frame, instances=shown, depth_m=filled)
            batch = build_instance_batch(stack, frame, crop_cfg, None, False)
            for b in range(len(batch)):
                inputs.append(batch.inputs[b])
                boxes.append(batch.boxes_crop[b])
                inst = frame.instances[int(batch.indices[b])]
                obj_ids.append(inst.obj_id)
                R_gt.append(inst.R_m2c)
    h = max(x.shape[1] for x in inputs)
    w = max(x.shape[2] for x in inputs)
    padded = torch.zeros((len(inputs), inputs[0].shape[0], h, w))
    for i, x in enumerate(inputs):
        padded[i, :, : x.shape[1], : x.shape[2]] = x
    return {
        "inputs": padded,
        "channels": tuple(batch.channels),
        "boxes": torch.stack(boxes),
        "obj_ids": np.array(obj_ids),
        "R_gt": np.array(R_gt, np.float64),
    }


def errors_by_object(R_est: np.ndarray, crops: dict, models: dict, class_ids, names) -> dict:
    """Per object: the median and p90 symmetry-aware rotation error (deg), the share under 10 deg."""
    labels = np.array([class_ids.index(c) for c in crops["obj_ids"]])
    out = {}
    for k, c in enumerate(class_ids):
        sel = labels == k
        if sel.any():
            err = rotation_error_sym_deg(
                R_est[sel].astype(np.float64), crops["R_gt"][sel], models[c].symmetry_transformations()
            )
            out[names[c]] = {
                "median": float(np.median(err)),
                "p90": float(np.percentile(err, 90)),
                "under_10": float((err < 10).mean()),
                "n": int(sel.sum()),
            }
    return out


@torch.no_grad()
def branch_rotations(branch, crops: dict, class_ids) -> np.ndarray:
    idx = [crops["channels"].index(c) for c in XYZ_CHANNELS]
    labels = torch.tensor([class_ids.index(c) + 1 for c in crops["obj_ids"]])
    out = []
    for s in range(0, len(labels), 128):
        x = crops["inputs"][s : s + 128][:, idx]
        out.append(rotation_6d_to_matrix(branch(x, crops["boxes"][s : s + 128], labels[s : s + 128]).float()))
    return torch.cat(out).numpy()


@torch.no_grad()
def pose_rotations(pose, crops: dict) -> np.ndarray:
    model = pose.model
    labels = torch.tensor([pose.class_ids.index(c) + 1 for c in crops["obj_ids"]])
    out = []
    for s in range(0, len(labels), 32):
        x = crops["inputs"][s : s + 32]
        boxes = [b[None] for b in crops["boxes"][s : s + 32]]
        out.append(model(x, boxes, labels[s : s + 32], with_aux=False).R.float())
    return torch.cat(out).numpy()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", required=True)
    ap.add_argument("--splits", nargs="+", default=["test", "test_far"])
    ap.add_argument("--frames", type=int, default=40, help="frames per split (evenly spread)")
    ap.add_argument("--xyz", nargs="*", default=[], help="runs of uni6d train --step xyz")
    ap.add_argument("--pose", nargs="*", default=[], help="NAME=CKPT step-2 checkpoints (one point each)")
    ap.add_argument("--pose-views", type=float, default=43000, help="the crops the --pose networks saw")
    ap.add_argument("--every", type=int, default=1, help="score every n-th checkpoint of a run")
    ap.add_argument("--out", required=True, help="output path without suffix")
    args = ap.parse_args(argv)
    t0 = time.time()
    # the lite crop settings; the step-2 configs of the runs share them
    first_cfg = None
    for run in args.xyz:
        first_cfg = from_dict(PoseConfig, load_checkpoint(sorted(Path(run).glob("iter_*.pth"))[0])["config"])
        break
    poses = []
    for spec_arg in args.pose:
        name, _, path = spec_arg.partition("=")
        poses.append((name, load_pose_checkpoint(path)))
        first_cfg = first_cfg or poses[-1][1].cfg
    if first_cfg is None:
        ap.error("give at least one --xyz run or --pose checkpoint")
    ds = open_dataset(args.data, split=args.splits[0])
    models = ds.models()
    class_ids = list(ds.info.obj_ids)
    names = {c: ds.info.obj_names.get(c, str(c)) for c in class_ids}
    symmetric = ds.info.symmetric() if ds.info.symmetric_ids else ()
    full_spec = (poses[0][1].cfg if poses else first_cfg).input.spec()
    crops = scene_crops(args.data, args.splits, args.frames, first_cfg, full_spec)
    print(f"{len(crops['obj_ids'])} crops from {args.splits} in {time.time() - t0:.0f} s", file=sys.stderr)

    result: dict = {"data": args.data, "splits": args.splits, "frames_per_split": args.frames, "runs": {}, "points": {}}
    for run in args.xyz:
        every = sorted(Path(run).glob("iter_*.pth"), key=lambda p: int(_ITER.search(p.name).group(1)))
        ckpts = every[:: args.every] + ([every[-1]] if every and (len(every) - 1) % args.every else [])  # and the last
        curve = []
        for path in ckpts:
            ckpt = load_checkpoint(path)
            cfg = from_dict(PoseConfig, ckpt["config"])
            branch = build_xyz_branch(cfg.model, XYZ_CHANNELS, cfg.input.depth_divisor, len(class_ids)).eval()
            branch.load_state_dict(ckpt["model"])
            views = views_seen(ckpt)  # a warm-started run (model.xyz_init) counts its start's views too
            per = errors_by_object(branch_rotations(branch, crops, class_ids), crops, models, class_ids, names)
            curve.append({"views": views, "objects": per})
            print(
                f"{run} {views:>8d} views: " + ", ".join(f"{n} {v['median']:.1f}" for n, v in per.items()),
                file=sys.stderr,
            )
        # early runs logged the objects under their model names (obj_000001): read both
        by_model_name = {f"re_median/obj_{c:06d}": f"re_median/{n}" for c, n in names.items()}
        renders = [
            {
                "views": r["metrics"]["views_seen"],
                **{by_model_name.get(k, k): v for k, v in r["metrics"].items() if k.startswith("re_median/")},
            }
            for r in xyz_curve(run)
        ]
        result["runs"][str(run)] = {"scene": curve, "renders": renders}
    for name, pose in poses:
        per = errors_by_object(pose_rotations(pose, crops), crops, models, class_ids, names)
        result["points"][name] = {"views": args.pose_views, "objects": per}
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".json").write_text(json.dumps(result, indent=1))
    _plot(result, names, symmetric, out.with_suffix(".png"))
    out.with_suffix(".md").write_text(_markdown(result, names, symmetric))
    print(out.with_suffix(".md").read_text())
    return 0


def _plot(result: dict, names: dict, symmetric, path: Path) -> None:
    """Two panels, median rotation error against views seen: held-out scene crops (left) and the
    runs' own held-out renders (right); one colour per object, one line style per run, the
    step-2 checkpoints as crosses."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    objs = list(names.values())
    colors = dict(zip(objs, plt.cm.tab10(np.arange(len(objs)))))
    styles = ["-", "--", ":", "-."]
    fig, axes = plt.subplots(1, 2, figsize=(13, 5), sharey=True)
    for r, (run, data) in enumerate(result["runs"].items()):
        style = styles[r % len(styles)]
        for n in objs:
            sym = " (sym.)" if [c for c, m in names.items() if m == n][0] in symmetric else ""
            pts = [p for p in data["scene"] if n in p["objects"]]
            axes[0].plot(
                [p["views"] for p in pts],
                [p["objects"][n]["median"] for p in pts],
                style,
                marker="o",
                ms=3,
                color=colors[n],
                label=f"{n}{sym}" if r == 0 else None,
            )
            key = f"re_median/{n}"
            rend = [p for p in data["renders"] if key in p]
            axes[1].plot([p["views"] for p in rend], [p[key] for p in rend], style, marker="o", ms=3, color=colors[n])
        axes[0].plot([], [], style, color="k", label=f"run {Path(run).name}")
    for name, p in result["points"].items():
        for n in objs:
            if n in p["objects"]:
                axes[0].plot([p["views"]], [p["objects"][n]["median"]], "x", color=colors[n], ms=9, mew=2)
        axes[0].annotate(name, (p["views"], 165), fontsize=8)
    for ax, title in zip(
        axes, ("held-out scene crops (lite test + test_far, GT masks)", "the run's held-out rendered views")
    ):
        ax.axhline(10, color="grey", lw=0.8, ls="--")
        ax.set_xscale("log")
        ax.set_ylim(0, 180)
        ax.set_xlabel("training views seen")
        ax.set_title(title, fontsize=10)
    axes[0].set_ylabel("median rotation error, deg (symmetry-aware)")
    axes[0].legend(fontsize=7, ncol=2)
    fig.suptitle("Rotation learning curve of the XYZ branch (lines) and the lite PoseNet's RT head (x)")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _markdown(result: dict, names: dict, symmetric) -> str:
    objs = list(names.values())
    head = (
        "| network | views seen | "
        + " | ".join(f"**{n}**" if c in symmetric else n for c, n in names.items())
        + " |\n|---|---:|"
        + "---:|" * len(objs)
        + "\n"
    )
    rows = []
    for run, data in result["runs"].items():
        for p in data["scene"]:
            cells = [f"{p['objects'][n]['median']:.1f}" if n in p["objects"] else "" for n in objs]
            rows.append(f"| XYZ branch ({Path(run).name}) | {p['views']} | " + " | ".join(cells) + " |")
    for name, p in result["points"].items():
        cells = [f"{p['objects'][n]['median']:.1f}" if n in p["objects"] else "" for n in objs]
        rows.append(f"| {name} | {int(p['views'])} | " + " | ".join(cells) + " |")
    return head + "\n".join(rows) + "\n"


if __name__ == "__main__":
    raise SystemExit(main())
