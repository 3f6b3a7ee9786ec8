"""The tables and plots of docs/results.md from the finished runs of ``benchmarks/study/repro.py``.

Every cell is read from a run's ``results.json`` (``uni6d evaluate``) or ``seg_results.json`` in
the study's store (``repro.Study.store``);
a run that is not finished shows "pending". The paper's own numbers (real YCB-Video, R50 networks
from pretrained weights, 16 GPUs) stand beside ours (the synthetic ``lite`` benchmark, R18 from
random weights, 2 CPU cores) for reference only. Cells are ADD-S AUC / ADD(S) AUC in percent,
pooled over the test instances (misses count as infinite error).
"""

from __future__ import annotations

import datetime as dt
import json
import statistics
import textwrap
from pathlib import Path

from uni6d.engine import read_log
from uni6d.files import write_text_atomic
from uni6d.metrics.pose_errors import rotation_spread

__all__ = [
    "CLAIMS",
    "PAPER",
    "estimate_rotations",
    "gt_rotations",
    "logged_seconds",
    "seed_sd",
    "verdict",
    "hard_gap",
    "write_hard_report",
    "write_report",
]

# The paper's numbers (ADD-S AUC, ADD(S) AUC), YCB-Video, "based on DT" unless named.
PAPER = {
    "t5": {  # Table 5: (GT, DT)
        "uni6d": (None, (95.18, 88.83)),
        "v2_box": ((96.39, 90.58), (96.01, 89.80)),
        "v2_box_mask": ((96.85, 91.55), (96.52, 91.27)),
        "v2": ((97.67, 92.52), (96.77, 91.51)),
    },
    "t6": {"uni6d": (95.18, 88.83), "v2_feature": (96.25, 90.21), "v2_box_mask": (96.52, 91.27)},
    "t7": {"seg_rgbd_uv": (78.15, 96.52, 91.28), "seg_rgbd": (80.43, 96.77, 91.51)},  # mIoU, ADD-S, ADD(S)
    "t8": {
        "v2_box_mask": (96.52, 91.27),
        "v2_aux_d": (96.51, 90.30),
        "v2_aux_dxy": (96.74, 91.26),
        "v2_aux_dnrm": (96.74, 91.23),
        "v2": (96.77, 91.51),
    },
    "t9": {
        "uni6d": {100: (95.18, 88.83), 10: (91.84, 81.47), 1: (89.95, 77.98), 0: (73.52, 54.71)},
        "v2": {100: (96.77, 91.51), 10: (95.60, 88.02), 1: (95.22, 86.41), 0: (93.63, 84.19)},
    },
    "t4": {"uni6d": (39, 25.64), "v2": (47, 21.27)},  # network ms, FPS (one GPU)
}

PENDING = "pending"


def _load(study, run: str, ev: str) -> dict | None:
    path = study.record_dir(run) / f"eval_{ev}" / "results.json"
    return json.loads(path.read_text()) if path.is_file() else None


# Table 9's shares of sensor-domain training frames, percent
SHARES = (100, 10, 1, 0)


def _share_run(method: str, share: int) -> str:
    """The run of ``method`` (``v2``, ``uni6d`` or step 1's ``seg_rgbd``) trained on ``share`` %."""
    return method if share == 100 else f"{method}_real{share}"


def _seg(study, run: str) -> dict | None:
    path = study.record_dir(run) / "eval_test" / "seg_results.json"
    return json.loads(path.read_text())["summary"] if path.is_file() else None


# The paper's claims as comparisons of two runs (the paper's direction: ``better`` above ``worse``).
CLAIMS = (
    ("Uni6Dv2 beats Uni6D (Table 5)", ("v2", "det"), ("uni6d", "det")),
    ("Uni6Dv2 beats Uni6D, based on GT (Table 5)", ("v2", "gt"), ("uni6d", "gt")),
    ("the box crop helps (Table 5, row 2 vs 1)", ("v2_box", "det"), ("uni6d", "det")),
    ("the mask helps (Table 5, row 3 vs 2)", ("v2_box_mask", "det"), ("v2_box", "det")),
    ("the depth denoiser helps (Table 5, row 4 vs 3)", ("v2", "det"), ("v2_box_mask", "det")),
    ("image-level beats feature-level denoising (Table 6)", ("v2_box_mask", "det"), ("v2_feature", "det")),
    ("RGB-D beats RGB-D + UV as step-1 input (Table 7)", ("v2", "det"), ("v2", "det_uv")),
    ("the aux target D alone does not help (Table 8: {D} below none)", ("v2_box_mask", "det"), ("v2_aux_d", "det")),
    ("{D, XY, NRM} beats {D, XY} (Table 8)", ("v2", "det"), ("v2_aux_dxy", "det")),
    ("{D, XY, NRM} beats {D, NRM} (Table 8)", ("v2", "det"), ("v2_aux_dnrm", "det")),
    ("Uni6Dv2 beats Uni6D with 10 % real frames (Table 9)", ("v2_real10", "det"), ("uni6d_real10", "det")),
    ("Uni6Dv2 beats Uni6D with 1 % real frames (Table 9)", ("v2_real1", "det"), ("uni6d_real1", "det")),
    ("Uni6Dv2 beats Uni6D with no real frames (Table 9)", ("v2_real0", "det"), ("uni6d_real0", "det")),
    ("centroid-residual t beats absolute t on the far split [ours]", ("v2", "far_det"), ("v2_abs", "far_det")),
)
KEYS = (("add_s_auc", "ADD-S AUC"), ("add_or_add_s_auc", "ADD(S) AUC"))


def seed_sd(study, key: str) -> float | None:
    """The seed-to-seed standard deviation of one pooled AUC (based on DT): the runs v2, v2_seed1,
    v2_seed2, uni6d, uni6d_seed1, uni6d_seed2, the two methods' variances pooled; None before two
    seeds of a method are done."""
    variances, dof = 0.0, 0
    for method in ("v2", "uni6d"):
        values = _seed_values(study, method, key)
        if len(values) >= 2:
            variances += statistics.variance(values) * (len(values) - 1)
            dof += len(values) - 1
    return (variances / dof) ** 0.5 if dof else None


def _seed_values(study, method: str, key: str) -> list[float]:
    """One pooled AUC (based on DT) of each seed of a method that is done (seeds 0, 1, 2)."""
    records = (_load(study, run, "det") for run in (method, f"{method}_seed1", f"{method}_seed2"))
    return [r["pooled"][key] for r in records if r]


def _margin(sd: float) -> float:
    """The smallest difference of two single runs that is claimed: 2 sd of a difference."""
    return 2 * 2**0.5 * sd


