"""Pure geometry functions over numpy arrays and torch tensors (SPEC §1, §2.1, §2.5).

- :mod:`.camera`: project / back-project, depth -> points, crop and resize with the K update.
- :mod:`.rotations`: quaternion (w, x, y, z), 6D (Gram-Schmidt), axis-angle, geodesic angle.
- :mod:`.depth_units`: the one rule that judges a depth map's unit (median of the valid pixels).
- :mod:`.depth_completion`: ip_basic ``fill_in_fast`` and the YCB-V ``fill_in_multiscale``.
- :mod:`.normals`: the FFB6D / normalSpeed depth normals.
- :mod:`.input_maps`: the RGB, D, UV, XY, NRM, PE input groups and their stacking.
- :mod:`.checks`: the input checks of the whole package (not re-exported here: import them
  from ``uni6d.geometry.checks``).

``camera`` and ``rotations`` accept numpy or torch (one torch implementation; numpy in -> numpy
out, torch in -> torch out with autograd); the preprocessing modules are numpy. This package
imports nothing else of uni6d. Every public name of the modules is re-exported here.
"""

from . import camera, depth_completion, depth_units, input_maps, normals, rotations
from .camera import *  # noqa: F401,F403
from .depth_completion import *  # noqa: F401,F403
from .depth_units import *  # noqa: F401,F403
from .input_maps import *  # noqa: F401,F403
from .normals import *  # noqa: F401,F403
from .rotations import *  # noqa: F401,F403

__all__ = [
    *camera.__all__,
    *rotations.__all__,
    *depth_completion.__all__,
    *depth_units.__all__,
    *normals.__all__,
    *input_maps.__all__,
]
