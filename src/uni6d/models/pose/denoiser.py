"""The depth denoiser (SPEC §2.3, the paper's instance-inside noise elimination): residual blocks
on the RoI features between RoIAlign and the heads.
"""

from __future__ import annotations

from torch import Tensor, nn
from torchvision.ops.misc import Conv2dNormActivation

from uni6d.geometry.checks import check_int
from uni6d.models.backbones import group_norm

__all__ = ["ResidualBlock", "DepthDenoiser"]


class ResidualBlock(nn.Module):
    """``relu(x + GN(conv3x3(x)))`` (ResNet post-activation order, one conv): the residual
    branch is signed, so it can raise or lower features.

    Args:
        channels: W, input and output width.
    """

    def __init__(self, channels: int) -> None:
        super().__init__()
        check_int(channels, "channels", 1, numpy_ints=False)
        # no bias: the GroupNorm that follows has its own shift
        self.body = Conv2dNormActivation(channels, channels, 3, norm_layer=group_norm, activation_layer=None)
        self.relu = nn.ReLU(inplace=True)

    def forward(self, x: Tensor) -> Tensor:
        """(R, W, s, s) -> (R, W, s, s)."""
        return self.relu(x + self.body(x))


class DepthDenoiser(nn.Module):
    """Uni6Dv2's depth denoising module on the RoI features (SPEC §2.3): ``num_blocks``
    :class:`ResidualBlock` of width ``channels`` (3x3 conv + GroupNorm(32) + ReLU, residual add).

    When ``channels`` differs from ``in_channels`` a 1x1 conv + GroupNorm + ReLU maps the input
    to the denoiser's width first (none when they are equal, the paper's 256 = the FPN width).

    Args:
        in_channels: width of the RoI features (the FPN width).
        num_blocks: residual blocks, >= 1 (2).
        channels: W, the width of the blocks and of the output; None = ``in_channels``.
    """

    def __init__(self, in_channels: int, num_blocks: int = 2, channels: int | None = None) -> None:
        super().__init__()
        check_int(in_channels, "in_channels", 1, numpy_ints=False)
        check_int(num_blocks, "num_blocks", 1, numpy_ints=False)
        channels = in_channels if channels is None else check_int(channels, "channels", 1, numpy_ints=False)
        self.project = (
            nn.Identity()
            if channels == in_channels
            else Conv2dNormActivation(in_channels, channels, 1, norm_layer=group_norm)
        )
        self.blocks = nn.Sequential(*(ResidualBlock(channels) for _ in range(num_blocks)))
        self.out_channels = channels

    def forward(self, x: Tensor) -> Tensor:
        """(R, in_channels, s, s) RoI features -> (R, W, s, s) denoised features."""
        return self.blocks(self.project(x))