def verdict(diff: float, sd: float | None) -> str:
    """A difference of two single runs is claimed beyond 2 sd of a difference (:func:`_margin`)."""
    if sd is None:
        return "no seed spread yet"
    margin = _margin(sd)
    if diff > margin:
        return "holds"
    return "reversed" if diff < -margin else "within noise"


READING = """\
- **The RT heads collapse to one pose per class (found 2026-12-17).** The table "Do the step-2
  networks use their input?" above: `v2_box` and `v2_box_mask` give every instance of a class the
  same rotation (0 degrees from the mean), and their translations agree within 0.03 mm (median, from
  the two runs' BOP results CSVs): their heads output constants, the class-mean pose placed at the
  masked centroid of the crop, so their two Table-5 rows are equal. Uni6D is almost constant too
  (0-2 degrees, ring 32); only `v2`, whose denoiser is trained by the auxiliary depth targets,
  varies (2-66 degrees), still far from the test set's own spread. In the trained `v2_box` all 512
  units of the RT head's last FC layer output 0 on test crops (dead ReLUs); a short rerun with a
  checkpoint every 10 iterations shows the head's activations shrinking from the start (first conv's
  output sd 0.30 at iteration 10, 0.03 at 80; live FC units 291 -> 120 of 512). The head (two convs
  without normalisation, two FC + ReLU, AdamW at lr 1e-3) learns the mean pose first and its units
  die on the way. The dead units are a symptom: heads kept alive by GroupNorm / LayerNorm, started
  from the step-1 weights, with a 10x or 1000x slower backbone, collapse to one rotation per class
  within 50-100 iterations too, and a linear readout of the RoI features predicts the rotation of
  test crops barely better than the class's mean rotation. RT heads trained on frozen step-1
  features with the paper's L_rt, an L2 regression of the 6D rotation or both, for up to 4000 steps,
  fit their training crops and stay near the mean on held-out ones, while the same heads learn a
  rotation that is in their input to ~5 degrees: the loss is not the cause, the features are
  ([benchmarks.md](benchmarks.md), "The RT-head collapse: what it is"). In 1200 CPU iterations these
  networks learn detection and translation, not rotation, so the rows compare heads that output the
  class-mean rotation: their differences come from detection and the masked centroid (translation,
  so ADD-S), not from what the claims are about. The non-symmetric duck, mug and bunny get ~0 %
  ADD(S) < 0.1 d in every run, and an ADD(S) difference is mostly mean-rotation luck, so the claims
  are judged on **ADD-S AUC** first.
"""

READING_TAIL = """\
- **The paper's claims are about pose quality with pretrained networks.** Where a verdict here
  is "within noise", the claim is not refuted: this benchmark cannot resolve it. Where it
  "holds", the mechanism (cleaner crops, a depth denoiser, a better detector input) acts on
  translation and detection here.
- **One run per row, up to three seeds for the spread.** The spread comes from the seeds of
  Uni6Dv2 and Uni6D that are done (n in Table 5); the other rows are single runs.
- **Runs trained on different machines.** Each run trained in fp32 or bf16 autocast depending on
  its CPU (see "The runs"); earlier measurements gave the same accuracy for both within the seed
  spread (step 1: mask AP 64.8 fp32 vs 65.9 bf16 vs 65.3 fp32 on another CPU).
"""


def estimate_rotations(csv: Path) -> dict[int, list]:
    """The estimated rotations of a BOP results CSV, by object id."""
    from uni6d.data.bop import read_bop_results

    rotations: dict[int, list] = {}
    for row in read_bop_results(csv, check_name=False):
        rotations.setdefault(int(row.obj_id), []).append(row.R_m2c)
    return rotations


def gt_rotations(data: Path, split: str = "test") -> dict[int, list]:
    """The ground-truth rotations of a dataset split, by object id: the instances its reader
    keeps (``load_annotations``, no image read), as the evaluation sees them."""
    from uni6d.data.detect import open_dataset

    dataset = open_dataset(data, split=split)
    rotations: dict[int, list] = {}
    for frame_id in dataset.frame_ids():
        for instance in dataset.load_annotations(frame_id).instances:
            rotations.setdefault(int(instance.obj_id), []).append(instance.R_m2c)
    return rotations


def _rotation_section(study, runs, data: Path | None) -> list[str]:
    """Median angle of each run's rotation estimates (step-1 detections) from their class mean."""
    rows = {}
    for run in runs:
        path = study.record_dir(run.name) / "eval_det" / "rotation_spread.json"
        if run.step == "pose" and path.is_file():
            rows[run.name] = {int(k): v for k, v in json.loads(path.read_text()).items()}
    if not rows:
        return []
    names = {
        o["obj_id"]: (f"**{o['name']}**" if o["symmetric"] else o["name"])
        for o in _load(study, next(iter(rows)), "det")["per_object"]
    }
    if data is not None and (Path(data) / "test").is_dir():
        rows = {"test set, GT rotations": rotation_spread(gt_rotations(data)), **rows}
    lines = [
        "## Do the step-2 networks use their input?",
        "",
        "Median angle, in degrees, of each run's rotation estimates (on step-1 detections) from their mean, "
        "per object: 0 means the network gives every instance of the class the same rotation whatever it "
        "sees; the first row is the spread of the true rotations of the test set, which a network that got "
        "the rotations right would match. Symmetric objects in bold (their rotation about the symmetry "
        "axis is arbitrary, so their spread need not match).",
        "",
        f"| run | {' | '.join(names.values())} |",
        "|---|" + "---:|" * len(names),
    ]
    for name, spread in rows.items():
        lines.append(f"| {name} | {' | '.join(f'{spread[o]:.0f}' if o in spread else '-' for o in names)} |")
    return lines


def _auc(study, run: str, ev: str = "det") -> tuple[float, float] | None:
    """A run's pooled (ADD-S AUC, ADD(S) AUC), None while pending."""
    record = _load(study, run, ev)
    return None if record is None else tuple(record["pooled"][key] for key, _ in KEYS)


def _range_of_spread(study, run: str) -> str | None:
    """The lowest and highest per-object rotation spread of a run (degrees), as "lo-hi"."""
    path = study.record_dir(run) / "eval_det" / "rotation_spread.json"
    if not path.is_file():
        return None
    values = json.loads(path.read_text()).values()
    return f"{min(values):.0f}-{max(values):.0f}"


