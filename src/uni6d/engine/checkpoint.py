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

:func:`publish_weights` is the export for files that travel (``weights/``): no machine paths
(the step-1 checkpoint is recorded relative to the file, the training data and other training
inputs are dropped) and, in ``extra_state["objects"]``, a small summary of each object model
(name, diameter, box, 300 surface points), so that ``uni6d predict`` draws its overlays with
nothing but the checkpoint. A relative path in a checkpoint's config is looked up beside the
checkpoint first (:func:`resolve_recorded_path`).

A write killed mid-way (``kill -9``) leaves its temporary ``.NAME.pth.XXXXXXXX.tmp`` beside the
checkpoint; the training engine removes those of its run folder when it resumes or saves
(:func:`remove_stale_temporaries`).
"""

from __future__ import annotations

import os
import pickle
import re
import warnings
from collections import OrderedDict
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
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
    "publish_weights",
    "remove_stale_temporaries",
    "resolve_recorded_path",
    "object_records",
    "read_checkpoint_objects",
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


_ZIP_MAGIC = b"PK\x03\x04"  # torch.save's format since PyTorch 1.6
_PICKLE_PROTOCOLS = tuple(bytes([0x80, v]) for v in range(2, 6))  # the legacy torch.save format starts so
_FILE_KINDS = ((b"\x89PNG", "a PNG image"), (b"\xff\xd8\xff", "a JPEG image"), (b"%PDF", "a PDF file"))


def _file_kind(head: bytes) -> str | None:
    """What the first bytes of a file that is not a torch checkpoint look like (None: it may be one)."""
    if not head:
        return "an empty file"
    if head.startswith(_ZIP_MAGIC) or head[:2] in _PICKLE_PROTOCOLS:
        return None
    for magic, kind in _FILE_KINDS:
        if head.startswith(magic):
            return kind
    try:
        text = head.decode("utf-8")
    except UnicodeDecodeError:
        return "binary data of an unknown format"
    if "\x00" in text:
        return "binary data of an unknown format"
    first = text.strip().splitlines()[0][:40] if text.strip() else ""
    return f"text ({first!r}...)" if first else "a text file of blanks"


def load_checkpoint(path: str | os.PathLike, map_location: str | torch.device = "cpu") -> dict[str, Any]:
    """Read a checkpoint (any ``torch.save`` of plain data) with ``weights_only=True``.

    Every error is one line that names the file: not a checkpoint (says what the file looks
    like), truncated or corrupt, or asking to run code when unpickled (refused, never run).

    Raises:
        FileNotFoundError: ``path`` does not exist.
        ValueError: the file is not a PyTorch checkpoint, is truncated, needs pickled Python code
            to load, or does not hold a dict.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint not found: {path}")
    with open(path, "rb") as f:
        kind = _file_kind(f.read(4096))
    if kind is not None:
        raise ValueError(
            f"{path}: not a uni6d checkpoint (expected a torch .pth file written by uni6d train, got {kind})"
        )
    try:
        with warnings.catch_warnings():  # e.g. "Detected pickle protocol 4": the error below says it all
            warnings.simplefilter("ignore")
            data = torch.load(path, map_location=map_location, weights_only=True)
    except pickle.UnpicklingError as exc:
        if "weights only" in str(exc).lower() or "weights_only" in str(exc).lower():
            found = re.search(r"GLOBAL ([\w.]+)", str(exc))
            what = f" ({found.group(1)})" if found else ""
            raise ValueError(
                f"{path}: refused: it asks to run Python code when loaded{what}; uni6d reads checkpoints with "
                "torch.load(weights_only=True) and never runs code from a file (if you trust the file, load it "
                "yourself and re-save its tensors)"
            ) from None
        raise ValueError(f"{path}: a truncated or corrupt checkpoint ({_first_line(exc)})") from None
    except Exception as exc:  # noqa: BLE001 - a torn file fails in many ways (RuntimeError, EOFError, KeyError, ...)
        raise ValueError(
            f"{path}: a truncated or corrupt checkpoint ({type(exc).__name__}: "
            f"{_first_line(exc) or 'ends early'}); copy or export it again"
        ) from None
    if not isinstance(data, dict):
        raise ValueError(f"{path} holds a {type(data).__name__}, expected a dict (a checkpoint or a state_dict)")
    return data


