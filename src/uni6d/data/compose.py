"""Training sets of synthetic frames plus a share of the real ones (SPEC §2.6, paper Table 9).

The reduced-real-data experiment trains on all synthetic frames plus x % of the real training
frames, x in {0, 1, 10, 100}. :class:`MixedDataset` builds that set:

- ``mode="subset"`` (the paper's experiment): a seeded random subset of
  ``n_used = floor(real_share * n_real + 0.5)`` real frames (round half up), at least one when
  ``real_share > 0`` and the real split is not empty. The subset is the first ``n_used``
  entries of one seeded permutation of the real frames, so for the same seed the 1 % subset lies
  inside the 10 % subset, which lies inside the 100 % set: the rows of the ablation differ only
  by the frames added.
- ``mode="ratio"``: all real frames are kept and ``real_share`` is the probability ``p`` that a
  training draw is a real frame; :meth:`MixedDataset.sample_weights` gives the per-frame weights
  for ``torch.utils.data.WeightedRandomSampler``.

Frame ids are namespaced so they stay unique across the sources: ``"syn0:" + id`` for the
frames of the first synthetic dataset (``"syn1:"`` for the second, ...) and ``"real:" + id``
for the real ones, e.g. ``"syn0:000001/000002"``, ``"real:000048/000001"``. :meth:`load_frame`
returns the source frame with ``frame_id`` set to the namespaced id (``scene_id`` and ``im_id``
are those of the source).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterator, Sequence
from pathlib import Path

import numpy as np

from uni6d.data.base import DatasetInfo, PoseDataset
from uni6d.geometry.checks import check_choice, check_int, check_integer, is_real
from uni6d.models3d import ObjectModel
from uni6d.structures import RGBDFrame

__all__ = ["MODES", "REAL_PREFIX", "MixedDataset", "count_real_used"]

MODES = ("subset", "ratio")
REAL_PREFIX = "real:"

# Synthetic and real models of one obj_id must be the same model in the same frame: BOP ycbv
# models are re-centred relative to the original YCB-Video ones (SPEC §3), which shows as a
# shifted bounding box. A re-meshed copy of one model (BOP models vs models_eval) stays far
# inside this tolerance.
_MODEL_BBOX_TOLERANCE_M = 2e-3


def count_real_used(real_share: float, n_real: int) -> int:
    """Number of real frames of the ``real_share`` subset: ``floor(share * n + 0.5)``, >= 1 if share > 0.

    Args:
        real_share: fraction in [0, 1] of the real frames.
        n_real: number of real frames, >= 0.
    """
    share = _check_share(real_share)
    check_int(n_real, "n_real", 0)
    n_used = int(math.floor(share * n_real + 0.5))
    if share > 0.0 and n_real > 0:
        n_used = max(n_used, 1)
    return min(n_used, int(n_real))


class MixedDataset(PoseDataset):
    """All synthetic frames plus a seeded share of the real frames, as one :class:`PoseDataset`.

    Args:
        synthetic: one synthetic dataset or a sequence of them (may be empty when ``real`` is
            given).
        real: the real training split, or None (then ``real_share`` must be 0).
        real_share: ``mode="subset"``: fraction in [0, 1] of the real frames used (0.01 = 1 %);
            ``mode="ratio"``: probability in [0, 1] that a weighted draw is a real frame.
        seed: seed of the permutation the real subset is taken from.
        mode: ``"subset"`` or ``"ratio"`` (see the module docstring).

    ``info`` is the real dataset's (the synthetic one's when ``real`` is None); :meth:`models` are
    the real dataset's, checked against the synthetic ones.
    """

    def __init__(
        self,
        synthetic: PoseDataset | Sequence[PoseDataset],
        real: PoseDataset | None,
        real_share: float,
        seed: int = 0,
        mode: str = "subset",
    ) -> None:
        if isinstance(synthetic, PoseDataset):
            synthetic = [synthetic]
        if isinstance(synthetic, (str, bytes)) or not isinstance(synthetic, Sequence):
            raise TypeError(f"synthetic must be a PoseDataset or a sequence of them, got {type(synthetic).__name__}")
        for k, ds in enumerate(synthetic):
            if not isinstance(ds, PoseDataset):
                raise TypeError(f"synthetic[{k}] must be a PoseDataset, got {type(ds).__name__}")
        if real is not None and not isinstance(real, PoseDataset):
            raise TypeError(f"real must be a PoseDataset or None, got {type(real).__name__}")
        check_choice(mode, "mode", MODES)
        check_integer(seed, "seed", 0)
        share = _check_share(real_share)
        if real is None and share != 0.0:
            raise ValueError(f"real_share must be 0 when real is None, got {real_share}")
        if real is None and not synthetic:
            raise ValueError("MixedDataset needs at least one dataset: synthetic is empty and real is None")

        self.synthetic: tuple[PoseDataset, ...] = tuple(synthetic)
        self.real = real
        self.real_share = share
        self.seed = int(seed)
        self.mode = mode
        reference = real if real is not None else self.synthetic[0]
        self.info: DatasetInfo = reference.info
        self.root = Path(reference.root) if getattr(reference, "root", None) is not None else Path(".")
        self.split = "mixed"
        self._check_obj_ids()

        # prefix -> source dataset; ids are read once (readers may list thousands of files).
        self._sources: dict[str, PoseDataset] = {}
        ids: list[str] = []
        self._n_synthetic = 0
        for k, ds in enumerate(self.synthetic):
            prefix = f"syn{k}:"
            self._sources[prefix] = ds
            source_ids = _unique_ids(ds, f"synthetic[{k}]")
            ids.extend(prefix + i for i in source_ids)
            self._n_synthetic += len(source_ids)
        real_ids = [] if real is None else _unique_ids(real, "real")
        self._n_real_total = len(real_ids)
        if real is not None:
            self._sources[REAL_PREFIX] = real
        if mode == "ratio":
            if share > 0.0 and not real_ids:
                raise ValueError(f"real_share={share} draws real frames with that probability, but real has no frames")
            if share < 1.0 and self._n_synthetic == 0:
                raise ValueError(
                    f"real_share={share} draws synthetic frames with probability {1.0 - share:g}, "
                    "but there are no synthetic frames"
                )
            chosen = np.arange(len(real_ids))
        else:
            n_used = count_real_used(share, len(real_ids))
            order = np.random.default_rng(self.seed).permutation(len(real_ids))
            chosen = np.sort(order[:n_used])
        self._real_selected: tuple[str, ...] = tuple(real_ids[i] for i in chosen)
        ids.extend(REAL_PREFIX + i for i in self._real_selected)
        self._ids: tuple[str, ...] = tuple(ids)
        self._id_set = frozenset(self._ids)

    # ---------------------------------------------------------------------------------------
    # PoseDataset
    # ---------------------------------------------------------------------------------------
    def frame_ids(self) -> list[str]:
        """Synthetic frames (dataset by dataset, source order), then the selected real ones."""
        return list(self._ids)

    def load_frame(self, frame_id: str) -> RGBDFrame:
        """The source frame of a namespaced id, with ``frame_id`` set to that id."""
        dataset, source_id = self.source_of(frame_id)
        frame = dataset.load_frame(source_id)
        return dataclasses.replace(frame, frame_id=frame_id)

    def _load_models(self) -> dict[int, ObjectModel]:
        """The reference dataset's models, after checking the synthetic ones agree with them."""
        reference = self.real if self.real is not None else self.synthetic[0]
        models = reference.models()
        others = [(f"synthetic[{k}]", ds) for k, ds in enumerate(self.synthetic) if ds is not reference]
        for name, ds in others:
            needed = set(ds.info.obj_ids)
            missing = sorted(needed - set(models))
            if missing:
                raise ValueError(
                    f"{name} has objects without a model in the {'real' if self.real is not None else 'synthetic[0]'} "
                    f"dataset: obj_ids {missing}"
                )
            theirs = ds.models()
            differ = []
            for obj_id in sorted(needed & set(theirs)):
                a, b = models[obj_id], theirs[obj_id]
                centre_gap = np.abs((a.bbox_min + a.bbox_size / 2) - (b.bbox_min + b.bbox_size / 2)).max()
                size_gap = np.abs(a.bbox_size - b.bbox_size).max()
                if max(centre_gap, size_gap) > _MODEL_BBOX_TOLERANCE_M:
                    differ.append(
                        f"{obj_id} (box centre {centre_gap * 1e3:.1f} mm, size {size_gap * 1e3:.1f} mm apart)"
                    )
            if differ:
                raise ValueError(
                    f"{name} and the reference dataset have different models for obj_ids {', '.join(differ)}: "
                    "poses of one would be wrong in the other's model frame (e.g. BOP ycbv vs original "
                    "YCB-Video models, which are re-centred)"
                )
        return models

    def __len__(self) -> int:
        return len(self._ids)

    def __getitem__(self, index: int) -> RGBDFrame:
        if not -len(self._ids) <= index < len(self._ids):
            raise IndexError(f"frame index {index} out of range for {len(self._ids)} frames of {self!r}")
        return self.load_frame(self._ids[index])

    def __iter__(self) -> Iterator[RGBDFrame]:
        for frame_id in self._ids:
            yield self.load_frame(frame_id)

    def __repr__(self) -> str:
        return (
            f"MixedDataset(synthetic={self._n_synthetic} frames from {len(self.synthetic)} dataset(s), "
            f"real={len(self._real_selected)}/{self._n_real_total} frames, real_share={self.real_share:g}, "
            f"mode={self.mode!r}, seed={self.seed})"
        )

    # ---------------------------------------------------------------------------------------
    # Composition
    # ---------------------------------------------------------------------------------------
    def source_of(self, frame_id: str) -> tuple[PoseDataset, str]:
        """``(source dataset, source frame id)`` of a namespaced id of this dataset."""
        if not isinstance(frame_id, str):
            raise TypeError(f"frame_id must be a str, got {type(frame_id).__name__}")
        if frame_id not in self._id_set:
            raise KeyError(
                f"frame_id {frame_id!r} is not in this MixedDataset (ids look like 'syn0:SCENE/IMAGE' or "
                f"'real:SCENE/IMAGE'; a real frame outside the selected {self.real_share:g} share is not part of it)"
            )
        prefix, _, source_id = frame_id.partition(":")
        return self._sources[prefix + ":"], source_id

    def is_real(self, frame_id: str) -> bool:
        """True when ``frame_id`` (a namespaced id of this dataset) is a real frame."""
        self.source_of(frame_id)
        return frame_id.startswith(REAL_PREFIX)

    def selected_real_ids(self) -> list[str]:
        """The source ids (not namespaced) of the real frames used, in the real split's order."""
        return list(self._real_selected)

    def sample_weights(self) -> np.ndarray:
        """(N,) float64 per-frame weights in :meth:`frame_ids` order, summing to 1.

        ``mode="ratio"``: real frames share ``real_share``, synthetic frames ``1 - real_share``,
        uniformly within each group. ``mode="subset"``: uniform. For
        ``torch.utils.data.WeightedRandomSampler(weights, num_samples, replacement=True)``.
        """
        n = len(self._ids)
        if n == 0:
            return np.zeros(0)
        if self.mode == "subset":
            return np.full(n, 1.0 / n)
        # The constructor guarantees a group is non-empty whenever its probability is > 0.
        n_syn, n_real = self._n_synthetic, len(self._real_selected)
        weights = np.zeros(n)
        if n_syn:
            weights[:n_syn] = (1.0 - self.real_share) / n_syn
        if n_real:
            weights[n_syn:] = self.real_share / n_real
        return weights

    def summary(self) -> dict:
        """Counts for reports: ``n_synthetic``, ``n_real_total``, ``n_real_used``, ``share``, ``mode``, ``seed``."""
        return {
            "n_synthetic": self._n_synthetic,
            "n_real_total": self._n_real_total,
            "n_real_used": len(self._real_selected),
            "share": self.real_share,
            "mode": self.mode,
            "seed": self.seed,
        }

    def _check_obj_ids(self) -> None:
        """Every synthetic obj_id must exist in the reference dataset (else it has no model)."""
        known = set(self.info.obj_ids)
        where = "real" if self.real is not None else "synthetic[0]"
        for k, ds in enumerate(self.synthetic):
            missing = sorted(set(ds.info.obj_ids) - known)
            if missing:
                raise ValueError(
                    f"synthetic[{k}] ({ds.info.name}) has obj_ids {missing} that the {where} dataset "
                    f"({self.info.name}, obj_ids {sorted(known)}) does not have"
                )


def _check_share(real_share: float) -> float:
    if not is_real(real_share):
        raise TypeError(f"real_share must be a number in [0, 1], got {type(real_share).__name__}")
    share = float(real_share)
    if not 0.0 <= share <= 1.0:  # also rejects NaN
        raise ValueError(f"real_share must lie in [0, 1] (0.01 = 1 %), got {real_share}")
    return share


def _unique_ids(dataset: PoseDataset, name: str) -> list[str]:
    ids = list(dataset.frame_ids())
    if len(set(ids)) != len(ids):
        seen: set[str] = set()
        dup = next(i for i in ids if i in seen or seen.add(i))
        raise ValueError(f"{name} lists frame id {dup!r} more than once")
    return ids
