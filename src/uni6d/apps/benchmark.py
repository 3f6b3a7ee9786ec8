"""``uni6d benchmark``: the speed protocol of SPEC §5 for Uni6Dv2 and the Uni6D baseline in one run.

Batch 1, frames of a dataset split (optionally resized to ``size``, K scaled with them), a
warm-up, then per frame the wall time of each stage as :class:`uni6d.PoseEstimator` measures it
(CUDA synchronised around every stage): preprocessing (hole completion + input groups), step 1,
crop/mask, step 2, total; the median, p10 and p90 over the timed frames and the FPS of the median
total. Uni6D is one network: its stages are preprocessing and the network (detection and pose).

The report helpers (:func:`cpu_name`, :func:`time_calls`, :func:`table_section`,
:func:`append_section`) also serve the scripts of ``benchmarks/speed/``.
"""

from __future__ import annotations

import datetime as dt
import os
import platform
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TypeVar

import cv2
import numpy as np
import torch
from tqdm import tqdm

from uni6d.inference.estimator import PoseEstimator
from uni6d.metrics.timing import timing_spread
from uni6d.structures import RGBDFrame

__all__ = [
    "cpu_name",
    "timing_spread",
    "resize_frame",
    "time_estimator",
    "format_report",
    "append_section",
    "run_benchmark",
    "table_section",
    "time_calls",
]

T = TypeVar("T")

STAGES = ("preprocess", "step1", "crop_mask", "step2", "network", "total")


