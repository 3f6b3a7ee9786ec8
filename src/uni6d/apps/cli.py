"""The ``uni6d`` command line.

    uni6d demo [--out DIR] [--quick] [--skip-train | --checkpoints SEG POSE] [--xyz-branch PATH|none]
    uni6d demo --geometry [--out DIR] [--size H W] [--seed N] [--estimates N]
    uni6d data check PATH [--split S] [--max-frames N]
    uni6d data export-gt PATH [--split S] --out FILE.json
    uni6d data export-coco PATH [--split S] --out FILE.json [--image-root DIR] [--full-masks]
    uni6d train --step seg --config PRESET_OR_YAML --out DIR [--data PATH] [--set k=v ...] [--resume]
    uni6d train --step pose [--method uni6dv2|uni6d] --config PRESET_OR_YAML --out DIR [--data PATH]
                [--seg-checkpoint FILE] [--set k=v ...] [--resume]
    uni6d train --step xyz --config PRESET_OR_YAML --out DIR [--data PATH] [--set k=v ...] [--resume]
    uni6d evaluate --step seg --checkpoint FILE --out DIR [--data PATH] [--split S] [--max-frames N]
    uni6d evaluate --step pose --checkpoint FILE --out DIR [--seg-checkpoint FILE] [--oracle none|masks|depth]
                [--refine none|icp|fit] [--rotation-from rt|abc] [--data PATH] [--split S] [--max-frames N]
    uni6d predict --checkpoint FILE [--seg-checkpoint FILE] --out DIR [--refine none|icp|fit] [--rotation-from rt|abc]
                  (--data PATH [--split S] [--max-frames N] | --rgb F|DIR --depth F|DIR --camera JSON)
    uni6d benchmark --checkpoint FILE [--seg-checkpoint FILE] [--uni6d-checkpoint FILE] --data PATH
                    [--split S] [--frames N] [--size H W] [--device D] [--precision P] [--write FILE.md]
    uni6d live --checkpoint FILE [--seg-checkpoint FILE] (--realsense [SERIAL] | --bag FILE | --data PATH
               | --rgb DIR --depth DIR --camera JSON) [--out DIR] [--show] [--max-frames N] [--refine none|icp|fit]
               [--rotation-from rt|abc]
    uni6d export --checkpoint FILE --out FILE [--format pth|onnx] [--half]
    uni6d synth [--preset {tiny,demo,lite,lite_hard}] [--set KEY=VALUE] --out DIR [--models DIR --unit mm] [--workers N] [--seed S]

Every sub-command is a thin shell over a library call; user mistakes exit with status 2 and a
one-line message, never a traceback.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence
from pathlib import Path

__all__ = ["main", "build_parser"]


def _add_refine_flag(parser: argparse.ArgumentParser, prefix: str = "", needs_models: bool = False) -> None:
    """``--refine``, the post-processing choices of :data:`uni6d.refine.REFINEMENTS`."""
    from uni6d.refine import REFINEMENTS

    models = "; needs the CAD models (--models, else --data's, else the training dataset's)" if needs_models else ""
    parser.add_argument(
        "--refine",
        choices=REFINEMENTS,
        default="none",
        help=f"{prefix}post-processing on the masked depth, labelled as its own row: icp = point-to-plane ICP from "
        f"the network's pose, fit = the depth fit [ours] (a training-free rotation search, then ICP){models} "
        "(default none: the method)",
    )


def _add_rotation_from_flag(parser: argparse.ArgumentParser, prefix: str = "") -> None:
    """``--rotation-from``, the pose sources of :data:`uni6d.inference.abc_fit.ROTATION_SOURCES`."""
    from uni6d.inference.abc_fit import ROTATION_SOURCES

    parser.add_argument(
        "--rotation-from",
        choices=ROTATION_SOURCES,
        default="rt",
        help=f"{prefix}where the pose comes from: rt = the network's own pose (default: the method), abc = "
        "post-processing [ours], the rotation of a RANSAC rigid fit of the abc head's map to the masked depth "
        "(the translation stays the network's), labelled as its own row; needs a network trained with its abc "
        "head; runs before --refine",
    )


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of the `uni6d` command (one sub-parser per sub-command)."""
    parser = argparse.ArgumentParser(prog="uni6d", description="RGB-D 6D object pose estimation (Uni6Dv2, Uni6D).")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    demo = sub.add_parser("demo", help="the README's main job: generate frames, train both steps, evaluate, report")
    demo.add_argument("--out", default="outputs/demo", help="output folder (default outputs/demo)")
    demo.add_argument(
        "--quick", action="store_true", help="the same path on the tiny presets (about a minute; numbers mean nothing)"
    )
    demo.add_argument(
        "--skip-train",
        action="store_true",
        help="evaluate OUT/seg/final.pth and OUT/pose/final.pth as they are (no training)",
    )
    demo.add_argument(
        "--checkpoints",
        nargs=2,
        metavar=("SEG", "POSE"),
        help="evaluate these step-1 and step-2 checkpoints (no training)",
    )
    demo.add_argument(
        "--xyz-branch",
        metavar="PATH|none",
        default="auto",
        help="the XYZ rotation branch grafted onto step 2 before it is evaluated (default: the published "
        "weights/xyz_lite.pth onto the network the full demo trains; none: the RT head's rotation)",
    )
    demo.add_argument(
        "--geometry",
        action="store_true",
        help="instead: the preprocessing + metrics demo on an exact ray-cast scene (seconds)",
    )
    demo.add_argument("--size", nargs=2, type=int, metavar=("H", "W"), help="--geometry: image size (default 480 640)")
    demo.add_argument("--seed", type=int, help="--geometry: random seed (default 0)")
    demo.add_argument("--estimates", type=int, help="--geometry: simulated estimates per object (default 200)")

    data = sub.add_parser("data", help="inspect and convert datasets (BOP, YCB-Video, LineMOD)")
    data_sub = data.add_subparsers(dest="data_command", required=True, metavar="DATA_COMMAND")
    check = data_sub.add_parser("check", help="validate a dataset folder; exit 1 on errors")
    check.add_argument("path", help="dataset folder (format auto-detected) or BOP split folder")
    check.add_argument("--split", help="split name (default: test / keyframe)")
    check.add_argument("--max-frames", type=int, help="read at most N evenly spaced frames")
    export = data_sub.add_parser("export-gt", help="write every frame's id, K and poses (metres) as JSON")
    export.add_argument("path", help="dataset folder (format auto-detected) or BOP split folder")
    export.add_argument("--split", help="split name (default: test / keyframe)")
    export.add_argument("--out", required=True, help="output JSON file")
    coco = data_sub.add_parser("export-coco", help="write COCO instance annotations (pycocotools-readable)")
    coco.add_argument("path", help="dataset folder (format auto-detected) or BOP split folder")
    coco.add_argument("--split", help="split name (default: test / keyframe)")
    coco.add_argument("--out", required=True, help="output JSON file")
    coco.add_argument("--image-root", help="also write the RGB images there; file_name is relative to it")
    coco.add_argument("--full-masks", action="store_true", help="segment full silhouettes, not visible masks")
    coco.add_argument("--min-visib-fract", type=float, default=0.0, help="skip instances less visible than this")

    train = sub.add_parser(
        "train",
        help="train step 1 (seg), step 2 (pose) or step 2's XYZ rotation branch on rendered views (xyz); "
        "runs under torchrun for DDP",
    )
    train.add_argument(
        "--step",
        choices=("seg", "pose", "xyz"),
        required=True,
        help="which step to train (xyz: pre-train the XYZ rotation branch of a pose config with "
        "model.rotation: xyz_branch, e.g. --config lite_xyz; then --step pose --set model.xyz_init=OUT/final.pth)",
    )
    train.add_argument(
        "--method",
        choices=("uni6dv2", "uni6d"),
        help="pose: Uni6Dv2 step 2 or the one-network Uni6D baseline (default: the config's)",
    )
    train.add_argument("--seg-checkpoint", help="pose: the step-1 checkpoint the pose model is paired with")
    train.add_argument("--config", required=True, help="preset name (tiny, lite, ycbv, lm) or a YAML file")
    train.add_argument("--out", required=True, help="run folder: checkpoints, logs, resolved config")
    train.add_argument("--data", help="dataset folder (default: the config's data.path; tiny generates its own)")
    train.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a config value, e.g. --set optim.lr=0.01 (repeatable)",
    )
    train.add_argument("--resume", action="store_true", help="continue the run in --out exactly")

    evaluate = sub.add_parser(
        "evaluate",
        help="evaluate a trained step (seg: COCO box/mask AP and mIoU; pose: ADD-S / ADD(S) AUC and accuracy)",
    )
    evaluate.add_argument("--step", choices=("seg", "pose"), required=True, help="which step to evaluate")
    evaluate.add_argument("--seg-checkpoint", help="pose: the step-1 checkpoint (Uni6Dv2 without an oracle)")
    evaluate.add_argument(
        "--oracle",
        choices=("none", "masks", "depth"),
        default="none",
        help="pose: 'masks' = GT boxes and masks, 'depth' = also the noiseless depth (default none)",
    )
    evaluate.add_argument("--device", default="cpu", help="pose: cpu, cuda or auto (default cpu)")
    evaluate.add_argument("--min-score", type=float, default=0.3, help="pose: detections scored below are dropped")
    _add_refine_flag(evaluate, prefix="pose: ")
    _add_rotation_from_flag(evaluate, prefix="pose: ")
    evaluate.add_argument("--precision", choices=("fp32", "bf16", "fp16"), default="fp32", help="pose: default fp32")
    evaluate.add_argument(
        "--backend",
        choices=("torch", "onnxruntime"),
        default="torch",
        help="pose: run the networks with PyTorch (default) or exported to ONNX with onnxruntime (CPU, fp32)",
    )
    evaluate.add_argument("--checkpoint", required=True, help="a checkpoint written by uni6d train")
    evaluate.add_argument("--out", required=True, help="output folder for the tables")
    evaluate.add_argument("--data", help="dataset folder (default: the one the checkpoint was trained on)")
    evaluate.add_argument(
        "--split", help="split (default: the config's data.val_split on its data, else the reader's default)"
    )
    evaluate.add_argument("--max-frames", type=int, default=0, help="evaluate N evenly spaced frames (0 = all)")

    predict = sub.add_parser("predict", help="poses of a frame, a folder of frames or a dataset split: JSON + overlays")
    predict.add_argument("--checkpoint", required=True, help="the step-2 (or Uni6D) checkpoint")
    predict.add_argument(
        "--seg-checkpoint", help="the step-1 checkpoint (Uni6Dv2; default: the one it was trained with)"
    )
    predict.add_argument("--out", required=True, help="output folder: predictions.json and overlays/")
    predict.add_argument("--data", help="a dataset folder (any supported format)")
    predict.add_argument("--split", help="its split (default: the reader's default)")
    predict.add_argument("--max-frames", type=int, default=0, help="N evenly spaced frames of the split (0 = all)")
    predict.add_argument("--rgb", help="an RGB image or a folder of them")
    predict.add_argument("--depth", help="the matching 16-bit depth PNG or folder (paired by file name)")
    predict.add_argument("--camera", help="camera JSON: 'K' (3x3) or fx, fy, cx, cy")
    predict.add_argument("--depth-scale", type=float, default=0.001, help="metres per depth unit (default 0.001 = mm)")
    predict.add_argument("--models", help="BOP models folder for the overlays (default: the training dataset's)")
    predict.add_argument("--device", default="cpu", help="cpu, cuda or auto (default cpu)")
    predict.add_argument("--precision", choices=("fp32", "bf16", "fp16"), default="fp32", help="default fp32")
    predict.add_argument(
        "--backend",
        choices=("torch", "onnxruntime"),
        default="torch",
        help="run the networks with PyTorch (default) or exported to ONNX with onnxruntime (CPU, fp32)",
    )
    predict.add_argument(
        "--min-score", type=float, default=0.3, help="detections scored below are dropped (default 0.3)"
    )
    predict.add_argument("--no-overlays", action="store_true", help="write only predictions.json")
    _add_refine_flag(predict, needs_models=True)
    _add_rotation_from_flag(predict)

    bench = sub.add_parser("benchmark", help="speed per stage (SPEC §5) of Uni6Dv2 and the Uni6D baseline in one run")
    bench.add_argument("--checkpoint", help="a step-2 checkpoint (Uni6Dv2, or a Uni6D one)")
    bench.add_argument("--seg-checkpoint", help="its step-1 checkpoint (default: the one recorded at training time)")
    bench.add_argument("--uni6d-checkpoint", help="a Uni6D checkpoint timed in the same run")
    bench.add_argument("--data", required=True, help="dataset folder whose frames are timed")
    bench.add_argument("--split", help="split (default: the reader's default)")
    bench.add_argument("--frames", type=int, default=50, help="timed frames (default 50)")
    bench.add_argument("--warmup", type=int, default=5, help="untimed warm-up calls (default 5)")
    bench.add_argument("--size", nargs=2, type=int, metavar=("H", "W"), help="resize the frames (SPEC §5: 480 640)")
    bench.add_argument("--device", default="cpu", help="cpu, cuda or auto (default cpu)")
    bench.add_argument("--precision", choices=("fp32", "bf16", "fp16"), default="fp32", help="default fp32")
    bench.add_argument(
        "--backend",
        nargs="+",
        choices=("torch", "onnxruntime"),
        default=["torch"],
        help="time the networks with these backends (default torch; both: onnxruntime vs PyTorch)",
    )
    bench.add_argument("--min-score", type=float, default=0.3, help="detections scored below are dropped")
    bench.add_argument("--write", help="append the report to this Markdown file (e.g. docs/benchmarks.md)")

    export = sub.add_parser("export", help="write a trained checkpoint for inference only (weights, config, classes)")
    export.add_argument("--checkpoint", required=True, help="a step-1, step-2 or Uni6D training checkpoint")
    export.add_argument("--out", required=True, help="the exported file (.pth or .onnx)")
    export.add_argument(
        "--format",
        choices=("pth", "onnx"),
        default="pth",
        help="pth: a uni6d checkpoint without training state; onnx: the network as an ONNX graph "
        "for onnxruntime (step 1, step 2 or Uni6D)",
    )
    export.add_argument(
        "--size",
        nargs=2,
        type=int,
        metavar=("H", "W"),
        help="--format onnx of step 1 or Uni6D: the image size the graph takes (the camera's)",
    )
    export.add_argument("--half", action="store_true", help="store the weights as fp16 (half the size; fp32 on load)")

    live = sub.add_parser("live", help="run the estimator frame by frame on a RealSense camera, a recording or frames")
    live.add_argument("--checkpoint", required=True, help="the step-2 (or Uni6D) checkpoint")
    live.add_argument("--seg-checkpoint", help="the step-1 checkpoint (Uni6Dv2; default: the one it was trained with)")
    live.add_argument(
        "--realsense", nargs="?", const="", metavar="SERIAL", help="a RealSense camera (default: the first)"
    )
    live.add_argument("--bag", help="a RealSense recording (.bag or .db3), played as a stream")
    live.add_argument("--data", help="a dataset folder played as a recorded stream")
    live.add_argument("--split", help="its split (default: the reader's default)")
    live.add_argument("--rgb", help="a folder of RGB images (with --depth and --camera), played in name order")
    live.add_argument("--depth", help="the matching 16-bit depth PNGs (paired by file name)")
    live.add_argument("--camera", help="camera JSON: 'K' (3x3) or fx, fy, cx, cy")
    live.add_argument("--depth-scale", type=float, default=0.001, help="metres per depth unit of --depth (default mm)")
    live.add_argument("--max-frames", type=int, default=0, help="stop after N frames (0 = the whole stream)")
    live.add_argument("--out", help="write the overlays to DIR/overlays/")
    live.add_argument("--show", action="store_true", help="show the overlays in a window (needs an OpenCV with a GUI)")
    live.add_argument("--models", help="BOP models folder for the overlays (default: the training dataset's)")
    live.add_argument("--device", default="cpu", help="cpu, cuda or auto (default cpu)")
    live.add_argument("--precision", choices=("fp32", "bf16", "fp16"), default="fp32", help="default fp32")
    live.add_argument(
        "--backend",
        choices=("torch", "onnxruntime"),
        default="torch",
        help="run the networks with PyTorch (default) or exported to ONNX with onnxruntime (CPU, fp32)",
    )
    live.add_argument("--min-score", type=float, default=0.3, help="detections scored below are dropped (default 0.3)")
    _add_refine_flag(live, needs_models=True)
    _add_rotation_from_flag(live)

    synth = sub.add_parser(
        "synth", help="generate the synthetic RGB-D benchmark (BOP format; resumes an interrupted run)"
    )
    # the names of uni6d.synth.generate.SYNTH_PRESETS, spelled out so `uni6d --help` imports nothing heavy
    synth.add_argument(
        "--preset",
        choices=("tiny", "demo", "lite", "lite_hard"),
        default="lite",
        help="dataset size (default lite; lite_hard adds the hard domain's three splits to lite)",
    )
    synth.add_argument("--out", required=True, help="output folder (new, empty, or an interrupted run to resume)")
    synth.add_argument("--models", help="folder of PLY/OBJ meshes to use instead of the default objects")
    synth.add_argument(
        "--unit", choices=("m", "cm", "mm"), help="length unit of the --models meshes (required with it)"
    )
    synth.add_argument("--workers", type=int, default=1, help="worker processes (default 1)")
    synth.add_argument("--seed", type=int, help="dataset seed (default: the preset's)")
    synth.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a config value over the preset's, e.g. hard.appearance.hue_shift_deg=0 or "
        "depth_noise.quantisation=disparity (keys: uni6d.synth.generate.SynthConfig; repeatable)",
    )
    return parser


