"""Step 2 of Uni6Dv2: the pose network on instance crops (SPEC §2.3), and the Uni6D baseline.

- :mod:`.denoiser`: the depth denoiser (:class:`DepthDenoiser`), between RoIAlign and the heads.
- :mod:`.heads`: the heads on RoI features: :class:`AuxReconstructionHead`, :class:`AbcHead`,
  :class:`RTHead`.
- :mod:`.network`: the input normalisation, the aligned multi-level RoIAlign and :class:`PoseNet`.
- :mod:`.output`: what a step-2 network returns (:class:`PoseOutput`) and the translation codec.
- :mod:`.protocol`: :class:`PoseNetwork`, the interface both step-2 networks implement.
- :mod:`.uni6d_net`: :class:`Uni6DNet`, the Uni6D baseline (one network, detector and pose heads).

:func:`uni6d.models.build.build_pose_network` builds the network of a step-2 config (a
:class:`PoseNet` from :func:`~uni6d.models.build.build_pose_model`, or a :class:`Uni6DNet`).
"""

from . import denoiser, heads, network, output, protocol
from .denoiser import *  # noqa: F401,F403
from .heads import *  # noqa: F401,F403
from .network import *  # noqa: F401,F403
from .output import *  # noqa: F401,F403
from .protocol import *  # noqa: F401,F403

__all__ = [*denoiser.__all__, *heads.__all__, *network.__all__, *output.__all__, *protocol.__all__]