def cpu_name() -> str:
    """The CPU model from /proc/cpuinfo (Linux), else what ``platform`` knows."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


def resize_frame(frame: RGBDFrame, size: tuple[int, int]) -> RGBDFrame:
    """The frame resized to ``size`` = (H, W): rgb linear, depth nearest, K scaled (pixel centres
    at integers: ``u' = s u + (s - 1) / 2``)."""
    h, w = size
    sy, sx = h / frame.height, w / frame.width
    rgb = cv2.resize(frame.rgb, (w, h), interpolation=cv2.INTER_LINEAR)
    depth = cv2.resize(frame.depth_m, (w, h), interpolation=cv2.INTER_NEAREST)
    S = np.array([[sx, 0, (sx - 1) / 2], [0, sy, (sy - 1) / 2], [0, 0, 1.0]])
    return RGBDFrame(rgb=rgb, depth_m=depth, K=S @ np.asarray(frame.K, float), frame_id=frame.frame_id)


def time_estimator(
    estimator: PoseEstimator, frames: Sequence[RGBDFrame], warmup: int = 5, progress: bool = True, desc: str = ""
) -> dict[str, dict[str, float]]:
    """Per stage :func:`timing_spread` (ms) over ``frames`` after ``warmup`` untimed calls,
    plus ``"n_poses"`` (mean estimates per frame)."""
    for i in range(warmup):
        f = frames[i % len(frames)]
        estimator.predict(f.rgb, f.depth_m, f.K)
    per_stage: dict[str, list[float]] = {}
    n_poses = []
    for f in tqdm(frames, desc=desc or estimator.method, disable=not progress):
        estimates = estimator.predict(f.rgb, f.depth_m, f.K)
        n_poses.append(len(estimates))
        for stage, ms in (estimates[0].timings_ms if estimates else {}).items():
            per_stage.setdefault(stage, []).append(ms)
    out = {stage: timing_spread(per_stage[stage]) for stage in STAGES if per_stage.get(stage)}
    out["n_poses"] = {"mean": float(np.mean(n_poses)) if n_poses else 0.0}
    return out


def format_report(results: dict[str, dict], header: dict[str, str]) -> str:
    """A Markdown section: the set-up lines, then one row per method and stage."""
    lines = [f"## End-to-end speed, `uni6d benchmark` ({header['date']})", ""]
    lines += [f"- {k}: {v}" for k, v in header.items() if k != "date"]
    lines += ["", "| method | stage | median ms | p10 ms | p90 ms |", "|---|---|---:|---:|---:|"]
    for method, stages in results.items():
        for stage in STAGES:
            if stage in stages:
                s = stages[stage]
                lines.append(f"| {method} | {stage} | {s['median']:.1f} | {s['p10']:.1f} | {s['p90']:.1f} |")
        total = stages.get("total", {}).get("median")
        if total:
            lines.append(f"| {method} | **FPS** (1 / median total) | {1e3 / total:.2f} | | |")
    return "\n".join(lines) + "\n"


def append_section(path: str | Path, text: str, title: str = "# Benchmarks") -> None:
    """Append a Markdown section to ``path`` (created with ``title`` if missing), atomically."""
    from uni6d.files import write_text_atomic

    path = Path(path)
    old = path.read_text() if path.exists() else f"{title}\n\n"
    write_text_atomic(path, old.rstrip("\n") + "\n\n" + text)


def run_benchmark(
    estimators: dict[str, PoseEstimator],
    frames: Sequence[RGBDFrame],
    *,
    warmup: int = 5,
    write: str | Path | None = None,
    command: str = "",
    progress: bool = True,
) -> str:
    """Time every estimator on the same frames; return (and optionally append) the report."""
    if not frames:
        raise ValueError("the benchmark needs at least one frame")
    results = {name: time_estimator(est, frames, warmup, progress, desc=name) for name, est in estimators.items()}
    device = next(iter(estimators.values())).device
    device_name = torch.cuda.get_device_name(device) if device.type == "cuda" else cpu_name()
    h, w = frames[0].height, frames[0].width
    header = {
        "date": dt.date.today().isoformat(),
        "Command": f"`{command}`" if command else "(library call)",
        "Device": f"{device} ({device_name}), {os.cpu_count()} CPU cores, torch {torch.__version__} with "
        f"{torch.get_num_threads()} threads",
        "Precision": ", ".join(f"{n}: {e.precision}, {e.backend}" for n, e in estimators.items()),
        "Frames": f"{len(frames)} timed frames of {h}x{w} after {warmup} warm-up calls, batch 1; "
        + ", ".join(f"{n}: {r['n_poses']['mean']:.1f} poses per frame" for n, r in results.items()),
    }
    text = format_report(results, header)
    if write:
        append_section(write, text)
    return text


def table_section(
    title: str,
    script: str,
    argv: list[str] | None,
    bullets: list[str],
    columns: list[str],
    align: str,
    rows: list[str],
    write: str | None = None,
) -> str:
    """A dated Markdown section: its command line, ``bullets`` (lines starting with "- "), then a
    table of ``columns`` (``align``: one ``l`` or ``r`` per column) and ``rows``; appended to
    ``write`` when given. Returns the section."""
    command = f"python benchmarks/{script} " + " ".join(sys.argv[1:] if argv is None else argv)
    rule = "|" + "|".join("---:" if a == "r" else "---" for a in align) + "|"
    text = "\n".join(
        [
            f"## {title} ({dt.date.today().isoformat()})",
            "",
            f"- Command: `{command.strip()}`.",
            *bullets,
            "",
            "| " + " | ".join(columns) + " |",
            rule,
            *rows,
            "",
        ]
    )
    if write:
        append_section(write, text)
    return text


def time_calls(fn: Callable[[T], object], items: Sequence[T], n_calls: int, warmup: int) -> list[float]:
    """Wall times in ms of ``n_calls`` calls ``fn(item)`` cycling over ``items``, after ``warmup``
    untimed calls (cycling the same way)."""
    for i in range(warmup):
        fn(items[i % len(items)])
    out = []
    for i in range(n_calls):
        item = items[i % len(items)]
        t0 = time.perf_counter()
        fn(item)
        out.append((time.perf_counter() - t0) * 1e3)
    return out