def _run_data(args: argparse.Namespace) -> int:
    from uni6d.data.check import check_dataset
    from uni6d.data.detect import detect_format, open_dataset
    from uni6d.data.export import export_ground_truth

    if args.data_command == "check":
        report = check_dataset(args.path, split=args.split, max_frames=args.max_frames, progress=sys.stderr.isatty())
        print(report.to_text())
        return 0 if report.ok else 1
    fmt = detect_format(args.path)[0]
    dataset = open_dataset(args.path, split=args.split)
    if args.data_command == "export-coco":
        from uni6d.data.coco import export_coco

        summary = export_coco(
            dataset,
            args.out,
            image_root=args.image_root,
            use_visible_masks=not args.full_masks,
            min_visib_fract=args.min_visib_fract,
            progress=sys.stderr.isatty(),
        )
        print(
            f"wrote {args.out}: {summary['n_images']} images, {summary['n_annotations']} annotations, "
            f"{summary['n_categories']} categories ({summary['n_skipped_empty']} empty masks skipped)"
        )
        return 0
    record = export_ground_truth(dataset, args.out, progress=sys.stderr.isatty(), fmt=fmt)
    n_inst = sum(len(f["instances"]) for f in record["frames"])
    print(f"wrote {args.out}: {len(record['frames'])} frames, {n_inst} instances ({fmt}, split {dataset.split})")
    return 0


