"""Accumulate per-instance pose errors and report them per object (SPEC §4).

Protocols covered (metres inside, percent in the reports):

* YCB-Video (Xiang et al. 2018, PoseCNN): AUC of ADD-S and of ADD(S) up to 0.1 m (VOCap,
  :func:`uni6d.metrics.accuracy.auc`), missed detections counting as infinite errors; per object,
  pooled over all instances, and the mean of the per-object values.
* LineMOD / LM-O (Hinterstoisser et al. 2012): accuracy of ADD(S) < 0.1 x diameter.

Beside them, per object, the median rotation error (degrees) of the matched instances: RE(S), the
symmetry-aware angle (:func:`~uni6d.metrics.pose_errors.rotation_error_sym_deg`) for an object the
protocol lists as symmetric and the plain one (bop_toolkit ``re``) otherwise, as ADD(S) picks
ADD-S or ADD. A missed instance has no rotation: it counts in the AUCs and accuracies (infinite
error), not in the median, and ``n_matched`` says over how many instances the median is.

Which objects count as symmetric is the protocol's choice (SPEC §3), passed in; their symmetry
transformations are the object models' (BOP ``models_info``, a continuous one in 315 steps).
"""

from __future__ import annotations

from collections.abc import Hashable, Iterable, Mapping

import numpy as np

from uni6d.geometry.checks import check_integer, check_point_set
from uni6d.metrics.accuracy import accuracy_within, auc
from uni6d.metrics.pose_errors import add, add_s, rotation_error_deg, rotation_error_sym_deg, stack_symmetries

__all__ = ["PoseEvaluator"]

_ERROR_NAMES = ("add", "add_s", "add_or_add_s")
_ROTATION_NAMES = ("re_deg", "re_sym_deg", "re_or_re_sym_deg")


def _as_obj_id(obj_id, name: str = "obj_id") -> int:
    return check_integer(obj_id, name, show_value=True)


