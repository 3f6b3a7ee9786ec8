"""Step-2 training losses as plain functions (Uni6Dv2 Sec. 3.3; SPEC §2.3, §2.4).

Conventions (:mod:`uni6d.conventions`, stated once here):

- Poses ``x_cam = R @ x_model + t``, column vectors, ``R``/``t`` model-to-camera, metres.
  Model points are in the model frame; translations and reconstructed XYZ in the OpenCV
  camera frame.
- A symmetry transformation ``(R_s, t_s)`` maps the model onto itself in the model frame,
  ``x' = R_s x + t_s`` (BOP; :func:`uni6d.models3d.symmetry_transformations`), so
  ``(R* R_s, R* t_s + T*)`` is a GT pose as correct as ``(R*, T*)``.

One module a loss (the paper's equations):

- :mod:`.rt`, Eq. 2 ``L_rt = 1/m sum_x ||(R x + T) - (R* x + T*)||`` (L2 norm per point, not
  squared): :func:`rt_loss`, with the symmetry handling of SPEC §2.4 [ours].
- :mod:`.abc`, Eq. 3 ``L_abc = |a - a*| + |b - b*| + |c - c*|`` over the visible pixels: :func:`abc_loss`.
- :mod:`.depth`, Eq. 4 ``L_depth = |d - d*| + |x - x*| + |y - y*| + |nx - nx*| + |ny - ny*| + |nz - nz*|``:
  :func:`depth_loss`.
- :mod:`.total`, Eq. 5 ``L = λ0 L_rt + λ1 L_abc + λ2 L_depth``: :func:`total_loss`, λ0 from
  :func:`lambda0_schedule`.
- :mod:`.common`: what they share.

Every loss is computed in the promoted float dtype of its inputs, at least float32, with
autocast off (a half-precision sum over many pixels or points loses digits). Shapes are checked;
values are not (a value check would synchronise the device). Every public name is re-exported here.
"""

from __future__ import annotations

from uni6d._compat import moved_names

from . import abc, depth, rt, total
from .abc import *  # noqa: F401,F403
from .depth import *  # noqa: F401,F403
from .rt import *  # noqa: F401,F403
from .total import *  # noqa: F401,F403

__all__ = [*rt.__all__, *abc.__all__, *depth.__all__, *total.__all__]

# names that moved in 0.2 (issue 22); the old paths go in the next release
__getattr__ = moved_names(
    __name__,
    dict.fromkeys(
        ("TRANSLATION_MODES", "masked_centroid", "encode_translation", "decode_translation"), "uni6d.models.pose.output"
    ),
)
