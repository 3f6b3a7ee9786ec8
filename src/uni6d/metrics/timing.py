"""The spread of measured times: what the evaluation's ``results.json`` and ``uni6d benchmark``
report for each stage (SPEC §5)."""

from __future__ import annotations

import statistics
from collections.abc import Sequence

import numpy as np

__all__ = ["timing_spread"]


def timing_spread(values: Sequence[float]) -> dict[str, float]:
    """``{"median", "p10", "p90", "n"}`` of a list of times (ms); {} for none."""
    if not values:
        return {}
    p10, p90 = np.percentile(values, [10, 90])
    return {"median": float(statistics.median(values)), "p10": float(p10), "p90": float(p90), "n": len(values)}
