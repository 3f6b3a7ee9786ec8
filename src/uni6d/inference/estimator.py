"""The user-facing pose estimator: trained checkpoints in, poses of one RGB-D frame out.

    est = uni6d.PoseEstimator.from_checkpoints("runs/seg/final.pth", "runs/pose/final.pth")
    for p in est.predict(rgb, depth_m, K):
        print(p.obj_id, p.score, p.R_m2c, p.t_m2c, p.timings_ms)

Uni6Dv2 needs its two checkpoints (step 1, step 2); the Uni6D baseline is one network and one
checkpoint (``PoseEstimator.from_checkpoints(None, "runs/uni6d/final.pth")``). Poses come straight
from the network, batched over the frame's instances, with no post-processing (SPEC §2.3) unless
``refine="icp"`` (ICP from the network's pose) or ``refine="fit"`` (the depth fit [ours] of
:mod:`uni6d.inference.depth_fit`: a training-free rotation search, then ICP) asks for it, or
``rotation_from="abc"`` (the abc fit [ours] of :mod:`uni6d.inference.abc_fit`: the rotation of
a RANSAC rigid fit of the abc head's map to the depth, instead of the network's), which composes
with ``refine`` (the abc fit first).

Precision: ``"fp32"`` (the numerical reference), ``"bf16"`` (CPU autocast, with channels_last:
several times faster on CPUs with AVX-512 / AMX) or ``"fp16"`` (CUDA autocast). Under autocast the
backbones and heads compute in half precision; box decoding, NMS, masks, rotations and
translations stay fp32.

Denormal floats (process-wide): :class:`PoseEstimator` turns on flushing them to zero
(``torch.set_flush_denormal(True)``: FTZ / DAZ, the CPU's SSE3 flags) when it is built, loaded
and on every :meth:`~PoseEstimator.predict`, and leaves it on. Denormals (|x| < 1.2e-38 in fp32)
make CPU arithmetic several times slower; flushed, they read as 0, far below any output's
precision. The flag is per CPU thread and torch sets the calling thread's: threads started after
it (torch's OpenMP pool, when it starts later) inherit it, so
:meth:`~PoseEstimator.from_checkpoints` sets it before it loads anything. On CPUs without the
flags (``set_flush_denormal`` returns False) nothing changes.
"""

from __future__ import annotations

import contextlib
import tempfile
import time
from collections.abc import Mapping
from pathlib import Path

import numpy as np
import torch

from uni6d.geometry import fill_depth_holes
from uni6d.geometry.checks import check_intrinsics
from uni6d.inference.abc_fit import ROTATION_SOURCES, AbcFitConfig, fit_pose_abc
from uni6d.inference.depth_fit import DepthFitConfig, FitModel, fit_pose_depth
from uni6d.inference.pose import PoseCheckpoint, estimate_frame, load_pose_checkpoint
from uni6d.inference.seg import SegCheckpoint, detect_frame, load_seg_checkpoint
from uni6d.models3d import ObjectModel
from uni6d.refine import REFINEMENTS, IcpConfig, ModelSurface, observed_points, refine_pose_icp
from uni6d.structures import Detections, PoseEstimate, RGBDFrame, uint8_conversion_hint

__all__ = ["BACKENDS", "PRECISIONS", "REFINEMENTS", "ROTATION_SOURCES", "PoseEstimator"]

PRECISIONS = ("fp32", "bf16", "fp16")
BACKENDS = ("torch", "onnxruntime")


def _resolve_device(device: str | torch.device) -> torch.device:
    if str(device) == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    device = torch.device(device)
    if device.type == "cuda" and not torch.cuda.is_available():
        raise ValueError("device 'cuda' was asked for, but CUDA is not available here; use device='cpu'")
    return device


