"""Re-run the study of the paper's claims on the synthetic ``lite`` benchmark, from nothing, resumably.

    python benchmarks/study/repro.py --out outputs/repro                  # everything, from nothing (~21 h on 2 cores)
    python benchmarks/study/repro.py --out outputs/repro --list           # the runs and what is done
    python benchmarks/study/repro.py --out outputs/repro --only v2 uni6d  # some runs (and their deps)
    python benchmarks/study/repro.py --out outputs/repro --report docs/results.md   # tables from what is done
    python benchmarks/study/repro.py --out outputs/repro --threads 1 &    # two workers on 2 cores, each
    python benchmarks/study/repro.py --out outputs/repro --threads 1 &    # taking the runs nobody holds

    # the committed study (docs/results.md): resumes from its records and stored weights
    python benchmarks/study/repro.py --out outputs/repro --store benchmarks/study/repro_results --weights weights/study

    # the same study on the hard domain (issue 24: lite_hard's train_real_hard / test_hard)
    python benchmarks/study/repro.py --domain hard --out outputs/repro_hard --store benchmarks/study/repro_results_hard

What it does, in :data:`RUNS` order (the most informative comparisons first):

1. generates the ``lite`` frames into ``OUT/data`` (or uses ``--data``);
2. trains every run of :data:`RUNS` into ``OUT/runs/NAME`` with the ``lite`` presets plus the run's
   overrides (all with ``train.cpu_bf16=auto``: bf16 autocast on a CPU with AVX-512 BF16 / AMX,
   ~1.7x faster per step there, fp32 on other CPUs and on a GPU; ``STORE/runs/NAME/train.json``
   records the machine, the precision and the wall time of each run). An interrupted run resumes from its
   ``last.pth``, so the script can be stopped and rerun at will. A finished run is exported as
   its fp16 inference copy (``uni6d export --half``): ``WEIGHTS/FILE`` for the runs of
   :data:`KEEP` (the models users get), ``OUT/runs/NAME/model.pth`` for the others. Every
   evaluation loads these copies, so the published numbers are those of the published weights;
3. evaluates each run as its row needs (``OUT/runs/NAME/eval_EVAL``: the ``uni6d evaluate``
   outputs) and copies the records (``results.json``, ``tables.md``; ``seg_results.*``) and the
   run's resolved config and training log to ``STORE/runs/NAME``. An evaluation whose record is in
   the store is done;
4. once ``v2`` and ``uni6d`` are trained, times both in one ``uni6d benchmark`` run (SPEC §5,
   480x640, 50 test frames) into ``STORE/timing.md`` (Table 4);
5. with ``--report``, writes the tables of docs/results.md from the store.

The store and the kept weights are all a later session needs to resume (the working folder
``OUT`` can be lost): a run whose evaluations are all in the store is not trained again unless
a run still to do needs its model (its step 1, or the detector of an evaluation); ``--list``
calls it ``recorded``.

Several workers can share one study (``--threads`` each): a stage needs the lock of its run
(``OUT/locks/NAME``, :meth:`Study.claim`), so each worker trains and evaluates what nobody else
holds, and waits for nothing: it stops when what is left is held by others. The timing run
waits for a worker that is alone (idle cores).

A tqdm bar counts the stages (train and evaluate) of the selected runs, done by any worker. Step-2 runs train with
GT boxes and masks (the paper's recipe). Their "based on DT" rows use the step-1 run ``seg_rgbd``;
Uni6D uses its own detections. The Table-9 rows (p % of the sensor-domain frames) have a step-1
run of their own share, ``seg_rgbd_realP`` (``Run.seg``), for their detections: a step 1 that saw
every sensor-domain frame would lend them what the row takes away.

``--domain hard`` [ours, issue 24] runs the same study with the hard domain as "real": every run
trains on ``train_pbr`` plus ``train_real_hard`` (Table 9: a share of it), and each evaluation
reads the hard split of its own (``test_hard``, ``test_far_hard``; :data:`DOMAIN_SPLITS`). Its
data is the ``lite_hard`` preset, and its Table-9 step-2 runs are also evaluated on GT masks
(:func:`domain_runs`): step 2's own gap, without step 1's misses. It has no timing run (Table 4
does not depend on the domain).
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path

__all__ = ["DOMAIN_SPLITS", "Eval", "KEEP", "Run", "RUNS", "Study", "domain_runs", "main"]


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
    """One training run: step, method, the overrides on top of the ``lite`` preset, evaluations,
    and (step 2) ``seg``, the step-1 run of its training record and of its detections."""

    name: str
    step: str = "pose"
    method: str = "uni6dv2"
    overrides: tuple[str, ...] = ()
    evals: tuple[Eval, ...] = (DET, GT)
    purpose: str = ""
    seg: str = "seg_rgbd"

    def config_overrides(self, threads: int = 0) -> list[str]:
        # last.pth and final.pth only: 21 runs keeping every periodic checkpoint would take ~40 GB.
        # bf16 autocast where the CPU computes it natively (1.5-2x faster), fp32 elsewhere: emulated
        # bf16 is many times slower. train.json in the store records which one each run used.
        return ["train.cpu_bf16=auto", "train.keep_checkpoints=false", f"train.threads={threads}", *self.overrides]


METHODS = {"v2": "uni6dv2", "uni6d": "uni6d"}


def _seed_run(method: str, seed: int) -> Run:
    return Run(
        f"{method}_seed{seed}",
        method=METHODS[method],
        overrides=(f"train.seed={seed}",),
        purpose=f"seed spread of {method} (seed {seed})",
    )


RUNS: tuple[Run, ...] = (
    Run("seg_rgbd", step="seg", evals=(Eval("test"),), purpose="step 1, RGB-D input (Tables 5-9 detections, Table 7)"),
    Run(
        "v2",
        evals=(DET, GT, FAR_DET, Eval("det_uv", seg="seg_rgbd_uv")),
        purpose="Uni6Dv2: box + mask + depth denoiser, aux D/XY/NRM, centroid_residual t (every table)",
    ),
    Run("uni6d", method="uni6d", purpose="the Uni6D baseline (Tables 4, 5, 9)"),
    Run(
        "v2_box",
        overrides=("instance.apply_mask=false", "model.denoiser=false", "model.aux_targets=[]"),
        purpose="box crop only (Table 5 row 2)",
    ),
    Run(
        "v2_box_mask",
        overrides=("model.denoiser=false", "model.aux_targets=[]"),
        purpose="box crop + mask (Table 5 row 3; Table 8 row 1)",
    ),
    # seed 1 of both methods right after Table 5: every verdict needs the seed-to-seed spread, so it
    # comes before the other single-run rows (seed 2 tightens it at the end)
    *(_seed_run(m, 1) for m in ("v2", "uni6d")),
    Run(
        "v2_feature",
        overrides=("model.denoising_level=feature", "model.denoiser=false", "model.aux_targets=[]"),
        purpose="feature-level instance-outside denoising, no depth denoiser (Table 6, beside v2_box_mask)",
    ),
    Run(
        "v2_abs",
        overrides=("model.translation=absolute",),
        evals=(DET, GT, FAR_DET),
        purpose="absolute translation (paper-faithful) vs centroid_residual, near and far test splits",
    ),
    Run(
        "seg_rgbd_uv",
        step="seg",
        overrides=("input.uv=true",),
        evals=(Eval("test"),),
        purpose="step 1 with RGB-D + UV input (Table 7)",
    ),
    Run("v2_aux_d", overrides=("model.aux_targets=[depth]",), evals=(DET,), purpose="aux {D} (Table 8)"),
    Run("v2_aux_dxy", overrides=("model.aux_targets=[depth,xy]",), evals=(DET,), purpose="aux {D, XY} (Table 8)"),
    Run("v2_aux_dnrm", overrides=("model.aux_targets=[depth,nrm]",), evals=(DET,), purpose="aux {D, NRM} (Table 8)"),
    # Table 9: both steps see only p % of the sensor-domain frames, so step 1 of the same share
    # gives the detections (seg_rgbd saw them all)
    *(
        run
        for p in (10, 1, 0)
        for run in (
            Run(
                f"seg_rgbd_real{p}",
                step="seg",
                overrides=(f"data.real_share={p / 100}",),
                evals=(Eval("test"),),
                purpose=f"step 1 on {p} % of the sensor-domain training frames (Table 9)",
            ),
            *(
                Run(
                    f"{m}_real{p}",
                    method=METHODS[m],
                    overrides=(f"data.real_share={p / 100}",),
                    evals=(Eval("det", seg=f"seg_rgbd_real{p}"),),
                    seg=f"seg_rgbd_real{p}",
                    purpose=f"{p} % of the sensor-domain training frames (Table 9)",
                )
                for m in ("v2", "uni6d")
            ),
        )
    ),
    *(_seed_run(m, 2) for m in ("v2", "uni6d")),
)


# the frames of each domain of "real" frames: its training split, and the split each evaluation
# of the sensor study reads instead (Eval.split)
DOMAIN_SPLITS = {
    "sensor": {"train": "train_real", "test": "test", "test_far": "test_far"},
    "hard": {"train": "train_real_hard", "test": "test_hard", "test_far": "test_far_hard"},
}


def domain_runs(domain: str) -> tuple[Run, ...]:
    """The runs of a domain's study: :data:`RUNS`, and in ``hard`` the Table-9 step-2 runs
    (``*_realP``) also evaluated on GT masks."""
    if domain not in DOMAIN_SPLITS:
        raise SystemExit(f"--domain must be one of {sorted(DOMAIN_SPLITS)}, got {domain!r}")
    if domain == "sensor":
        return RUNS
    return tuple(
        dataclasses.replace(r, evals=(*r.evals, GT)) if r.step == "pose" and "_real" in r.name else r for r in RUNS
    )


# the runs whose fp16 inference copies are published (weights/ in the repository), and their files
KEEP = {"seg_rgbd": "seg_lite.pth", "v2": "uni6dv2_lite.pth", "uni6d": "uni6d_lite.pth"}
RECORDS = ("results.json", "tables.md", "rotation_spread.json", "seg_results.json", "seg_results.md")


@dataclass(frozen=True)
class Study:
    """Where a study lives: ``out`` (training folders, data; disposable), ``store`` (the records
    of finished evaluations, small, kept) and ``weights`` (the fp16 copies of the :data:`KEEP` runs)."""

    out: Path
    store: Path
    weights: Path
    preset: str = "lite"  # the synth, seg and pose presets (tests: "tiny")
    threads: int = 0  # torch intra-op threads of this worker (0: torch's default)
    overrides: tuple[str, ...] = ()  # appended to every run's (--set; tests: a shorter run)
    domain: str = "sensor"  # the "real" frames: DOMAIN_SPLITS

    def split(self, name: str) -> str:
        """The split an evaluation of split ``name`` (the sensor study's) reads in this domain."""
        return DOMAIN_SPLITS[self.domain].get(name, name)

    def domain_overrides(self) -> list[str]:
        """Every run's config overrides for the domain (none for the sensor study's)."""
        if self.domain == "sensor":
            return []
        return [f"data.real_split={DOMAIN_SPLITS[self.domain]['train']}", f"data.val_split={self.split('test')}"]

    def run_dir(self, name: str) -> Path:
        return self.out / "runs" / name

    def record_dir(self, name: str) -> Path:
        return self.store / "runs" / name

    def model(self, name: str) -> Path:
        """The run's inference checkpoint (what every evaluation loads)."""
        return self.weights / KEEP[name] if name in KEEP else self.run_dir(name) / "model.pth"

    def trained(self, name: str) -> bool:
        return self.model(name).is_file()

    def claim(self, name: str) -> bool:
        """Take the lock ``OUT/locks/NAME`` for this process; False while another live process
        holds it. Several workers (``--threads 1`` each) can so share one study: each trains and
        evaluates the runs nobody else holds. A lock whose process is gone is taken over: the lock
        names its process by pid and start time, so a pid reused after a restart does not hold it."""
        path = self.out / "locks" / name
        path.parent.mkdir(parents=True, exist_ok=True)
        for _ in range(2):
            try:
                fd = os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
            except FileExistsError:
                holder = _holder(path)
                if holder == os.getpid() or (holder and _alive(holder)):
                    return holder == os.getpid()
                path.unlink(missing_ok=True)  # stale: its process is gone
                continue
            with os.fdopen(fd, "w") as f:
                f.write(f"{os.getpid()} {_started(os.getpid())}".strip())
            return True
        return False

    def release(self, name: str) -> None:
        (self.out / "locks" / name).unlink(missing_ok=True)


def _started(pid: int) -> str:
    """When a process started (clock ticks since boot, /proc/PID/stat field 22); "" where there is
    no /proc or no such process. With the pid it names a process even across a restart of the
    machine, where a later process may get the same pid."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[19]
    except (OSError, IndexError):
        return ""


def _holder(lock: Path) -> int:
    """The pid of the process holding a lock file ("PID START", or "PID" alone as older locks
    were written); 0 when none is readable (e.g. still being written) or when that pid now
    belongs to a process that started at another time (the holder is gone, its pid reused)."""
    try:
        pid, *start = lock.read_text().split()
        pid = int(pid)
    except (OSError, ValueError):
        return 0
    return 0 if start and _started(pid) not in ("", start[0]) else pid


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _detector(run: Run, ev: Eval) -> str | None:
    """The step-1 run whose detections ``ev`` uses (None: an oracle, Uni6D's own, or a step-1 run)."""
    from uni6d.config.pose import method_needs_detections

    return ev.seg if run.step == "pose" and method_needs_detections(run.method) and ev.oracle == "none" else None


def _by_name(runs: tuple[Run, ...] = RUNS) -> dict[str, Run]:
    return {r.name: r for r in runs}


def _dependencies(run: Run) -> list[str]:
    """The runs this one needs first: its step-1 runs (training record and detections)."""
    if run.step == "seg":
        return []
    detectors = [d for d in (_detector(run, e) for e in run.evals) if d]
    return list(dict.fromkeys([run.seg, *detectors]))


def select(names: list[str] | None, study_runs: tuple[Run, ...] = RUNS) -> list[Run]:
    """The runs named (all when None) and the runs they depend on, in :data:`RUNS` order
    (``study_runs``: the runs of a domain, :func:`domain_runs`)."""
    runs = _by_name(study_runs)
    if not names:
        return list(study_runs)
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
    return [r for r in study_runs if r.name in wanted]


def _copy(src: Path, dst: Path) -> None:
    from uni6d.files import atomic_write

    with atomic_write(dst, "wb") as f:
        f.write(src.read_bytes())


def _write_train_record(run_dir: Path, cpu_bf16, seconds: float, resumed: bool, shared: bool) -> None:
    """``train.json``: where and how the run trained (its last leg, when it was resumed), and
    whether another worker of the study shared the CPU at its end (its seconds are then longer)."""
    import platform

    import torch

    from uni6d.engine.train import resolve_cpu_bf16
    from uni6d.files import write_json_atomic

    cpu = (
        next(
            (
                line.split(":", 1)[1].strip()
                for line in Path("/proc/cpuinfo").read_text().splitlines()
                if line.startswith("model name")
            ),
            platform.processor(),
        )
        if Path("/proc/cpuinfo").is_file()
        else platform.processor()
    )
    cuda = torch.cuda.is_available()
    write_json_atomic(
        run_dir / "train.json",
        {
            "date": datetime.date.today().isoformat(),
            "cpu": cpu,
            "threads": torch.get_num_threads(),
            "device": torch.cuda.get_device_name(0) if cuda else "cpu",
            "torch": torch.__version__,
            "precision": "fp32 / cuda amp" if cuda else ("bf16 autocast" if resolve_cpu_bf16(cpu_bf16) else "fp32"),
            "seconds": round(seconds, 1),
            "resumed": resumed,
            "shared_cpu": shared,
        },
    )


def _train(run: Run, study: Study, data: Path) -> None:
    """Train the run (resuming its ``last.pth``) unless ``final.pth`` exists, then export its
    inference copy and record its resolved config and training log in the store."""
    from uni6d.config import PoseConfig, SegConfig, load_config
    from uni6d.engine.checkpoint import export_weights, publish_weights
    from uni6d.engine.distributed import cleanup
    from uni6d.engine.pose_task import run_pose_training
    from uni6d.engine.seg_task import run_seg_training

    run_dir = study.run_dir(run.name)
    record = study.record_dir(run.name)
    if not (run_dir / "final.pth").is_file():
        resume = (run_dir / "last.pth").is_file()
        start = time.perf_counter()
        if run.step == "seg":
            overrides = [*run.config_overrides(study.threads), *study.domain_overrides(), *study.overrides]
            cfg = load_config(SegConfig, "seg", study.preset, overrides)
            run_seg_training(cfg, run_dir, data_path=str(data), resume=resume)
        else:
            overrides = [
                f"method={run.method}",
                f"seg_checkpoint={study.model(run.seg).resolve()}",
                *run.config_overrides(study.threads),
                *study.domain_overrides(),
                *study.overrides,
            ]
            cfg = load_config(PoseConfig, "pose", study.preset, overrides)
            run_pose_training(cfg, run_dir, data_path=str(data), resume=resume)
        cleanup()
        _write_train_record(run_dir, cfg.train.cpu_bf16, time.perf_counter() - start, resume, not _alone(study))
    record.mkdir(parents=True, exist_ok=True)
    for name in ("config.yaml", "log.jsonl", "train.json"):
        if (run_dir / name).is_file():
            _copy(run_dir / name, record / name)
    study.model(run.name).parent.mkdir(parents=True, exist_ok=True)
    if run.name in KEEP:  # published: no machine path, the objects for the overlays
        from uni6d.data import open_dataset

        seg = study.model(run.seg) if run.step == "pose" else None
        publish_weights(
            run_dir / "final.pth",
            study.model(run.name),
            seg_checkpoint=seg,
            models=open_dataset(data, split="train_pbr").models() if run.step == "pose" else None,
            half=True,
        )
    else:
        export_weights(run_dir / "final.pth", study.model(run.name), half=True)


def _write_rotation_spread(target: Path, results: dict) -> None:
    """``rotation_spread.json`` beside an evaluation's ``results.json`` (``results``): per object,
    the median angle of its rotation estimates from their mean (``repro_report.rotation_spread``)."""
    from repro_report import estimate_rotations

    from uni6d.files import write_json_atomic
    from uni6d.metrics.pose_errors import rotation_spread

    csv = target / results["bop_results"]
    write_json_atomic(
        target / "rotation_spread.json",
        {str(k): round(v, 3) for k, v in rotation_spread(estimate_rotations(csv)).items()},
    )


def _evaluate(run: Run, ev: Eval, study: Study, data: Path) -> None:
    from uni6d.evaluation.pose import evaluate_checkpoint
    from uni6d.evaluation.seg import evaluate_seg_checkpoint

    target = study.run_dir(run.name) / f"eval_{ev.name}"
    if run.step == "seg":
        evaluate_seg_checkpoint(study.model(run.name), target, data_path=str(data), split=study.split(ev.split))
    else:
        seg = _detector(run, ev)
        results = evaluate_checkpoint(
            study.model(run.name),
            target,
            data_path=str(data),
            split=study.split(ev.split),
            seg_checkpoint=None if seg is None else str(study.model(seg)),
            oracle=ev.oracle,
        )
        _write_rotation_spread(target, results)
    record = study.record_dir(run.name) / f"eval_{ev.name}"
    record.mkdir(parents=True, exist_ok=True)
    for name in RECORDS:
        if (target / name).is_file():
            _copy(target / name, record / name)


def _eval_done(study: Study, run: Run, ev: Eval) -> bool:
    name = "seg_results.json" if run.step == "seg" else "results.json"
    return (study.record_dir(run.name) / f"eval_{ev.name}" / name).is_file()


def _stages(runs: list[Run], study: Study) -> list[tuple[Run, Eval | None]]:
    """What is left, in order: (run, None) = train it, (run, eval) = evaluate it. An evaluation
    on the detections of a step-1 run that is not trained yet waits for that run's training."""
    left: list[tuple[Run, Eval | None]] = []
    waiting: dict[str, list[tuple[Run, Eval]]] = {}
    for run in runs:
        if not study.trained(run.name) and _model_needed(run, runs, study):
            left.append((run, None))
            left += waiting.pop(run.name, [])
        for ev in run.evals:
            if _eval_done(study, run, ev):
                continue
            dep = _detector(run, ev)
            if (
                dep
                and dep != run.name
                and not study.trained(dep)
                and not any(r.name == dep for r, e in left if e is None)
            ):
                waiting.setdefault(dep, []).append((run, ev))
            else:
                left.append((run, ev))
    return left + [stage for stages in waiting.values() for stage in stages]


def _model_needed(run: Run, runs: list[Run], study: Study) -> bool:
    """Whether the run's model is still needed: an evaluation of its own is not in the store, or
    a run of the selection needs it as its step 1 (an untrained step-2 run that is needed, or an
    evaluation on its detections not in the store). A finished run whose working folder is gone
    (``OUT/runs/NAME/model.pth``) is not retrained for nothing."""
    if any(not _eval_done(study, run, ev) for ev in run.evals):
        return True
    for other in runs:
        if other is run:
            continue
        if (
            other.step == "pose"
            and other.seg == run.name
            and not study.trained(other.name)
            and _model_needed(other, runs, study)
        ):
            return True
        if any(_detector(other, ev) == run.name and not _eval_done(study, other, ev) for ev in other.evals):
            return True
    return False


def _label(run: Run, ev: Eval | None) -> str:
    return f"{run.name} {'train' if ev is None else 'eval ' + ev.name}"


def _ready(run: Run, ev: Eval | None, study: Study) -> bool:
    """Whether the runs a stage needs are trained: its step-1 run for a step-2 training; the run
    itself, and the step-1 run of its detections, for an evaluation."""
    if ev is None:
        return run.step == "seg" or study.trained(run.seg)
    dep = _detector(run, ev)
    return study.trained(run.name) and (dep is None or study.trained(dep))


def _needed(run: Run, ev: Eval | None, study: Study, runs: list[Run]) -> bool:
    if ev is None:
        return not study.trained(run.name) and _model_needed(run, runs, study)
    return not _eval_done(study, run, ev)


def _alone(study: Study) -> bool:
    """No other live worker holds a lock of this study (timings need idle cores)."""
    locks = study.out / "locks"
    pids = {_holder(path) for path in locks.iterdir()} if locks.is_dir() else set()
    return not any(pid and pid != os.getpid() and _alive(pid) for pid in pids)


def _list(runs: list[Run], study: Study) -> str:
    lines = []
    for run in runs:
        trained = (
            "trained"
            if study.trained(run.name)
            else (
                "partial"
                if (study.run_dir(run.name) / "last.pth").is_file()
                else "to train"
                if _model_needed(run, runs, study)
                else "recorded"
            )
        )  # recorded: in the store, model not kept
        evals = ", ".join(f"{e.name}{'' if _eval_done(study, run, e) else ' (to do)'}" for e in run.evals)
        lines.append(f"{run.name:15s} {trained:9s} evals: {evals:40s} {run.purpose}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", default="outputs/repro", help="study folder (default outputs/repro)")
    parser.add_argument("--data", help="an existing lite dataset (default: generate OUT/data)")
    parser.add_argument("--only", nargs="+", metavar="RUN", help="these runs (and the step-1 runs they need)")
    parser.add_argument("--list", action="store_true", help="list the runs and their state, then stop")
    parser.add_argument("--store", help="records of the finished evaluations (default OUT/store)")
    parser.add_argument("--weights", help="folder of the kept runs' fp16 weights (default OUT/weights)")
    parser.add_argument("--preset", default="lite", help="synth / seg / pose preset (default lite; tiny for a check)")
    parser.add_argument(
        "--domain",
        choices=sorted(DOMAIN_SPLITS),
        default="sensor",
        help="the 'real' frames: sensor (the first study) or hard (issue 24; data: the lite_hard preset)",
    )
    parser.add_argument("--report", metavar="FILE.md", help="write the study's tables from the finished runs")
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a config override for every run, after the run's own (e.g. a short check: --set optim.max_iters=4)",
    )

    parser.add_argument(
        "--threads",
        type=int,
        default=0,
        help="torch threads of this worker (default: torch's); start several workers "
        "on one study, e.g. two with --threads 1 on 2 cores",
    )
    args = parser.parse_args(argv)
    out = Path(args.out)
    study = Study(
        out,
        Path(args.store) if args.store else out / "store",
        Path(args.weights) if args.weights else out / "weights",
        args.preset,
        args.threads,
        tuple(args.set),
        args.domain,
    )
    study_runs = domain_runs(args.domain)
    runs = select(args.only, study_runs)
    if args.list:
        print(_list(runs, study))
        return 0
    if args.report:
        from repro_report import write_hard_report, write_report

        pending = any(stage for stage in _stages(list(study_runs), study))
        if args.domain == "hard":  # beside the first study's committed records
            status = _list(list(study_runs), study) if pending else ""
            first = Study(out, Path(__file__).parent / "repro_results", out / "weights")
            write_hard_report(study, Path(args.report), first if first.store.is_dir() else None, status=status)
            print(f"wrote {args.report}")
            return 0
        write_report(
            study,
            Path(args.report),
            study_runs,
            data=Path(args.data) if args.data else out / "data",
            status=_list(list(study_runs), study) if pending else "",
        )
        print(f"wrote {args.report}")
        return 0

    import torch
    from tqdm import tqdm

    all_threads = torch.get_num_threads()
    if args.threads:
        torch.set_num_threads(args.threads)
    data = Path(args.data) if args.data else out / "data"
    needed = ["train_pbr", *DOMAIN_SPLITS[args.domain].values()]
    if not args.data:
        from uni6d.synth.generate import SYNTH_PRESETS, generate_dataset, synth_preset

        preset = args.preset if args.domain == "sensor" else f"{args.preset}_{args.domain}"
        if preset not in SYNTH_PRESETS:
            raise SystemExit(f"--domain {args.domain} --preset {args.preset}: no synth preset {preset}; give --data")
        while not study.claim("data"):  # another worker is generating it
            time.sleep(10)
        try:
            generate_dataset(data, synth_preset(preset), workers=2)
        finally:
            study.release("data")
    elif not (data / "train_pbr").is_dir():
        raise SystemExit(f"--data {data}: not a uni6d synthetic dataset (no train_pbr)")
    missing = [name for name in needed if not (data / name).is_dir()]
    if args.data and missing and args.domain != "sensor":
        raise SystemExit(
            f"--data {data}: no {', '.join(missing)} split (--domain {args.domain} needs them: "
            f"uni6d synth --preset lite_{args.domain} --out {data} adds them to a lite folder)"
        )
    total = len(_stages(runs, study))
    with tqdm(total=total, desc="repro", unit="stage", dynamic_ncols=True, position=0) as bar:
        while True:
            stages = _stages(runs, study)
            bar.n = total - len(stages)
            bar.refresh()
            pick = next(((r, e) for r, e in stages if _ready(r, e, study) and study.claim(r.name)), None)
            if pick is None:
                break
            run, ev = pick
            try:
                if not _needed(run, ev, study, runs):  # another worker did it meanwhile
                    continue
                bar.set_postfix_str(_label(run, ev))
                if ev is None:
                    _train(run, study, data)
                else:
                    _evaluate(run, ev, study, data)
            finally:
                study.release(run.name)
    if stages:
        print(f"{len(stages)} stages left to other workers: " + ", ".join(_label(r, e) for r, e in stages))
    timing = study.store / "timing.md"
    if (
        args.domain == "sensor"
        and study.trained("v2")
        and study.trained("uni6d")
        and not timing.is_file()
        and _alone(study)
        and study.claim("timing")
    ):  # Table 4: one run, same frames, on otherwise idle cores
        from uni6d.apps.cli import main as uni6d

        torch.set_num_threads(all_threads)
        work = out / "timing.md"
        try:
            status = uni6d(
                [
                    "benchmark",
                    "--checkpoint",
                    str(study.model("v2")),
                    "--seg-checkpoint",
                    str(study.model("seg_rgbd")),
                    "--uni6d-checkpoint",
                    str(study.model("uni6d")),
                    "--data",
                    str(data),
                    "--split",
                    "test",
                    "--size",
                    "480",
                    "640",
                    "--frames",
                    "50",
                    "--write",
                    str(work),
                ]
            )
            if status:
                raise SystemExit(f"the timing run failed (status {status})")
            _copy(work, timing)
        finally:
            study.release("timing")
    print(_list(runs, study))
    return 0


if __name__ == "__main__":
    sys.exit(main())
