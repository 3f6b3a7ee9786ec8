"""Step 2 of Uni6Dv2: the pose network on instance crops (SPEC §2.3).

- :mod:`.denoiser`: the depth denoiser (:class:`DepthDenoiser`), between RoIAlign and the heads.
- :mod:`.heads`: the heads on RoI features: :class:`AuxReconstructionHead`, :class:`AbcHead`,
  :class:`RTHead`.
- :mod:`.network`: the input normalisation, the aligned multi-level RoIAlign and :class:`PoseNet`.
- :mod:`.output`: what a step-2 network returns (:class:`PoseOutput`) and the translation codec.
- :mod:`.uni6d_net`: :class:`Uni6DNet`, the Uni6D baseline (one network, detector and pose heads).

:func:`uni6d.models.build_pose_model` builds a :class:`PoseNet` from a ``PoseModelConfig``.
"""

from . import denoiser, heads, network, output
from .denoiser import *  # noqa: F401,F403
from .heads import *  # noqa: F401,F403
from .network import *  # noqa: F401,F403
from .output import *  # noqa: F401,F403

__all__ = [*denoiser.__all__, *heads.__all__, *network.__all__, *output.__all__]