class PoseEstimator:
    """Uni6Dv2 (step 1 + step 2) or the Uni6D baseline (one network) on single frames.

    Args:
        pose: the loaded step-2 checkpoint (:func:`~uni6d.inference.pose.load_pose_checkpoint`).
        seg: the loaded step-1 checkpoint (Uni6Dv2); None for Uni6D, or for a Uni6Dv2 that is
            always given its detections (another detector's boxes and masks).
        device: where the networks run.
        precision: one of :data:`PRECISIONS`.
        min_score: step-1 detections scored below this are dropped before step 2 (the detector
            keeps everything above its own 0.05; a pose per low-score box costs time and adds
            false positives). Given ``detections`` are used as they are.
        refine: ``"none"`` (the method: no post-processing), ``"icp"``: point-to-plane ICP of
            each object model on its mask's depth points (:mod:`uni6d.refine`), or ``"fit"``:
            the depth fit [ours], a search over SO(3) against the model's distance field and
            the free space of the depth, then ICP (:mod:`uni6d.inference.depth_fit`); both are
            timed as ``refine`` and need ``models``.
        models: obj_id -> :class:`~uni6d.models3d.ObjectModel` (the CAD models), for ``"icp"``
            and ``"fit"``.
        icp: the ICP settings (``"icp"``).
        fit: the depth-fit settings (``"fit"``).
        rotation_from: ``"rt"`` (the method: the network's own pose) or ``"abc"``: the abc fit
            [ours] (:mod:`uni6d.inference.abc_fit`), a weighted RANSAC rigid fit of the abc
            head's map to the mask's depth points, whose rotation replaces the network's (the
            translation stays the network's: the module docstring says why); then ``refine``
            if asked. Needs a network with an abc head (``model.abc: true``) and the
            torch backend; its map is decoded with the model boxes the checkpoint records
            (``pose.objects``), else with ``models``'. The abc head runs inside ``step2``, the
            fit is timed as ``abc_fit``. Where the fit is not accepted (too few cells with
            depth, or too few inliers) the network's pose is kept, and counted in
            :attr:`abc_fit_counts`.
        abc_fit: the abc-fit settings (``rotation_from="abc"``).
        backend: ``"torch"`` or ``"onnxruntime"``: the networks exported to ONNX
            (:func:`uni6d.inference.onnx.onnx_checkpoints`; fp32, CPU) and run with onnxruntime.
            Everything else (hole completion, crops, translation decoding, ICP) is the same
            code. Step 1 and the Uni6D network are exported for each new image size on its first
            frame (a few seconds); the Uni6D network runs on its own detections only.
        onnx_dir: where the ONNX graphs are written (default: a temporary folder that lives as
            long as the estimator).

    Building one turns on flushing denormal floats to zero for the process (module docstring).

    Attributes:
        flush_denormal: whether this CPU flushes denormals (``torch.set_flush_denormal``).
        abc_fit_counts: ``{"fitted": n, "kept_rt": n}``, instances whose pose came from the abc
            fit and instances where it kept the network's pose, since the estimator was built
            (``rotation_from="abc"``; both 0 otherwise).
    """

    def __init__(
        self,
        pose: PoseCheckpoint,
        seg: SegCheckpoint | None = None,
        device: str | torch.device = "cpu",
        precision: str = "fp32",
        min_score: float = 0.3,
        refine: str = "none",
        models: Mapping[int, ObjectModel] | None = None,
        icp: IcpConfig | None = None,
        backend: str = "torch",
        onnx_dir: str | Path | None = None,
        fit: DepthFitConfig | None = None,
        rotation_from: str = "rt",
        abc_fit: AbcFitConfig | None = None,
    ) -> None:
        if not isinstance(pose, PoseCheckpoint):
            raise TypeError(f"pose must be a PoseCheckpoint (load_pose_checkpoint), got {type(pose).__name__}")
        self.flush_denormal = torch.set_flush_denormal(True)  # process-wide (module docstring)
        if not pose.needs_detections and seg is not None:
            raise ValueError("the Uni6D baseline is one network: give no step-1 checkpoint")
        if precision not in PRECISIONS:
            raise ValueError(f"precision must be one of {PRECISIONS}, got {precision!r}")
        self.device = _resolve_device(device)
        if precision == "fp16" and self.device.type != "cuda":
            raise ValueError("precision 'fp16' needs a CUDA device; on CPU use 'bf16' (or 'fp32')")
        self.pose = pose
        self.seg = seg
        self.precision = precision
        if not 0.0 <= float(min_score) <= 1.0:
            raise ValueError(f"min_score must lie in [0, 1], got {min_score!r}")
        self.min_score = float(min_score)
        if refine not in REFINEMENTS:
            raise ValueError(f"refine must be one of {REFINEMENTS}, got {refine!r}")
        self.refine = refine
        self.icp = icp or IcpConfig()
        self.fit = fit or DepthFitConfig()
        self._surfaces: dict[int, ModelSurface] = {}
        self._fit_models: dict[int, FitModel] = {}
        if refine != "none":
            missing = [o for o in pose.class_ids if models is None or o not in models]
            if missing:
                raise ValueError(
                    f"refine={refine!r} needs the object models (models=...): none given for obj_ids {missing}"
                )
            self._models = {o: models[o] for o in pose.class_ids}
        if backend not in BACKENDS:
            raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
        self.backend = backend
        self.rotation_from = self._check_rotation_from(rotation_from, pose, backend, models)
        self.abc_fit = abc_fit or AbcFitConfig()
        if not isinstance(self.abc_fit, AbcFitConfig):
            raise TypeError(f"abc_fit must be an AbcFitConfig, got {type(abc_fit).__name__}")
        self.abc_fit_counts = {"fitted": 0, "kept_rt": 0}
        if backend == "onnxruntime":
            if self.device.type != "cpu" or precision != "fp32":
                raise ValueError("backend 'onnxruntime' runs fp32 on the CPU: use device='cpu', precision='fp32'")
            from uni6d.inference.onnx import onnx_checkpoints

            if onnx_dir is None:  # the graphs live as long as the estimator
                self._onnx_tmp = tempfile.TemporaryDirectory(prefix="uni6d-onnx-")
                onnx_dir = self._onnx_tmp.name
            self.pose, self.seg = onnx_checkpoints(pose, seg, onnx_dir)
            seg = self.seg
        self.pose.model.to(self.device).eval()
        if seg is not None:
            seg.model.to(self.device).eval()
        if precision == "bf16":
            for model in (pose.model, None if seg is None else seg.model):
                if model is not None:
                    model.to(memory_format=torch.channels_last)

    @classmethod
    def from_checkpoints(
        cls,
        seg_checkpoint: str | Path | None,
        pose_checkpoint: str | Path,
        device: str | torch.device = "cpu",
        precision: str = "fp32",
        min_score: float = 0.3,
        refine: str = "none",
        models: Mapping[int, ObjectModel] | None = None,
        backend: str = "torch",
        onnx_dir: str | Path | None = None,
        rotation_from: str = "rt",
    ) -> "PoseEstimator":
        """Load the checkpoints written by ``uni6d train`` (``seg_checkpoint`` None for Uni6D)."""
        torch.set_flush_denormal(True)  # before torch starts its worker threads (module docstring)
        for name, path in (("pose_checkpoint", pose_checkpoint), ("seg_checkpoint", seg_checkpoint)):
            if path is not None and not Path(path).is_file():
                raise FileNotFoundError(f"{name} {path}: no such file")
        pose = load_pose_checkpoint(pose_checkpoint)
        seg = None if seg_checkpoint is None else load_seg_checkpoint(seg_checkpoint)
        return cls(
            pose,
            seg,
            device=device,
            precision=precision,
            min_score=min_score,
            refine=refine,
            models=models,
            backend=backend,
            onnx_dir=onnx_dir,
            rotation_from=rotation_from,
        )

    def _check_rotation_from(
        self, rotation_from: str, pose: PoseCheckpoint, backend: str, models: Mapping[int, ObjectModel] | None
    ) -> str:
        """``rotation_from`` checked; for ``"abc"`` the models that decode each object's map are set."""
        if rotation_from not in ROTATION_SOURCES:
            raise ValueError(f"rotation_from must be one of {ROTATION_SOURCES}, got {rotation_from!r}")
        if rotation_from == "rt":
            return rotation_from
        if getattr(pose.model, "abc_head", None) is None:
            raise ValueError(
                f"rotation_from='abc' needs a network with an abc head; this {pose.method} checkpoint has none "
                "(trained with model.abc: false): use rotation_from='rt'"
            )
        if backend != "torch":
            raise ValueError(
                f"rotation_from='abc' needs backend 'torch' (the exported ONNX graph returns R and t only), got {backend!r}"
            )
        # the boxes the abc targets were normalised with: the checkpoint's summaries, else the given models
        found = {o: pose.objects.get(o) or (models or {}).get(o) for o in pose.class_ids}
        missing = [o for o, m in found.items() if m is None]
        if missing:
            raise ValueError(
                f"rotation_from='abc' needs the object models (models=...) to decode the abc map: the checkpoint "
                f"carries none and none were given for obj_ids {missing}"
            )
        self._abc_models = found
        return rotation_from

    def _abc_hook(self, captured: list[torch.Tensor]):
        """Run the abc head wherever the network runs its RT head (the same RoI features and
        labels, the same rows), appending its (R, 3, 2s, 2s) maps to ``captured``; returns the
        hook's handle (``.remove()``). The step-2 networks skip the abc head at inference
        (``with_aux=False``); reading it this way costs the head alone, not a second pass."""
        network = self.pose.model

        def run_abc_head(module, args, output) -> None:
            features, labels = args[0], args[1]
            captured.append(network.abc_head(features, labels).float())

        return network.rt_head.register_forward_hook(run_abc_head)

    @property
    def method(self) -> str:
        """``"uni6dv2"`` or ``"uni6d"``."""
        return self.pose.method

    @property
    def obj_ids(self) -> tuple[int, ...]:
        """The objects the pose network knows."""
        return self.pose.class_ids

    def _autocast(self):
        if self.precision == "fp32":
            return contextlib.nullcontext()
        dtype = torch.bfloat16 if self.precision == "bf16" else torch.float16
        return torch.autocast(self.device.type, dtype=dtype)

    def predict(
        self, rgb: np.ndarray, depth_m: np.ndarray, K: np.ndarray, detections: Detections | None = None
    ) -> list[PoseEstimate]:
        """The poses of the known objects in one RGB-D frame, highest score first.

        Args:
            rgb: (H, W, 3) uint8.
            depth_m: (H, W) float depth in METRES, 0 = missing (raw sensor depth: the holes are
                completed as the model was trained).
            K: (3, 3) intrinsics, pixels.
            detections: optional boxes and masks to use instead of step 1 (e.g. another
                detector's, or the GT for an oracle run).

        Returns:
            One :class:`~uni6d.structures.PoseEstimate` per detection: obj_id, R_m2c, t_m2c
            (metres), score, box, mask, and ``timings_ms`` of the frame (``preprocess``,
            ``step1``, ``crop_mask``, ``step2``, ``total``; Uni6D: ``preprocess``, ``network``,
            ``total``; plus ``abc_fit`` with ``rotation_from="abc"`` and ``refine`` with ICP or the
            depth fit), the same dict for every estimate of the frame.
            Denormal floats are flushed to zero from here on (module docstring).
        """
        torch.set_flush_denormal(True)  # in the calling thread, which may not be the one that built this
        if detections is None and self.seg is None and self.pose.needs_detections:
            raise ValueError(
                "this Uni6Dv2 estimator has no step-1 checkpoint: pass detections=..., or build it with "
                "PoseEstimator.from_checkpoints(seg_checkpoint, pose_checkpoint)"
            )
        if detections is not None and not isinstance(detections, Detections):
            raise TypeError(f"detections must be a uni6d.Detections, got {type(detections).__name__}")
        frame = self._frame(rgb, depth_m, K)
        timings: dict[str, float] = {}
        start = time.perf_counter()
        filled = None
        with self._autocast():
            if detections is None and self.seg is not None:
                if self.seg.cfg.input.fill == self.pose.cfg.input.fill:  # complete the holes once for both steps
                    filled = fill_depth_holes(frame.depth_m, method=self.pose.cfg.input.fill)
                    timings["preprocess"] = (time.perf_counter() - start) * 1e3
                t0 = time.perf_counter()
                detections = detect_frame(self.seg, frame, self.device, filled_depth_m=filled)
                detections = detections.select(detections.scores >= self.min_score)
                if self.device.type == "cuda":
                    torch.cuda.synchronize()
                timings["step1"] = (time.perf_counter() - t0) * 1e3
            captured: list[torch.Tensor] = []
            hook = self._abc_hook(captured) if self.rotation_from == "abc" else None
            try:
                poses = estimate_frame(
                    self.pose, frame, detections, self.device, timings=timings, filled_depth_m=filled
                )
            finally:
                if hook is not None:
                    hook.remove()
            abc = None
            if hook is not None:  # one map per row of poses, in its order
                abc = torch.cat(captured).cpu().numpy() if captured else np.zeros((0, 3, 1, 1), np.float32)
                if len(abc) != len(poses.scores):
                    raise RuntimeError(f"the abc head ran on {len(abc)} RoIs, the network posed {len(poses.scores)}")
            if detections is None:  # Uni6D with its own detector
                keep = poses.scores >= self.min_score
                poses = poses.select(keep)
                abc = None if abc is None else abc[keep]
        out = []
        abc_ms = refine_ms = 0.0
        for row in np.argsort(-poses.scores, kind="stable"):
            if poses.masks is not None:  # Uni6D's own detections
                mask = poses.masks[row]
            else:
                mask = None if detections is None else detections.masks[int(poses.det_index[row])]
            R, t = poses.R[row], poses.t[row]
            if abc is not None and mask is not None:
                t0 = time.perf_counter()
                R, t = self._fit_abc(int(poses.obj_ids[row]), abc[row], poses.boxes[row], R, t, frame, mask)
                abc_ms += (time.perf_counter() - t0) * 1e3
            if self.refine != "none" and mask is not None:
                t0 = time.perf_counter()
                R, t = self._refine(int(poses.obj_ids[row]), R, t, frame, mask)
                refine_ms += (time.perf_counter() - t0) * 1e3
            out.append(
                PoseEstimate(
                    obj_id=int(poses.obj_ids[row]),
                    R_m2c=R,
                    t_m2c=t,
                    score=float(poses.scores[row]),
                    box=poses.boxes[row],
                    mask=mask,
                    timings_ms=timings,
                )
            )
        if self.rotation_from == "abc":
            timings["abc_fit"] = abc_ms
        if self.refine != "none":
            timings["refine"] = refine_ms
        timings["total"] = (time.perf_counter() - start) * 1e3
        return out

    def _fit_abc(
        self, obj_id: int, abc: np.ndarray, box: np.ndarray, R: np.ndarray, t: np.ndarray, frame: RGBDFrame, mask
    ) -> tuple[np.ndarray, np.ndarray]:
        # the raw depth, as for ICP: completed holes are guesses
        result = fit_pose_abc(abc, box, frame.depth_m, mask, frame.K, self._abc_models[obj_id], R, t, self.abc_fit)
        self.abc_fit_counts["fitted" if result.accepted else "kept_rt"] += 1
        return result.R, t  # the network's translation (abc_fit module docstring)

    def _refine(self, obj_id: int, R: np.ndarray, t: np.ndarray, frame: RGBDFrame, mask: np.ndarray):
        if self.refine == "fit":
            if obj_id not in self._fit_models:  # distance field and grid built once per object
                self._fit_models[obj_id] = FitModel(self._models[obj_id], self.fit)
            observed = observed_points(frame.depth_m, mask, frame.K)  # the raw depth, as for ICP
            result = fit_pose_depth(observed, frame.depth_m, frame.K, R, t, self._fit_models[obj_id])
            return result.R, result.t
        if obj_id not in self._surfaces:  # sampled and indexed once per object
            self._surfaces[obj_id] = ModelSurface(self._models[obj_id])
        observed = observed_points(frame.depth_m, mask, frame.K)  # the raw depth: completed holes are guesses
        result = refine_pose_icp(R, t, observed, self._surfaces[obj_id], self.icp)
        return result.R, result.t

    # ---------------------------------------------------------------- input checks
    @staticmethod
    def _frame(rgb, depth_m, K) -> RGBDFrame:
        if not isinstance(rgb, np.ndarray) or rgb.ndim != 3 or rgb.shape[2] != 3:
            got = f"{rgb.shape} {rgb.dtype}" if isinstance(rgb, np.ndarray) else type(rgb).__name__
            raise ValueError(f"rgb must be an (H, W, 3) uint8 array, got {got}")
        if rgb.dtype != np.uint8:
            raise TypeError(f"rgb must be uint8 (0-255), got {rgb.dtype}; convert with {uint8_conversion_hint(rgb)}")
        if not isinstance(depth_m, np.ndarray) or depth_m.shape != rgb.shape[:2]:
            got = depth_m.shape if isinstance(depth_m, np.ndarray) else type(depth_m).__name__
            raise ValueError(f"depth_m must be an (H, W) = {rgb.shape[:2]} array (the rgb's size), got {got}")
        if not np.issubdtype(depth_m.dtype, np.floating):
            raise TypeError(
                f"depth_m must be float metres, got {depth_m.dtype} (a uint16 PNG is usually millimetres: "
                "divide by 1000)"
            )
        # the one depth rule (uni6d.geometry.depth_units): the unit judged from the median of the
        # valid pixels, beyond-range / NaN pixels made missing and counted in frame.depth_stats,
        # no valid pixel at all refused
        return RGBDFrame(rgb=rgb, depth_m=depth_m, K=check_intrinsics(K, "K"), require_depth=True)
