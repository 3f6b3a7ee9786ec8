"""Pose-estimation metrics (numpy in and out, float64, metres; SPEC §4).

Per-instance errors (:mod:`.pose_errors`): ADD, ADD-S, ADD(S), rotation error (plain and
symmetry-aware), translation error, MSSD, MSPD, 2D projection error. Areas and accuracies of error sets (:mod:`.accuracy`): the
YCB-Video VOCap AUC in percent, the exact area and accuracies as fractions. Per-object
accumulation and reports (:mod:`.evaluator`). Step-1 segmentation: COCO box/mask AP and
the mIoU of matched instances (:mod:`.segmentation`). The spread of measured times
(:mod:`.timing`). Every public name is re-exported here.
"""

from . import accuracy, evaluator, pose_errors, segmentation, timing
from .accuracy import *  # noqa: F401,F403
from .evaluator import *  # noqa: F401,F403
from .pose_errors import *  # noqa: F401,F403
from .segmentation import *  # noqa: F401,F403
from .timing import *  # noqa: F401,F403

__all__ = [*pose_errors.__all__, *accuracy.__all__, *evaluator.__all__, *segmentation.__all__, *timing.__all__]
