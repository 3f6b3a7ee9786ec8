"""Rendered step-2 training crops per second on this CPU (``render.share``, issue 23), beside the
time of one ``lite`` step-2 training step.

Samples of the ``pose_lite`` config with ``render.share=1`` (every item a fresh rendered crop:
render, sensor noise, input stack, instance crop, 28x28 targets; exactly what training gets),
built in the main process and through a DataLoader with 1 and 2 worker processes (each worker
opens its own renderer). The views are made at their crop window's size (the source's default);
``--full-frame`` makes them on the whole frame instead (the same samples, slower), for comparison. Rate = samples / wall time after one warm-up batch per loader (the
workers' start-up and first renderer are not counted). ``--step`` also times one Uni6Dv2
``lite`` training step (``benchmarks/speed/train_speed.py``: batch of 4 scene frames, fp32 and
bf16), so the two can be compared: a step of B instances needs B rendered crops.

    python benchmarks/speed/render_source_speed.py --data outputs/datasets/lite --step --write docs/benchmarks.md

Without ``--data`` the ``tiny`` synthetic dataset (the ``lite`` camera and objects) is generated
into a temporary folder first.
"""

from __future__ import annotations

import argparse
import functools
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

import torch

from uni6d.apps.benchmark import cpu_name, table_section
from uni6d.config import PoseConfig, load_config
from uni6d.data import open_dataset
from uni6d.data.pose_dataset import PoseTrainingSet, pose_collate
from uni6d.synth.noise import SensorNoiseConfig, apply_depth_noise

BATCH = 16


def rendered_set(data: str, overrides: tuple[str, ...] = (), full_frame: bool = False) -> PoseTrainingSet:
    """The ``pose_lite`` training set of ``data`` with every item a rendered crop (made on the
    whole frame with ``full_frame``, else on its window)."""
    cfg = load_config(PoseConfig, "pose", "lite", [f"data.path={data}", "render.share=1.0", *overrides])
    noise = functools.partial(apply_depth_noise, config=SensorNoiseConfig())
    ds = PoseTrainingSet(open_dataset(data, split="train_pbr"), cfg, train=True, depth_noise=noise)
    ds.render_source.full_frame = full_frame
    return ds


def samples_per_second(ds: PoseTrainingSet, workers: int, batches: int) -> tuple[float, float]:
    """Rendered samples per second through a DataLoader (``workers`` = 0: the main process), and
    the main process's CPU ms per sample (all of a sample's work when ``workers`` = 0; on a
    shared machine it moves less than the wall-clock rate)."""
    n = (batches + 1) * BATCH
    loader = torch.utils.data.DataLoader(
        _Epochs(ds), batch_size=BATCH, sampler=list(range(n)), num_workers=workers, collate_fn=pose_collate
    )
    it = iter(loader)
    next(it)  # warm-up: worker start, renderer and meshes
    t, cpu = time.perf_counter(), time.process_time()
    count = sum(len(b.frame_ids) for b in it)
    if count != n - BATCH:
        raise RuntimeError(f"the loader gave {count} samples, expected {n - BATCH}")
    return count / (time.perf_counter() - t), (time.process_time() - cpu) / count * 1e3


class _Epochs(torch.utils.data.Dataset):
    """Item k of ``ds`` at epoch k // len(ds): k rendered views, all different."""

    def __init__(self, ds: PoseTrainingSet) -> None:
        self.ds = ds

    def __len__(self) -> int:
        return 1 << 30

    def __getitem__(self, k: int):
        self.ds.set_epoch(k // len(self.ds))
        return self.ds[k % len(self.ds)]


def main(argv=None) -> str:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--data", help="a uni6d synth dataset (train_pbr); default: generate `tiny` to a temp folder")
    parser.add_argument("--batches", type=int, default=8, help=f"timed batches of {BATCH} per setting (default 8)")
    parser.add_argument("--step", action="store_true", help="also time one lite step-2 training step")
    parser.add_argument(
        "--full-frame", action="store_true", help="make the views on the whole frame, not their window (slower)"
    )
    parser.add_argument("--write", help="append the results to this Markdown file")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)  # the loader's cost, not the kernels' threads
    with tempfile.TemporaryDirectory(prefix="uni6d_render_speed_") as tmp:
        data = args.data
        if data is None:
            from uni6d.synth.generate import generate_dataset, synth_preset

            data = str(Path(tmp) / "tiny")
            generate_dataset(data, synth_preset("tiny", seed=0), workers=1, progress=False)
        ds = rendered_set(data, full_frame=args.full_frame)
        rows = []
        for workers in (0, 1, 2):
            rate, cpu_ms = samples_per_second(ds, workers, args.batches)
            where = "main process" if workers == 0 else f"DataLoader, {workers} worker{'s' * (workers > 1)}"
            rows.append(f"| rendered crops ({where}) | {rate:.1f} | {1e3 / rate:.0f} | {cpu_ms:.1f} |")
            print(rows[-1], flush=True)
        step_note = []
        if args.step:
            sys.path.insert(0, str(Path(__file__).resolve().parent))
            from train_speed import time_steps

            torch.set_num_threads(os.cpu_count() or 1)
            r = time_steps("Uni6Dv2 step 2 (pose_lite)", data, 8)
            step_note = [
                f"- One Uni6Dv2 `lite` training step (batch of 4 scene frames, `train_speed.py`): "
                f"{r['fp32']:.0f} ms fp32, {r['bf16']:.0f} ms bf16, with {torch.get_num_threads()} threads."
            ]
            print(step_note[0], flush=True)
    bullets = [
        f"- Machine: {cpu_name()}, {os.cpu_count()} cores; torch {torch.__version__}; Python {platform.python_version()}.",
        f"- `pose_lite` with `render.share=1`, sensor noise on (`uni6d.synth.noise` defaults), batches of {BATCH} "
        f"rendered crops (one instance each), {args.batches} timed batches after one warm-up batch per setting; "
        f"views made on {'the whole frame' if args.full_frame else 'their window'}.",
        *step_note,
    ]
    return table_section(
        "Rendered step-2 training crops per second, on CPU",
        "speed/render_source_speed.py",
        argv,
        bullets,
        ["source", "samples / s", "ms / sample", "main-process CPU ms / sample"],
        "lrrr",
        rows,
        args.write,
    )


if __name__ == "__main__":
    main()
