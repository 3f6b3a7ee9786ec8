"""Checkpoints: plain data written atomically, read back with ``torch.load(weights_only=True)``.

A checkpoint is data, never code: tensors, numbers, strings, ``None`` and lists / tuples /
dicts of them. :func:`save_checkpoint` refuses anything else (so every file it writes can be
read without unpickling arbitrary objects) and writes through :func:`uni6d.files.atomic_write`,
so a crash leaves the previous file intact. The training engine's checkpoints hold:

=============== ==========================================================================
``format``      ``"uni6d-checkpoint"``; ``version`` (int)
``model``       the model's ``state_dict`` (never DDP-wrapped: no ``module.`` prefix)
``optimizer``   / ``scheduler`` / ``scaler``: their ``state_dict`` (``scaler`` is ``{}`` without AMP)
``epoch``       the epoch in progress (0-based); ``iteration``: optimiser steps done
``rng``         one entry per rank: torch CPU / CUDA, numpy and python ``random`` states
``config``      the resolved config dict (:func:`uni6d.config.to_dict`)
``extra_state`` step data needed at inference (input normalisation, class ids, ...)
``metrics``     the last evaluation results (may be empty)
=============== ==========================================================================

:func:`export_weights` writes the inference part of one (``model``, ``config``, ``extra_state``,
``metrics``, ``epoch``, ``iteration``; optionally fp16 weights): what ``uni6d evaluate``,
``predict``, ``demo --checkpoints`` and :class:`uni6d.PoseEstimator` read, at half (SGD with
momentum) or a third (AdamW) of the size, half that again in fp16, and nothing to resume from.
"""

from __future__ import annotations

import os
import pickle
from collections import OrderedDict
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch
from torch import nn

from uni6d.files import atomic_write

__all__ = [
    "CHECKPOINT_FORMAT",
    "save_checkpoint",
    "load_checkpoint",
    "load_model_weights",
    "read_checkpoint_config",
    "check_plain_data",
    "export_weights",
]

CHECKPOINT_FORMAT = "uni6d-checkpoint"
_SCALARS = (type(None), bool, int, float, str, torch.Size)


def check_plain_data(obj: Any, name: str = "state") -> None:
    """Raise ``TypeError`` naming the first value that ``weights_only`` loading could not read.

    Allowed: tensors, ``None``, bool, int, float, str, torch dtypes / devices / sizes, and
    lists, tuples and dicts (str or int keys) of these.
    """
    stack: list[tuple[Any, str]] = [(obj, name)]
    while stack:
        value, where = stack.pop()
        # Exact types: a subclass (str-derived TorchVersion, a tensor subclass) needs its class
        # pickled by reference, which weights_only loading refuses.
        kind = type(value)
        if kind in _SCALARS or kind in (torch.Tensor, nn.Parameter) or isinstance(value, (torch.dtype, torch.device)):
            continue
        if kind in (list, tuple):
            stack.extend((v, f"{where}[{i}]") for i, v in enumerate(value))
        elif kind in (dict, OrderedDict):
            for k, v in value.items():
                if not isinstance(k, (str, int)) or isinstance(k, bool):
                    raise TypeError(f"{where} has a key {k!r} of type {type(k).__name__}; use str or int keys")
                stack.append((v, f"{where}[{k!r}]"))
        else:
            raise TypeError(
                f"{where} is a {type(value).__module__}.{type(value).__name__}, which a weights_only "
                "checkpoint cannot hold; convert it to a tensor, number, string, list or dict"
            )


def save_checkpoint(path: str | os.PathLike, state: Mapping[str, Any]) -> Path:
    """Write ``state`` to ``path`` atomically (temporary file + rename); returns the path.

    Raises:
        TypeError: ``state`` holds a value that ``torch.load(weights_only=True)`` cannot read.
    """
    if not isinstance(state, Mapping):
        raise TypeError(f"state must be a dict, got {type(state).__name__}")
    state = dict(state)
    check_plain_data(state)
    path = Path(path)
    with atomic_write(path, "wb") as f:
        torch.save(state, f)
    return path


