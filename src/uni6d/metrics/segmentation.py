"""Step-1 metrics (SPEC §2.2): COCO box and mask AP, and the mIoU of matched instances.

Units: IoUs of single instances (:func:`mask_iou_matrix`, :func:`match_instances`, the
``iou`` of :meth:`SegEvaluator.instances`) are **fractions** (0-1); every AP and mIoU that
:class:`SegEvaluator` reports is in **percent** (0-100), as the Uni6Dv2 paper prints them.

Definitions used by :class:`SegEvaluator`:

* **AP** (COCO, Lin et al. 2014; computed by ``pycocotools.cocoeval.COCOeval``): per object,
  precision averaged over the 101 recall points 0:0.01:1 and the 10 IoU thresholds
  0.50:0.05:0.95 (AP50, AP75: one threshold), area range "all", at most 100 detections per
  image and object; box AP matches boxes, mask AP matches RLE masks. An object with ground
  truth but no detection has AP 0. An object without ground truth (only false positives) has
  no AP (pycocotools: -1, reported here as NaN) and is left out of the mean. The overall AP
  is the mean over the objects that have ground truth, which is exactly COCO's summary number.
* **mIoU of matched instances** (Uni6Dv2 Table 7 reports an mIoU without defining it; this is
  our definition [ours]): in every image, ground-truth instances and detections of the same
  object are matched one to one, maximising the summed mask IoU (Hungarian;
  ``matching="greedy"``: detections by descending score each take the free ground truth of
  highest IoU, as COCO matches). A pair with IoU 0 is not a match. Every ground-truth instance
  is a target: an unmatched one counts as IoU 0. Unmatched detections (false positives) do not
  change the mIoU; they are counted separately (``n_fp``). Per object: mean over its
  ground-truth instances; overall both pooled over all instances and the mean of objects.

Ground-truth instances with an empty visible mask (fully occluded or outside the image) are
left out of both metrics and counted in ``n_gt_empty``, as :func:`uni6d.data.coco.export_coco`
leaves them out.
"""

from __future__ import annotations

import contextlib
import io
import math
from collections.abc import Hashable, Iterable, Mapping, Sequence

import numpy as np
from pycocotools.coco import COCO
from pycocotools.cocoeval import COCOeval
from scipy.optimize import linear_sum_assignment

from uni6d.geometry.checks import check_choice, check_integer
from uni6d.structures import Detections, FrameAnnotation, RGBDFrame, box_from_mask, encode_mask_rle

__all__ = ["mask_iou_matrix", "match_instances", "SegEvaluator"]

_MATCHING = ("hungarian", "greedy")
_AP_KEYS = ("box_ap", "box_ap50", "box_ap75", "mask_ap", "mask_ap50", "mask_ap75")


def _as_obj_id(value, name: str) -> int:
    return check_integer(value, name, show_value=True)


def _as_mask_stack(masks, name: str) -> np.ndarray:
    """(K, H, W) bool from a bool or integer array (nonzero = inside); floats are refused."""
    arr = np.asarray(masks)
    if arr.ndim != 3:
        raise ValueError(f"{name} must have shape (K, H, W), got {arr.shape}")
    if arr.dtype == bool:
        return arr
    if np.issubdtype(arr.dtype, np.integer):
        return arr != 0
    raise TypeError(
        f"{name} must be a boolean (K, H, W) array, got dtype {arr.dtype} — threshold soft masks first "
        "(e.g. masks > 0.5)"
    )


def mask_iou_matrix(masks_a, masks_b) -> np.ndarray:
    """Pairwise IoU of two mask stacks (intersection / union of pixel counts).

    Args:
        masks_a: (N, H, W) bool (integer arrays: nonzero = inside).
        masks_b: (M, H, W) bool, same H, W.

    Returns:
        (N, M) float64 IoU as a fraction in [0, 1]; 0 where both masks are empty.
    """
    a = _as_mask_stack(masks_a, "masks_a")
    b = _as_mask_stack(masks_b, "masks_b")
    if a.shape[1:] != b.shape[1:]:
        raise ValueError(f"masks_a and masks_b must have one image size, got {a.shape[1:]} and {b.shape[1:]}")
    n, m = len(a), len(b)
    if n == 0 or m == 0:
        return np.zeros((n, m))
    a2, b2 = a.reshape(n, -1), b.reshape(m, -1)
    # float32 BLAS sums 0/1 products exactly while every partial sum stays below 2**24
    dtype = np.float32 if a2.shape[1] <= 2**24 else np.float64
    inter = (a2.astype(dtype) @ b2.astype(dtype).T).astype(np.float64)
    union = a2.sum(axis=1, dtype=np.int64)[:, None] + b2.sum(axis=1, dtype=np.int64)[None, :] - inter
    return np.divide(inter, union, out=np.zeros_like(inter), where=union > 0)


