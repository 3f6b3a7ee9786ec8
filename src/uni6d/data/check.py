"""Validate a dataset folder: every problem with its file and frame, then a summary.

``check_dataset`` opens the folder with the reader of its format and reads every frame of the
split. Each problem found is reported once, naming the file (where the reader knows it) and
the frame:

- errors: the folder or split cannot be opened, the split is empty, an image is missing or
  unreadable (truncated PNG), a mask has the wrong size, a pose is not a rotation, the depth
  fails the unit rule of :mod:`uni6d.geometry.depth_units` (kind ``depth-unit``: median in
  millimetres or below 5 cm, i.e. a wrong depth_scale; kind ``depth``: no valid pixel at all),
  a translation is obviously in millimetres, an annotated object id has no model, the models
  cannot be read;
- warnings: an instance's visible mask is empty although it is annotated as visible.

The depth rule is the readers' own (they refuse such a frame), applied again to every frame
read, so a reader that does not go through :func:`~uni6d.data.image_io.read_depth_m` is checked
the same way. The summary counts frames, instances and instances per object, a histogram of
the visible fractions, and the depth pixels beyond the sensor range that the frames set to
missing (``depth_out_of_range_px``).
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from uni6d.data.base import DatasetError, PoseDataset
from uni6d.data.detect import detect_format, open_dataset
from uni6d.data.subset import select_frames
from uni6d.geometry import is_rotation_matrix
from uni6d.geometry.depth_units import DepthUnitError, check_depth_units

__all__ = ["Problem", "CheckReport", "check_dataset"]

# Beyond this a translation is in millimetres (no RGB-D benchmark sees > 20 m); the depth unit
# rule is uni6d.geometry.depth_units'.
_MAX_TRANSLATION_M = 20.0
_VISIB_BINS = np.linspace(0.0, 1.0, 11)


@dataclass(frozen=True)
class Problem:
    """One finding: ``severity`` is ``"error"`` or ``"warning"``; ``file``/``frame`` may be empty."""

    severity: str
    kind: str
    message: str
    file: str = ""
    frame: str = ""

    def __str__(self) -> str:
        where = ", ".join(
            x for x in (f"file {self.file}" if self.file else "", f"frame {self.frame}" if self.frame else "") if x
        )
        return f"{self.severity.upper()} [{self.kind}] {self.message}" + (f" ({where})" if where else "")


@dataclass
class CheckReport:
    """All problems of a dataset check and the summary of what was read."""

    path: str
    format: str = ""
    split: str = ""
    problems: list[Problem] = field(default_factory=list)
    summary: dict = field(default_factory=dict)

    @property
    def errors(self) -> list[Problem]:
        return [p for p in self.problems if p.severity == "error"]

    @property
    def ok(self) -> bool:
        return not self.errors

    def to_text(self) -> str:
        lines = [f"uni6d data check {self.path} [{self.format or '?'} / {self.split or '?'}]"]
        lines += [f"  {p}" for p in self.problems]
        s = self.summary
        if s:
            lines.append(
                f"  {s['frames_read']} of {s['frames']} frames read, {s['instances']} instances of "
                f"{len(s['instances_per_object'])} objects, {len(self.errors)} errors, "
                f"{len(self.problems) - len(self.errors)} warnings"
            )
            lines.append(
                "  instances per object: " + ", ".join(f"{k}: {v}" for k, v in s["instances_per_object"].items())
            )
            hist = s["visib_fract_histogram"]
            lines.append("  visible fraction: " + "  ".join(f"{b}: {n}" for b, n in hist.items()))
            if s.get("depth_out_of_range_px"):
                lines.append(f"  depth pixels beyond the sensor range (set to missing): {s['depth_out_of_range_px']}")
        lines.append("OK" if self.ok else f"FAILED with {len(self.errors)} error(s)")
        return "\n".join(lines)


def _file_of(exc: Exception) -> str:
    """The path a reader error names, if it names one (readers put it in the message)."""
    return str(getattr(exc, "path", None) or getattr(exc, "filename", None) or "")


def _depth_kind(exc: BaseException | None) -> str | None:
    """The check kind of an error caused by the depth unit rule (anywhere in its cause chain)."""
    while exc is not None:
        if isinstance(exc, DepthUnitError):
            return "depth" if exc.kind == "no-valid" else "depth-unit"
        exc = exc.__cause__
    return None


def check_dataset(
    path_or_dataset: str | Path | PoseDataset,
    split: str | None = None,
    max_frames: int | None = None,
    progress: bool = False,
) -> CheckReport:
    """Validate a dataset split; see the module docstring for what is checked.

    Args:
        path_or_dataset: a dataset folder (format auto-detected) or an opened reader.
        split: split name (default: the reader's default).
        max_frames: read at most this many frames (evenly spaced), None = all.
        progress: show a tqdm bar.

    Returns:
        A :class:`CheckReport`; ``report.ok`` is False when any error was found.
    """
    report = CheckReport(path=str(getattr(path_or_dataset, "root", path_or_dataset)))
    if isinstance(path_or_dataset, PoseDataset):
        dataset = path_or_dataset
        report.format = type(dataset).__name__
    else:
        try:
            report.format = detect_format(path_or_dataset)[0]
            dataset = open_dataset(path_or_dataset, split=split)
        except (DatasetError, ValueError, OSError) as exc:
            report.problems.append(Problem("error", "open", str(exc), file=_file_of(exc)))
            return report
    report.split = dataset.split

    try:
        frame_ids = dataset.frame_ids()
    except (DatasetError, OSError) as exc:
        report.problems.append(Problem("error", "split", str(exc), file=_file_of(exc)))
        return report
    if not frame_ids:
        report.problems.append(
            Problem("error", "empty-split", f"split {dataset.split!r} has no frames", file=report.path)
        )
    frame_ids = select_frames(frame_ids, max_frames)

    try:
        model_ids = set(dataset.models())
    except (DatasetError, ValueError, OSError) as exc:
        report.problems.append(Problem("error", "models", f"cannot read the object models: {exc}", file=_file_of(exc)))
        model_ids = None

    per_object: Counter = Counter()
    visib: list[float] = []
    unknown_visib = 0
    missing_models: set[int] = set()
    frames_read = 0
    out_of_range_px = 0
    for frame_id in tqdm(frame_ids, desc="check", disable=not progress):
        try:
            frame = dataset.load_frame(frame_id)
        except (DatasetError, ValueError, OSError) as exc:
            kind = _depth_kind(exc) or "frame"
            report.problems.append(Problem("error", kind, str(exc), file=_file_of(exc), frame=frame_id))
            continue
        frames_read += 1
        ann_file = str(dataset.annotation_path(frame_id) or "")
        try:
            check_depth_units(frame.depth_m, "depth", hint="check the dataset's depth_scale")
        except DepthUnitError as exc:
            report.problems.append(Problem("error", _depth_kind(exc), str(exc), frame=frame_id))
        stats = getattr(frame, "depth_stats", None)
        out_of_range_px += 0 if stats is None else stats.n_out_of_range
        for inst in frame.instances:
            who = f"gt_id {inst.gt_id} (obj_id {inst.obj_id})"
            per_object[inst.obj_id] += 1
            if inst.visib_fract is None:
                unknown_visib += 1
            else:
                visib.append(inst.visib_fract)
            if not bool(is_rotation_matrix(inst.R_m2c, atol=1e-4)):
                det = float(np.linalg.det(inst.R_m2c))
                err = float(np.abs(inst.R_m2c.T @ inst.R_m2c - np.eye(3)).max())
                report.problems.append(
                    Problem(
                        "error",
                        "rotation",
                        f"{who}: R_m2c is not a rotation (det {det:.4f}, max |R^T R - I| {err:.2e})",
                        file=ann_file,
                        frame=frame_id,
                    )
                )
            if float(np.abs(inst.t_m2c).max()) > _MAX_TRANSLATION_M:
                report.problems.append(
                    Problem(
                        "error",
                        "translation-unit",
                        f"{who}: t_m2c {inst.t_m2c.tolist()} looks like millimetres",
                        file=ann_file,
                        frame=frame_id,
                    )
                )
            if model_ids is not None and inst.obj_id not in model_ids and inst.obj_id not in missing_models:
                missing_models.add(inst.obj_id)
                report.problems.append(
                    Problem(
                        "error",
                        "model",
                        f"obj_id {inst.obj_id} is annotated but has no object model (models: {sorted(model_ids)})",
                        file=ann_file,
                        frame=frame_id,
                    )
                )
            if inst.mask_visib is not None and not inst.mask_visib.any() and (inst.visib_fract or 0) > 0:
                report.problems.append(
                    Problem(
                        "warning",
                        "mask",
                        f"{who}: visible mask is empty but visib_fract is {inst.visib_fract:.3f}",
                        file=ann_file,
                        frame=frame_id,
                    )
                )

    counts, _ = np.histogram(np.asarray(visib, float), bins=_VISIB_BINS)
    hist = {f"{lo:.1f}-{hi:.1f}": int(n) for lo, hi, n in zip(_VISIB_BINS[:-1], _VISIB_BINS[1:], counts)}
    if unknown_visib:
        hist["unknown"] = unknown_visib
    report.summary = {
        "frames": len(dataset.frame_ids()),
        "frames_read": frames_read,
        "instances": int(sum(per_object.values())),
        "instances_per_object": {int(k): int(v) for k, v in sorted(per_object.items())},
        "visib_fract_histogram": hist,
        "depth_out_of_range_px": out_of_range_px,
    }
    return report