def _pose_summary(record: dict) -> str:
    """One line of an evaluation record: pooled AUCs, mean accuracy, instances and misses."""
    p, m = record["pooled"], record["mean_of_objects"]
    return (
        f"ADD-S AUC {p['add_s_auc']:.1f}, ADD(S) AUC {p['add_or_add_s_auc']:.1f} (pooled); ADD(S) < 0.1d "
        f"{m['add_or_add_s_acc']:.1f} (mean of objects); {p['n_instances']} instances, {p['n_missed']} missed"
    )


def _run_demo(args: argparse.Namespace) -> int:
    if args.geometry:
        from uni6d.apps.geometry_demo import format_report, run_demo

        if args.quick or args.skip_train or args.checkpoints or args.xyz_branch != "auto":
            raise ValueError(
                "--geometry runs no network: --quick, --skip-train, --checkpoints and --xyz-branch do not apply"
            )
        if args.size and min(args.size) < 64:
            raise ValueError(f"--size: the demo image must be at least 64x64 pixels, got {args.size[0]}x{args.size[1]}")
        if args.estimates is not None and args.estimates < 1:
            raise ValueError(f"--estimates must be >= 1, got {args.estimates}")
        size = args.size or (480, 640)
        result = run_demo(
            args.out,
            height=size[0],
            width=size[1],
            seed=0 if args.seed is None else args.seed,
            n_estimates=200 if args.estimates is None else args.estimates,
        )
        print(format_report(result))
        return 0
    from uni6d.apps.demo import format_summary, run_pipeline_demo

    for flag, value in (("--size", args.size), ("--seed", args.seed), ("--estimates", args.estimates)):
        if value is not None:
            raise ValueError(f"{flag} goes with --geometry")
    summary = run_pipeline_demo(
        args.out,
        mode="quick" if args.quick else "full",
        checkpoints=args.checkpoints,
        skip_train=args.skip_train,
        progress=sys.stderr.isatty(),
        xyz_branch=None if args.xyz_branch == "none" else args.xyz_branch,
    )
    print(format_summary(summary))
    return 0


