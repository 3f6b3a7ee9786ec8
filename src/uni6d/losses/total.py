"""Uni6Dv2 Eq. 5, ``L = λ0 L_rt + λ1 L_abc + λ2 L_depth`` (:func:`total_loss`), and the λ0
schedule over epochs (:func:`lambda0_schedule`; the supplement's by default, SPEC §2.4).
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Mapping, Sequence

import numpy as np
import torch

from uni6d.geometry.checks import check_integer, is_int

__all__ = ["LAMBDA0_SUPPLEMENT", "LAMBDA0_MAIN_TEXT", "lambda0_schedule", "total_loss"]


LAMBDA0_SUPPLEMENT = ((15, 25, 35), (1.0, 5.0, 10.0, 20.0))
"""``(milestones, values)`` of λ0 in the paper's supplement (SPEC §2.4, the default): 1 in
(1-based) epochs 1-15, 5 in 16-25, 10 in 26-35, 20 in 36-40."""


LAMBDA0_MAIN_TEXT = ((19, 29, 37), (1.0, 5.0, 20.0, 50.0))
"""``(milestones, values)`` of λ0 in the paper's main text: 1 in (1-based) epochs [1, 20),
5 in [20, 30), 20 in [30, 38), 50 in [38, 40]; the 1-based epoch 20 is the 0-based epoch 19."""


def lambda0_schedule(
    epoch: int,
    milestones: Sequence[int] = LAMBDA0_SUPPLEMENT[0],
    values: Sequence[float] = LAMBDA0_SUPPLEMENT[1],
) -> float:
    """λ0 of Eq. 5 for a 0-based epoch: ``values[number of milestones <= epoch]``.

    The default is the supplement's schedule (1 / 5 / 10 / 20 from the 0-based epochs
    0 / 15 / 25 / 35, SPEC §2.4); the main text's is ``lambda0_schedule(epoch,
    *LAMBDA0_MAIN_TEXT)`` (1 / 5 / 20 / 50 from 0 / 19 / 29 / 37). Milestones read like the
    learning-rate schedule's (``uni6d.engine.schedule``): a milestone at 15 changes the value
    from the 16th epoch (0-based 15) on.

    Args:
        epoch: 0-based epoch, >= 0 (past the last milestone the last value holds).
        milestones: strictly increasing non-negative epochs.
        values: ``len(milestones) + 1`` finite weights.

    Returns:
        λ0 as a float.
    """
    check_integer(epoch, "epoch", 0, unit=" (0-based)")
    if isinstance(milestones, (str, bytes)) or not isinstance(milestones, Sequence):
        raise TypeError(f"milestones must be a sequence of ints, got {type(milestones).__name__}")
    if isinstance(values, (str, bytes)) or not isinstance(values, Sequence):
        raise TypeError(f"values must be a sequence of numbers, got {type(values).__name__}")
    ms = list(milestones)
    if any(not is_int(m) or m < 0 for m in ms):
        raise ValueError(f"milestones must be non-negative ints, got {ms}")
    if any(b <= a for a, b in zip(ms, ms[1:])):
        raise ValueError(f"milestones must be strictly increasing, got {ms}")
    if len(values) != len(ms) + 1:
        raise ValueError(f"values must hold len(milestones) + 1 = {len(ms) + 1} weights, got {len(values)}")
    if any(
        isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)) or not math.isfinite(v)
        for v in values
    ):
        raise ValueError(f"values must be finite numbers, got {list(values)}")
    return float(values[bisect.bisect_right(ms, int(epoch))])


def total_loss(
    terms: Mapping[str, torch.Tensor], lambdas: Mapping[str, float | torch.Tensor]
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """The step-2 objective ``L = λ0 L_rt + λ1 L_abc + λ2 L_depth`` (Uni6Dv2 Eq. 5).

    Generic in the names: ``L = sum_k lambdas[k] * terms[k]``. Use the keys "rt", "abc",
    "depth" with ``lambdas = {"rt": lambda0_schedule(epoch), "abc": 1.0, "depth": 1.0}``. A
    weight whose term is absent is ignored (an ablation without that head); a term without a
    weight is an error.

    Args:
        terms: name -> scalar loss tensor.
        lambdas: name -> weight (float or scalar tensor).

    Returns:
        ``(loss, logged)``: the weighted total (scalar, with autograd) and a dict for the
        training engine's loss contract: ``"loss"`` -> the total, and every raw (unweighted)
        term detached.
    """
    if not isinstance(terms, Mapping) or len(terms) == 0:
        raise TypeError(f"terms must be a non-empty mapping name -> scalar tensor, got {terms!r:.80}")
    if not isinstance(lambdas, Mapping):
        raise TypeError(f"lambdas must be a mapping name -> weight, got {type(lambdas).__name__}")
    if "loss" in terms:
        raise ValueError("terms must not contain the key 'loss' (it names the weighted total)")
    total = None
    logged: dict[str, torch.Tensor] = {}
    for name, value in terms.items():
        if not isinstance(value, torch.Tensor) or value.ndim != 0:
            what = type(value).__name__ if not isinstance(value, torch.Tensor) else f"shape {tuple(value.shape)}"
            raise TypeError(f"terms[{name!r}] must be a scalar tensor, got {what}")
        if name not in lambdas:
            raise ValueError(f"terms[{name!r}] has no weight in lambdas (keys {sorted(lambdas)})")
        lam = lambdas[name]
        if isinstance(lam, bool) or not isinstance(lam, (int, float, np.integer, np.floating, torch.Tensor)):
            raise TypeError(f"lambdas[{name!r}] must be a number, got {type(lam).__name__}")
        weighted = lam * value
        total = weighted if total is None else total + weighted
        logged[name] = value.detach()
    return total, {"loss": total, **logged}
