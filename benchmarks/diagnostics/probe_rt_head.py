"""Is a trained step-2 network's RT head alive? Activation statistics on test crops.

A head that outputs one pose per class (the collapse found in the study, docs/benchmarks.md)
shows it here before any evaluation: its ReLU units output 0 for every input ("dead") and its
6D rotation outputs do not vary between the instances of a class. For each layer of the RT head
(:class:`uni6d.models.pose.RTHead`) this prints, over the GT-box crops of the first ``--frames``
frames of a split:

- ``zero``: the share of the layer's outputs that are exactly 0 (ReLU off);
- ``live``: the units (channels for the convs) that are non-zero for at least one crop;
- ``sd``: the standard deviation of the outputs over all crops and positions;
- ``crop_sd``: the standard deviation over the crops, averaged over the outputs: how much the
  layer's output changes with its input (0: the same output for every crop);

and for the predictor the root mean square of its weights and the median spread of the rotation across the instances of each class (the
angle of each estimate from the class's chordal mean rotation, degrees; the GT rotations of the
lite test split spread 110-123 degrees).

    python benchmarks/diagnostics/probe_rt_head.py --checkpoint weights/study/uni6dv2_lite.pth --data outputs/repro/data
    python benchmarks/diagnostics/probe_rt_head.py --checkpoint outputs/repro/runs/v2/last.pth --frames 8 --json out.json
    python benchmarks/diagnostics/probe_rt_head.py --checkpoint CKPT --data DATA --fresh-head   # the backbone's features

Works for Uni6Dv2 and Uni6D checkpoints (both have ``rt_head``; Uni6D pools the GT boxes).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

import numpy as np
import torch
from rotation_probes import LAYERS, rt_head_layers, untrained

from uni6d.data import open_dataset, select_frames
from uni6d.evaluation.oracle import gt_detections
from uni6d.inference.pose import PoseCheckpoint, estimate_frame, load_pose_checkpoint
from uni6d.metrics.pose_errors import rotation_spread
from uni6d.models.build import build_pose_network


def _fresh_rt_head(pose: PoseCheckpoint) -> PoseCheckpoint:
    """The checkpoint's network with a newly initialised RT head (seed 0), everything else kept."""
    torch.manual_seed(0)
    model = build_pose_network(pose.cfg, len(pose.class_ids))
    trained = {k: v for k, v in pose.model.state_dict().items() if not k.startswith("rt_head.")}
    missing, unexpected = model.load_state_dict(trained, strict=False)
    assert all(k.startswith("rt_head.") for k in missing) and not unexpected
    return dataclasses.replace(pose, model=model.eval())


def probe(
    checkpoint: str | Path,
    data: str | Path,
    split: str = "test",
    frames: int = 4,
    fresh_head: bool = False,
    start: bool = False,
) -> dict:
    """The statistics of the module docstring, as a dict (``layers``, ``spread_deg``, ``crops``);
    ``fresh_head``: of a newly initialised RT head on the checkpoint's features; ``start``: of
    the network the checkpoint's config starts from (:func:`untrained`)."""
    pose = load_pose_checkpoint(checkpoint)
    if start:
        pose = untrained(checkpoint, pose)
    elif fresh_head:
        pose = _fresh_rt_head(pose)
    head = pose.model.rt_head
    outputs: dict[str, list[torch.Tensor]] = {name: [] for name in LAYERS}
    hooks = []
    for name, layer in rt_head_layers(head).items():
        hooks.append(layer.register_forward_hook(lambda m, i, o, name=name: outputs[name].append(o.detach().float())))
    dataset = open_dataset(data, split=split)
    rotations: dict[int, list[np.ndarray]] = {}
    try:
        with torch.no_grad():
            for frame in map(dataset.load_frame, select_frames(dataset.frame_ids(), frames, "first")):
                est = estimate_frame(pose, frame, gt_detections(frame))
                for obj_id, R in zip(est.obj_ids.tolist(), est.R):
                    rotations.setdefault(int(obj_id), []).append(R)
    finally:
        for h in hooks:
            h.remove()
    layers = {}
    for name, chunks in outputs.items():
        if not chunks:
            raise SystemExit(f"{checkpoint}: the RT head never ran on {frames} frames of {split!r} (no instances)")
        x = torch.cat(chunks)  # (crops, units) or (crops, channels, h, w)
        per_unit = x.transpose(0, 1).reshape(x.shape[1], -1)
        layers[name] = {
            "zero": round(float((x == 0).float().mean()), 4),
            "live": int((per_unit != 0).any(dim=1).sum()),
            "units": int(x.shape[1]),
            "sd": round(float(x.std()), 5),
            "crop_sd": round(float(x.std(dim=0).mean()), 5),
        }
    several = {k: v for k, v in rotations.items() if len(v) >= 2}
    spread = {str(k): round(v, 2) for k, v in rotation_spread(several).items()}
    crops = sum(len(v) for v in rotations.values())
    predictor_rms = float(head.predictor.weight.detach().float().pow(2).mean().sqrt())
    return {
        "checkpoint": str(checkpoint),
        "split": split,
        "frames": frames,
        "crops": crops,
        "layers": layers,
        "spread_deg": spread,
        "predictor_rms": round(predictor_rms, 6),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--checkpoint", required=True, help="a step-2 checkpoint (training or exported)")
    parser.add_argument("--data", required=True, help="the dataset folder")
    parser.add_argument("--split", default="test", help="split (default test)")
    parser.add_argument("--frames", type=int, default=4, help="frames probed (default 4)")
    parser.add_argument(
        "--fresh-head",
        action="store_true",
        help="probe a newly initialised RT head on the checkpoint's RoI features instead (does the "
        "backbone still vary with the crop?)",
    )
    parser.add_argument(
        "--untrained",
        action="store_true",
        help="probe the network the checkpoint's config starts from instead (random weights, the "
        "backbone from its model.pretrained)",
    )
    parser.add_argument("--json", help="also write the statistics here")
    args = parser.parse_args(argv)
    for flag, path in (("--checkpoint", args.checkpoint), ("--data", args.data)):
        if not Path(path).exists():
            raise SystemExit(f"{flag} {path}: not found")
    if args.frames < 1:
        raise SystemExit(f"--frames must be >= 1, got {args.frames}")
    stats = probe(args.checkpoint, args.data, args.split, args.frames, args.fresh_head, args.untrained)
    print(f"{stats['checkpoint']}: {stats['crops']} crops of {stats['frames']} {stats['split']} frames")
    for name, s in stats["layers"].items():
        print(
            f"  {name:6s} zero {s['zero']:.3f}  live {s['live']:4d} / {s['units']:4d}  sd {s['sd']:.4f}  "
            f"crop_sd {s['crop_sd']:.4f}"
        )
    print(f"  predictor weight rms {stats['predictor_rms']:.5f}")
    print("  rotation spread per object (deg): " + ", ".join(f"{k}: {v}" for k, v in stats["spread_deg"].items()))
    if args.json:
        tmp = Path(args.json).with_suffix(".tmp")
        tmp.write_text(json.dumps(stats, indent=1) + "\n")
        tmp.replace(args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