class PoseEvaluator:
    """Per-object accumulator of ADD, ADD-S and ADD(S) errors and of rotation errors.

    Args:
        model_points: {obj_id: (N, 3) model points, metres, model frame}.
        diameters: {obj_id: model diameter, metres} (the 0.1 d threshold).
        symmetric_ids: obj_ids the protocol lists as symmetric (ADD(S) uses ADD-S for them,
            RE(S) the symmetry-aware rotation error).
        names: optional {obj_id: display name}; default ``str(obj_id)``.
        max_distance: AUC threshold range, metres (YCB-V: 0.1).
        diameter_fraction: ACC threshold as a fraction of the diameter (LineMOD: 0.1).
        symmetries: optional {obj_id: the model's symmetry transformations, any form
            :func:`~uni6d.metrics.pose_errors.stack_symmetries` takes, e.g.
            :meth:`uni6d.models3d.ObjectModel.symmetry_transformations`}. An object not in it has
            the identity alone, except one in ``symmetric_ids``: its symmetry-aware rotation
            error is unknown (NaN per instance, None in the reports), not the plain angle.

    Reported values (``per_object``, ``pooled``, ``mean_of_objects``): in percent
    ``add_s_auc``, ``add_or_add_s_auc`` (VOCap, 0-100) and ``add_or_add_s_acc``
    (share of ADD(S) < diameter_fraction x diameter, 0-100); in degrees the medians over the
    ``n_matched`` instances that got an estimate of ``re_deg`` (plain), ``re_sym_deg``
    (symmetry-aware) and ``re_or_re_sym_deg`` (RE(S): the latter for a symmetric object),
    None where no instance was matched.
    """

    def __init__(
        self,
        model_points: Mapping[int, np.ndarray],
        diameters: Mapping[int, float],
        symmetric_ids: Iterable[int] = (),
        names: Mapping[int, str] | None = None,
        max_distance: float = 0.1,
        diameter_fraction: float = 0.1,
        symmetries: Mapping[int, object] | None = None,
    ) -> None:
        if not isinstance(model_points, Mapping) or len(model_points) == 0:
            raise TypeError("model_points must be a non-empty mapping {obj_id: (N, 3) points in metres}")
        if not isinstance(diameters, Mapping):
            raise TypeError(f"diameters must be a mapping {{obj_id: metres}}, got {type(diameters).__name__}")
        self._points: dict[int, np.ndarray] = {}
        for oid, pts in model_points.items():
            oid = _as_obj_id(oid, "model_points key")
            try:
                self._points[oid] = check_point_set(pts, "points")
            except (ValueError, TypeError) as exc:
                raise type(exc)(f"model_points[{oid}]: {exc}") from exc
        ids = sorted(self._points)
        self._diameters: dict[int, float] = {}
        for oid in ids:
            if oid not in diameters:
                raise ValueError(f"diameters has no entry for obj_id {oid} (has {sorted(diameters)})")
            dia = float(diameters[oid])
            if not (np.isfinite(dia) and dia > 0):
                raise ValueError(f"diameters[{oid}] must be a positive number of metres, got {dia:g}")
            self._diameters[oid] = dia
        self._symmetric = {_as_obj_id(o, "symmetric_ids entry") for o in symmetric_ids}
        unknown = self._symmetric - set(ids)
        if unknown:
            raise ValueError(f"symmetric_ids {sorted(unknown)} are not in model_points (ids {ids})")
        names = dict(names or {})
        unknown = {_as_obj_id(o, "names key") for o in names} - set(ids)
        if unknown:
            raise ValueError(f"names has obj_ids {sorted(unknown)} that are not in model_points (ids {ids})")
        self._names = {oid: str(names.get(oid, oid)) for oid in ids}
        if symmetries is not None and not isinstance(symmetries, Mapping):
            raise TypeError(
                f"symmetries must be a mapping {{obj_id: symmetry transformations}}, got {type(symmetries).__name__}"
            )
        self._sym_R: dict[int, np.ndarray | None] = {}
        given = {_as_obj_id(o, "symmetries key"): syms for o, syms in (symmetries or {}).items()}
        unknown = set(given) - set(ids)
        if unknown:
            raise ValueError(f"symmetries has obj_ids {sorted(unknown)} that are not in model_points (ids {ids})")
        for oid in ids:
            if oid in given:
                try:
                    self._sym_R[oid] = stack_symmetries(given[oid])[0]
                except (ValueError, TypeError) as exc:
                    raise type(exc)(f"symmetries[{oid}]: {exc}") from exc
            else:  # no set given: the identity, unless the protocol says there is more
                self._sym_R[oid] = None if oid in self._symmetric else np.eye(3)[None]
        self.max_distance = float(max_distance)
        self.diameter_fraction = float(diameter_fraction)
        if not (np.isfinite(self.max_distance) and self.max_distance > 0):
            raise ValueError(f"max_distance must be positive metres, got {max_distance!r}")
        if not (np.isfinite(self.diameter_fraction) and self.diameter_fraction > 0):
            raise ValueError(f"diameter_fraction must be positive, got {diameter_fraction!r}")
        self._records: list[dict] = []
        self._keys: set = set()

    # ------------------------------------------------------------------ accumulate
    @property
    def obj_ids(self) -> list[int]:
        """Registered object ids, sorted."""
        return sorted(self._points)

    def is_symmetric(self, obj_id: int) -> bool:
        """Whether the protocol treats ``obj_id`` as symmetric."""
        return self._check_known(obj_id) in self._symmetric

    def _check_known(self, obj_id) -> int:
        oid = _as_obj_id(obj_id)
        if oid not in self._points:
            raise ValueError(f"obj_id {oid} is not registered (known ids {self.obj_ids})")
        return oid

    def _append(self, oid: int, key, errors: dict[str, float], missed: bool) -> dict:
        if key is not None:
            if not isinstance(key, Hashable):
                raise TypeError(
                    f"key must be hashable (e.g. a tuple (scene_id, im_id, gt_id)), got {type(key).__name__}"
                )
            if key in self._keys:
                raise ValueError(f"key {key!r} was already recorded")
            self._keys.add(key)
        record = {"obj_id": oid, "key": key, "missed": missed, **errors}
        self._records.append(record)
        return dict(record)

    def add_estimate(self, obj_id: int, R_est, t_est, R_gt, t_gt, key: Hashable | None = None) -> dict:
        """Record one estimated instance.

        Args:
            obj_id: a registered object id.
            R_est, R_gt: (3, 3) rotations (model to camera).
            t_est, t_gt: (3,) translations, metres, camera frame.
            key: optional unique id of the instance, e.g. (scene_id, im_id, gt_id).

        Returns:
            The record: obj_id, key, missed, add, add_s, add_or_add_s (metres), re_deg,
            re_sym_deg, re_or_re_sym_deg (degrees; re_sym_deg NaN when unknown, see the class).
        """
        oid = self._check_known(obj_id)
        if np.ndim(R_est) != 2 or np.ndim(R_gt) != 2:
            raise ValueError(
                f"add_estimate takes one pose: R_est and R_gt must be (3, 3), got "
                f"{np.shape(R_est)} and {np.shape(R_gt)}"
            )
        pts = self._points[oid]
        e_add = add(pts, R_est, t_est, R_gt, t_gt)
        e_adds = add_s(pts, R_est, t_est, R_gt, t_gt)
        errors = {"add": e_add, "add_s": e_adds, "add_or_add_s": e_adds if oid in self._symmetric else e_add}
        e_re = rotation_error_deg(R_est, R_gt)
        sym_R = self._sym_R[oid]
        e_re_sym = (
            float("nan") if sym_R is None else rotation_error_sym_deg(R_est, R_gt, (sym_R, np.zeros((len(sym_R), 3))))
        )
        errors.update(re_deg=e_re, re_sym_deg=e_re_sym, re_or_re_sym_deg=e_re_sym if oid in self._symmetric else e_re)
        return self._append(oid, key, errors, missed=False)

    def add_miss(self, obj_id: int, key: Hashable | None = None) -> dict:
        """Record a ground-truth instance without an estimate (missed detection): infinite errors
        (the rotation errors too; the medians leave a missed instance out)."""
        oid = self._check_known(obj_id)
        return self._append(oid, key, {name: float("inf") for name in (*_ERROR_NAMES, *_ROTATION_NAMES)}, missed=True)

    # ------------------------------------------------------------------ raw errors
    def instances(self) -> list[dict]:
        """All records in insertion order (copies): obj_id, key, missed, add, add_s, add_or_add_s (m),
        re_deg, re_sym_deg, re_or_re_sym_deg (degrees; infinite for a missed instance)."""
        return [dict(r) for r in self._records]

    def errors(self, obj_id: int | None = None) -> dict[str, np.ndarray]:
        """Per-instance errors, metres, insertion order: {"add", "add_s", "add_or_add_s": (M,)}.

        Args:
            obj_id: restrict to one object; ``None`` = all instances (pooled).
        """
        oid = None if obj_id is None else self._check_known(obj_id)
        rows = [r for r in self._records if oid is None or r["obj_id"] == oid]
        return {name: np.array([r[name] for r in rows], dtype=np.float64) for name in _ERROR_NAMES}

    def rotation_errors(self, obj_id: int | None = None) -> dict[str, np.ndarray]:
        """Rotation errors of the matched instances (missed ones left out), degrees, insertion
        order: {"re_deg", "re_sym_deg", "re_or_re_sym_deg": (M,)}; NaN: unknown (see the class).

        Args:
            obj_id: restrict to one object; ``None`` = all instances (pooled).
        """
        oid = None if obj_id is None else self._check_known(obj_id)
        rows = [r for r in self._records if (oid is None or r["obj_id"] == oid) and not r["missed"]]
        return {name: np.array([r[name] for r in rows], dtype=np.float64) for name in _ROTATION_NAMES}

    # ------------------------------------------------------------------ reports
    def _summary(self, rows: list[dict]) -> dict:
        adds = np.array([r["add_s"] for r in rows], dtype=np.float64)
        addss = np.array([r["add_or_add_s"] for r in rows], dtype=np.float64)
        thr = np.array([self.diameter_fraction * self._diameters[r["obj_id"]] for r in rows])
        matched = [r for r in rows if not r["missed"]]
        return {
            "n_instances": len(rows),
            "n_missed": sum(bool(r["missed"]) for r in rows),
            "add_s_auc": auc(adds, self.max_distance),
            "add_or_add_s_auc": auc(addss, self.max_distance),
            "add_or_add_s_acc": 100.0 * accuracy_within(addss, thr),
            "n_matched": len(matched),
            **{f"median_{name}": _median([r[name] for r in matched]) for name in _ROTATION_NAMES},
        }

    def per_object(self) -> list[dict]:
        """One row per object that has at least one instance, sorted by obj_id.

        Keys: obj_id, name, symmetric, n_instances, n_missed, add_s_auc, add_or_add_s_auc,
        add_or_add_s_acc (percent), n_matched, median_re_deg, median_re_sym_deg,
        median_re_or_re_sym_deg (degrees over the matched instances; None: none matched).
        """
        out = []
        for oid in self.obj_ids:
            rows = [r for r in self._records if r["obj_id"] == oid]
            if rows:
                head = {"obj_id": oid, "name": self._names[oid], "symmetric": oid in self._symmetric}
                out.append({**head, **self._summary(rows)})
        return out

    def pooled(self) -> dict:
        """The same values over all instances of all objects together (each with its own 0.1 d;
        the rotation medians over all matched instances, each object's RE(S) its own choice)."""
        if not self._records:
            raise ValueError("no instances recorded yet: call add_estimate or add_miss first")
        return {"obj_id": None, "name": "ALL", "symmetric": None, **self._summary(self._records)}

    def mean_of_objects(self) -> dict:
        """The unweighted mean of the per-object values (counts are summed); the rotation medians'
        mean is over the objects with a matched instance (None when none has one, or when one of
        them has an unknown value)."""
        rows = self.per_object()
        if not rows:
            raise ValueError("no instances recorded yet: call add_estimate or add_miss first")
        out = {"obj_id": None, "name": "MEAN", "symmetric": None}
        out["n_instances"] = sum(r["n_instances"] for r in rows)
        out["n_missed"] = sum(r["n_missed"] for r in rows)
        for name in ("add_s_auc", "add_or_add_s_auc", "add_or_add_s_acc"):
            out[name] = float(np.mean([r[name] for r in rows]))
        out["n_matched"] = sum(r["n_matched"] for r in rows)
        for name in _ROTATION_NAMES:
            medians = [r[f"median_{name}"] for r in rows if r["n_matched"]]
            known = bool(medians) and all(m is not None for m in medians)
            out[f"median_{name}"] = float(np.mean(medians)) if known else None
        return out

    def to_rows(self) -> list[dict]:
        """per_object() rows, then the pooled ("ALL") and the mean ("MEAN") rows, for CSV."""
        return [*self.per_object(), self.pooled(), self.mean_of_objects()]

    def to_markdown(self, decimals: int = 1) -> str:
        """A paper-style table (Uni6Dv2 Table 1): symmetric objects' names in bold, percent, and
        the median RE(S) in degrees (``-``: nothing matched, or unknown)."""
        frac = f"{self.diameter_fraction:g}"
        lines = [
            f"| Object | ADD-S AUC | ADD(S) AUC | ADD(S) < {frac}d | RE (deg) | N | missed |",
            "|---|---:|---:|---:|---:|---:|---:|",
        ]
        for r in self.to_rows():
            name = f"**{r['name']}**" if r["symmetric"] else str(r["name"])
            if r["obj_id"] is None:
                name = "ALL (pooled)" if r["name"] == "ALL" else "MEAN (per object)"
            lines.append(
                f"| {name} | {r['add_s_auc']:.{decimals}f} | {r['add_or_add_s_auc']:.{decimals}f} | "
                f"{r['add_or_add_s_acc']:.{decimals}f} | {_rotation_cell(r, decimals)} | "
                f"{r['n_instances']} | {r['n_missed']} |"
            )
        return "\n".join(lines) + "\n"


def _rotation_cell(row: dict, decimals: int = 1) -> str:
    """A report row's median RE(S) (``median_re_or_re_sym_deg``) in degrees, ``-`` when None."""
    value = row["median_re_or_re_sym_deg"]
    return "-" if value is None else f"{value:.{decimals}f}"


def _median(values: list[float]) -> float | None:
    """The median, None for no value or when one is unknown (NaN)."""
    arr = np.asarray(values, dtype=np.float64)
    if arr.size == 0 or np.isnan(arr).any():
        return None
    return float(np.median(arr))
