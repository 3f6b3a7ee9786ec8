"""Step 1: the RGB-D Mask R-CNN (instance-outside noise elimination, SPEC §2.2).

Every public name of :mod:`.maskrcnn` is re-exported here.
"""

from uni6d._compat import moved_names

from . import maskrcnn
from .maskrcnn import *  # noqa: F401,F403

__all__ = [*maskrcnn.__all__]


# the names that moved in 0.2 (issue 22)
__getattr__ = moved_names(__name__, maskrcnn.MOVED_NAMES)