def _seed_counts(study) -> tuple[str, int]:
    """The seed sd's provenance (seeds done per method) and its degrees of freedom."""
    counts = {m: len(_seed_values(study, m, "add_s_auc")) for m in ("v2", "uni6d")}
    dof = sum(max(n - 1, 0) for n in counts.values())
    return f"{counts['v2']} seeds of Uni6Dv2 and {counts['uni6d']} of Uni6D, {dof} degrees of freedom pooled", dof


# Table 8's rows: run, label
TABLE8 = {
    "v2_box_mask": "none",
    "v2_aux_d": "{D}",
    "v2_aux_dxy": "{D, XY}",
    "v2_aux_dnrm": "{D, NRM}",
    "v2": "{D, XY, NRM}",
}


def _table8_order(ours: dict[str, float], sd: float) -> str:
    """Table 8's five rows ordered by ADD-S AUC (``ours``: by run), ours against the paper's order."""
    paper = {run: PAPER["t8"][run][0] for run in TABLE8}

    def order(values: dict[str, float]) -> str:
        digits = 2 if values is paper else 1
        ranked = sorted(TABLE8, key=values.get)
        text = f"{TABLE8[ranked[0]]} {values[ranked[0]]:.{digits}f}"
        for low, high in zip(ranked, ranked[1:]):
            tie = f"{values[low]:.{digits}f}" == f"{values[high]:.{digits}f}"
            text += f" {'=' if tie else '<'} {TABLE8[high]} {values[high]:.{digits}f}"
        return text

    span = max(ours.values()) - min(ours.values())
    return (
        f" Ordered by ADD-S AUC, ours: {order(ours)}; the paper's: {order(paper)}. The whole span here is "
        f"{span:.1f} points, against a margin of {_margin(sd):.2f} for one pair: "
        "an order of five single runs, not a verdict."
    )


def _findings(study) -> list[str]:
    """The reading's bullets that quote the store: each is written from the runs it is about, so
    it stays true as runs are added; a bullet whose runs are pending says which."""
    sd = seed_sd(study, "add_s_auc")
    judge = lambda a, b: verdict(a[0] - b[0], sd)  # noqa: E731  (ADD-S AUC first, see above)
    fmt = lambda pair: f"{pair[0]:.1f} / {pair[1]:.1f}"  # noqa: E731
    bullets = []

    near, far = _auc(study, "v2"), _auc(study, "v2", "far_det")
    abs_near, abs_far = _auc(study, "v2_abs"), _auc(study, "v2_abs", "far_det")
    if None in (near, far, abs_near, abs_far):
        bullets.append(
            "- **Translation, centroid-residual against absolute [ours].** Pending (`v2`, `v2_abs` with "
            "their far-split evaluations)."
        )
    else:
        bullets.append(
            "- **Translation, centroid-residual against absolute [ours].** The one verdict about a mechanism "
            f"that the collapse leaves intact: translation is what these networks learn. Regressing t itself "
            f"(`model.translation=absolute`, the paper's) gives {abs_near[0]:.1f} ADD-S AUC on the test split and "
            f"{abs_far[0]:.1f} on the far split (camera distances outside the training range), against "
            f"{near[0]:.1f} and {far[0]:.1f} for a residual to the masked centroid's back-projection: "
            f"the claim {judge(near, abs_near)} near and {judge(far, abs_far)} far. The absolute head keeps "
            f"{100 * abs_far[0] / abs_near[0]:.0f} % of its near-split score on the far split, the residual "
            f"{100 * far[0] / near[0]:.0f} %"
            + (
                ": the residual's translation carries to unseen distances, the absolute head's does not."
                if far[0] / near[0] > 2 * abs_far[0] / abs_near[0]
                else "."
            )
        )

    feature, image = _auc(study, "v2_feature"), _auc(study, "v2_box_mask")
    if feature is None or image is None:
        bullets.append("- **Table 6.** Pending (`v2_feature`, `v2_box_mask`).")
    else:
        spreads = [_range_of_spread(study, run) for run in ("v2_feature", "v2_box_mask")]
        spread = (
            ""
            if None in spreads
            else f" Its RT head's rotations vary {spreads[0]} degrees from their class "
            f"mean (per object) against {spreads[1]} for `v2_box_mask` (the table above): a difference of "
            "two single runs whose heads collapsed to different degrees says which run escaped the collapse "
            "more, not which denoising a network that learns rotation prefers."
        )
        bullets.append(
            f"- **Table 6.** Feature-level denoising scores {fmt(feature)} against image-level "
            f"{fmt(image)} ({feature[0] - image[0]:+.1f} ADD-S AUC; the claim, image-level above "
            f"feature-level, is {judge(image, feature)}).{spread}"
        )

    uv, rgbd = _seg(study, "seg_rgbd_uv"), _seg(study, "seg_rgbd")
    det_uv, det = _auc(study, "v2", "det_uv"), _auc(study, "v2")
    if None in (uv, rgbd, det_uv, det):
        bullets.append("- **Table 7.** Pending (`seg_rgbd_uv`, `v2` on its detections).")
    else:
        paper = PAPER["t7"]["seg_rgbd"][0] - PAPER["t7"]["seg_rgbd_uv"][0]
        bullets.append(
            f"- **Table 7.** UV as a step-1 input: mIoU {uv['miou_mean_of_objects']:.1f} against "
            f"{rgbd['miou_mean_of_objects']:.1f} and mask AP {uv['mask_ap']:.1f} against {rgbd['mask_ap']:.1f} "
            "(step 1's own run-to-run spread was 64.8-65.9 mask AP, docs/benchmarks.md), and Uni6Dv2 on its "
            f"detections scores {fmt(det_uv)} against {fmt(det)} on the RGB-D step 1's ({judge(det, det_uv)}); "
            f"the paper saw UV lower its mIoU by {paper:.1f} points."
        )

    table8 = {run: _auc(study, run) for run in TABLE8}
    spreads = {run: _range_of_spread(study, run) for run in TABLE8}
    none, full = table8["v2_box_mask"], table8["v2"]
    pending = [f"`{run}`" for run, pair in table8.items() if pair is None]
    parts = []
    for run in ("v2_aux_d", "v2_aux_dxy", "v2_aux_dnrm"):
        pair = table8[run]
        if pair is None or none is None or full is None:
            continue
        spread = "" if spreads[run] is None else f"; rotations vary {spreads[run]} degrees from the class mean"
        parts.append(
            f"{TABLE8[run]} scores {fmt(pair)} ({pair[0] - none[0]:+.1f} ADD-S AUC against no auxiliary "
            f"target, {judge(pair, none)}; {pair[0] - full[0]:+.1f} against {{D, XY, NRM}}, "
            f"{judge(pair, full)}{spread})"
        )
    if parts:
        paper = PAPER["t8"]
        bullets.append(
            f"- **Table 8.** Against no auxiliary target ({fmt(none)}) and all three ({fmt(full)}): "
            + "; ".join(parts)
            + ". The paper: {D} alone "
            f"{paper['v2_aux_d'][0] - paper['v2_box_mask'][0]:+.2f} ADD-S AUC, {{D, XY}} and {{D, NRM}} "
            f"{paper['v2_aux_dxy'][0] - paper['v2'][0]:+.2f} and {paper['v2_aux_dnrm'][0] - paper['v2'][0]:+.2f} "
            "against all three. The targets train only the depth denoiser; how far each run's RT head "
            f"collapsed is in the table above (all three: {spreads['v2'] or 'pending'} degrees, "
            f"none: {spreads['v2_box_mask'] or 'pending'})."
            + (
                f" Still to run: {', '.join(pending)}."
                if pending
                else _table8_order({run: pair[0] for run, pair in table8.items()}, sd)
            )
        )
    else:
        bullets.append("- **Table 8.** Pending (`v2_box_mask`, `v2`, `v2_aux_*`).")

    table9 = {m: {p: _auc(study, _share_run(m, p)) for p in SHARES} for m in ("v2", "uni6d")}
    shares = []
    for share in SHARES[1:]:
        v2, uni6d = table9["v2"][share], table9["uni6d"][share]
        if v2 is not None and uni6d is not None:
            shares.append(f"{share} %: {fmt(v2)} against {fmt(uni6d)} ({v2[0] - uni6d[0]:+.1f}, {judge(v2, uni6d)})")
    if shares:
        gaps = {p: PAPER["t9"]["v2"][p][0] - PAPER["t9"]["uni6d"][p][0] for p in (100, 0)}
        bullets.append(
            "- **Table 9.** Uni6Dv2 against Uni6D by share of sensor-domain training frames (ADD-S / "
            "ADD(S) AUC, each on the step-1 run of its share): " + "; ".join(shares) + ". The paper's "
            f"gap widens as the share falls ({gaps[100]:+.1f} ADD-S AUC at 100 %, {gaps[0]:+.1f} at 0 %)."
            + _table9_spans(study, table9, sd)
        )
    else:
        bullets.append("- **Table 9.** Pending (the `*_real10`, `*_real1`, `*_real0` runs).")

    if sd is not None:
        from scipy.stats import chi2

        provenance, dof = _seed_counts(study)
        low, high = ((dof / chi2.ppf(q, dof)) ** 0.5 for q in (0.95, 0.05))
        bullets.append(
            f"- **The seed spread.** The seed sd rests on {provenance}, so the margin (2 x sqrt(2) x sd, "
            f"{_margin(sd):.2f} ADD-S AUC points) is itself uncertain: with {dof} degrees of freedom a 90 % confidence "
            f"interval of the true sd runs from {low:.2f} to {high:.1f} times the estimate (chi-square), so verdicts "
            "near the margin are provisional."
        )
    return bullets