def match_instances(
    iou,
    gt_obj_ids,
    det_obj_ids,
    det_scores=None,
    method: str = "hungarian",
) -> tuple[np.ndarray, np.ndarray]:
    """One-to-one matching of ground truth to detections of the same object in one image.

    Args:
        iou: (N, M) IoU fractions, ground truth x detections (e.g. :func:`mask_iou_matrix`).
        gt_obj_ids: (N,) int object ids of the ground-truth instances.
        det_obj_ids: (M,) int object ids of the detections.
        det_scores: (M,) detection scores; needed by ``method="greedy"``, ignored otherwise.
        method: ``"hungarian"`` maximises the summed IoU per object; ``"greedy"`` lets the
            detections, by descending score (stable), each take the unmatched ground truth of
            highest IoU (lowest index on ties). Pairs with IoU 0 are never matched.

    Returns:
        gt_to_det: (N,) int64 index of the matched detection, -1 when unmatched.
        gt_iou: (N,) float64 IoU fraction of the match, 0 when unmatched.
    """
    check_choice(method, "method", _MATCHING)
    iou = np.asarray(iou, dtype=np.float64)
    if iou.ndim != 2:
        raise ValueError(f"iou must have shape (N, M), got {iou.shape}")
    n, m = iou.shape
    gt_ids = np.asarray(gt_obj_ids)
    det_ids = np.asarray(det_obj_ids)
    if gt_ids.shape != (n,):
        raise ValueError(f"gt_obj_ids must have shape ({n},) to match iou {iou.shape}, got {gt_ids.shape}")
    if det_ids.shape != (m,):
        raise ValueError(f"det_obj_ids must have shape ({m},) to match iou {iou.shape}, got {det_ids.shape}")
    if not np.all(np.isfinite(iou)) or np.any(iou < 0) or np.any(iou > 1):
        raise ValueError("iou must hold fractions in [0, 1]")
    scores = None
    if method == "greedy":
        if det_scores is None:
            raise ValueError('det_scores are required for method="greedy"')
        scores = np.asarray(det_scores, dtype=np.float64)
        if scores.shape != (m,):
            raise ValueError(f"det_scores must have shape ({m},), got {scores.shape}")
    gt_to_det = np.full(n, -1, dtype=np.int64)
    for oid in np.unique(gt_ids):
        g = np.flatnonzero(gt_ids == oid)
        d = np.flatnonzero(det_ids == oid)
        if d.size == 0:
            continue
        sub = iou[np.ix_(g, d)]
        if method == "hungarian":
            rows, cols = linear_sum_assignment(sub, maximize=True)
            for r, c in zip(rows, cols):
                if sub[r, c] > 0:
                    gt_to_det[g[r]] = d[c]
        else:
            free = np.ones(g.size, dtype=bool)
            for c in np.argsort(-scores[d], kind="mergesort"):
                cand = np.where(free, sub[:, c], 0.0)
                r = int(np.argmax(cand))
                if cand[r] > 0:
                    gt_to_det[g[r]] = d[c]
                    free[r] = False
    matched = gt_to_det >= 0
    gt_iou = np.zeros(n)
    gt_iou[matched] = iou[np.flatnonzero(matched), gt_to_det[matched]]
    return gt_to_det, gt_iou


def _coco_box(box) -> list[float]:
    """(x_min, y_min, x_max, y_max) -> COCO ``[x, y, w, h]`` px."""
    x_min, y_min, x_max, y_max = (float(v) for v in box)
    return [x_min, y_min, x_max - x_min, y_max - y_min]