def _load_config(cls: type, kind: str, args: argparse.Namespace, overrides: list[str]):
    """The training config of --config and the overrides; an error in a --set value names it."""
    from uni6d.config import ConfigError, load_config

    try:
        return load_config(cls, kind, args.config, overrides)
    except ConfigError as exc:
        given = [o for o in args.overrides if exc.key and o.split("=", 1)[0].strip() == exc.key.split("[")[0]]
        if not given:  # an override that does not parse or names no key: the --set that fails alone
            for item in args.overrides:
                try:
                    load_config(cls, kind, args.config, [item])
                except ConfigError:
                    given = [item]
                    break
        raise ConfigError(f"--set {given[-1]}: {exc}" if given else str(exc), key=exc.key) from None


def _check_step1_checkpoint(path: str) -> None:
    """--seg-checkpoint is a step-1 checkpoint (read now, before any data is made or trained)."""
    from uni6d.engine.checkpoint import load_checkpoint

    try:
        task = (load_checkpoint(path).get("extra_state") or {}).get("task")
    except ValueError as exc:
        raise ValueError(f"--seg-checkpoint {exc}") from None
    if task != "seg":
        raise ValueError(
            f"--seg-checkpoint {path}: a {task or 'non-uni6d'} checkpoint, expected a step-1 (seg) one "
            "written by uni6d train --step seg"
        )