def _table9_spans(study, table9: dict[str, dict[int, tuple[float, float] | None]], sd: float | None) -> str:
    """Table 9 read along the shares: how far each method moves from 100 % to 0 % real frames (the paper's ends).

    ``table9``: each method's pooled AUC pair by share (None while pending). Empty until every
    share of both methods and of step 1 is done and the seed sd is known.
    """
    seg = [_seg(study, _share_run("seg_rgbd", p)) for p in SHARES]
    if sd is None or None in [*table9["v2"].values(), *table9["uni6d"].values(), *seg]:
        return ""
    span = {
        m: (min(a[0] for a in by_share.values()), max(a[0] for a in by_share.values()))
        for m, by_share in table9.items()
    }
    change = {m: by_share[0][0] - by_share[100][0] for m, by_share in table9.items()}  # the paper's ends
    aps = [s["mask_ap"] for s in seg]
    moved = [name for m, name in (("v2", "Uni6Dv2"), ("uni6d", "Uni6D")) if verdict(change[m], sd) != "within noise"]
    paper = {m: PAPER["t9"][m][100][0] - PAPER["t9"][m][0][0] for m in ("v2", "uni6d")}
    head = (
        f" From 100 % to 0 % Uni6Dv2 changes by {change['v2']:+.1f} ADD-S AUC and Uni6D by "
        f"{change['uni6d']:+.1f} (all four shares: {span['v2'][0]:.1f}-{span['v2'][1]:.1f} and "
        f"{span['uni6d'][0]:.1f}-{span['uni6d'][1]:.1f}; step 1 {min(aps):.1f}-{max(aps):.1f} mask AP), "
    )
    if moved:
        return (
            head + f"{' and '.join(moved)} beyond the margin ({_margin(sd):.2f}); the paper's Uni6D loses "
            f"{paper['uni6d']:.1f} points from 100 % to 0 % and its Uni6Dv2 {paper['v2']:.1f}."
        )
    return (
        head + f"both within noise (margin {_margin(sd):.2f}), where the paper's Uni6D loses "
        f"{paper['uni6d']:.1f} points and its Uni6Dv2 {paper['v2']:.1f}. Why, we think: "
        "the sensor-domain frames here are the clean renders (same renderer, materials and lighting) passed "
        "through `uni6d.synth.noise`: Kinect-v1 axial depth noise of 1.2-1.6 mm at the test split's "
        "0.45-0.85 m, dropouts at depth edges and grazing angles, 0-3 holes, and in the image read noise "
        "of 2 DN, shot noise and 3 % colour gains, no blur or JPEG. That is a far smaller step than from "
        "the paper's synthetic frames to real YCB-V ones (materials, lighting, the sensor's systematic "
        "errors), so the clean frames already train both networks for the test domain, and the gap that "
        "Uni6Dv2's denoising closes in the paper is not there to close. The share is the knob "
        "`data.real_share`; a harsher sensor model (`SynthConfig.depth_noise` and `photometric_noise`, "
        "Python API) would be the test of the claim."
    )


