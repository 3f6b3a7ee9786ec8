"""The one interface of the step-2 networks (:class:`PoseNetwork`), so that training, inference and
the ONNX stand-ins call every network the same way and none of them asks which method it is.

Two networks implement it: :class:`~uni6d.models.pose.PoseNet` (Uni6Dv2's step 2, on the instances
step 1 detected) and :class:`~uni6d.models.pose.uni6d_net.Uni6DNet` (the Uni6D baseline, which
detects them itself). :func:`uni6d.models.build.build_pose_network` is the one place a config's
``method`` picks one; what a consumer needs to know before it has a network (does it need step-1
detections, does it read full images) are derived properties of the config
(:class:`uni6d.config.pose.PoseConfig`).

Training (:meth:`PoseNetwork.training_outputs`)
    A collated batch (:class:`uni6d.data.pose_dataset.PoseBatch`) in, the poses of its instances
    (a :class:`~uni6d.models.pose.output.PoseOutput` with the maps the losses read) and the
    network's own losses out: none for PoseNet, the Mask R-CNN losses for Uni6D. The pose terms
    (``uni6d.losses``) are computed from the output by the engine, the same way for both.

Inference (:meth:`PoseNetwork.estimate`)
    One frame's input stack and its instance batch (:func:`uni6d.data.build_instance_batch`), or
    no instances for a network that detects them itself, in; one ``PoseOutput`` out, with the
    detections it made (labels, scores, boxes, masks) where it made them. Its translation is
    decoded with :meth:`PoseOutput.translation` and the instances' centroids.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

from torch import Tensor

if TYPE_CHECKING:
    from uni6d.data.instance_inputs import InstanceBatch
    from uni6d.data.pose_dataset import PoseBatch
    from uni6d.models.pose.output import PoseOutput

__all__ = ["PoseNetwork"]


@runtime_checkable
class PoseNetwork(Protocol):
    """What a step-2 network offers its callers (module docstring)."""

    @property
    def channels(self) -> tuple[str, ...]:
        """The C input channel names (``InputSpec.channels`` order)."""
        ...

    @property
    def num_classes(self) -> int:
        """K object classes; labels are 1..K."""
        ...

    @property
    def aux_channels(self) -> tuple[str, ...]:
        """The channel names of ``PoseOutput.aux`` (empty without an auxiliary head)."""
        ...

    @property
    def translation_mode(self) -> str:
        """What ``PoseOutput.t_out`` is (``TRANSLATION_MODES``)."""
        ...

    def training_outputs(
        self, batch: PoseBatch, forward: Callable[..., Any] | None = None
    ) -> tuple[PoseOutput | None, dict[str, Tensor]]:
        """``(pose, own_losses)`` of a training batch.

        Args:
            batch: collated training samples (:func:`uni6d.data.pose_collate`).
            forward: what runs the network's ``forward``: the network itself (default) or the
                ``DistributedDataParallel`` wrapper around it, so that the gradients synchronise.

        Returns:
            The poses of the batch's instances in its order (None when the batch holds none and
            the network ran nothing), and the network's own scalar losses, to be added to the
            pose terms (empty when it has none).
        """
        ...

    def estimate(self, image: Tensor, instances: InstanceBatch | None, labels: Tensor | None) -> PoseOutput:
        """The poses of one frame's instances (inference: no auxiliary maps).

        Args:
            image: (C, H, W) float the frame's full input stack, natural units, on any device.
            instances: the frame's instance batch, on the network's device, or None: the
                network detects the instances itself.
            labels: (B,) int64 classes 1..K of ``instances`` (None without them).

        Returns:
            A ``PoseOutput`` of the instances (raw ``t_out``), with ``labels``, ``scores``,
            ``boxes`` and ``masks`` when the network detected them.
        """
        ...