def _quiet(fn, *args):
    """Call a pycocotools function without its progress prints."""
    with contextlib.redirect_stdout(io.StringIO()):
        return fn(*args)


class SegEvaluator:
    """Accumulates ground truth and step-1 detections image by image; reports AP and mIoU.

    Args:
        obj_ids: the object ids that may occur; ``None`` accepts any id. With a list, an
            instance or detection of another id is an error (e.g. a label map off by one).
        names: optional {obj_id: display name}; default ``str(obj_id)``.
        matching: how the mIoU matches instances: ``"hungarian"`` (default) or ``"greedy"``
            (see :func:`match_instances`).

    The module docstring defines every number. Masks are stored as COCO RLE, so a whole test
    split fits in memory; pycocotools runs once, lazily, when a report is first asked for.
    """

    def __init__(
        self,
        obj_ids: Iterable[int] | None = None,
        names: Mapping[int, str] | None = None,
        matching: str = "hungarian",
    ) -> None:
        check_choice(matching, "matching", _MATCHING)
        self.matching = matching
        self._allowed = None if obj_ids is None else {_as_obj_id(o, "obj_ids entry") for o in obj_ids}
        if names is not None and not isinstance(names, Mapping):
            raise TypeError(f"names must be a mapping {{obj_id: name}}, got {type(names).__name__}")
        self._names = {_as_obj_id(k, "names key"): str(v) for k, v in (names or {}).items()}
        self._images: list[dict] = []
        self._keys: set = set()
        self._gt_anns: list[dict] = []
        self._dt_anns: list[dict] = []
        self._records: list[dict] = []
        self._n_gt_empty = 0
        self._cache: dict | None = None

    # ------------------------------------------------------------------ accumulate
    def add(
        self,
        gt: RGBDFrame | FrameAnnotation | Sequence,
        detections: Detections,
        image_key: Hashable | None = None,
    ) -> list[dict]:
        """Record one image.

        Args:
            gt: an :class:`~uni6d.structures.RGBDFrame`, a
                :class:`~uni6d.data.base.FrameAnnotation`, or a sequence of ground-truth
                instances (anything with ``obj_id``, ``mask_visib`` (H, W) bool and optionally
                ``box`` (4,) xyxy px; the box of the mask when missing). May be empty.
            detections: the step-1 output for the image (may hold 0 detections); its masks
                (N, H, W) give the image size.
            image_key: unique id of the image; default the frame's ``frame_id``, else the
                running image index.

        Returns:
            The records of the image's non-empty ground-truth instances (see :meth:`instances`).
        """
        instances, hw, frame_id = self._unpack_gt(gt)
        if not isinstance(detections, Detections):
            raise TypeError(f"detections must be a Detections, got {type(detections).__name__}")
        h, w = (int(s) for s in detections.masks.shape[1:])
        where = f" (frame {frame_id})" if frame_id else ""
        if hw is not None and hw != (h, w):
            raise ValueError(f"detections.masks must have the image size {hw}, got {(h, w)}{where}")
        if not np.all(np.isfinite(detections.scores)):
            raise ValueError(f"detections.scores must be finite, got {detections.scores}{where}")
        if not np.all(np.isfinite(detections.boxes)):
            raise ValueError(f"detections.boxes must be finite{where}")
        key = image_key
        if key is None:
            key = frame_id if frame_id else len(self._images)
        if not isinstance(key, Hashable):
            raise TypeError(f"image_key must be hashable, got {type(key).__name__}")
        if key in self._keys:
            raise ValueError(f"image_key {key!r} was already added")

        gt_ids, gt_masks, gt_boxes, gt_index = [], [], [], []
        n_empty = 0
        for i, inst in enumerate(instances):
            label = f"gt instance {i}{where}"
            if not hasattr(inst, "obj_id") or not hasattr(inst, "mask_visib"):
                raise TypeError(f"{label} must have obj_id and mask_visib, got {type(inst).__name__}")
            oid = _as_obj_id(inst.obj_id, f"{label} obj_id")
            self._check_allowed(oid, label)
            if inst.mask_visib is None:
                raise ValueError(f"{label} (obj_id {oid}) has no mask_visib")
            mask = _as_mask_stack(np.asarray(inst.mask_visib)[None], f"{label} mask_visib")[0]
            if mask.shape != (h, w):
                raise ValueError(
                    f"{label} (obj_id {oid}): mask_visib size {mask.shape} differs from the image size {(h, w)}"
                )
            if not mask.any():
                n_empty += 1
                continue
            box = getattr(inst, "box", None)
            box = box_from_mask(mask) if box is None else np.asarray(box, dtype=np.float64)
            if box.shape != (4,) or not np.all(np.isfinite(box)):
                raise ValueError(f"{label} (obj_id {oid}): box must be 4 finite numbers (xyxy px), got {box}")
            gt_ids.append(oid)
            gt_masks.append(mask)
            gt_boxes.append(box)
            gt_index.append(i)
        det_ids = detections.obj_ids
        for j, oid in enumerate(det_ids):
            self._check_allowed(int(oid), f"detection {j}{where}")

        gt_stack = np.stack(gt_masks) if gt_masks else np.zeros((0, h, w), dtype=bool)
        iou = mask_iou_matrix(gt_stack, detections.masks)
        gt_to_det, gt_iou = match_instances(
            iou, np.array(gt_ids, dtype=np.int64), det_ids, detections.scores, self.matching
        )

        # every check passed: change the state
        image_id = len(self._images) + 1  # COCO ids are 1-based
        self._images.append({"id": image_id, "width": w, "height": h, "file_name": str(key)})
        self._keys.add(key)
        self._n_gt_empty += n_empty
        records = []
        for k, (oid, mask, box) in enumerate(zip(gt_ids, gt_masks, gt_boxes)):
            self._gt_anns.append(
                {
                    "id": len(self._gt_anns) + 1,
                    "image_id": image_id,
                    "category_id": oid,
                    "bbox": _coco_box(box),
                    "area": int(np.count_nonzero(mask)),
                    "segmentation": encode_mask_rle(mask),
                    "iscrowd": 0,
                }
            )
            d = int(gt_to_det[k])
            records.append(
                {
                    "image_key": key,
                    "obj_id": oid,
                    "gt_index": gt_index[k],
                    "det_index": d,
                    "iou": float(gt_iou[k]),
                    "score": float(detections.scores[d]) if d >= 0 else float("nan"),
                }
            )
        for j in range(len(detections)):
            self._dt_anns.append(
                {
                    "id": len(self._dt_anns) + 1,
                    "image_id": image_id,
                    "category_id": int(det_ids[j]),
                    "bbox": _coco_box(detections.boxes[j]),
                    "segmentation": encode_mask_rle(detections.masks[j]),
                    "score": float(detections.scores[j]),
                    "mask_area": int(np.count_nonzero(detections.masks[j])),
                }
            )
        self._records.extend(records)
        self._cache = None
        return [dict(r) for r in records]

    @staticmethod
    def _unpack_gt(gt) -> tuple[Sequence, tuple[int, int] | None, str]:
        if isinstance(gt, RGBDFrame):
            return gt.instances, (gt.height, gt.width), gt.frame_id
        if isinstance(gt, FrameAnnotation):
            hw = (int(gt.height), int(gt.width)) if gt.height > 0 and gt.width > 0 else None
            return gt.instances, hw, gt.frame_id
        if isinstance(gt, (str, bytes)) or not isinstance(gt, Sequence):
            raise TypeError(
                f"gt must be an RGBDFrame, a FrameAnnotation or a sequence of instances, got {type(gt).__name__}"
            )
        return gt, None, ""

    def _check_allowed(self, oid: int, label: str) -> None:
        if self._allowed is not None and oid not in self._allowed:
            raise ValueError(f"{label}: obj_id {oid} is not one of obj_ids {sorted(self._allowed)}")

    # ------------------------------------------------------------------ raw values
    def instances(self) -> list[dict]:
        """One record per non-empty ground-truth instance, insertion order (copies).

        Keys: image_key, obj_id, gt_index (position in the ``gt`` given to :meth:`add`),
        det_index (-1 = missed), iou (fraction, 0 when missed), score (NaN when missed).
        """
        return [dict(r) for r in self._records]

    def to_coco(self) -> tuple[dict, list[dict]]:
        """The accumulated data in COCO form (JSON-ready copies).

        Returns:
            gt: a COCO instances dataset (``images`` with ``file_name`` = ``str(image_key)``,
                ``annotations`` with RLE masks and ``iscrowd`` 0, ``categories``).
            results: the detections in COCO results form (image_id, category_id, bbox
                ``[x, y, w, h]`` px, segmentation RLE, score). Note that ``COCO.loadRes`` gives
                results that carry a bbox the box area; for mask AP in other area ranges than
                "all" drop ``bbox`` first.
        """
        cats = [{"id": c, "name": self._name(c)} for c in self._cat_ids()]
        gt = {
            "images": [dict(i) for i in self._images],
            "annotations": [{**a, "segmentation": dict(a["segmentation"])} for a in self._gt_anns],
            "categories": cats,
        }
        results = [
            {k: (dict(v) if k == "segmentation" else v) for k, v in a.items() if k not in ("id", "mask_area")}
            for a in self._dt_anns
        ]
        return gt, results

    # ------------------------------------------------------------------ evaluation
    def _name(self, oid: int) -> str:
        return self._names.get(oid, str(oid))

    def _cat_ids(self) -> list[int]:
        return sorted({a["category_id"] for a in self._gt_anns} | {a["category_id"] for a in self._dt_anns})

    def _coco_ap(self, iou_type: str, cat_ids: list[int]) -> np.ndarray:
        """(K, 3) AP, AP50, AP75 in percent per category of ``cat_ids``; NaN without ground truth."""
        images = [dict(i) for i in self._images]
        cats = [{"id": c} for c in cat_ids]
        # fresh copies: COCOeval writes "ignore" flags and decoded RLEs into the dicts it gets
        gt_anns = [{**a, "segmentation": dict(a["segmentation"])} for a in self._gt_anns]
        dt_anns = []
        for a in self._dt_anns:
            bbox = a["bbox"]
            # the area COCO.loadRes would give (only the "all" range is evaluated, so unused)
            area = a["mask_area"] if iou_type == "segm" else bbox[2] * bbox[3]
            dt_anns.append({**a, "segmentation": dict(a["segmentation"]), "area": area, "iscrowd": 0})
        coco_gt, coco_dt = COCO(), COCO()
        coco_gt.dataset = {"images": images, "annotations": gt_anns, "categories": cats}
        coco_dt.dataset = {"images": images, "annotations": dt_anns, "categories": cats}
        _quiet(coco_gt.createIndex)
        _quiet(coco_dt.createIndex)
        ev = COCOeval(coco_gt, coco_dt, iou_type)
        p = ev.params
        p.imgIds = [i["id"] for i in images]
        p.catIds = list(cat_ids)
        p.areaRng, p.areaRngLbl = [[0.0, 1e5**2]], ["all"]
        p.maxDets = [100]
        _quiet(ev.evaluate)
        _quiet(ev.accumulate)
        prec = ev.eval["precision"][:, :, :, 0, 0]  # (T iou thresholds, R recall points, K)
        thr = np.asarray(p.iouThrs)
        t50 = int(np.flatnonzero(np.isclose(thr, 0.5))[0])
        t75 = int(np.flatnonzero(np.isclose(thr, 0.75))[0])
        out = np.full((len(cat_ids), 3), np.nan)
        for k in range(len(cat_ids)):
            pk = prec[:, :, k]
            if np.all(pk > -1):  # -1: no ground truth of this category
                out[k] = 100.0 * np.array([pk.mean(), pk[t50].mean(), pk[t75].mean()])
        return out

    def _evaluate(self) -> dict:
        if self._cache is not None:
            return self._cache
        if not self._images:
            raise ValueError("no image added yet: call add(gt, detections) first")
        cat_ids = self._cat_ids()
        if cat_ids:
            box, segm = self._coco_ap("bbox", cat_ids), self._coco_ap("segm", cat_ids)
        else:
            box = segm = np.zeros((0, 3))
        rows = []
        for k, oid in enumerate(cat_ids):
            ious = np.array([r["iou"] for r in self._records if r["obj_id"] == oid])
            n_det = sum(a["category_id"] == oid for a in self._dt_anns)
            n_matched = int(np.count_nonzero([r["det_index"] >= 0 for r in self._records if r["obj_id"] == oid]))
            rows.append(
                {
                    "obj_id": oid,
                    "name": self._name(oid),
                    "n_gt": int(ious.size),
                    "n_det": int(n_det),
                    "n_matched": n_matched,
                    "n_missed": int(ious.size) - n_matched,
                    "n_fp": int(n_det) - n_matched,
                    **dict(zip(_AP_KEYS, (*box[k], *segm[k]))),
                    "miou": 100.0 * float(ious.mean()) if ious.size else float("nan"),
                }
            )
        self._cache = {"rows": rows}
        return self._cache

    def per_object_rows(self) -> list[dict]:
        """One row per object with ground truth or detections, sorted by obj_id.

        Keys: obj_id, name, n_gt, n_det, n_matched, n_missed, n_fp, box_ap, box_ap50,
        box_ap75, mask_ap, mask_ap50, mask_ap75, miou (percent; NaN for an object without
        ground truth).
        """
        return [dict(r) for r in self._evaluate()["rows"]]

    def summary(self) -> dict:
        """Overall numbers, percent.

        Keys: box_ap, box_ap50, box_ap75, mask_ap, mask_ap50, mask_ap75 (COCO: mean over the
        objects with ground truth; NaN when there is none), miou_pooled (mean over all
        ground-truth instances), miou_mean_of_objects (mean of the per-object mIoUs), and the
        counts n_images, n_gt, n_gt_empty, n_det, n_matched, n_missed, n_fp,
        n_objects_without_gt (objects with detections only, left out of every mean).
        """
        rows = self._evaluate()["rows"]
        with_gt = [r for r in rows if r["n_gt"] > 0]
        out: dict = {}
        for name in _AP_KEYS:
            out[name] = float(np.mean([r[name] for r in with_gt])) if with_gt else float("nan")
        ious = np.array([r["iou"] for r in self._records])
        out["miou_pooled"] = 100.0 * float(ious.mean()) if ious.size else float("nan")
        out["miou_mean_of_objects"] = float(np.mean([r["miou"] for r in with_gt])) if with_gt else float("nan")
        out["n_images"] = len(self._images)
        out["n_gt"] = len(self._records)
        out["n_gt_empty"] = self._n_gt_empty
        for name in ("n_det", "n_matched", "n_missed", "n_fp"):
            out[name] = int(sum(r[name] for r in rows))
        out["n_objects_without_gt"] = len(rows) - len(with_gt)
        return out

    def to_markdown(self, decimals: int = 1) -> str:
        """A per-object table in percent, then the pooled ("ALL") and mean-of-objects rows.

        COCO AP has no pooled form, so the ALL row leaves the AP cells empty; the MEAN row
        holds COCO's overall AP. "n/a" marks an object without ground truth.
        """

        def cell(v: float) -> str:
            return "n/a" if math.isnan(v) else f"{v:.{decimals}f}"

        s = self.summary()
        lines = [
            "| Object | box AP | mask AP | mask AP50 | mIoU | n GT | n det |",
            "|---|---:|---:|---:|---:|---:|---:|",
        ]
        for r in self.per_object_rows():
            lines.append(
                f"| {r['name']} | {cell(r['box_ap'])} | {cell(r['mask_ap'])} | {cell(r['mask_ap50'])} | "
                f"{cell(r['miou'])} | {r['n_gt']} | {r['n_det']} |"
            )
        lines.append(f"| ALL (pooled) |  |  |  | {cell(s['miou_pooled'])} | {s['n_gt']} | {s['n_det']} |")
        lines.append(
            f"| MEAN (per object) | {cell(s['box_ap'])} | {cell(s['mask_ap'])} | {cell(s['mask_ap50'])} | "
            f"{cell(s['miou_mean_of_objects'])} | {s['n_gt']} | {s['n_det']} |"
        )
        return "\n".join(lines) + "\n"