def _claims(study) -> list[str]:
    sds = {key: seed_sd(study, key) for key, _ in KEYS}
    spread = ", ".join(f"{name} {'-' if sds[k] is None else f'{sds[k]:.2f}'}" for k, name in KEYS)
    lines = [
        "## Which of the paper's claims hold here",
        "",
        f"Each claim compares two runs (pooled AUC, the first minus the second). A single-run difference is "
        f"claimed only beyond 2 standard deviations of a difference, 2 x sqrt(2) x the seed-to-seed sd "
        f"(the seeds 0-2 of both methods that are done, pooled; n in Table 5): sd = {spread} points.",
        "",
        "| claim | ADD-S AUC: difference | verdict | ADD(S) AUC: difference | verdict |",
        "|---|---:|---|---:|---|",
    ]
    findings = [textwrap.fill(b, width=100, subsequent_indent="  ", break_on_hyphens=False) for b in _findings(study)]
    tail = ["", "How to read the verdicts:", "", READING.rstrip(), *findings, READING_TAIL]
    for claim, a, b in CLAIMS:
        ra, rb = _load(study, *a), _load(study, *b)
        if ra is None or rb is None:
            lines.append(f"| {claim} | {PENDING} | | {PENDING} | |")
            continue
        cells = []
        for key, _ in KEYS:
            diff = ra["pooled"][key] - rb["pooled"][key]
            cells += [f"{diff:+.1f}", verdict(diff, sds[key])]
        lines.append(f"| {claim} | {' | '.join(cells)} |")
    return lines + tail


def _timing_section(path) -> str:
    """The ``uni6d benchmark`` report, its sections one level down, without the file's title
    (``--write`` starts a new file with ``# Benchmarks``)."""
    lines = [line for line in path.read_text().strip().splitlines() if not line.startswith("# ")]
    return "\n".join("#" + line if line.startswith("## ") else line for line in lines).strip()


def _train_info(study, run: str) -> dict | None:
    path = study.record_dir(run) / "train.json"
    return json.loads(path.read_text()) if path.is_file() else None


def logged_seconds(record_dir: Path) -> float | None:
    """A run's training time over all its parts, from ``log.jsonl``: each "train" line gives the
    images/s of the steps since the line before, so steps x batch / rate adds up to the time spent
    in steps (checkpoint saves and the gaps between parts left out). None without a log or batch.

    ``train.json`` times the last part only, which for a resumed run is not the run's cost; the
    log covers every part (a resume drops the lines past its checkpoint, uni6d.engine.train).
    """
    import yaml

    log, config = record_dir / "log.jsonl", record_dir / "config.yaml"
    if not (log.is_file() and config.is_file()):
        return None
    batch = (yaml.safe_load(config.read_text()) or {}).get("optim", {}).get("batch_size")
    rates = {int(r["iteration"]): float(r["images_per_s"]) for r in read_log(log, "train") if r.get("images_per_s")}
    if not batch or not rates:
        return None
    seconds, previous = 0.0, -1
    for iteration in sorted(rates):
        seconds += (iteration - previous) * batch / rates[iteration]
        previous = iteration
    return seconds


def _train_minutes(study, run: str, info: dict) -> str:
    """The training column of "The runs": minutes, and for a resumed run those of all its parts."""
    last = f"{info['seconds'] / 60:.0f}"
    if not info.get("resumed"):
        return last
    total = logged_seconds(study.record_dir(run))
    return f"{last} (resumed: the last part only)" if total is None else f"{total / 60:.0f} (resumed; last part {last})"


def _pair(record: dict | None) -> str:
    if record is None:
        return PENDING
    p = record["pooled"]
    return f"{p['add_s_auc']:.1f} / {p['add_or_add_s_auc']:.1f}"


def _paper(pair) -> str:
    return "-" if pair is None else f"{pair[0]:.2f} / {pair[1]:.2f}"


def _spread(study, runs: list[str], ev: str) -> str:
    records = [r for r in (_load(study, run, ev) for run in runs) if r is not None]
    if len(records) < 2:
        return PENDING
    cells = []
    for key in ("add_s_auc", "add_or_add_s_auc"):
        values = [r["pooled"][key] for r in records]
        cells.append(f"{statistics.mean(values):.1f} ± {statistics.stdev(values):.1f}")
    return " / ".join(cells) + f" (n = {len(records)})"


def _per_object(study, runs: list[str], ev: str) -> list[str]:
    records = {run: _load(study, run, ev) for run in runs}
    done = {k: v for k, v in records.items() if v is not None}
    if not done:
        return []
    first = next(iter(done.values()))
    names = [(o["obj_id"], o["name"], o["symmetric"]) for o in first["per_object"]]
    lines = [f"| Object | {' | '.join(done)} |", "|---|" + "---:|" * len(done)]
    for obj_id, name, sym in names:
        label = f"**{name}**" if sym else name
        cells = []
        for rec in done.values():
            row = next(o for o in rec["per_object"] if o["obj_id"] == obj_id)
            cells.append(f"{row['add_s_auc']:.1f} / {row['add_or_add_s_auc']:.1f}")
        lines.append(f"| {label} | {' | '.join(cells)} |")
    for key, label in (("pooled", "ALL (pooled)"), ("mean_of_objects", "MEAN (per object)")):
        cells = [f"{r[key]['add_s_auc']:.1f} / {r[key]['add_or_add_s_auc']:.1f}" for r in done.values()]
        lines.append(f"| {label} | {' | '.join(cells)} |")
    return lines


def _plot_real_share(study, path: Path) -> Path | None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    shares = (0, 1, 10, 100)
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.5))
    # Error bars: +-1 seed-to-seed sd of the metric, so a gap inside them reads as noise.
    sds = [seed_sd(study, key) for key in ("add_s_auc", "add_or_add_s_auc")]
    drawn = False
    for method, label, dodge in (("v2", "Uni6Dv2", 0.94), ("uni6d", "Uni6D", 1.06)):
        points = []
        for p in shares:
            rec = _load(study, _share_run(method, p), "det")
            if rec is not None:
                points.append((p, rec["pooled"]["add_s_auc"], rec["pooled"]["add_or_add_s_auc"]))
        if points:
            drawn = True
            # 0 % drawn at 0.3 on the log axis; the methods a little apart so their bars don't overlap
            xs = [max(p[0], 0.3) * dodge for p in points]
            for ax, k, sd in zip(axes, (1, 2), sds):
                ax.errorbar(xs, [p[k] for p in points], yerr=sd, fmt="o-", capsize=3, label=label)
    if not drawn:
        plt.close(fig)
        return None
    for ax, title, sd in zip(axes, ("ADD-S AUC", "ADD(S) AUC"), sds):
        ax.set_xscale("log")
        if sd is not None:
            title += f" (bars: +-1 seed sd, {sd:.2f})"
        ax.set_xticks([0.3, 1, 10, 100], ["0", "1", "10", "100"])
        ax.set_xlabel("sensor-domain training frames, %")
        ax.set_title(title)
        ax.grid(alpha=0.3)
        ax.legend()
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _errors(record: dict, key: str):
    import numpy as np

    return np.array([np.inf if i[key] is None else i[key] for i in record["instances"]], float)