def _check_run_folder(out: Path, resume: bool) -> None:
    """--out and --resume agree with what the folder holds (checked before anything is written)."""
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out} exists and is not a folder")
    if resume and not (out / "last.pth").is_file():
        raise ValueError(f"--resume: {out} holds no last.pth to continue from; run without --resume to start it")
    if not resume and (out / "last.pth").exists():
        raise ValueError(
            f"--out {out} already holds a run (last.pth): add --resume to continue it, or choose another --out"
        )


def _run_train(args: argparse.Namespace) -> int:
    import shutil

    from uni6d.config import PoseConfig, SegConfig
    from uni6d.engine.distributed import cleanup
    from uni6d.files import missing_folders

    # every check first: a refused value leaves nothing behind (the tiny presets generate data)
    if args.step == "seg":
        from uni6d.engine.seg_task import run_seg_training as run

        if args.method or args.seg_checkpoint:
            raise ValueError("--method and --seg-checkpoint belong to --step pose")
        cfg = _load_config(SegConfig, "seg", args, list(args.overrides))
    elif args.step == "xyz":
        from uni6d.engine.xyz_task import run_xyz_training as run

        if args.method or args.seg_checkpoint:
            raise ValueError("--method and --seg-checkpoint belong to --step pose")
        cfg = _load_config(PoseConfig, "pose", args, list(args.overrides))
        if cfg.model.rotation != "xyz_branch":
            raise ValueError(
                f"--step xyz trains the XYZ rotation branch, but --config {args.config} has model.rotation "
                f"{cfg.model.rotation!r}: use a config with model.rotation: xyz_branch (e.g. lite_xyz) or "
                "--set model.rotation=xyz_branch"
            )
    else:
        from uni6d.engine.pose_task import run_pose_training as run

        overrides = list(args.overrides)
        if args.method:
            overrides.insert(0, f"method={args.method}")
        if args.seg_checkpoint:
            if not os.path.isfile(args.seg_checkpoint):
                raise ValueError(f"--seg-checkpoint {args.seg_checkpoint}: no such file")
            _check_step1_checkpoint(args.seg_checkpoint)
            overrides.insert(0, f"seg_checkpoint={os.path.abspath(args.seg_checkpoint)}")
        cfg = _load_config(PoseConfig, "pose", args, overrides)
    out = Path(args.out)
    _check_run_folder(out, args.resume)
    if args.data is not None and not Path(args.data).exists():
        raise ValueError(f"--data {args.data}: no such file or folder")
    data = os.path.abspath(args.data) if args.data else None  # the checkpoints record it: from any folder
    created = missing_folders(out)
    try:
        if not (data or cfg.data.path):  # the tiny presets train on frames generated for the run
            from uni6d.apps.demo import generate_tiny_data

            data = generate_tiny_data(out, cfg.train.seed, cfg.train.device)
        extra = {}
        if args.step in ("pose", "xyz"):  # rendered training views get the synthetic benchmark's sensor noise
            from uni6d.apps.demo import render_depth_noise, sensor_depth_noise

            extra["depth_noise"] = (sensor_depth_noise if args.step == "xyz" else render_depth_noise)(cfg)
        result = run(cfg, args.out, data_path=data, resume=args.resume, progress=sys.stderr.isatty(), **extra)
    except (ValueError, TypeError, OSError):
        if created and os.environ.get("RANK", "0") == "0" and not (out / "last.pth").exists():
            shutil.rmtree(created[0], ignore_errors=True)  # a refused run leaves no half-made folder
        raise
    finally:
        cleanup()
    if result.final_checkpoint and os.environ.get("RANK", "0") == "0":  # rank 0 reports under torchrun
        last = {k: round(float(v), 4) for k, v in (result.losses or {}).items()}
        print(f"trained {result.iterations} iterations in {result.elapsed_s:.0f} s; final losses {last}")
        print(f"checkpoint: {result.final_checkpoint}")
    return 0


