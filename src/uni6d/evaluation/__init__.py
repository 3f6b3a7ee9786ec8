"""Evaluation as the papers do it: ``uni6d evaluate``.

- :mod:`.pose`: the pose evaluation of a split (paper tables, results.json, BOP CSV, curves).
- :mod:`.seg`: step 1's COCO mask and box AP.
- :mod:`.oracle`: the "based on GT" test-time inputs and the matching of estimates to GT.

The public names of :mod:`.pose` (``uni6d.evaluation`` was that module before 0.2) and of
:mod:`.oracle` and :mod:`.seg` are re-exported here.
"""

from . import oracle, pose, seg
from .oracle import *  # noqa: F401,F403
from .pose import *  # noqa: F401,F403
from .seg import *  # noqa: F401,F403

__all__ = [*pose.__all__, *oracle.__all__, *seg.__all__]
