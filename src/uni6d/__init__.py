"""uni6d: RGB-D 6D object pose estimation — Uni6Dv2 (default) and the Uni6D baseline.

Conventions (metres, OpenCV camera, ``x_cam = R_m2c @ x_model + t_m2c``, quaternions w-first)
are stated once in :mod:`uni6d.conventions`.
"""

from ._compat import install_module_aliases
from .structures import Detections, Instance, PoseEstimate, RGBDFrame

install_module_aliases()  # the module paths of 0.1 (uni6d.cli, uni6d.estimator, ...), for one release

__version__ = "0.2.0"

__all__ = ["__version__", "RGBDFrame", "Instance", "Detections", "PoseEstimate", "PoseEstimator"]


def __getattr__(name: str):
    # PoseEstimator imports torch and the models: loaded on first use, so `import uni6d` stays light
    if name == "PoseEstimator":
        from uni6d.inference.estimator import PoseEstimator

        return PoseEstimator
    raise AttributeError(f"module 'uni6d' has no attribute {name!r}")