def _run_evaluate(args: argparse.Namespace) -> int:
    from uni6d.evaluation.seg import evaluate_seg_checkpoint

    _check_checkpoint_flags(args)
    if args.max_frames < 0:
        raise ValueError(f"--max-frames must be >= 0 (0 = all), got {args.max_frames}")
    if args.data is None:
        _recorded_data(args.checkpoint)

    if args.step == "pose":
        from uni6d.evaluation.pose import evaluate_checkpoint

        record = evaluate_checkpoint(
            args.checkpoint,
            args.out,
            data_path=args.data,
            split=args.split,
            seg_checkpoint=args.seg_checkpoint,
            oracle=args.oracle,
            max_frames=args.max_frames,
            device=args.device,
            precision=args.precision,
            min_score=args.min_score,
            refine=args.refine,
            rotation_from=args.rotation_from,
            backend=args.backend,
            progress=sys.stderr.isatty(),
        )
        print(f"oracle {args.oracle}: " + _pose_summary(record))
        print(f"wrote {args.out}/tables.md, tables.csv, results.json, {record['bop_results']} and curves.png")
        return 0
    if args.seg_checkpoint or args.oracle != "none":
        raise ValueError("--seg-checkpoint and --oracle belong to --step pose")
    if args.rotation_from != "rt":
        raise ValueError("--rotation-from belongs to --step pose")
    record = evaluate_seg_checkpoint(
        args.checkpoint,
        args.out,
        data_path=args.data,
        split=args.split,
        max_frames=args.max_frames,
        progress=sys.stderr.isatty(),
    )
    s = record["summary"]
    print(
        f"{s['n_images']} images: box AP {s['box_ap']:.1f}, mask AP {s['mask_ap']:.1f}, mask AP50 "
        f"{s['mask_ap50']:.1f}, mIoU {s['miou_mean_of_objects']:.1f} (mean of objects)"
    )
    print(f"wrote {args.out}/seg_results.md and seg_results.json")
    return 0


def _recorded_data(checkpoint: str) -> str:
    """The dataset a checkpoint was trained on (its config's data.path), when it is still there."""
    from uni6d.engine.checkpoint import read_checkpoint_config, resolve_recorded_path

    recorded = str((read_checkpoint_config(checkpoint).get("data") or {}).get("path") or "")
    if not recorded:
        raise ValueError(f"{checkpoint} records no dataset (published weights carry none): give --data PATH")
    path = resolve_recorded_path(checkpoint, recorded)
    if not Path(path).exists():
        raise ValueError(f"{checkpoint}: its config's data.path {recorded!r} does not exist; pass --data")
    return path


def _load_estimator(
    args: argparse.Namespace,
    path: str | None = None,
    seg_only_for_uni6dv2: bool = False,
    backend: str | None = None,
    data_models: dict | None = None,
):
    """The estimator of ``path`` (default --checkpoint) with --seg-checkpoint, else the step-1
    checkpoint recorded at training (predict, live, benchmark); returns it and the step-2 checkpoint.
    A Uni6D checkpoint given --seg-checkpoint is an error, unless ``seg_only_for_uni6dv2`` (the
    benchmark times a Uni6Dv2 and a Uni6D checkpoint with one --seg-checkpoint). ``data_models``:
    the --data dataset's models when the caller has already read them with its frames."""
    from uni6d.inference.estimator import PoseEstimator
    from uni6d.inference.pose import load_pose_checkpoint, recorded_seg_checkpoint

    path = path or args.checkpoint
    _check_checkpoint_flags(args)
    pose = load_pose_checkpoint(path)
    _check_rotation_from(args, pose, path)
    seg_path = args.seg_checkpoint
    if not seg_path and pose.needs_detections:
        seg_path = recorded_seg_checkpoint(pose, path)
    if seg_only_for_uni6dv2 and not pose.needs_detections:
        seg_path = None
    # predict and live have --refine and --rotation-from, the benchmark times the method
    refine = getattr(args, "refine", "none")
    rotation_from = getattr(args, "rotation_from", "rt")
    # the abc fit decodes its map with the boxes the checkpoint records, else with the models'
    needs_models = refine != "none" or (rotation_from != "rt" and any(o not in pose.objects for o in pose.class_ids))
    estimator = PoseEstimator.from_checkpoints(
        seg_path,
        path,
        device=args.device,
        precision=args.precision,
        min_score=args.min_score,
        refine=refine,
        models=_refine_models(args, pose, data_models) if needs_models else None,
        backend=backend or args.backend,
        rotation_from=rotation_from,
    )
    return estimator, pose


def _check_rotation_from(args: argparse.Namespace, pose, checkpoint: str) -> None:
    """--rotation-from abc on a network without an abc head: refused before anything else loads."""
    if getattr(args, "rotation_from", "rt") == "abc" and getattr(pose.model, "abc_head", None) is None:
        raise ValueError(
            f"--rotation-from abc needs a network with an abc head; {checkpoint} ({pose.method}) has none "
            "(trained with model.abc: false): use --rotation-from rt"
        )


def _refine_models(args: argparse.Namespace, pose, data_models: dict | None = None) -> dict:
    """The CAD models --refine (and --rotation-from abc) need: --models, else the --data dataset's
    (``data_models`` when already read, so the dataset is not opened twice), else the training
    dataset's, else the point clouds the checkpoint carries."""
    from uni6d.data.detect import open_dataset
    from uni6d.models3d import load_bop_models

    if args.models:
        return load_bop_models(args.models)
    if data_models:
        return data_models
    for data, split in ((args.data, args.split), (pose.cfg.data.path, pose.cfg.data.train_split)):
        if data and Path(data).exists():
            try:
                return open_dataset(data, split=split).models()
            except (ValueError, OSError):
                pass
    if pose.objects:
        return dict(pose.objects)
    flag = f"--refine {args.refine}" if getattr(args, "refine", "none") != "none" else "--rotation-from abc"
    raise ValueError(f"{flag} needs the object models: pass --models DIR (a BOP models folder)")


