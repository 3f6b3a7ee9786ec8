"""Step 1: the RGB-D Mask R-CNN (instance-outside noise elimination, SPEC §2.2).

Every public name of :mod:`.maskrcnn` is re-exported here.
"""

from uni6d._compat import moved_names

from . import maskrcnn
from .maskrcnn import *  # noqa: F401,F403

__all__ = [*maskrcnn.__all__]


# names that moved in 0.2 (issue 22); the old paths go in the next release
__getattr__ = moved_names(
    __name__,
    {
        "group_norm": "uni6d.models.backbones",
        "adapt_first_conv": "uni6d.models.backbones",
        "resnet_fpn": "uni6d.models.backbones",
        "mobilenet_fpn": "uni6d.models.backbones",
        "PretrainedReport": "uni6d.models.backbones",
        "load_pretrained_state": "uni6d.models.backbones",
    },
)
