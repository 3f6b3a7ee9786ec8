"""Can an RT head learn the rotation from frozen RoI features, and with which loss?

The study's RT heads output one rotation per class (docs/benchmarks.md, "The RT-head
collapse"), yet a ridge readout of the step-1 backbone's RoI features beats the class's mean
rotation on held-out crops. This probe separates the head from the features: it caches the RT
head's input (the (W, 14, 14) RoI features after the denoiser, GT boxes and masks) of one
network for the crops of ``--train-frames`` ``train_pbr`` frames, then trains fresh RT heads
(:class:`uni6d.models.pose.RTHead`) on those frozen features, the translation fixed at the GT,
with each rotation loss of ``--variants``:

- ``gs``: the paper's L_rt (Eq. 2, symmetry-aware, :func:`uni6d.losses.rt_loss`) of the
  Gram-Schmidt rotation of the 6D output; what the study trains;
- ``mse``: the squared error of the 6D output against the first two columns of the closest
  symmetric GT equivalent (an L2 regression of the rotation, like the ridge readout's); items
  of objects whose symmetry lists no transformation (ADD-S style) keep ``gs``;
- ``gs+mse``: the sum of both (``mse`` as an auxiliary term of L_rt).

Each variant is run with the plain head (the study's) and, with ``:norm``, the normalised one
(``model.rt_head_norm``). For every non-symmetric object it prints the median angle of the
estimates from the GT on the training crops, on held-out crops of other ``train_pbr`` frames
(same domain) and on ``test`` crops (sensor domain), beside the class's mean training rotation
and a ridge readout of the same features (pooled 4x4), and the spread of the estimates (deg;
~0: one rotation for every crop).

    python benchmarks/diagnostics/probe_head_on_features.py --checkpoint weights/study/uni6dv2_lite.pth \\
        --pretrained weights/seg_lite.pth --data outputs/repro/data --variants gs mse gs:norm mse:norm
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch
from rotation_probes import angle_deg, readout

from uni6d.data import open_dataset, select_frames
from uni6d.engine.pose_task import PoseObjects
from uni6d.evaluation.oracle import gt_detections
from uni6d.geometry import project_to_so3, rotation_6d_to_matrix
from uni6d.inference.pose import estimate_frame, load_pose_checkpoint
from uni6d.losses import closest_symmetric_gt, rt_loss
from uni6d.metrics.pose_errors import rotation_spread
from uni6d.models.build import build_pose_network
from uni6d.models.pose.heads import RTHead

LOSSES = ("gs", "mse", "gs+mse")


@dataclasses.dataclass
class Crops:
    """The cached RT-head inputs of a split's GT crops."""

    x: torch.Tensor  # (n, W, s, s) float32
    labels: torch.Tensor  # (n,) int64, 1..K
    R: torch.Tensor  # (n, 3, 3) GT model-to-camera rotations
    obj_ids: np.ndarray  # (n,)

    def take(self, idx) -> "Crops":
        return Crops(self.x[idx], self.labels[idx], self.R[idx], self.obj_ids[np.asarray(idx)])

    def pooled(self) -> np.ndarray:
        return torch.nn.functional.adaptive_avg_pool2d(self.x, 4).flatten(1).numpy()


def collect(pose, data: str | Path, split: str, frames: int, first: int = 0) -> tuple[Crops, np.ndarray]:
    """The RT-head inputs of the GT crops of ``frames`` frames of ``split`` spread evenly over
    its frames from the ``first``-th on; also the frame index of each crop."""
    seen: list[tuple[torch.Tensor, torch.Tensor]] = []
    hook = pose.model.rt_head.register_forward_pre_hook(lambda m, args: seen.append((args[0].float(), args[1])))
    dataset = open_dataset(data, split=split)
    ids = select_frames(dataset.frame_ids()[first:], frames, "stride")
    xs, labels, Rs, objs, frame_of = [], [], [], [], []
    try:
        with torch.no_grad():
            for n, frame_id in enumerate(ids):
                frame = dataset.load_frame(frame_id)
                visible = [i for i in frame.instances if i.mask_visib is not None and i.mask_visib.any()]
                seen.clear()
                est = estimate_frame(pose, frame, gt_detections(frame))
                if not seen:
                    continue
                x, lab = (torch.cat(t) for t in zip(*seen))
                for row, det in enumerate(est.det_index):
                    xs.append(x[row])
                    labels.append(lab[row])
                    Rs.append(torch.as_tensor(visible[det].R_m2c, dtype=torch.float32))
                    objs.append(visible[det].obj_id)
                    frame_of.append(n)
    finally:
        hook.remove()
    if not xs:
        raise SystemExit(f"{data}: no GT crops in {frames} frames of {split!r}")
    return Crops(torch.stack(xs), torch.stack(labels).long(), torch.stack(Rs), np.array(objs)), np.array(frame_of)


