"""Deprecated (0.2): the step-2 losses are one module each, :mod:`uni6d.losses.rt`, ``.abc``,
``.depth`` and ``.total`` (every public name is in :mod:`uni6d.losses`); the translation codec
is in :mod:`uni6d.models.pose.output`. This path is removed in the next release."""

from __future__ import annotations

from uni6d._compat import moved_names

__all__: list[str] = []

_LOSSES = {
    "uni6d.losses.rt": ("rt_loss", "pad_symmetries", "closest_symmetric_gt"),
    "uni6d.losses.abc": ("abc_loss",),
    "uni6d.losses.depth": ("depth_loss", "normals_valid"),
    "uni6d.losses.total": ("LAMBDA0_SUPPLEMENT", "LAMBDA0_MAIN_TEXT", "lambda0_schedule", "total_loss"),
    "uni6d.losses.common": ("REDUCTIONS",),
    "uni6d.models.pose.output": ("TRANSLATION_MODES", "masked_centroid", "encode_translation", "decode_translation"),
}
__getattr__ = moved_names(__name__, {name: module for module, names in _LOSSES.items() for name in names})