def _first_line(exc: BaseException) -> str:
    """The first sentence of an exception's message (torch's run over several lines)."""
    text = " ".join(str(exc).split())
    return text.split(". ")[0][:160]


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
    bad = next(
        (k for k, v in state.items() if not isinstance(v, torch.Tensor) and not k.endswith("_extra_state")), None
    )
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
        state = {k[len("module.") :]: v for k, v in state.items()}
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
        out["model"] = {
            k: v.half() if isinstance(v, torch.Tensor) and v.is_floating_point() else v
            for k, v in ckpt["model"].items()
        }
    out["exported"] = {"from": str(src), "half": bool(half)}
    return save_checkpoint(dst, out)


def remove_stale_temporaries(folder: str | os.PathLike) -> list[Path]:
    """Delete the temporary files that interrupted atomic writes left in ``folder`` (not below).

    :func:`uni6d.files.atomic_write` names them ``.NAME.XXXXXXXX.tmp``; a process killed between
    the write and the rename (``kill -9``, power loss) leaves one, as large as a checkpoint.
    Call it only where no other process is writing into ``folder``. Returns the removed files.
    """
    folder = Path(folder)
    if not folder.is_dir():
        return []
    removed = []
    for tmp in folder.glob(".*.tmp"):
        if tmp.is_file():
            try:
                tmp.unlink()
            except FileNotFoundError:
                continue
            removed.append(tmp)
    return removed


def resolve_recorded_path(checkpoint: str | os.PathLike, value: str) -> str:
    """A path recorded in the config of ``checkpoint``, as a path usable from here.

    An empty or absolute value is returned as is. A relative one is looked up beside the
    checkpoint first (what :func:`publish_weights` records); when nothing is there it is
    returned unchanged (older runs stored paths relative to their working directory).
    """
    if not value or os.path.isabs(value):
        return value
    beside = Path(checkpoint).parent / value
    return str(beside) if beside.exists() else value


