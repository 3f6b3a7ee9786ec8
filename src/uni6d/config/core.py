"""Typed configuration: frozen dataclasses, strict YAML, ``--set a.b=v`` overrides.

A config is a tree of frozen dataclasses. :func:`from_dict` builds one from plain data and
rejects unknown keys with the nearest valid key ("unknown key 'optim.lr_rate'; did you mean
'optim.lr'?"), and values of the wrong type with the field's expected type. :func:`load_config`
reads a preset name or a YAML file and applies ``key=value`` overrides (values parsed as YAML,
so ``--set optim.milestones=[10,20]`` works). :func:`to_dict` gives the resolved config that every
checkpoint and result stores, and :func:`from_dict` reads it back exactly.

Presets are YAML files shipped in ``uni6d/config/presets/`` named ``<kind>_<name>.yaml``
(e.g. ``seg_lite.yaml``); each is complete on its own (no inheritance chains).

A numeric field's allowed range is declared once, on the field (:func:`ranged`); every config
class checks its ranged fields in ``__post_init__`` (:func:`check_ranges`), so a config built
from YAML, an override, a checkpoint or Python code is refused alike, and :func:`from_dict` names
the full key ("optim.max_iters must be an integer >= 0 (0 = count epochs), got -5").
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import re
import types
import typing
from collections.abc import Mapping
from pathlib import Path
from typing import Any, TypeVar

import yaml

__all__ = [
    "ConfigError",
    "ranged",
    "check_ranges",
    "field_choices",
    "from_dict",
    "to_dict",
    "apply_overrides",
    "load_config",
    "preset_names",
    "save_config",
]

# numbers in exponent notation without a dot (1e-4, 5E3), which YAML 1.1 reads as strings
_YAML11_EXPONENT = re.compile(r"[-+]?[0-9]+[eE][-+]?[0-9]+")

T = TypeVar("T")
PRESET_DIR = Path(__file__).resolve().parent / "presets"


class ConfigError(ValueError):
    """A config file, preset or override is invalid; the message names the key.

    ``key`` is the dotted key at fault when one is known (``"optim.max_iters"``), else None.
    """

    def __init__(self, message: str, key: str | None = None, detail: str | None = None) -> None:
        super().__init__(message)
        self.key = key
        self.detail = detail  # the message without the key, to re-prefix it with the section


@dataclasses.dataclass(frozen=True)
class _Range:
    ge: float | None = None
    gt: float | None = None
    le: float | None = None
    lt: float | None = None
    note: str = ""

    def contains(self, v: float) -> bool:  # written so that NaN is outside every range
        return (
            (self.ge is None or v >= self.ge)
            and (self.gt is None or v > self.gt)
            and (self.le is None or v <= self.le)
            and (self.lt is None or v < self.lt)
        )

    def describe(self, integer: bool) -> str:
        kind = "an integer" if integer else "a number"
        low = f"[{_num(self.ge)}" if self.ge is not None else f"({_num(self.gt)}" if self.gt is not None else ""
        high = f"{_num(self.le)}]" if self.le is not None else f"{_num(self.lt)})" if self.lt is not None else ""
        if low and high:
            text = f"{kind} in {low}, {high}"
        elif low:
            text = f"{kind} {'>=' if self.ge is not None else '>'} {low[1:]}"
        elif high:
            text = f"{kind} {'<=' if self.le is not None else '<'} {high[:-1]}"
        else:
            text = f"a finite {'integer' if integer else 'number'}"
        return text + (f" ({self.note})" if self.note else "")


def _num(x: float) -> str:
    return str(x) if isinstance(x, int) else f"{x:g}"


def ranged(
    default: Any,
    *,
    ge: float | None = None,
    gt: float | None = None,
    le: float | None = None,
    lt: float | None = None,
    note: str = "",
) -> Any:
    """A dataclass field whose value (every item, for a tuple) must lie in a range.

    ``ge``/``gt``/``le``/``lt``: the bounds (>=, >, <=, <); ``note``: what a special value means,
    shown in the error ("0 = count epochs"). Floats must also be finite. Checked by
    :func:`check_ranges`, which every config class calls in ``__post_init__``.
    """
    return dataclasses.field(default=default, metadata={"range": _Range(ge, gt, le, lt, note)})


def check_ranges(config: Any) -> None:
    """Raise :class:`ConfigError` naming the first field of ``config`` outside its declared range.

    A range is the metadata :func:`ranged` declares, or a plain mapping of the same bounds
    (``{"ge": 1}``): a type below the config (:class:`uni6d.geometry.InputSpec`) declares its
    ranges so without importing this module.
    """
    for f in dataclasses.fields(config):
        bounds = f.metadata.get("range")
        if bounds is None:
            continue
        if isinstance(bounds, Mapping):
            bounds = _Range(**bounds)
        integer = "int" in str(f.type)  # the annotation: "int", "tuple[int, ...]" or "float", ...
        value = getattr(config, f.name)
        items = list(enumerate(value)) if isinstance(value, (list, tuple)) else [(None, value)]
        for i, v in items:
            name = f.name if i is None else f"{f.name}[{i}]"
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                numeric = False
            else:
                numeric = isinstance(v, int) if integer else math.isfinite(v)
            if not numeric or not bounds.contains(v):
                detail = f"must be {bounds.describe(integer)}, got {v!r}"
                raise ConfigError(f"{name} {detail}", key=name, detail=detail)


def _hints(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def field_choices(cls: type, name: str) -> tuple[Any, ...]:
    """The values a ``Literal`` field of config class ``cls`` allows, in declaration order.

    The config type is where a choice is spelled; code that needs the list reads it here
    (``field_choices(TrainConfig, "device")`` -> ``("auto", "cpu", "cuda")``). For a tuple of
    literals (``aux_targets``) the item's values; a union contributes its literal members.
    """
    tp = _hints(cls)[name]
    if typing.get_origin(tp) in (tuple, list):
        tp = typing.get_args(tp)[0]
    parts = typing.get_args(tp) if typing.get_origin(tp) in (typing.Union, types.UnionType) else (tp,)
    values = tuple(v for part in parts if typing.get_origin(part) is typing.Literal for v in typing.get_args(part))
    if not values:
        raise TypeError(f"{cls.__name__}.{name} is not a Literal field, got {tp!r}")
    return values


def _config_fields(cls_or_config: Any) -> tuple[dataclasses.Field, ...]:
    """The fields of a config class that are config keys: all but those with ``metadata={"saved": False}``.

    Such a field (``InputSpec.normal_max_depth_m``) keeps its default: it is neither saved in a
    checkpoint nor read from YAML or an override.
    """
    return tuple(f for f in dataclasses.fields(cls_or_config) if f.metadata.get("saved", True))


def _coerce(value: Any, tp: Any, key: str) -> Any:
    """``value`` converted to the annotated type ``tp`` (dataclass, tuple, union, scalars)."""
    origin = typing.get_origin(tp)
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise ConfigError(f"{key} must be a mapping of {tp.__name__} fields, got {type(value).__name__}")
        return _build(tp, value, key + ".")
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(tp)
        if value is None and type(None) in args:
            return None
        errors = []
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _coerce(value, arg, key)
            except ConfigError as exc:
                errors.append(str(exc))
        raise ConfigError(errors[0] if errors else f"{key}: cannot be {value!r}")
    if origin is typing.Literal:
        allowed = typing.get_args(tp)
        if value not in allowed:
            close = difflib.get_close_matches(str(value), [str(a) for a in allowed], n=1)
            hint = f"; did you mean {close[0]!r}?" if close else ""
            raise ConfigError(f"{key} must be one of {list(allowed)}, got {value!r}{hint}")
        return value
    if origin in (tuple, list):
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{key} must be a list, got {type(value).__name__} {value!r}")
        args = typing.get_args(tp)
        item_tp = args[0] if args else Any
        if origin is tuple and len(args) == 2 and args[1] is Ellipsis or origin is list:
            items = [_coerce(v, item_tp, f"{key}[{i}]") for i, v in enumerate(value)]
        else:
            if len(args) != len(value):
                raise ConfigError(f"{key} must have {len(args)} items, got {len(value)}")
            items = [_coerce(v, a, f"{key}[{i}]") for i, (v, a) in enumerate(zip(value, args))]
        return tuple(items) if origin is tuple else items
    if tp is Any:
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{key} must be true or false, got {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{key} must be an integer, got {value!r}")
        return value
    if tp is float:
        if isinstance(value, str) and _YAML11_EXPONENT.fullmatch(value.strip()):
            value = float(value)  # 1e-4: a number to any reader, a string to YAML 1.1 (it wants 1.0e-4)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{key} must be a number, got {value!r}")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{key} must be a string, got {value!r}")
        return value
    raise ConfigError(f"{key}: unsupported config type {tp!r}")


def _build(cls: type[T], data: dict, prefix: str = "") -> T:
    hints = _hints(cls)
    names = [f.name for f in _config_fields(cls)]
    unknown = [k for k in data if k not in names]
    if unknown:
        key = unknown[0]
        close = difflib.get_close_matches(str(key), names, n=1)
        hint = (
            f"; did you mean {prefix + close[0]!r}?"
            if close
            else f" (valid keys: {', '.join(prefix + n for n in names)})"
        )
        raise ConfigError(f"unknown key {prefix + str(key)!r}{hint}")
    kwargs = {k: _coerce(v, hints[k], prefix + k) for k, v in data.items()}
    try:
        return cls(**kwargs)
    except ConfigError as exc:
        if exc.detail is None or exc.key is None:
            raise
        raise ConfigError(f"{prefix}{exc.key} {exc.detail}", key=prefix + exc.key, detail=exc.detail) from None
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{prefix.rstrip('.') or cls.__name__}: {exc}") from exc


def from_dict(cls: type[T], data: dict | None) -> T:
    """Build config class ``cls`` from plain data, strictly (unknown keys and wrong types raise)."""
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(f"a {cls.__name__} config must be a mapping, got {type(data).__name__}")
    return _build(cls, data)


def to_dict(config: Any) -> dict:
    """The resolved config as plain data (tuples become lists): what checkpoints store."""

    def plain(v):
        if dataclasses.is_dataclass(v):
            return {f.name: plain(getattr(v, f.name)) for f in _config_fields(v)}
        if isinstance(v, (list, tuple)):
            return [plain(x) for x in v]
        return v

    return plain(config)


def _set_path(data: dict, cls: type, dotted: str, value: Any) -> None:
    parts = dotted.split(".")
    node, node_cls, prefix = data, cls, ""
    for i, part in enumerate(parts):
        names = [f.name for f in _config_fields(node_cls)]
        if part not in names:
            close = difflib.get_close_matches(part, names, n=1)
            hint = (
                f"; did you mean {prefix + close[0]!r}?"
                if close
                else f" (valid keys: {', '.join(prefix + n for n in names)})"
            )
            raise ConfigError(f"unknown key {prefix + part!r}{hint}")
        if i == len(parts) - 1:
            node[part] = value
            return
        sub_cls = _hints(node_cls)[part]
        if not dataclasses.is_dataclass(sub_cls):
            raise ConfigError(f"{prefix + part!r} is a value, not a section; cannot set {dotted!r}")
        node = node.setdefault(part, {})
        node_cls, prefix = sub_cls, prefix + part + "."


def apply_overrides(cls: type[T], data: dict, overrides: list[str] | tuple[str, ...] = ()) -> T:
    """Apply ``["a.b=v", ...]`` (v parsed as YAML) to plain ``data`` and build ``cls``."""
    data = yaml.safe_load(yaml.safe_dump(data)) or {}  # a deep copy with plain types
    for item in overrides:
        if "=" not in item:
            raise ConfigError(f"override {item!r} must look like key.sub=value")
        key, raw = item.split("=", 1)
        try:
            value = yaml.safe_load(raw) if raw.strip() else ""
        except yaml.YAMLError as exc:
            raise ConfigError(f"override {item!r}: cannot parse the value: {exc}") from exc
        _set_path(data, cls, key.strip(), value)
    return from_dict(cls, data)


def preset_names(kind: str) -> list[str]:
    """Names of the shipped presets of a config kind (``"seg"``, ``"pose"``, ...)."""
    return sorted(p.stem[len(kind) + 1 :] for p in PRESET_DIR.glob(f"{kind}_*.yaml"))


def _read_yaml(path: Path) -> dict:
    try:
        data = yaml.safe_load(path.read_text())
    except OSError as exc:
        raise ConfigError(f"cannot read config file {path}: {exc}") from exc
    except yaml.YAMLError as exc:
        raise ConfigError(f"config file {path} is not valid YAML: {exc}") from exc
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(f"config file {path} must hold a mapping, got {type(data).__name__}")
    return data


def load_config(cls: type[T], kind: str, preset_or_path: str, overrides: list[str] | tuple[str, ...] = ()) -> T:
    """A config from a shipped preset name (``"lite"``) or a YAML file path, then ``overrides``.

    Raises:
        ConfigError: unknown preset (lists the shipped ones), unreadable file, unknown key, bad value.
    """
    path = Path(preset_or_path)
    if path.suffix in (".yaml", ".yml") or path.exists():
        if not path.is_file():
            raise ConfigError(f"config file not found: {path}")
        data = _read_yaml(path)
    else:
        preset = PRESET_DIR / f"{kind}_{preset_or_path}.yaml"
        if not preset.is_file():
            raise ConfigError(
                f"unknown {kind} preset {preset_or_path!r}; shipped presets: {preset_names(kind)} "
                f"(or give a path to a YAML file)"
            )
        data = _read_yaml(preset)
    return apply_overrides(cls, data, overrides)


def save_config(config: Any, path: str | Path) -> Path:
    """Write the resolved config as YAML, atomically."""
    from uni6d.files import write_text_atomic

    return write_text_atomic(path, yaml.safe_dump(to_dict(config), sort_keys=False))
