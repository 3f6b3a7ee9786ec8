"""Training losses as plain functions (SPEC §2.4).

- :mod:`uni6d.losses.pose`: the step-2 losses of Uni6Dv2 (L_rt, L_abc, L_depth, their weighted
  sum and the λ0 schedule).
"""

from __future__ import annotations

from uni6d._compat import moved_names
from uni6d.losses.pose import (
    LAMBDA0_MAIN_TEXT,
    LAMBDA0_SUPPLEMENT,
    abc_loss,
    closest_symmetric_gt,
    depth_loss,
    lambda0_schedule,
    normals_valid,
    pad_symmetries,
    rt_loss,
    total_loss,
)

from . import pose

__all__ = [*pose.__all__]


# names that moved in 0.2 (issue 22); the old paths go in the next release
__getattr__ = moved_names(
    __name__,
    {
        "TRANSLATION_MODES": "uni6d.models.pose.output",
        "masked_centroid": "uni6d.models.pose.output",
        "encode_translation": "uni6d.models.pose.output",
        "decode_translation": "uni6d.models.pose.output",
    },
)
