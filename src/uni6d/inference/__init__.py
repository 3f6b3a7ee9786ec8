"""Inference: checkpoints in, detections and poses of a frame out.

- :mod:`.checkpoints`: reading a step's checkpoint (task, config, classes, recorded paths).
- :mod:`.seg`: a step-1 checkpoint loaded and the detections of a frame.
- :mod:`.pose`: a step-2 checkpoint loaded and the poses of a frame's instances.
- :mod:`.estimator`: :class:`PoseEstimator`, both steps behind one call (the user API).
- :mod:`.onnx`: the ONNX export of the networks and the onnxruntime backend.

Modules are imported by their own paths (``uni6d.inference.estimator``); ``uni6d.PoseEstimator``
is the short name.
"""
