"""The frame subset: which ``n`` frames of a split a quick run, an evaluation or a check reads.

One helper, so every command that takes ``--max-frames`` (and ``data.max_frames`` of the
configs) picks the same frames of a split for the same ``n``.
"""

from __future__ import annotations

import typing
from collections.abc import Sequence
from typing import Literal, TypeVar

import numpy as np

from uni6d.geometry.checks import check_choice

__all__ = ["FrameSpacing", "FRAME_SPACINGS", "select_frames"]

T = TypeVar("T")

FrameSpacing = Literal["even", "first", "stride"]
"""How :func:`select_frames` spreads ``n`` frames over a split."""
FRAME_SPACINGS: tuple[str, ...] = typing.get_args(FrameSpacing)


def select_frames(frame_ids: Sequence[T], n: int | None, spacing: FrameSpacing = "even") -> list[T]:
    """At most ``n`` of ``frame_ids``, in their order.

    Args:
        frame_ids: the split's frame ids (any items).
        n: how many to keep; None keeps all, and so does an ``n`` >= the number of frames.
            Callers whose option reads "0 = all" pass ``max_frames or None``.
        spacing: ``"even"``: evenly spaced, the first and the last frame included (indices
            ``round(linspace(0, N - 1, n))``; what the evaluations and ``uni6d data check`` read);
            ``"first"``: the first ``n`` (training on ``data.max_frames``); ``"stride"``: every
            ``max(1, N // n)``-th frame from the first, at most ``n`` of them (the probes).

    Returns:
        A new list.
    """
    check_choice(spacing, "spacing", FRAME_SPACINGS)
    ids = list(frame_ids)
    if n is None or len(ids) <= n:
        return ids
    if spacing == "first":
        return ids[:n]
    if spacing == "stride":
        return ids[:: max(1, len(ids) // n)][:n]
    return [ids[i] for i in np.linspace(0, len(ids) - 1, n).round().astype(int)]
