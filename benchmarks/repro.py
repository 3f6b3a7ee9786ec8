"""Re-run the study of the paper's claims on the synthetic ``lite`` benchmark, from nothing, resumably.

    python benchmarks/repro.py --out outputs/repro                  # everything (many CPU hours)
    python benchmarks/repro.py --out outputs/repro --list           # the runs and what is done
    python benchmarks/repro.py --out outputs/repro --only v2 uni6d  # some runs (and their deps)
    python benchmarks/repro.py --out outputs/repro --report docs/results.md   # tables from what is done

What it does, in :data:`RUNS` order (the most informative comparisons first):

1. generates the ``lite`` frames into ``OUT/data`` (or uses ``--data``);
2. trains every run of :data:`RUNS` into ``OUT/runs/NAME`` with the ``lite`` presets plus the run's
   overrides (all with ``train.cpu_bf16=true``: bf16 autocast on the CPU, ~1.7x faster per step
   here; fp32 on a GPU, where the flag is ignored). A finished run (``final.pth``) is kept, an
   interrupted one resumes from its ``last.pth``, so the script can be stopped and rerun at will;
3. evaluates each run as its row needs (``OUT/runs/NAME/eval_EVAL``: the ``uni6d evaluate``
   outputs), skipping evaluations whose ``results.json`` exists;
4. once ``v2`` and ``uni6d`` are trained, times both in one ``uni6d benchmark`` run (SPEC §5,
   480x640, 50 test frames) into ``OUT/timing.md`` (Table 4);
5. with ``--report``, writes the tables of docs/results.md from whatever is finished.

A tqdm bar counts the stages (train and evaluate) of the selected runs. Step-2 runs train with
GT boxes and masks (the paper's recipe). Their "based on DT" rows use the step-1 run ``seg_rgbd``;
Uni6D uses its own detections.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass
from pathlib import Path

__all__ = ["Eval", "Run", "RUNS", "main"]


@dataclass(frozen=True)
class Eval:
    """One evaluation of a run: folder ``eval_NAME``, oracle, split, step-1 run for detections."""

    name: str
    oracle: str = "none"
    split: str = "test"
    seg: str = "seg_rgbd"


DET, GT = Eval("det"), Eval("gt", oracle="masks")
FAR_DET = Eval("far_det", split="test_far")


@dataclass(frozen=True)
class Run:
    """One training run: step, method, the overrides on top of the ``lite`` preset, evaluations."""

    name: str
    step: str = "pose"
    method: str = "uni6dv2"
    overrides: tuple[str, ...] = ()
    evals: tuple[Eval, ...] = (DET, GT)
    purpose: str = ""

    def config_overrides(self) -> list[str]:
        # last.pth and final.pth only: 21 runs keeping every periodic checkpoint would take ~40 GB
        return ["train.cpu_bf16=true", "train.keep_checkpoints=false", *self.overrides]


METHODS = {"v2": "uni6dv2", "uni6d": "uni6d"}
RUNS: tuple[Run, ...] = (
    Run("seg_rgbd", step="seg", evals=(Eval("test"),), purpose="step 1, RGB-D input (Tables 5-9 detections, Table 7)"),
    Run("v2", evals=(DET, GT, FAR_DET, Eval("det_uv", seg="seg_rgbd_uv")),
        purpose="Uni6Dv2: box + mask + depth denoiser, aux D/XY/NRM, centroid_residual t (every table)"),
    Run("uni6d", method="uni6d", purpose="the Uni6D baseline (Tables 4, 5, 9)"),
    Run("v2_box", overrides=("instance.apply_mask=false", "model.denoiser=false", "model.aux_targets=[]"),
        purpose="box crop only (Table 5 row 2)"),
    Run("v2_box_mask", overrides=("model.denoiser=false", "model.aux_targets=[]"),
        purpose="box crop + mask (Table 5 row 3; Table 8 row 1)"),
    Run("v2_feature", overrides=("model.denoising_level=feature", "model.denoiser=false", "model.aux_targets=[]"),
        purpose="feature-level instance-outside denoising, no depth denoiser (Table 6, beside v2_box_mask)"),
    Run("v2_abs", overrides=("model.translation=absolute",), evals=(DET, GT, FAR_DET),
        purpose="absolute translation (paper-faithful) vs centroid_residual, near and far test splits"),
    Run("seg_rgbd_uv", step="seg", overrides=("input.uv=true",), evals=(Eval("test"),),
        purpose="step 1 with RGB-D + UV input (Table 7)"),
    Run("v2_aux_d", overrides=("model.aux_targets=[depth]",), evals=(DET,), purpose="aux {D} (Table 8)"),
    Run("v2_aux_dxy", overrides=("model.aux_targets=[depth,xy]",), evals=(DET,), purpose="aux {D, XY} (Table 8)"),
    Run("v2_aux_dnrm", overrides=("model.aux_targets=[depth,nrm]",), evals=(DET,), purpose="aux {D, NRM} (Table 8)"),
    *(Run(f"{m}_real{p}", method=METHODS[m], overrides=(f"data.real_share={p / 100}",), evals=(DET,),
          purpose=f"{p} % of the sensor-domain training frames (Table 9)")
      for p in (10, 1, 0) for m in ("v2", "uni6d")),
    *(Run(f"{m}_seed{s}", method=METHODS[m], overrides=(f"train.seed={s}",), purpose=f"seed spread of {m} (seed {s})")
      for s in (1, 2) for m in ("v2", "uni6d")),
)  # fmt: skip


def _detector(run: Run, ev: Eval) -> str | None:
    """The step-1 run whose detections ``ev`` uses (None: an oracle, Uni6D's own, or a step-1 run)."""
    return ev.seg if run.step == "pose" and run.method == "uni6dv2" and ev.oracle == "none" else None


def _by_name() -> dict[str, Run]:
    return {r.name: r for r in RUNS}


def _dependencies(run: Run) -> list[str]:
    """The runs this one needs first: its step-1 runs (for training records and detections)."""
    if run.step == "seg":
        return []
    detectors = [d for d in (_detector(run, e) for e in run.evals) if d]
    return list(dict.fromkeys(["seg_rgbd", *detectors]))


def select(names: list[str] | None) -> list[Run]:
    """The runs named (all when None) and the runs they depend on, in :data:`RUNS` order."""
    runs = _by_name()
    if not names:
        return list(RUNS)
    unknown = [n for n in names if n not in runs]
    if unknown:
        raise SystemExit(f"--only: unknown runs {unknown}; the runs are {list(runs)}")
    wanted: set[str] = set()
    todo = list(names)
    while todo:
        name = todo.pop()
        if name not in wanted:
            wanted.add(name)
            todo += _dependencies(runs[name])
    return [r for r in RUNS if r.name in wanted]


def _train(run: Run, run_dir: Path, data: Path, out: Path) -> None:
    from uni6d.config import PoseConfig, SegConfig, load_config
    from uni6d.engine.distributed import cleanup
    from uni6d.engine.pose_task import run_pose_training
    from uni6d.engine.seg_task import run_seg_training

    resume = (run_dir / "last.pth").is_file()
    if run.step == "seg":
        cfg = load_config(SegConfig, "seg", "lite", run.config_overrides())
        run_seg_training(cfg, run_dir, data_path=str(data), resume=resume)
    else:
        seg = out / "runs" / "seg_rgbd" / "final.pth"
        overrides = [f"method={run.method}", f"seg_checkpoint={seg.resolve()}", *run.config_overrides()]
        cfg = load_config(PoseConfig, "pose", "lite", overrides)
        run_pose_training(cfg, run_dir, data_path=str(data), resume=resume)
    cleanup()


def _evaluate(run: Run, ev: Eval, run_dir: Path, data: Path, out: Path) -> None:
    from uni6d.engine.seg_task import evaluate_seg_checkpoint
    from uni6d.evaluation import evaluate_checkpoint

    target = run_dir / f"eval_{ev.name}"
    if run.step == "seg":
        evaluate_seg_checkpoint(run_dir / "final.pth", target, data_path=str(data), split=ev.split)
        return
    seg = _detector(run, ev)
    evaluate_checkpoint(run_dir / "final.pth", target, data_path=str(data), split=ev.split,
                        seg_checkpoint=None if seg is None else str(out / "runs" / seg / "final.pth"),
                        oracle=ev.oracle)  # fmt: skip


def _eval_done(run_dir: Path, ev: Eval, step: str) -> bool:
    return (run_dir / f"eval_{ev.name}" / ("seg_results.json" if step == "seg" else "results.json")).is_file()


def _stages(runs: list[Run], out: Path) -> list[tuple[Run, Eval | None]]:
    """What is left, in order: (run, None) = train it, (run, eval) = evaluate it. An evaluation
    on the detections of a step-1 run that is not trained yet waits for that run's training."""
    left: list[tuple[Run, Eval | None]] = []
    waiting: dict[str, list[tuple[Run, Eval]]] = {}
    for run in runs:
        run_dir = out / "runs" / run.name
        if not (run_dir / "final.pth").is_file():
            left.append((run, None))
            left += waiting.pop(run.name, [])
        for ev in run.evals:
            if _eval_done(run_dir, ev, run.step):
                continue
            dep = _detector(run, ev)
            if dep and dep != run.name and not (out / "runs" / dep / "final.pth").is_file() and \
                    not any(r.name == dep for r, e in left if e is None):
                waiting.setdefault(dep, []).append((run, ev))
            else:
                left.append((run, ev))
    return left + [stage for stages in waiting.values() for stage in stages]


def _list(runs: list[Run], out: Path) -> str:
    lines = []
    for run in runs:
        run_dir = out / "runs" / run.name
        trained = "trained" if (run_dir / "final.pth").is_file() else ("partial" if (run_dir / "last.pth").is_file()
                                                                       else "to train")  # fmt: skip
        evals = ", ".join(f"{e.name}{'' if _eval_done(run_dir, e, run.step) else ' (to do)'}" for e in run.evals)
        lines.append(f"{run.name:14s} {trained:9s} evals: {evals:40s} {run.purpose}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", default="outputs/repro", help="study folder (default outputs/repro)")
    parser.add_argument("--data", help="an existing lite dataset (default: generate OUT/data)")
    parser.add_argument("--only", nargs="+", metavar="RUN", help="these runs (and the step-1 runs they need)")
    parser.add_argument("--list", action="store_true", help="list the runs and their state, then stop")
    parser.add_argument("--report", metavar="FILE.md", help="write the study's tables from the finished runs")
    args = parser.parse_args(argv)
    out = Path(args.out)
    runs = select(args.only)
    if args.list:
        print(_list(runs, out))
        return 0
    if args.report:
        from repro_report import write_report

        pending = any(stage for stage in _stages(list(RUNS), out))
        write_report(out, Path(args.report), RUNS, data=Path(args.data) if args.data else out / "data",
                     status=_list(list(RUNS), out) if pending else "")  # fmt: skip
        print(f"wrote {args.report}")
        return 0

    from tqdm import tqdm

    data = Path(args.data) if args.data else out / "data"
    if not args.data:
        from uni6d.synth.generate import generate_dataset, synth_preset

        generate_dataset(data, synth_preset("lite"), workers=2)
    elif not (data / "train_pbr").is_dir():
        raise SystemExit(f"--data {data}: not a uni6d lite dataset (no train_pbr)")
    stages = _stages(runs, out)
    with tqdm(total=len(stages), desc="repro", unit="stage", dynamic_ncols=True, position=0) as bar:
        for run, ev in stages:
            run_dir = out / "runs" / run.name
            bar.set_postfix_str(f"{run.name} {'train' if ev is None else 'eval ' + ev.name}")
            if ev is None:
                _train(run, run_dir, data, out)
            else:
                _evaluate(run, ev, run_dir, data, out)
            bar.update()
    timing = out / "timing.md"
    trained = all((out / "runs" / r / "final.pth").is_file() for r in ("v2", "uni6d"))
    if trained and not timing.is_file():  # Table 4: both methods on the same frames, in one run
        from uni6d.cli import main as uni6d

        status = uni6d(["benchmark", "--checkpoint", str(out / "runs" / "v2" / "final.pth"), "--uni6d-checkpoint",
                        str(out / "runs" / "uni6d" / "final.pth"), "--data", str(data), "--split", "test",
                        "--size", "480", "640", "--frames", "50", "--write", str(timing)])  # fmt: skip
        if status:
            raise SystemExit(f"the timing run failed (status {status})")
    print(_list(runs, out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