def _check_checkpoint_flags(args: argparse.Namespace) -> None:
    """The checkpoint files the flags name exist (before anything slow runs)."""
    for flag in ("checkpoint", "seg_checkpoint", "uni6d_checkpoint"):
        value = getattr(args, flag, None)
        if value and not Path(value).is_file():
            raise ValueError(f"--{flag.replace('_', '-')} {value}: no such file")


def _overlay_models(args: argparse.Namespace, checkpoint: str, pose, models: dict, names: dict) -> tuple[dict, dict]:
    """The object models and names the overlays draw: --models, else the --data dataset's, else
    the ones the checkpoint carries (``pose.objects``), else the training dataset's; none: one
    warning line."""
    from uni6d.data.detect import open_dataset

    if args.models:
        from uni6d.models3d import load_bop_models

        return load_bop_models(args.models), names
    if models:
        return models, names
    stored = pose.objects
    if stored:
        return stored, names or {i: m.name for i, m in stored.items()}
    data = pose.cfg.data.path
    if data:
        try:
            dataset = open_dataset(data, split=pose.cfg.data.train_split)
            return dataset.models(), names or dict(dataset.info.obj_names)
        except (ValueError, OSError):
            pass
    where = f"and its training data {data} is not here" if data else "and records no training data"
    print(
        f"uni6d {args.command}: warning: the overlays show labels only, without model points, boxes or axes: "
        f"{checkpoint} carries no object models {where}; pass --models DIR (a BOP models folder)",
        file=sys.stderr,
    )
    return {}, names


def _frames_of(args: argparse.Namespace, check: bool = False):
    """(frames, total, models, names) of --data or --rgb/--depth/--camera; ``check``: read every
    file pair once now, so that a bad one fails before the networks load."""

    from uni6d.apps.predict import frames_from_files
    from uni6d.data.detect import open_dataset
    from uni6d.data.subset import select_frames

    if args.data is not None:
        dataset = open_dataset(args.data, split=args.split)
        ids = select_frames(dataset.frame_ids(), args.max_frames or None)
        return (dataset.load_frame(i) for i in ids), len(ids), dataset.models(), dict(dataset.info.obj_names)
    files = frames_from_files(args.rgb, args.depth, args.camera, depth_scale=args.depth_scale)
    if check:
        files.check()
    return files, len(files), {}, {}


def _run_predict(args: argparse.Namespace) -> int:
    from uni6d.apps.predict import predict_frames

    from_files = [args.rgb, args.depth, args.camera]
    if (args.data is None) == all(v is None for v in from_files) or (args.data is None and None in from_files):
        raise ValueError("give either --data PATH, or --rgb, --depth and --camera together")
    if args.max_frames < 0:
        raise ValueError(f"--max-frames must be >= 0 (0 = all), got {args.max_frames}")
    if args.models is not None and not Path(args.models).is_dir():
        raise ValueError(f"--models {args.models}: no such folder")
    _check_checkpoint_flags(args)
    frames, total, models, names = _frames_of(args, check=True)  # the inputs first, then the networks
    estimator, pose = _load_estimator(args, data_models=models)
    if not args.no_overlays:
        models, names = _overlay_models(args, args.checkpoint, pose, models, names)
    record = predict_frames(
        estimator,
        frames,
        args.out,
        models=models,
        names=names,
        overlays=not args.no_overlays,
        total=total,
        progress=sys.stderr.isatty(),
    )
    n = sum(len(f["poses"]) for f in record["frames"])
    print(
        f"{record['n_frames']} frames, {n} poses ({record['method_label']}, {args.precision}); wrote "
        f"{args.out}/predictions.json" + ("" if args.no_overlays else f" and {args.out}/overlays/")
    )
    return 0


def _run_live(args: argparse.Namespace) -> int:
    from uni6d.apps.streams import RealSenseStream, run_stream
    from uni6d.evaluation.pose import method_label

    sources = [args.realsense is not None, args.bag is not None, args.data is not None, args.rgb is not None]
    if sum(sources) != 1 or (args.rgb is not None and (args.depth is None or args.camera is None)):
        raise ValueError("give one source: --realsense [SERIAL], --bag FILE, --data PATH, or --rgb/--depth/--camera")
    if args.out is None and not args.show:
        raise ValueError("give --out DIR (overlays written there) and/or --show")
    estimator, pose = _load_estimator(args)
    models, names = {}, {}
    if args.realsense is not None or args.bag is not None:
        frames = RealSenseStream(path=args.bag, serial=args.realsense or None, max_frames=args.max_frames)
    else:
        frames, _, models, names = _frames_of(args, check=True)  # a bad image file fails before any overlay
    models, names = _overlay_models(args, args.checkpoint, pose, models, names)
    try:
        stats = run_stream(
            estimator,
            frames,
            out_dir=args.out,
            models=models,
            names=names,
            show=args.show,
            progress=sys.stderr.isatty(),
        )
    except ImportError as exc:  # pyrealsense2 (an optional dependency) is missing
        raise ValueError(str(exc)) from exc
    print(
        f"live ({method_label(estimator)}, {args.precision}, {estimator.device}, {args.backend}): {stats.summary()}"
        + (f"; overlays in {args.out}/overlays/" if args.out else "")
    )
    return 0 if stats.frames else 1


