"""Networks and the builders that turn configs into them.

- :mod:`.backbones`: ResNet / MobileNetV3 + FPN over C channels, shared by both steps, and the
  loading of local pretrained weights.
- :mod:`.segmentation`: step 1, the RGB-D Mask R-CNN (SPEC §2.2).
- :mod:`.pose`: step 2, the pose network and its parts (SPEC §2.3), and the Uni6D baseline.
- :mod:`.build`: the one place a config becomes modules (:func:`build_seg_model`, ...).

Every public name of backbones, segmentation and build is re-exported here.
"""

from . import backbones, build, segmentation
from .backbones import *  # noqa: F401,F403
from .build import *  # noqa: F401,F403
from .segmentation import *  # noqa: F401,F403

__all__ = [*backbones.__all__, *segmentation.__all__, *build.__all__]
