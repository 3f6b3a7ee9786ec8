"""How much of the rotation can a linear readout take from a step-2 network's RoI features?

The RT head regresses the rotation from the (R, W, 14, 14) RoI features. If those features carry
the rotation in a linearly readable form, a ridge regression from them to the 9 entries of the GT
rotation matrix, projected onto SO(3), beats the class's mean rotation on held-out crops; if it
does not, the head has to build that information first, and a short run cannot (the collapse in
docs/benchmarks.md, 2026-12-17). Per non-symmetric object this prints the median angle of the
test crops' rotations from the class's mean training rotation, and from the ridge readout at
several strengths.

Features: the input of the RT head (after the denoiser), average-pooled to 4x4 (W x 16 numbers)
and standardised per feature on the training crops; GT boxes and masks, the test-time crops.

    python benchmarks/diagnostics/probe_rotation_readout.py --checkpoint weights/study/uni6dv2_lite.pth --data outputs/repro/data
    # the backbone a run would start from, untrained heads (its config's model.pretrained):
    python benchmarks/diagnostics/probe_rotation_readout.py --checkpoint RUN/last.pth --data DATA --untrained
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch
from rotation_probes import ALPHAS, readout, untrained

from uni6d.data import open_dataset, select_frames
from uni6d.evaluation.oracle import gt_detections
from uni6d.inference.pose import PoseCheckpoint, estimate_frame, load_pose_checkpoint


def collect(pose: PoseCheckpoint, data: str | Path, split: str, frames: int):
    """(features (n, W*16), GT rotations (n, 9), obj_ids (n,)) of the GT crops of ``frames``
    frames spread evenly over ``split``."""
    pooled: list[np.ndarray] = []
    hook = pose.model.rt_head.register_forward_pre_hook(
        lambda m, args: pooled.append(torch.nn.functional.adaptive_avg_pool2d(args[0], 4).flatten(1).float().numpy())
    )
    dataset = open_dataset(data, split=split)
    ids = select_frames(dataset.frame_ids(), frames, "stride")
    X, Y, C = [], [], []
    try:
        with torch.no_grad():
            for frame_id in ids:
                frame = dataset.load_frame(frame_id)
                visible = [i for i in frame.instances if i.mask_visib is not None and i.mask_visib.any()]
                pooled.clear()
                est = estimate_frame(pose, frame, gt_detections(frame))
                if not pooled:
                    continue
                features = np.concatenate(pooled)
                for row, det in enumerate(est.det_index):
                    X.append(features[row])
                    Y.append(visible[det].R_m2c.reshape(-1))
                    C.append(visible[det].obj_id)
    finally:
        hook.remove()
    return np.array(X), np.array(Y), np.array(C)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--checkpoint", required=True, help="a step-2 checkpoint (Uni6Dv2)")
    parser.add_argument("--data", required=True, help="the dataset folder")
    parser.add_argument(
        "--untrained",
        action="store_true",
        help="rebuild the checkpoint's network from its config instead (random heads; the backbone "
        "from model.pretrained when the config names one)",
    )
    parser.add_argument("--train-split", default="train_pbr", help="crops the readout is fitted on (train_pbr)")
    parser.add_argument("--test-split", default="test", help="crops it is tested on (test)")
    parser.add_argument("--train-frames", type=int, default=200, help="frames of the training split (200)")
    parser.add_argument("--test-frames", type=int, default=60, help="frames of the test split (60)")
    parser.add_argument("--json", help="also write the numbers here")
    args = parser.parse_args(argv)
    for flag, path in (("--checkpoint", args.checkpoint), ("--data", args.data)):
        if not Path(path).exists():
            raise SystemExit(f"{flag} {path}: not found")
    pose = load_pose_checkpoint(args.checkpoint)
    if not pose.needs_detections:
        raise SystemExit(f"--checkpoint {args.checkpoint}: a {pose.method} checkpoint; this probe reads Uni6Dv2 crops")
    if args.untrained:
        pose = untrained(args.checkpoint, pose)
    info = open_dataset(args.data, split=args.test_split).info
    symmetric = set(info.symmetric()) if info.symmetric_ids else set()
    train = collect(pose, args.data, args.train_split, args.train_frames)
    test = collect(pose, args.data, args.test_split, args.test_frames)
    rows = readout(train, test, symmetric)
    print(
        f"{args.checkpoint}{' (untrained heads)' if args.untrained else ''}: {len(train[0])} training crops, "
        f"{len(test[0])} test crops, {train[0].shape[1]} features; median angle from the GT, degrees"
    )
    for obj, row in rows.items():
        ridge = ", ".join(f"alpha {a:g}: {row[f'ridge_{a:g}']}" for a in ALPHAS)
        print(
            f"  obj {obj} ({row['train']} / {row['test']} crops): mean rotation {row['mean_rotation']}; ridge {ridge}"
        )
    if args.json:
        tmp = Path(args.json).with_suffix(".tmp")
        tmp.write_text(json.dumps({str(k): v for k, v in rows.items()}, indent=1) + "\n")
        tmp.replace(args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
