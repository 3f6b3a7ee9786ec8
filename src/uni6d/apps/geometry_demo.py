"""The ``uni6d demo`` job: the most end-to-end path that exists today, on an exact scene.

1. Ray-cast an exact RGB-D tabletop (two spheres and two cans on a plane, YCB-V-like camera).
2. Punch sensor-like holes into the depth (blobs, edge dropouts, speckle).
3. Run the full per-frame preprocessing of the pose network (YCB-V hole completion, normals,
   the RGB/D/UV/XY/NRM/PE input stack) and measure it against the exact depth and normals.
4. Score simulated pose estimates of the two cans (the ground truth plus rotation and
   translation noise, a free spin about the can's symmetry axis, and some missed detections)
   with ADD, ADD-S, ADD(S) and the YCB-V AUC, exactly as the evaluation protocol does.

There is no trained network yet (it lands with the step-1/step-2 issues); the estimates of step
4 are simulated and the output says so.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from uni6d.files import atomic_write, write_json_atomic, write_text_atomic
from uni6d.geometry import InputSpec, axis_angle_to_matrix, preprocess_frame, random_rotations
from uni6d.metrics import PoseEvaluator, accuracy_curve, add, auc
from uni6d.models3d import ObjectModel
from uni6d.synth.analytic import Cylinder, default_scene, punch_holes, render_scene

__all__ = ["DemoResult", "run_demo"]


@dataclass(frozen=True)
class DemoResult:
    """What the demo measured (all errors in metres / degrees, times in ms)."""

    summary: dict
    table_markdown: str
    out_dir: Path


def _can_model(obj_id: int, name: str, can: Cylinder) -> ObjectModel:
    import trimesh

    mesh = trimesh.creation.cylinder(radius=can.radius, height=can.height, sections=64)
    return ObjectModel.from_mesh(
        obj_id,
        name,
        np.asarray(mesh.vertices),
        np.asarray(mesh.faces),
        n_points=1000,
        symmetries_continuous=[{"axis": [0.0, 0.0, 1.0], "offset": [0.0, 0.0, 0.0]}],
    )


def _angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    cos = np.clip((a * b).sum(-1) / (np.linalg.norm(a, axis=-1) * np.linalg.norm(b, axis=-1)), -1, 1)
    return np.degrees(np.arccos(cos))


def _save_inputs_figure(path: Path, rgb, raw, filled, exact, normals, stack) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = [
        ("RGB", rgb, None),
        ("raw depth (m), holes = 0", raw, "viridis"),
        ("completed depth (m)", filled, "viridis"),
        ("|completed - exact| (mm)", np.abs(filled - exact) * 1e3 * (exact > 0), "magma"),
        ("normals (NRM group)", np.clip(-normals * 0.5 + 0.5, 0, 1), None),
        ("plain U (u / W)", stack.group("uv")[0], "coolwarm"),
        ("X (m)", stack.group("xy")[0], "coolwarm"),
        ("PE sin(8 pi v / H)", stack.data[stack.channels.index("pe_sin3_v")], "coolwarm"),
    ]
    fig, axes = plt.subplots(2, 4, figsize=(16, 6.4))
    for ax, (title, img, cmap) in zip(axes.ravel(), panels):
        im = ax.imshow(img, cmap=cmap)
        ax.set_title(title, fontsize=10)
        ax.axis("off")
        if cmap is not None:
            fig.colorbar(im, ax=ax, fraction=0.035)
    fig.tight_layout()
    with atomic_write(path, "wb") as f:
        fig.savefig(f, format="png", dpi=80)
    plt.close(fig)


def _save_curves_figure(path: Path, evaluator: PoseEvaluator, names: dict[int, str]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4.2))
    for oid, name in names.items():
        errs = evaluator.errors(oid)
        for key, style, label in (("add_s", "-", "ADD-S"), ("add", "--", "ADD")):
            thr, acc = accuracy_curve(errs[key], max_distance=0.1)
            ax.plot(thr * 100, acc * 100, style, label=f"{name} {label} (AUC {auc(errs[key]):.1f})")
    ax.set_xlabel("threshold (cm)")
    ax.set_ylabel("accuracy (%)")
    ax.set_xlim(0, 10)
    ax.set_ylim(0, 100)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="lower right")
    ax.set_title("accuracy-threshold curves (simulated estimates)")
    fig.tight_layout()
    with atomic_write(path, "wb") as f:
        fig.savefig(f, format="png", dpi=100)
    plt.close(fig)


def run_demo(
    out_dir: str | Path = "outputs/demo", height: int = 480, width: int = 640, seed: int = 0, n_estimates: int = 200
) -> DemoResult:
    """Run the demo job; writes inputs.png, accuracy.png, results.md and summary.json to ``out_dir``."""
    if height < 64 or width < 64:
        raise ValueError(f"the demo image must be at least 64x64 pixels, got {height}x{width}")
    if n_estimates < 1:
        raise ValueError(f"n_estimates must be >= 1, got {n_estimates}")
    out_dir = Path(out_dir)
    rng = np.random.default_rng(seed)

    scene = default_scene(height, width)
    exact = render_scene(scene)
    raw = punch_holes(exact.depth_m, exact.labels, seed=seed)

    t0 = time.perf_counter()
    filled, stack = preprocess_frame(exact.rgb, raw, exact.K, InputSpec(), fill="multiscale")
    preprocess_ms = (time.perf_counter() - t0) * 1e3

    holes = (raw == 0) & (exact.depth_m > 0)
    filled_holes = holes & (filled > 0)
    fill_err = np.abs(filled - exact.depth_m)[filled_holes]
    nrm = stack.group("nrm").transpose(1, 2, 0)
    valid_n = (np.linalg.norm(nrm, axis=-1) > 0.5) & (exact.depth_m > 0)
    normal_err = _angle_deg(nrm[valid_n], exact.normals[valid_n])

    # the two cans are objects 1 and 2 (scene objects 3 and 4)
    cans = [obj for obj in scene.objects if isinstance(obj, Cylinder)]
    names = {1: "can_blue", 2: "can_yellow"}
    models = {oid: _can_model(oid, names[oid], can) for oid, can in zip(names, cans)}
    evaluator = PoseEvaluator(
        {oid: m.points for oid, m in models.items()},
        {oid: m.diameter for oid, m in models.items()},
        symmetric_ids=[oid for oid, m in models.items() if m.is_symmetric],
        names=names,
        symmetries={oid: m.symmetry_transformations() for oid, m in models.items()},
    )
    spin_add = []
    for oid, can in zip(names, cans):
        R_gt, t_gt = can.pose()
        noise_deg = rng.uniform(0.0, 15.0, n_estimates)
        noise_t = rng.uniform(0.0, 0.03, n_estimates)
        axes = random_rotations(n_estimates, seed=int(rng.integers(1 << 31)))[:, :, 0]
        for i in range(n_estimates):
            if rng.random() < 0.05:
                evaluator.add_miss(oid)
                continue
            spin = axis_angle_to_matrix(np.array([0.0, 0.0, rng.uniform(-np.pi, np.pi)]))  # about the can's axis
            R_noise = axis_angle_to_matrix(axes[i] * np.radians(noise_deg[i]))
            R_est = R_noise @ R_gt @ spin
            direction = rng.normal(size=3)
            t_est = t_gt + noise_t[i] * direction / np.linalg.norm(direction)
            evaluator.add_estimate(oid, R_est, t_est, R_gt, t_gt)
            spin_add.append(add(models[oid].points, R_gt @ spin, t_gt, R_gt, t_gt))

    table = evaluator.to_markdown()
    summary = {
        "image": {"height": height, "width": width, "seed": seed},
        "preprocessing": {
            "total_ms": round(preprocess_ms, 2),
            "channels": list(stack.channels),
            "hole_pixels_on_surfaces": int(holes.sum()),
            "holes_filled_fraction": float(filled_holes.sum() / max(holes.sum(), 1)),
            "fill_error_mm_median": float(np.median(fill_err) * 1e3) if fill_err.size else None,
            "fill_error_mm_p90": float(np.percentile(fill_err, 90) * 1e3) if fill_err.size else None,
            "normal_error_deg_median": float(np.median(normal_err)),
            "normal_error_deg_p90": float(np.percentile(normal_err, 90)),
        },
        "evaluation": {
            "estimates": "simulated: ground truth + rotation noise U(0,15) deg, translation noise U(0,3) cm, "
            "a free spin about the symmetry axis, 5 % missed detections",
            "add_of_a_pure_spin_mm_median": float(np.median(spin_add) * 1e3),
            "rows": evaluator.to_rows(),
        },
    }

    _save_inputs_figure(out_dir / "inputs.png", exact.rgb, raw, filled, exact.depth_m, nrm, stack)
    _save_curves_figure(out_dir / "accuracy.png", evaluator, names)
    write_text_atomic(out_dir / "results.md", "# uni6d demo: simulated estimates of two cans\n\n" + table)
    write_json_atomic(out_dir / "summary.json", summary)
    return DemoResult(summary=summary, table_markdown=table, out_dir=out_dir)


def format_report(result: DemoResult) -> str:
    """The human-readable account of what the demo did."""
    p = result.summary["preprocessing"]
    e = result.summary["evaluation"]
    lines = [
        f"uni6d demo — exact ray-cast tabletop {result.summary['image']['width']}x{result.summary['image']['height']}, "
        "2 spheres + 2 cans, YCB-V-like camera",
        f"  preprocessing (hole completion + {len(p['channels'])}-channel input stack): {p['total_ms']:.1f} ms",
        f"  hole completion: {p['holes_filled_fraction'] * 100:.1f} % of {p['hole_pixels_on_surfaces']} hole pixels filled, "
        f"error vs exact depth median {p['fill_error_mm_median']:.2f} mm, p90 {p['fill_error_mm_p90']:.2f} mm",
        f"  normals: angle to the exact surface normal median {p['normal_error_deg_median']:.2f} deg, "
        f"p90 {p['normal_error_deg_p90']:.2f} deg",
        f"  evaluation of {e['estimates']}",
        f"  (a pure spin about a can's axis costs ADD {e['add_of_a_pure_spin_mm_median']:.1f} mm median, ADD-S ~0)",
        "",
        result.table_markdown.rstrip(),
        "",
        f"  wrote {result.out_dir}/inputs.png, accuracy.png, results.md, summary.json",
    ]
    return "\n".join(lines)