def object_records(models: Mapping[int, Any], n_points: int = 300) -> list[dict[str, Any]]:
    """Plain-data summaries of object models (:class:`uni6d.models3d.ObjectModel`) for a checkpoint.

    Each holds ``obj_id``, ``name``, ``diameter`` (m), ``bbox_min`` / ``bbox_size`` (3, m) and
    ``points``: (P, 3) float32 tensor, m, at most ``n_points`` of the model's points (evenly
    strided): what the overlays draw. About 4 KB per object.
    """
    records = []
    for obj_id in sorted(models):
        m = models[obj_id]
        pts = np.asarray(m.points, np.float32)
        pts = pts[:: max(1, -(-len(pts) // n_points))]
        records.append(
            {
                "obj_id": int(obj_id),
                "name": str(m.name),
                "diameter": float(m.diameter),
                "bbox_min": [float(v) for v in m.bbox_min],
                "bbox_size": [float(v) for v in m.bbox_size],
                "points": torch.from_numpy(np.ascontiguousarray(pts)),
            }
        )
    return records


def read_checkpoint_objects(path_or_checkpoint: str | os.PathLike | Mapping[str, Any]) -> dict[int, Any]:
    """{obj_id: ObjectModel} from the object summaries a checkpoint carries (:func:`object_records`);
    empty when it carries none. The models are point clouds (no faces): enough to draw overlays."""
    from uni6d.models3d import ObjectModel

    ckpt = path_or_checkpoint
    if isinstance(ckpt, (str, os.PathLike)):
        ckpt = load_checkpoint(ckpt)
    records = (ckpt.get("extra_state") or {}).get("objects") or []
    models = {}
    for r in records:
        pts = r["points"].double().numpy() if isinstance(r["points"], torch.Tensor) else np.asarray(r["points"], float)
        models[int(r["obj_id"])] = ObjectModel(
            obj_id=int(r["obj_id"]),
            name=str(r["name"]),
            vertices=pts,
            faces=None,
            points=pts,
            diameter=float(r["diameter"]),
            bbox_min=np.asarray(r["bbox_min"], float),
            bbox_size=np.asarray(r["bbox_size"], float),
        )
    return models


# Training inputs a published file does not need and must not carry (they name the trainer's disk).
_TRAINING_PATHS = (
    ("data", "path"),
    ("model", "pretrained"),
    ("model", "xyz_init"),
    ("detector", "pretrained"),
    ("aug", "background_dir"),
    ("loss", "target_cache"),
)


def publish_weights(
    src: str | os.PathLike,
    dst: str | os.PathLike,
    seg_checkpoint: str | os.PathLike | None = None,
    models: Mapping[int, Any] | None = None,
    half: bool = False,
) -> Path:
    """Write the inference part of ``src`` to ``dst`` as a file that travels; returns ``dst``.

    Like :func:`export_weights` (no optimiser, scheduler, scaler or RNG state), and:

    - ``seg_checkpoint`` (a step-2 file's step-1 checkpoint; default: the recorded one) is
      stored relative to ``dst``'s folder, so it must lie in that folder or below it;
    - the training data path and the other training inputs (pretrained weights, background
      folder, target cache) are cleared, and ``exported.from`` keeps only the run folder's and
      the file's names (``v2/final.pth``);
    - ``models`` ({obj_id: ObjectModel}, e.g. the training dataset's), when given, are stored as
      :func:`object_records` for the overlays.

    ``src`` may be ``dst`` (the file is replaced atomically). With ``half`` (or when ``src`` was
    exported half) the floating-point weights are fp16.

    Raises:
        ValueError: ``src`` is not a uni6d checkpoint, or the step-1 checkpoint does not exist or
            lies outside ``dst``'s folder.
    """
    src, dst = Path(src), Path(dst)
    ckpt = load_checkpoint(src)
    if ckpt.get("format") != CHECKPOINT_FORMAT or not isinstance(ckpt.get("model"), Mapping):
        raise ValueError(f"{src} is not a uni6d training checkpoint (no format {CHECKPOINT_FORMAT!r} with a model)")
    out = {k: ckpt[k] for k in _INFERENCE_KEYS if k in ckpt}
    half = bool(half or (ckpt.get("exported") or {}).get("half"))
    if half:
        out["model"] = {
            k: v.half() if isinstance(v, torch.Tensor) and v.is_floating_point() else v
            for k, v in ckpt["model"].items()
        }
    config = {k: dict(v) if isinstance(v, dict) else v for k, v in (ckpt.get("config") or {}).items()}
    for section, key in _TRAINING_PATHS:
        if isinstance(config.get(section), dict) and config[section].get(key):
            config[section][key] = ""
    extra = dict(ckpt.get("extra_state") or {})
    recorded = seg_checkpoint or resolve_recorded_path(src, str(config.get("seg_checkpoint") or ""))
    if recorded:
        seg = Path(recorded)
        if not seg.is_file():
            raise ValueError(f"{src}: its step-1 checkpoint {seg} does not exist; pass seg_checkpoint")
        relative = os.path.relpath(seg.resolve(), dst.parent.resolve())
        if relative.startswith(".."):
            raise ValueError(
                f"the step-1 checkpoint {seg} must lie in {dst.parent} (or below) to be recorded "
                "relative to the published file; copy it there"
            )
        config["seg_checkpoint"] = extra["seg_checkpoint"] = Path(relative).as_posix()
    if models is not None:
        extra["objects"] = object_records(models)
    out["config"], out["extra_state"] = config, extra
    origin = Path(str((ckpt.get("exported") or {}).get("from") or src))  # the training run, when re-published
    out["exported"] = {
        "from": Path(*origin.parts[-2:]).as_posix() if len(origin.parts) > 1 else origin.name,
        "half": half,
    }
    return save_checkpoint(dst, out)