def _target_6d(objects: PoseObjects, k: torch.Tensor, R_pred: torch.Tensor, R_gt: torch.Tensor) -> torch.Tensor:
    """The first two columns of the GT equivalent closest to ``R_pred`` (L_rt's choice), (B, 6)."""
    t0 = torch.zeros(len(k), 3)
    with torch.no_grad():
        R_ref, _ = closest_symmetric_gt(
            objects.points[k], R_pred.detach(), t0, R_gt, t0, objects.sym_R[k], objects.sym_t[k]
        )
    return torch.cat([R_ref[:, :, 0], R_ref[:, :, 1]], dim=1)


def train_head(
    crops: Crops,
    objects: PoseObjects,
    loss: str,
    norm: bool,
    dims: dict,
    steps: int,
    batch: int,
    lr: float,
    seed: int = 0,
) -> tuple[RTHead, list[float]]:
    """A fresh RT head trained on the frozen crops with one rotation loss (AdamW, cosine lr)."""
    torch.manual_seed(seed)
    head = RTHead(crops.x.shape[1], dims["classes"], crops.x.shape[-1], dims["conv"], dims["fc"], norm=norm)
    opt = torch.optim.AdamW(head.parameters(), lr=lr, weight_decay=1e-4)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=lr, total_steps=steps, pct_start=0.05)
    gen = torch.Generator().manual_seed(seed)
    history = []
    head.train()
    for step in range(steps):
        idx = torch.randint(len(crops.labels), (batch,), generator=gen)
        labels, R_gt = crops.labels[idx], crops.R[idx]
        k = labels - 1
        rot6d, _ = head(crops.x[idx], labels)
        R = rotation_6d_to_matrix(rot6d)
        t0 = torch.zeros(batch, 3)
        terms = []
        if "gs" in loss or loss == "mse":
            per = rt_loss(
                objects.points[k],
                R,
                t0,
                R_gt,
                t0,
                objects.sym_R[k],
                objects.sym_t[k],
                use_nearest=objects.use_nearest[k],
                reduction="none",
            )
            if loss == "mse":  # ADD-S-style items only: they have no GT equivalent to regress
                per = per * objects.use_nearest[k]
            terms.append(per.mean())
        if "mse" in loss:
            regress = ~objects.use_nearest[k]
            err = ((rot6d - _target_6d(objects, k, R, R_gt)) ** 2).sum(1)
            terms.append((err * regress).sum() / max(1, int(regress.sum())))
        total = sum(terms)
        opt.zero_grad(set_to_none=True)
        total.backward()
        torch.nn.utils.clip_grad_norm_(head.parameters(), 10.0)
        opt.step()
        sched.step()
        history.append(float(total.detach()))
    return head.eval(), history


def evaluate(head: RTHead, crops: Crops, symmetric: set[int]) -> dict[int, dict]:
    """Per non-symmetric object: median angle from the GT and spread of the estimates (deg)."""
    with torch.no_grad():
        R = rotation_6d_to_matrix(
            torch.cat(
                [head(crops.x[s : s + 256], crops.labels[s : s + 256])[0] for s in range(0, len(crops.labels), 256)]
            )
        ).numpy()
    out = {}
    for obj in sorted(set(crops.obj_ids.tolist()) - symmetric):
        sel = np.flatnonzero(crops.obj_ids == obj)
        errors = angle_deg(R[sel], crops.R[sel].numpy())
        spread = rotation_spread({obj: list(R[sel])}).get(obj, float("nan")) if len(sel) >= 2 else float("nan")
        out[obj] = {"median_deg": round(float(np.median(errors)), 1), "spread_deg": round(float(spread), 2)}
    return out