def _run_benchmark(args: argparse.Namespace) -> int:

    from uni6d.apps.benchmark import resize_frame, run_benchmark
    from uni6d.data.detect import open_dataset
    from uni6d.data.subset import select_frames

    if not args.checkpoint and not args.uni6d_checkpoint:
        raise ValueError("give --checkpoint (Uni6Dv2 or Uni6D) and/or --uni6d-checkpoint")
    _check_checkpoint_flags(args)
    estimators = {}
    for path in (args.checkpoint, args.uni6d_checkpoint):
        for backend in dict.fromkeys(args.backend):
            if path:
                estimator, _ = _load_estimator(args, path, seg_only_for_uni6dv2=True, backend=backend)
                name = estimator.method if len(args.backend) == 1 else f"{estimator.method} ({backend})"
                estimators[name] = estimator
    dataset = open_dataset(args.data, split=args.split)
    ids = select_frames(dataset.frame_ids(), args.frames)
    frames = [dataset.load_frame(i) for i in ids]
    if args.size:
        frames = [resize_frame(f, tuple(args.size)) for f in frames]
    command = "uni6d " + " ".join(sys.argv[1:]) if sys.argv and sys.argv[0].endswith("uni6d") else ""
    print(
        run_benchmark(
            estimators, frames, warmup=args.warmup, write=args.write, command=command, progress=sys.stderr.isatty()
        )
    )
    if args.write:
        print(f"appended to {args.write}")
    return 0


def _run_export(args: argparse.Namespace) -> int:
    from uni6d.engine.checkpoint import export_weights

    if args.format == "onnx":
        from uni6d.inference.onnx import export_checkpoint_onnx

        if args.half:
            raise ValueError("--half goes with --format pth (the ONNX graph is fp32)")
        (out, *extra), task = export_checkpoint_onnx(args.checkpoint, args.out, size=args.size)
        print(f"wrote {out} ({task}; {out.stat().st_size / 1e6:.1f} MB; checked against PyTorch with onnxruntime)")
        for branch in extra:
            print(f"wrote {branch} (its XYZ rotation branch, fed the masked windows of the detections; checked)")
        return 0
    if args.size:
        raise ValueError("--size goes with --format onnx")
    _check_checkpoint_flags(args)
    if Path(args.out).exists() and Path(args.out).resolve() == Path(args.checkpoint).resolve():
        raise ValueError(f"--out {args.out} is the source checkpoint (--checkpoint); choose another file")
    out = export_weights(args.checkpoint, args.out, half=args.half)
    before, after = Path(args.checkpoint).stat().st_size, out.stat().st_size
    print(f"wrote {out} ({after / 1e6:.1f} MB; {args.checkpoint}: {before / 1e6:.1f} MB)")
    return 0


def _run_synth(args: argparse.Namespace) -> int:
    from uni6d.synth.generate import CONFIG_FILE, generate_dataset, synth_preset

    if (args.models is None) != (args.unit is None):
        raise ValueError("--models and --unit go together (e.g. --models meshes/ --unit mm)")
    config = synth_preset(args.preset, seed=args.seed)
    if args.set:
        import dataclasses

        from uni6d.config.core import ConfigError, apply_overrides
        from uni6d.synth.generate import SynthConfig

        try:
            config = apply_overrides(SynthConfig, dataclasses.asdict(config), args.set)
        except ConfigError as exc:
            raise ConfigError(f"--set: {exc}") from None
    objects = None
    if args.models is not None:
        from uni6d.synth.objects import load_object_folder

        objects = load_object_folder(args.models, unit=args.unit)
    try:
        summary = generate_dataset(
            args.out, config, objects=objects, workers=args.workers, progress=sys.stderr.isatty()
        )
    except KeyboardInterrupt:
        print("uni6d synth: interrupted; complete scenes are kept, rerun the same command to resume", file=sys.stderr)
        return 130
    print(summary.format())
    print(f"config: {summary.root / CONFIG_FILE}")
    return 0 if summary.complete else 1


def _silence_opencv_logging() -> None:
    """OpenCV logs its own warnings ("PNG input buffer is incomplete") to stderr; the error we
    raise for the file says it in one line. (libpng's own messages: :mod:`uni6d.data.image_io`.)"""
    import cv2

    try:
        cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_SILENT)
    except AttributeError:  # an OpenCV without the utils.logging module
        cv2.setLogLevel(0)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``uni6d`` command; returns the exit status."""
    args = build_parser().parse_args(argv)
    _silence_opencv_logging()
    handlers = {
        "demo": _run_demo,
        "data": _run_data,
        "train": _run_train,
        "evaluate": _run_evaluate,
        "predict": _run_predict,
        "benchmark": _run_benchmark,
        "export": _run_export,
        "live": _run_live,
        "synth": _run_synth,
    }
    try:
        code = handlers[args.command](args)
    except (ValueError, TypeError, OSError) as exc:  # user mistakes; DatasetError is a ValueError
        message = " ".join(str(exc).split()) or type(exc).__name__  # one line, whatever the message
        print(f"uni6d {args.command}: error: {message}", file=sys.stderr)
        code = 2
    from uni6d.engine.distributed import exit_after_process_group

    exit_after_process_group(code)  # a torchrun rank leaves here, without the interpreter's teardown
    return code


if __name__ == "__main__":
    sys.exit(main())
