"""What loading a step-1 and a step-2 checkpoint for inference share: :func:`read_step_checkpoint`.

It reads the file (``weights_only``), checks that it is a checkpoint of the expected step with a
config and class ids, and rebuilds its config for inference: the paths the config records
(``data.path``, ``seg_checkpoint``) looked up beside the file first
(:func:`uni6d.engine.checkpoint.resolve_recorded_path`), and every ``pretrained`` path cleared (the
weights come from the checkpoint). Each step's loader then builds its network from the result
(:func:`uni6d.inference.seg.load_seg_checkpoint`, :func:`uni6d.inference.pose.load_pose_checkpoint`).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any, Generic, TypeVar

from uni6d.config import from_dict, to_dict
from uni6d.engine.checkpoint import load_checkpoint, resolve_recorded_path

__all__ = ["STEP_NAMES", "StepCheckpoint", "read_step_checkpoint"]

# the ``extra_state["task"]`` of each step's checkpoints, as the messages name the step
STEP_NAMES = {"seg": "step-1", "pose": "step-2"}

C = TypeVar("C")


@dataclass(frozen=True)
class StepCheckpoint(Generic[C]):
    """A step's checkpoint read for inference, before its network is built.

    Attributes:
        state: the file's dict (the weights are ``state["model"]``).
        cfg: its config, recorded paths resolved and ``pretrained`` paths cleared.
        class_ids: the obj_id of each label (label ``k`` is ``class_ids[k - 1]``).
        extra: its ``extra_state`` (channels, dataset name, ...).
    """

    state: dict[str, Any]
    cfg: C
    class_ids: tuple[int, ...]
    extra: dict[str, Any]


def _inference_config(config: dict[str, Any], path: str | os.PathLike) -> dict[str, Any]:
    """``config`` (plain data) with its recorded paths resolved beside ``path`` and no pretrained paths (nor ``model.xyz_init``)."""
    out = {
        key: {**value, "pretrained": ""} if isinstance(value, dict) and "pretrained" in value else value
        for key, value in config.items()
    }
    if isinstance(out.get("model"), dict) and "xyz_init" in out["model"]:
        out["model"] = {**out["model"], "xyz_init": ""}  # the weights hold the trained branch
    out["data"] = {**config["data"], "path": resolve_recorded_path(path, config["data"]["path"])}
    if "seg_checkpoint" in config:
        out["seg_checkpoint"] = resolve_recorded_path(path, config["seg_checkpoint"])
    return out


def read_step_checkpoint(
    path: str | os.PathLike, task: str, config_type: type[C], wrong_task_hint: str = ""
) -> StepCheckpoint[C]:
    """Read the checkpoint of step ``task`` (``"seg"`` or ``"pose"``) at ``path`` for inference.

    Args:
        path: the checkpoint file (a training checkpoint or an exported / published one).
        task: the ``extra_state["task"]`` it must carry (:data:`STEP_NAMES`).
        config_type: its config class (:class:`uni6d.config.SegConfig`, :class:`uni6d.config.PoseConfig`).
        wrong_task_hint: appended to the error for another task's checkpoint (e.g. where that
            one goes).

    Raises:
        FileNotFoundError, ValueError: the file is missing or not a checkpoint
            (:func:`uni6d.engine.checkpoint.load_checkpoint`); it is another step's checkpoint,
            or it has no config or class ids.
    """
    step = STEP_NAMES[task]
    state = load_checkpoint(path, map_location="cpu")
    extra = state.get("extra_state") or {}
    if extra.get("task") != task:
        raise ValueError(f"{path} is not a {step} ({task}) checkpoint (task {extra.get('task')!r}){wrong_task_hint}")
    if not isinstance(state.get("config"), dict) or not isinstance(extra.get("class_ids"), list):
        raise ValueError(f"{path} is not a complete uni6d {step} checkpoint (no config or class ids)")
    cfg = from_dict(config_type, state["config"])
    cfg = from_dict(config_type, _inference_config(to_dict(cfg), path))
    return StepCheckpoint(state=state, cfg=cfg, class_ids=tuple(int(c) for c in extra["class_ids"]), extra=extra)
