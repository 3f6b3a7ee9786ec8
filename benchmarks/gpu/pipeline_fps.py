"""End-to-end FPS of Uni6Dv2 (step 1 + step 2) at 480x640 with a fixed number of instances per frame.

The GPU check's speed stage (``benchmarks/gpu/gpu_check.sh``), SPEC §5's protocol as
``uni6d benchmark`` runs it (batch 1, per-stage wall times that :class:`uni6d.PoseEstimator`
measures with CUDA synchronised, median / p10 / p90, FPS of the median total), for pairs of
presets with random weights (latency does not depend on the weights, only on how many instances
reach each stage):

    python benchmarks/gpu/pipeline_fps.py --data DIR --pairs ycbv:ycbv lite:lite --device cuda \
        --precision fp16 --instances 6 --frames 50 --write fps.md

Random weights give step 1 arbitrary scores, so two things hold the instance count at
``--instances`` as a trained detector on a frame of that many objects would: step 1's RoI heads
keep exactly that many boxes (``score_thresh`` 0, ``detections_per_img`` N), so its mask head runs
on N boxes, and its output is then replaced by the frame's GT instances repeated to N, so step 2
crops N real objects. The replacement is a precomputed lookup outside the timed network calls.
Frames are the dataset's, resized to ``--size`` (K scaled with them).
"""

from __future__ import annotations

import argparse
import datetime as dt
import sys
from collections.abc import Sequence

import cv2
import numpy as np
import torch

import uni6d.inference.estimator as estimator_module
from uni6d.apps.benchmark import format_report, resize_frame
from uni6d.config import PoseConfig, SegConfig, load_config
from uni6d.data.detect import open_dataset
from uni6d.data.pose_dataset import instance_crop_config
from uni6d.data.subset import select_frames
from uni6d.evaluation.oracle import gt_detections
from uni6d.inference.estimator import PoseEstimator
from uni6d.inference.pose import PoseCheckpoint
from uni6d.inference.seg import SegCheckpoint
from uni6d.metrics.timing import timing_spread
from uni6d.models.build import build_pose_network, build_seg_model
from uni6d.structures import Detections, RGBDFrame

__all__ = ["resize_detections", "repeat_detections", "random_estimator", "time_pipeline"]

STAGES = ("preprocess", "step1", "crop_mask", "step2", "total")


def resize_detections(dets: Detections, size: tuple[int, int], src_hw: tuple[int, int]) -> Detections:
    """``dets`` of an image of ``src_hw`` moved to one of ``size`` = (H, W): boxes scaled with the
    pixel-centre rule of :func:`uni6d.apps.benchmark.resize_frame`, masks resized nearest."""
    (h, w), (h0, w0) = size, src_hw
    sy, sx = h / h0, w / w0
    boxes = np.asarray(dets.boxes, np.float64) * np.array([sx, sy, sx, sy])
    masks = np.array([cv2.resize(m.astype(np.uint8), (w, h), interpolation=cv2.INTER_NEAREST) > 0 for m in dets.masks])
    return Detections(obj_ids=dets.obj_ids, scores=dets.scores, boxes=boxes, masks=masks.reshape(-1, h, w))


def repeat_detections(dets: Detections, n: int) -> Detections:
    """Exactly ``n`` detections: ``dets`` cycled (a frame of fewer objects) or cut."""
    if len(dets.obj_ids) == 0:
        raise ValueError("the frame has no GT instance to repeat")
    rows = np.arange(n) % len(dets.obj_ids)
    return Detections(
        obj_ids=np.asarray(dets.obj_ids)[rows],
        scores=np.asarray(dets.scores)[rows],
        boxes=np.asarray(dets.boxes)[rows],
        masks=np.asarray(dets.masks)[rows],
    )


def random_estimator(
    seg_preset: str, pose_preset: str, class_ids: Sequence[int], device: str, precision: str, instances: int
) -> PoseEstimator:
    """A Uni6Dv2 estimator of two presets with random weights, its step 1 keeping ``instances``
    boxes per frame."""
    torch.manual_seed(0)
    seg_cfg = load_config(SegConfig, "seg", seg_preset)  # model.pretrained "" in every preset: random weights
    pose_cfg = load_config(PoseConfig, "pose", pose_preset)
    ids = tuple(int(i) for i in class_ids)
    seg_model = build_seg_model(seg_cfg, num_classes=len(ids))
    seg_model.roi_heads.score_thresh = 0.0
    seg_model.roi_heads.detections_per_img = instances
    pose_model = build_pose_network(pose_cfg, len(ids))
    seg = SegCheckpoint(model=seg_model.eval(), cfg=seg_cfg, class_ids=ids)
    pose = PoseCheckpoint(model=pose_model.eval(), cfg=pose_cfg, class_ids=ids, crop_cfg=instance_crop_config(pose_cfg))
    return PoseEstimator(pose, seg, device=device, precision=precision, min_score=0.0)