def load_checkpoint(path: str | os.PathLike, map_location: str | torch.device = "cpu") -> dict[str, Any]:
    """Read a checkpoint (any ``torch.save`` of plain data) with ``weights_only=True``.

    Raises:
        FileNotFoundError: ``path`` does not exist.
        ValueError: the file is not a PyTorch checkpoint, needs pickled Python code to load, or
            does not hold a dict.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint not found: {path}")
    try:
        data = torch.load(path, map_location=map_location, weights_only=True)
    except pickle.UnpicklingError as exc:
        if "weights only" in str(exc).lower() or "weights_only" in str(exc).lower():
            raise ValueError(
                f"{path} holds pickled Python objects, not only tensors and plain data; uni6d reads "
                "checkpoints with torch.load(weights_only=True) and never runs code from a file. "
                "If you trust it, load it yourself and re-save plain data (e.g. its state_dict)"
            ) from exc
        raise ValueError(f"{path} is not a PyTorch checkpoint: {exc}") from exc
    except Exception as exc:  # noqa: BLE001 - a foreign or torn file fails in many ways (IndexError, KeyError, ...)
        raise ValueError(f"{path} is not a PyTorch checkpoint (or is truncated): {type(exc).__name__}: {exc}") from exc
    if not isinstance(data, dict):
        raise ValueError(f"{path} holds a {type(data).__name__}, expected a dict (a checkpoint or a state_dict)")
    return data


def _state_dict_of(path_or_state: str | os.PathLike | Mapping[str, Any]) -> tuple[Mapping[str, Any], str]:
    if isinstance(path_or_state, Mapping):
        state, source = path_or_state, "the given state"
    elif isinstance(path_or_state, (str, os.PathLike)):
        state, source = load_checkpoint(path_or_state), str(path_or_state)
    else:
        raise TypeError(f"path_or_state must be a path or a dict, got {type(path_or_state).__name__}")
    if "model" in state and isinstance(state["model"], Mapping):
        state = state["model"]
    # modules may store plain data beside their tensors (nn.Module.get_extra_state)
    bad = next((k for k, v in state.items() if not isinstance(v, torch.Tensor) and not k.endswith("_extra_state")),
               None)
    if bad is not None:
        raise ValueError(f"{source} is not a model state_dict: entry {bad!r} is not a tensor")
    return state, source


def load_model_weights(
    model: nn.Module, path_or_state: str | os.PathLike | Mapping[str, Any], strict: bool = True
) -> tuple[list[str], list[str]]:
    """Load model weights from a checkpoint file, a checkpoint dict or a plain ``state_dict``.

    A ``module.`` prefix (a state saved from a DDP-wrapped model) is removed when the model's
    own keys lack it.

    Returns:
        ``(missing_keys, unexpected_keys)`` (both empty when ``strict``).

    Raises:
        ValueError: keys or shapes do not match (``strict``), or shapes do not match.
    """
    if not isinstance(model, nn.Module):
        raise TypeError(f"model must be a torch.nn.Module, got {type(model).__name__}")
    state, source = _state_dict_of(path_or_state)
    own = model.state_dict()
    if state and all(k.startswith("module.") for k in state) and not any(k.startswith("module.") for k in own):
        state = {k[len("module."):]: v for k, v in state.items()}
    shape_errors = [
        f"{k}: {tuple(v.shape)} in {source}, {tuple(own[k].shape)} in the model"
        for k, v in state.items()
        if k in own and isinstance(v, torch.Tensor) and tuple(v.shape) != tuple(own[k].shape)
    ]
    if shape_errors:
        raise ValueError(f"weights from {source} do not fit {type(model).__name__}: " + "; ".join(shape_errors[:5]))
    missing = [k for k in own if k not in state]
    unexpected = [k for k in state if k not in own]
    if strict and (missing or unexpected):
        raise ValueError(
            f"weights from {source} do not match {type(model).__name__}: "
            f"{len(missing)} missing (e.g. {missing[:3]}), {len(unexpected)} unexpected (e.g. {unexpected[:3]}); "
            "pass strict=False to load the matching part"
        )
    model.load_state_dict(state, strict=False)
    return missing, unexpected


def read_checkpoint_config(path_or_checkpoint: str | os.PathLike | Mapping[str, Any]) -> dict[str, Any]:
    """The resolved config dict stored in a checkpoint (build it with :func:`uni6d.config.from_dict`).

    Raises:
        ValueError: the checkpoint has no ``config`` entry.
    """
    if isinstance(path_or_checkpoint, Mapping):
        ckpt, source = path_or_checkpoint, "the given checkpoint"
    elif isinstance(path_or_checkpoint, (str, os.PathLike)):
        ckpt, source = load_checkpoint(path_or_checkpoint), str(path_or_checkpoint)
    else:
        raise TypeError(f"path_or_checkpoint must be a path or a dict, got {type(path_or_checkpoint).__name__}")
    config = ckpt.get("config")
    if not isinstance(config, dict):
        raise ValueError(f"{source} has no resolved config (no 'config' dict); was it written by uni6d.engine.train?")
    return config


_INFERENCE_KEYS = ("format", "version", "model", "config", "extra_state", "metrics", "epoch", "iteration")


def export_weights(src: str | os.PathLike, dst: str | os.PathLike, half: bool = False) -> Path:
    """Write the inference part of a training checkpoint to ``dst`` (atomically); returns ``dst``.

    Drops the optimiser, scheduler, scaler and RNG states. With ``half`` the floating-point
    weights are stored as fp16; loading casts them back to the model's fp32 parameters, so a
    half copy differs from the original by fp16 rounding (relative 5e-4) only.

    Raises:
        ValueError: ``src`` is not a uni6d training checkpoint, or ``dst`` is ``src``.
    """
    src, dst = Path(src), Path(dst)
    if dst.exists() and dst.resolve() == src.resolve():
        raise ValueError(f"export destination {dst} is the source checkpoint; choose another file")
    ckpt = load_checkpoint(src)
    if ckpt.get("format") != CHECKPOINT_FORMAT or not isinstance(ckpt.get("model"), Mapping):
        raise ValueError(f"{src} is not a uni6d training checkpoint (no format {CHECKPOINT_FORMAT!r} with a model)")
    out = {k: ckpt[k] for k in _INFERENCE_KEYS if k in ckpt}
    if half:
        out["model"] = {k: v.half() if isinstance(v, torch.Tensor) and v.is_floating_point() else v
                        for k, v in ckpt["model"].items()}  # fmt: skip
    out["exported"] = {"from": str(src), "half": bool(half)}
    return save_checkpoint(dst, out)