def _mean_rotation_error(train: Crops, test: Crops, symmetric: set[int]) -> dict[int, float]:
    out = {}
    for obj in sorted(set(train.obj_ids.tolist()) - symmetric):
        mean_R = project_to_so3(train.R[train.obj_ids == obj].reshape(-1, 9).mean(0).numpy().reshape(3, 3))
        errors = angle_deg(mean_R, test.R[test.obj_ids == obj].numpy())
        out[obj] = round(float(np.median(errors)), 1) if len(errors) else float("nan")
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--checkpoint", required=True, help="a Uni6Dv2 step-2 checkpoint (its config and classes)")
    parser.add_argument("--data", required=True, help="the dataset folder")
    parser.add_argument(
        "--pretrained",
        default="",
        help="rebuild the checkpoint's network from its config with this model.pretrained (a step-1 "
        "checkpoint) and random heads: the features a run starts from",
    )
    parser.add_argument(
        "--untrained", action="store_true", help="rebuild it from its config with random weights (no --pretrained)"
    )
    parser.add_argument(
        "--variants", nargs="+", default=["gs", "mse"], help=f"LOSS[:norm] with LOSS in {LOSSES} (default: gs mse)"
    )
    parser.add_argument("--train-frames", type=int, default=300, help="train_pbr frames trained on (300)")
    parser.add_argument("--val-frames", type=int, default=60, help="held-out train_pbr frames (60)")
    parser.add_argument("--test-frames", type=int, default=60, help="test frames (60)")
    parser.add_argument("--steps", type=int, default=800, help="head training steps (800)")
    parser.add_argument("--batch", type=int, default=20, help="crops per step (20, the lite batch)")
    parser.add_argument("--lr", type=float, default=1e-3, help="peak AdamW lr (1e-3, the lite preset's)")
    parser.add_argument("--cache", help="cache the features here (a .pt file; reused when it exists)")
    parser.add_argument("--json", help="also write the numbers here")
    args = parser.parse_args(argv)
    for flag, path in (("--checkpoint", args.checkpoint), ("--data", args.data)):
        if not Path(path).exists():
            raise SystemExit(f"{flag} {path}: not found")
    if args.pretrained and not Path(args.pretrained).is_file():
        raise SystemExit(f"--pretrained {args.pretrained}: not found")
    variants = []
    for v in args.variants:
        loss, _, norm = v.partition(":")
        if loss not in LOSSES or norm not in ("", "norm"):
            raise SystemExit(f"--variants: {v!r} is not LOSS[:norm] with LOSS in {LOSSES}")
        variants.append((v, loss, norm == "norm"))

    pose = load_pose_checkpoint(args.checkpoint)
    if not pose.needs_detections:
        raise SystemExit(f"--checkpoint {args.checkpoint}: a {pose.method} checkpoint; this probe reads Uni6Dv2 crops")
    if args.pretrained or args.untrained:
        cfg = dataclasses.replace(pose.cfg, model=dataclasses.replace(pose.cfg.model, pretrained=args.pretrained))
        torch.manual_seed(0)
        pose = dataclasses.replace(pose, model=build_pose_network(cfg, len(pose.class_ids)).eval())
    if args.cache and Path(args.cache).is_file():
        cached = torch.load(args.cache, weights_only=False)
        train, val, test = (Crops(**c) for c in cached)
    else:
        pool, frame_of = collect(pose, args.data, "train_pbr", args.train_frames + args.val_frames)
        frames = np.unique(frame_of)
        held_out = frames[:: max(1, len(frames) // max(1, args.val_frames))][: args.val_frames]
        is_val = np.isin(frame_of, held_out)
        train, val = pool.take(np.flatnonzero(~is_val)), pool.take(np.flatnonzero(is_val))
        test, _ = collect(pose, args.data, "test", args.test_frames)
        if args.cache:
            tmp = Path(args.cache).with_suffix(".tmp")
            torch.save([dataclasses.asdict(c) for c in (train, val, test)], tmp)
            tmp.replace(args.cache)
    dataset = open_dataset(args.data, split="train_pbr")
    info = dataset.info
    symmetric = set(info.symmetric()) if info.symmetric_ids else set()
    objects = PoseObjects.from_models(dataset.models(), pose.class_ids, pose.cfg.loss.n_points, sorted(symmetric))
    head = pose.model.rt_head
    dims = {"classes": head.num_classes, "conv": head.convs[0][0].out_channels, "fc": head.predictor.in_features}

    rows: dict = {
        "crops": {"train": len(train.labels), "val": len(val.labels), "test": len(test.labels)},
        "mean_rotation": {},
        "ridge": {},
        "variants": {},
    }
    for split, crops in (("train", train), ("val", val), ("test", test)):
        rows["mean_rotation"][split] = _mean_rotation_error(train, crops, symmetric)
    for split, crops in (("val", val), ("test", test)):
        ridge = readout(
            (train.pooled(), train.R.reshape(-1, 9).numpy(), train.obj_ids),
            (crops.pooled(), crops.R.reshape(-1, 9).numpy(), crops.obj_ids),
            symmetric,
        )
        rows["ridge"][split] = {
            obj: min(v for key, v in r.items() if key.startswith("ridge_")) for obj, r in ridge.items()
        }
    print(
        f"{len(train.labels)} training crops, {len(val.labels)} held-out train_pbr crops, {len(test.labels)} test "
        f"crops; features {tuple(train.x.shape[1:])}; median angle from the GT (deg) per non-symmetric object"
    )
    for split in ("train", "val", "test"):
        print(f"  mean rotation, {split}: {rows['mean_rotation'][split]}")
    for split in ("val", "test"):
        print(f"  ridge readout (best strength), {split}: {rows['ridge'][split]}")
    for name, loss, norm in variants:
        start = time.perf_counter()
        trained, history = train_head(train, objects, loss, norm, dims, args.steps, args.batch, args.lr)
        result = {
            split: evaluate(trained, crops, symmetric)
            for split, crops in (("train", train), ("val", val), ("test", test))
        }
        result["loss_first_last"] = [round(float(np.mean(history[:20])), 4), round(float(np.mean(history[-20:])), 4)]
        rows["variants"][name] = result
        print(
            f"  {name}: loss {result['loss_first_last'][0]} -> {result['loss_first_last'][1]} "
            f"({time.perf_counter() - start:.0f} s)"
        )
        for split in ("train", "val", "test"):
            print(
                f"    {split}: "
                + ", ".join(f"{o}: {r['median_deg']} (spread {r['spread_deg']})" for o, r in result[split].items())
            )
    if args.json:
        tmp = Path(args.json).with_suffix(".tmp")
        tmp.write_text(json.dumps(rows, indent=1, default=str) + "\n")
        tmp.replace(args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