def _plot_curves(study, path: Path) -> Path | None:
    """Accuracy-threshold curves of the pooled ADD-S and ADD(S), Uni6Dv2 against Uni6D."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from uni6d.metrics.accuracy import accuracy_curve

    runs = [
        (run, ev, label)
        for run, ev, label in (
            ("v2", "det", "Uni6Dv2, DT"),
            ("uni6d", "det", "Uni6D, DT"),
            ("v2", "gt", "Uni6Dv2, GT"),
            ("uni6d", "gt", "Uni6D, GT"),
        )
        if _load(study, run, ev) is not None
    ]
    if not runs:
        return None
    fig, axes = plt.subplots(1, 2, figsize=(10, 4), sharey=True)
    for ax, key, name in zip(axes, ("add_s_m", "add_or_add_s_m"), ("ADD-S", "ADD(S)")):
        for run, ev, label in runs:
            thr, acc = accuracy_curve(_errors(_load(study, run, ev), key), 0.1, 201)
            ax.plot(thr * 100, acc * 100, lw=2 if ev == "det" else 1, ls="-" if ev == "det" else "--", label=label)
        ax.set_xlabel(f"{name} threshold (cm)")
        ax.set_xlim(0, 10)
        ax.set_ylim(0, 100)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("accuracy (%)")
    axes[1].legend(loc="lower right")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _half_size_jpeg(src: Path, dst: Path) -> Path:
    import cv2

    from uni6d.files import atomic_write

    image = cv2.imread(str(src))
    small = cv2.resize(image, (image.shape[1] // 2, image.shape[0] // 2), interpolation=cv2.INTER_AREA)
    ok, jpg = cv2.imencode(".jpg", small, [cv2.IMWRITE_JPEG_QUALITY, 85])
    if not ok:
        raise RuntimeError(f"could not encode {dst}")
    dst.parent.mkdir(parents=True, exist_ok=True)
    with atomic_write(dst, "wb") as f:
        f.write(jpg.tobytes())
    return dst


def _overlays(study, data: Path, images: Path) -> list[tuple[str, Path]]:
    """Overlays of the Uni6Dv2 run (step-1 detections) on its three best and three worst test
    frames by mean ADD(S) / diameter (a missed instance counts as 1 d)."""
    import numpy as np

    record = _load(study, "v2", "det")
    if record is None:
        return []
    from uni6d.apps.demo import overlay_grid
    from uni6d.apps.predict import predict_frames
    from uni6d.data.detect import open_dataset
    from uni6d.inference.estimator import PoseEstimator

    test = open_dataset(data, split="test", min_visib_fract=0.1)
    models = test.models()
    diameters = {o["obj_id"]: models[o["obj_id"]].diameter for o in record["per_object"]}
    per_frame: dict[str, list[float]] = {}
    for inst in record["instances"]:
        err = 1.0 if inst["add_or_add_s_m"] is None else min(inst["add_or_add_s_m"] / diameters[inst["obj_id"]], 1.0)
        per_frame.setdefault(inst["frame_id"], []).append(err)
    ranked = sorted(per_frame, key=lambda f: float(np.mean(per_frame[f])))
    est = PoseEstimator.from_checkpoints(study.model("seg_rgbd"), study.model("v2"))
    shown = []
    for label, frame_ids in (("successes", ranked[:3]), ("failures", ranked[-3:])):
        folder = study.out / "report_overlays" / label
        by_id = {f: test.load_frame(f) for f in frame_ids}
        predict_frames(
            est,
            (by_id[f] for f in frame_ids),
            folder,
            models=models,
            names=dict(test.info.obj_names),
            total=len(frame_ids),
            progress=False,
        )
        grid = overlay_grid(sorted((folder / "overlays").glob("*.png")), folder / "grid.png")
        shown.append((label, _half_size_jpeg(grid, images / f"results_{label}.jpg")))
    return shown


def write_report(study, path: Path, runs, data: Path | None = None, status: str = "") -> Path:
    """Write the study's Markdown (tables in the paper's layouts) to ``path``; ``status`` is the
    ``repro.py --list`` text, shown at the top while runs are pending."""
    load = lambda run, ev="det": _load(study, run, ev)  # noqa: E731
    lines = [
        "# The paper's claims on the synthetic benchmark",
        "",
        f"Generated by `python benchmarks/study/repro.py --out {study.out} --store {study.store} --weights {study.weights} "
        f"--report {path}` on {dt.date.today().isoformat()} from the records of the finished runs in "
        f"`{study.store}` (`--list` shows their state). Every number comes from the fp16 inference copy of its run; "
        f"the Uni6Dv2, Uni6D and step-1 models are published in `{study.weights}`.",
        "",
        "Cells: **ADD-S AUC / ADD(S) AUC**, percent, pooled over the test instances (VOCap, 0-10 cm; misses "
        "count as infinite error). Ours: the synthetic `lite` benchmark (train on clean synthetic + sensor-domain "
        "frames, test on sensor-domain frames), `lite` presets (R18-FPN 64 from random weights, 1200 step-2 "
        'iterations on 2 CPU cores; bf16 autocast where the CPU has it, see "The runs" at the end). Paper: real '
        "YCB-Video, R50 from pretrained weights, 40 epochs on 16 GPUs, given for reference only: the two are not "
        "comparable in level, only in direction.",
        "",
        *(["## Status of the runs", "", "```", status, "```", ""] if status else []),
        "## Table 5: noise elimination, step by step",
        "",
        "| Box | Mask | Depth | ours, based on GT | ours, based on DT | paper, GT | paper, DT |",
        "|:-:|:-:|:-:|---:|---:|---:|---:|",
    ]
    for run, marks in (
        ("uni6d", ("", "", "")),
        ("v2_box", ("x", "", "")),
        ("v2_box_mask", ("x", "x", "")),
        ("v2", ("x", "x", "x")),
    ):
        gt, det = PAPER["t5"][run]
        lines.append(
            f"| {' | '.join(marks)} | {_pair(load(run, 'gt'))} | {_pair(load(run))} | {_paper(gt)} | {_paper(det)} |"
        )
    lines += [
        "",
        "Seed spread (seeds 0, 1, 2 where done; mean ± standard deviation over n runs):",
        "",
        "| method | based on GT | based on DT |",
        "|---|---:|---:|",
    ]
    for name, method in (("Uni6Dv2", "v2"), ("Uni6D", "uni6d")):
        seeds = [method, f"{method}_seed1", f"{method}_seed2"]
        lines.append(f"| {name} | {_spread(study, seeds, 'gt')} | {_spread(study, seeds, 'det')} |")
    lines += [
        "",
        "## Table 6: feature-level vs image-level instance-outside denoising (no depth denoiser)",
        "",
        "| strategy | ours | paper |",
        "|---|---:|---:|",
    ]
    for run, name in (
        ("uni6d", "no denoising (Uni6D)"),
        ("v2_feature", "feature-level"),
        ("v2_box_mask", "image-level"),
    ):
        lines.append(f"| {name} | {_pair(load(run))} | {_paper(PAPER['t6'][run])} |")
    lines += [
        "",
        "## Table 7: step-1 input, RGB-D vs RGB-D + UV",
        "",
        "| step-1 input | ours: mIoU | ours: mask AP | ours: Uni6Dv2 on its detections | paper: mIoU | paper |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for seg, ev, name in (("seg_rgbd_uv", "det_uv", "RGB-D with UV"), ("seg_rgbd", "det", "RGB-D")):
        s = _seg(study, seg)
        miou = f"{s['miou_mean_of_objects']:.1f}" if s else PENDING
        ap = f"{s['mask_ap']:.1f}" if s else PENDING
        p = PAPER["t7"][seg]
        lines.append(f"| {name} | {miou} | {ap} | {_pair(load('v2', ev))} | {p[0]:.2f} | {_paper(p[1:])} |")
    lines += [
        "",
        "## Table 8: auxiliary targets of the depth denoiser",
        "",
        "| D | XY | NRM | ours | paper |",
        "|:-:|:-:|:-:|---:|---:|",
    ]
    for run, label in TABLE8.items():
        targets = () if label == "none" else label.strip("{}").split(", ")
        marks = ["x" if target in targets else "" for target in ("D", "XY", "NRM")]
        lines.append(f"| {' | '.join(marks)} | {_pair(load(run))} | {_paper(PAPER['t8'][run])} |")
    lines += [
        "",
        '## Table 9: share of sensor-domain ("real") training frames',
        "",
        "| method | 100 % | 10 % | 1 % | 0 % |",
        "|---|---:|---:|---:|---:|",
    ]
    for method, name in (("uni6d", "Uni6D"), ("v2", "Uni6Dv2")):
        ours = [_pair(load(_share_run(method, p))) for p in SHARES]
        paper = [_paper(PAPER["t9"][method][p]) for p in SHARES]
        lines.append(f"| {name}, ours | {' | '.join(ours)} |")
        lines.append(f"| {name}, paper | {' | '.join(paper)} |")
    aps = [_seg(study, _share_run("seg_rgbd", p)) for p in SHARES]
    aps = [PENDING if ap is None else f"{ap['mask_ap']:.1f}" for ap in aps]
    lines += [
        f"| step 1 of the same share, ours: mask AP | {' | '.join(aps)} |",
        "",
        "Each share trains both steps on it: the Uni6Dv2 rows use the detections of a step-1 run of the same "
        "share (`seg_rgbd_real10`, ...), Uni6D its own.",
    ]
    plot = _plot_real_share(study, path.parent / "images" / "results_real_share.png")
    if plot is not None:
        lines += [
            "",
            f"![AUC vs share of sensor-domain frames](images/{plot.name})",
            "",
            "Pooled AUC based on DT; the bars are +-1 seed-to-seed sd (\"Which of the paper's claims hold "
            'here"): two points less than 2.8 bar half-lengths apart (the margin, 2 x sqrt(2) sd) '
            "are within noise.",
        ]
    lines += [
        "",
        "## Translation: absolute vs centroid residual, near and far test splits",
        "",
        "`test`: camera distances 0.45-0.85 m, as in training; `test_far`: 0.95-1.25 m, outside it.",
        "",
        "| translation | test, based on DT | test, based on GT | test_far, based on DT |",
        "|---|---:|---:|---:|",
    ]
    for run, name in (("v2", "centroid_residual [ours]"), ("v2_abs", "absolute (paper)")):
        lines.append(f"| {name} | {_pair(load(run))} | {_pair(load(run, 'gt'))} | {_pair(load(run, 'far_det'))} |")
    lines += ["", "## Table 4: time per frame", ""]
    timing = study.store / "timing.md"
    if timing.is_file():
        lines += [
            "Ours: `uni6d benchmark`, both methods in one run (below); paper: one GPU, network ms / FPS: "
            f"Uni6D {PAPER['t4']['uni6d'][0]} ms / {PAPER['t4']['uni6d'][1]}, Uni6Dv2 {PAPER['t4']['v2'][0]} ms / "
            f"{PAPER['t4']['v2'][1]}.",
            "",
            _timing_section(timing),
        ]
    else:
        lines.append(PENDING)
    rotation = _rotation_section(study, runs, data)
    lines += [""] + (rotation + [""] if rotation else []) + _claims(study)
    curves = _plot_curves(study, path.parent / "images" / "results_curves.png")
    if curves is not None:
        lines += ["", "## Accuracy-threshold curves, Uni6Dv2 and Uni6D", "", f"![curves](images/{curves.name})"]
    if data is not None:
        shown = _overlays(study, data, path.parent / "images")
        if shown:
            lines += [
                "",
                "## Typical successes and failures (Uni6Dv2, step-1 detections)",
                "",
                "The three test frames with the lowest and the three with the highest mean ADD(S) / diameter "
                "(a missed instance counts as 1 d): model points, 3D box and axes at the estimated pose.",
                "",
            ]
            lines += [f"{label.capitalize()}:\n\n![{label}](images/{grid.name})\n" for label, grid in shown]
    lines += [
        "",
        "## The runs",
        "",
        "Where and how each finished run trained (`train.json` in the store; "
        'threads: torch threads of its worker, "shared" when another worker of the study trained or '
        "evaluated on the same cores at the time, which lengthens its minutes; a resumed run's minutes add up "
        "all its parts from the images/s in its `log.jsonl`, its last part's own time beside them):",
        "",
        "| run | purpose | overrides | precision | CPU | threads | training, min | date |",
        "|---|---|---|---|---|---:|---:|---|",
    ]
    for run in runs:
        info = _train_info(study, run.name)
        if info is not None:
            overrides = ", ".join(f"`{o}`" for o in run.overrides) or "-"
            threads = f"{info['threads']}{' shared' if info.get('shared_cpu') else ''}"
            lines.append(
                f"| {run.name} | {run.purpose} | {overrides} | {info['precision']} | {info['cpu']} | "
                f"{threads} | {_train_minutes(study, run.name, info)} | {info['date']} |"
            )
    lines += ["", "## Per object, based on DT", ""]
    lines += _per_object(study, [r.name for r in runs if r.step == "pose"], "det") or [PENDING]
    lines.append("")
    write_text_atomic(path, "\n".join(lines))
    return path


# --------------------------------------------------------------------------------------
# the hard-domain study (issue 24)
# --------------------------------------------------------------------------------------
# the objects whose rotation the goal names (non-symmetric)
ROTATION_OBJECTS = ("duck", "mug", "bunny")


def _auc_cell(record: dict | None, key: str = "add_s_auc") -> float | None:
    return None if record is None else record["pooled"][key]


def _rotation_cells(record: dict | None) -> str:
    if record is None:
        return PENDING
    rows = {o["name"]: o for o in record["per_object"]}
    values = [rows.get(name, {}).get("median_re_or_re_sym_deg") for name in ROTATION_OBJECTS]
    return " / ".join("-" if v is None else f"{v:.0f}" for v in values)


def hard_gap(study, sd: float | None) -> list[str]:
    """The issue's two readings of the hard study's Table 9: each method's change from 100 % to
    0 % hard frames (with detections and on GT masks) against the 10-point goal and the seed
    spread, and whether Uni6Dv2 loses less than Uni6D (a difference of two differences of single
    runs: its sd is 2 sd, the margin 2 x 2 sd)."""
    change: dict[tuple[str, str], float] = {}
    for method in ("v2", "uni6d"):
        for ev in ("det", "gt"):
            full, none = (_auc_cell(_load(study, _share_run(method, p), ev)) for p in (100, 0))
            if full is not None and none is not None:
                change[(method, ev)] = none - full
    if not change:
        return ["The gap: pending (the 100 % and 0 % runs of a method)."]
    lines = []
    for (method, ev), diff in change.items():
        name = {"v2": "Uni6Dv2", "uni6d": "Uni6D"}[method]
        goal = "meets" if diff <= -10 else "misses"
        lines.append(
            f"- {name}, {'based on DT' if ev == 'det' else 'based on GT'}: {diff:+.1f} ADD-S AUC from 100 % to 0 % "
            f"hard frames ({verdict(-diff, sd)} as a loss; the goal, a loss of at least 10 points: {goal} it)."
        )
    if ("v2", "det") in change and ("uni6d", "det") in change:
        less = change[("v2", "det")] - change[("uni6d", "det")]  # > 0: Uni6Dv2 loses less
        claim = "no seed spread yet" if sd is None else verdict(less, 2 * sd / 2**0.5)
        lines.append(
            f"- Uni6Dv2 loses {'less' if less > 0 else 'more'} than Uni6D by {abs(less):.1f} points "
            f'(the paper\'s Table 9: 3.1 against 21.7); the claim "Uni6Dv2 loses less": {claim} '
            f"(margin {'-' if sd is None else f'{2 * 2 * sd:.2f}'}, two differences of single runs)."
        )
    return lines


def write_hard_report(study, path: Path, sensor=None, status: str = "") -> Path:
    """Write the hard-domain study's Markdown (``repro.py --domain hard --report FILE``): Table 9
    with the hard domain as "real", beside the first (sensor) study's and the paper's; the gap and
    its verdicts; step 2's own gap on GT masks; and the per-object rotation errors. ``sensor``:
    the first study (a ``repro.Study`` of its store), or None."""
    sd = seed_sd(study, "add_s_auc")
    sd_note = "the hard study's seeds"
    if sd is None and sensor is not None:
        sd, sd_note = seed_sd(sensor, "add_s_auc"), "the sensor study's seeds (the hard study's are not done)"
    lines = [
        '# The hard domain: Table 9 rerun with a harsher "real" domain (issue 24)',
        "",
        f"Generated by `python benchmarks/study/repro.py --domain hard --out {study.out} --store {study.store} "
        f"--report {path}` on {dt.date.today().isoformat()} from the records in `{study.store}`. Every run trains "
        "on `train_pbr` plus its share of `train_real_hard` and is tested on `test_hard` (docs/synthetic.md, "
        '"The hard domain"). Cells: ADD-S AUC / ADD(S) AUC, percent, pooled over all `test_hard` frames; '
        "based on DT: the run's own step 1 of the same share (Uni6D: its own detections); based on GT: GT masks.",
        "",
        *(["## Status of the runs", "", "```", status, "```", ""] if status else []),
        "## Table 9 on the hard domain",
        "",
        "| hard frames | Uni6Dv2, DT | Uni6D, DT | Uni6Dv2, GT | Uni6D, GT | step 1 mask AP | first study (sensor), DT: Uni6Dv2; Uni6D | paper: Uni6Dv2; Uni6D |",
        "|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for share in SHARES:
        v2, u = _share_run("v2", share), _share_run("uni6d", share)
        seg = _seg(study, _share_run("seg_rgbd", share))
        first = f"{_pair(_load(sensor, v2, 'det'))}; {_pair(_load(sensor, u, 'det'))}" if sensor is not None else "-"
        paper = f"{_paper(PAPER['t9']['v2'][share])}; {_paper(PAPER['t9']['uni6d'][share])}"
        lines.append(
            f"| {share} % | {_pair(_load(study, v2, 'det'))} | {_pair(_load(study, u, 'det'))} | "
            f"{_pair(_load(study, v2, 'gt'))} | {_pair(_load(study, u, 'gt'))} | "
            f"{PENDING if seg is None else format(seg['mask_ap'], '.1f')} | {first} | {paper} |"
        )
    lines += [
        "",
        f"## The gap (seed sd {'-' if sd is None else f'{sd:.2f}'} ADD-S AUC, from {sd_note})",
        "",
        *hard_gap(study, sd),
        "",
        "## Median rotation error, duck / mug / bunny (degrees)",
        "",
        "Every compared run needs a learned rotation (the issue: at most 20 deg on these three) before a "
        "rotation-dependent claim gets a verdict.",
        "",
        "| run | based on DT | based on GT |",
        "|---|---:|---:|",
    ]
    for share in SHARES:
        for method in ("v2", "uni6d"):
            run = _share_run(method, share)
            lines.append(
                f"| {run} | {_rotation_cells(_load(study, run, 'det'))} | {_rotation_cells(_load(study, run, 'gt'))} |"
            )
    path = Path(path)
    write_text_atomic(path, "\n".join(lines) + "\n")
    return path
