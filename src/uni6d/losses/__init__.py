"""Training losses as plain functions (SPEC §2.4).

- :mod:`uni6d.losses.pose`: the step-2 losses of Uni6Dv2 (L_rt, L_abc, L_depth, their weighted
  sum and the λ0 schedule).
"""

from __future__ import annotations

from uni6d.losses.pose import (
    LAMBDA0_MAIN_TEXT,
    LAMBDA0_SUPPLEMENT,
    abc_loss,
    depth_loss,
    lambda0_schedule,
    normals_valid,
    pad_symmetries,
    rt_loss,
    total_loss,
)

from . import pose

__all__ = [*pose.__all__]