def time_pipeline(
    estimator: PoseEstimator, frames: Sequence[RGBDFrame], dets: Sequence[Detections], warmup: int
) -> dict[str, dict[str, float]]:
    """Per stage :func:`timing_spread` (ms) of ``estimator.predict`` over ``frames`` after
    ``warmup`` untimed calls, step 1's output replaced by ``dets[i]`` (module docstring)."""
    real_detect = estimator_module.detect_frame
    current: list[Detections] = []

    def detect_then_replace(seg, frame, device, filled_depth_m=None):
        real_detect(seg, frame, device, filled_depth_m=filled_depth_m)  # the network's full cost
        return current[0]

    per_stage: dict[str, list[float]] = {}
    n_poses = []
    estimator_module.detect_frame = detect_then_replace
    try:
        for k in range(warmup + len(frames)):
            i = k % len(frames)
            current[:] = [dets[i]]
            f = frames[i]
            estimates = estimator.predict(f.rgb, f.depth_m, f.K)
            if k < warmup:
                continue
            n_poses.append(len(estimates))
            for stage, ms in (estimates[0].timings_ms if estimates else {}).items():
                per_stage.setdefault(stage, []).append(ms)
    finally:
        estimator_module.detect_frame = real_detect
    out = {stage: timing_spread(per_stage[stage]) for stage in STAGES if per_stage.get(stage)}
    out["n_poses"] = {"mean": float(np.mean(n_poses)) if n_poses else 0.0}
    return out


def main(argv: list[str] | None = None) -> str:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--data", required=True, help="dataset whose frames are timed (e.g. the lite data)")
    parser.add_argument("--split", default="test", help="its split (default test)")
    parser.add_argument(
        "--pairs",
        nargs="+",
        default=["ycbv:ycbv", "lite:lite"],
        help="SEG:POSE preset pairs (default ycbv:ycbv lite:lite)",
    )
    parser.add_argument("--frames", type=int, default=50, help="timed frames (default 50)")
    parser.add_argument("--warmup", type=int, default=10, help="untimed warm-up calls (default 10)")
    parser.add_argument("--size", nargs=2, type=int, default=[480, 640], metavar=("H", "W"), help="default 480 640")
    parser.add_argument("--instances", type=int, default=6, help="instances per frame (default 6)")
    parser.add_argument("--device", default="cuda", help="cuda or cpu (default cuda)")
    parser.add_argument("--precision", default="fp16", choices=("fp32", "bf16", "fp16"), help="default fp16")
    parser.add_argument("--goal-fps", type=float, default=60.0, help="the FPS each pair is checked against")
    parser.add_argument("--write", help="write the report to this Markdown file")
    args = parser.parse_args(argv)
    if args.instances < 1:
        raise SystemExit(f"--instances must be >= 1, got {args.instances}")
    torch.set_flush_denormal(True)
    size = (int(args.size[0]), int(args.size[1]))
    dataset = open_dataset(args.data, split=args.split)
    frames, dets = [], []
    for fid in select_frames(dataset.frame_ids(), args.frames):
        frame = dataset.load_frame(fid)
        gt = gt_detections(frame)
        if len(gt.obj_ids) == 0:
            continue
        dets.append(repeat_detections(resize_detections(gt, size, (frame.height, frame.width)), args.instances))
        frames.append(resize_frame(frame, size))
    if not frames:
        raise SystemExit(f"{args.data} [{args.split}] has no frame with a GT instance")
    class_ids = sorted(dataset.models())
    results = {}
    for pair in args.pairs:
        seg_preset, _, pose_preset = pair.partition(":")
        est = random_estimator(
            seg_preset, pose_preset or seg_preset, class_ids, args.device, args.precision, args.instances
        )
        name = f"uni6dv2 seg_{seg_preset} + pose_{pose_preset or seg_preset} ({est.seg.cfg.model.backbone})"
        results[name] = time_pipeline(est, frames, dets, args.warmup)
        total = results[name]["total"]["median"]
        print(f"{name}: {total:.1f} ms median total, {1e3 / total:.1f} FPS", flush=True)
        del est
        if torch.cuda.is_available():
            torch.cuda.empty_cache()
    device = torch.device(args.device)
    device_name = torch.cuda.get_device_name(device) if device.type == "cuda" else "CPU"
    header = {
        "date": dt.date.today().isoformat(),
        "Command": "`python benchmarks/gpu/pipeline_fps.py " + " ".join(sys.argv[1:] if argv is None else argv) + "`",
        "Device": f"{device} ({device_name}), torch {torch.__version__}",
        "Precision": args.precision,
        "Frames": f"{len(frames)} timed frames of {size[0]}x{size[1]} after {args.warmup} warm-up calls, batch 1, "
        f"{args.instances} instances per frame (random weights; step 1 keeps {args.instances} boxes, step 2 crops "
        "the frame's GT instances)",
    }
    # format_report's title names the command it was written for; this is the same protocol
    text = format_report(results, header).replace("`uni6d benchmark`", "`benchmarks/gpu/pipeline_fps.py`", 1)
    verdict = [
        f"- {n}: {1e3 / r['total']['median']:.1f} FPS end to end ({r['n_poses']['mean']:.1f} poses per frame), "
        f"goal {args.goal_fps:g}: " + ("met" if 1e3 / r["total"]["median"] >= args.goal_fps else "NOT met")
        for n, r in results.items()
    ]
    text += "\n" + "\n".join(verdict) + "\n"
    if args.write:
        with open(args.write, "w") as f:
            f.write(text)
    print(text, flush=True)
    return text


if __name__ == "__main__":
    main()
