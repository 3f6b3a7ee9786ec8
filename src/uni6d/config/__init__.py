"""Typed configs (frozen dataclasses) with strict YAML presets and ``--set`` overrides."""

from .common import BACKBONES, NORMS, Backbone, DataConfig, InputConfig, Norm, OptimConfig, TrainConfig
from .core import ConfigError, apply_overrides, from_dict, load_config, preset_names, save_config, to_dict
from .pose import PoseAugConfig, PoseConfig, PoseInstanceConfig, PoseLossConfig, PoseModelConfig
from .seg import SegAugConfig, SegConfig, SegModelConfig

__all__ = [
    "ConfigError",
    "from_dict",
    "to_dict",
    "apply_overrides",
    "load_config",
    "preset_names",
    "save_config",
    "Backbone",
    "BACKBONES",
    "Norm",
    "NORMS",
    "DataConfig",
    "InputConfig",
    "OptimConfig",
    "TrainConfig",
    "SegConfig",
    "SegModelConfig",
    "SegAugConfig",
    "PoseModelConfig",
    "PoseConfig",
    "PoseInstanceConfig",
    "PoseAugConfig",
    "PoseLossConfig",
]
