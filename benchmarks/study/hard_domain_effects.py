"""Which effect of the hard domain moves a trained pipeline most (issue 24, Deliver 2).

    python benchmarks/study/hard_domain_effects.py --out /tmp/hard_effects \\
        --checkpoint weights/study/uni6dv2_lite.pth --seg-checkpoint weights/study/seg_lite.pth \\
        --name uni6dv2 --checkpoint-b weights/study/uni6d_lite.pth --name-b uni6d \\
        --results benchmarks/study/hard_domain_results/lite_2026-12-22.json \\
        --picture docs/images/hard_domain_effects.png

    # a curve: one value of the hard domain swept from "every effect off", GT masks only
    python benchmarks/study/hard_domain_effects.py --out /tmp/hard_bias --checkpoint ... \
        --sweep depth_noise.depth_scale_error=0,0.01,0.02,0.04 --inputs gt

For each panel of ``hard_domain_grid.variants`` (every effect off, each group alone, the whole
domain), or each value of ``--sweep`` (a ``HardDomainConfig`` key set on "every effect off"), it
generates the first ``--scenes`` scenes of ``lite_hard``'s ``test_hard`` split (the
same arrangements and cameras in every variant: the seed depends on the split and scene only)
and evaluates the networks on them, with their detections and with GT masks. The table and
the picture give ADD-S AUC, ADD(S) AUC and step 1's misses per variant: the drop from "all off"
is each group's own effect, and the drop with GT masks is step 2's share of it.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import sys
from pathlib import Path

from hard_domain_grid import variant_config, variants

from uni6d.synth.generate import generate_dataset

__all__ = ["sweep_variants", "summarise", "format_table", "main"]


def sweep_variants(sweep: str) -> list[tuple[str, object]]:
    """``KEY=V1,V2,...`` -> (label, config): "every effect off" with ``KEY`` (a
    ``HardDomainConfig`` key, e.g. ``depth_noise.depth_bias_m``) set to each value."""
    from uni6d.config.core import apply_overrides
    from uni6d.synth.generate import HardDomainConfig

    key, _, values = sweep.partition("=")
    if not key or not values:
        raise SystemExit(f"--sweep {sweep!r}: expected KEY=V1,V2,... (e.g. depth_noise.depth_bias_m=0,0.01)")
    off = dict(variants())["all off"]
    return [
        (f"{key}={v}", apply_overrides(HardDomainConfig, dataclasses.asdict(off), [f"{key}={v}"]))
        for v in values.split(",")
    ]


def summarise(results: dict) -> dict:
    """The numbers of one ``evaluate_checkpoint`` record that the table shows."""
    pooled, mean = results["pooled"], results["mean_of_objects"]
    return {
        "adds_auc": round(pooled["add_s_auc"], 2),
        "add_s_auc": round(pooled["add_or_add_s_auc"], 2),
        "add_s_01d": round(mean["add_or_add_s_acc"], 2),
        "missed": int(pooled["n_missed"]),
        "instances": int(pooled["n_instances"]),
        "re_median": {
            o["name"]: round(o["median_re_or_re_sym_deg"], 1)
            for o in results["per_object"]
            if o.get("median_re_or_re_sym_deg") is not None
        },
    }


def format_table(record: dict) -> str:
    """A markdown table: one row per variant, one column group per network and input."""
    columns = [
        (net, masks) for net in record["networks"] for masks in ("det", "gt") if masks in record["networks"][net]
    ]
    head = "| variant | " + " | ".join(f"{net} {masks}: ADD-S / ADD(S) AUC, missed" for net, masks in columns) + " |"
    lines = [head, "|---|" + "---:|" * len(columns)]
    for label in record["variants"]:
        cells = []
        for net, masks in columns:
            r = record["networks"][net][masks][label]
            cells.append(f"{r['adds_auc']:.1f} / {r['add_s_auc']:.1f}, {r['missed']}/{r['instances']}")
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _picture(record: dict, path: Path) -> None:
    """Bars per group of effects; for a sweep (labels ``KEY=VALUE``), ADD-S and ADD(S) AUC
    against the value."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    labels = record["variants"]
    series = [(net, masks) for net in record["networks"] for masks in ("det", "gt") if masks in record["networks"][net]]
    name = lambda net, masks: f"{net}, {'GT masks' if masks == 'gt' else 'step-1 detections'}"  # noqa: E731
    fig, ax = plt.subplots(figsize=(10, 4.2))
    if labels[0] == "all off":
        width = 0.8 / len(series)
        for k, (net, masks) in enumerate(series):
            values = [record["networks"][net][masks][label]["adds_auc"] for label in labels]
            offsets = [i + (k - (len(series) - 1) / 2) * width for i in range(len(labels))]
            ax.bar(offsets, values, width, label=name(net, masks))
        ax.set_xticks(range(len(labels)), labels, rotation=20, ha="right")
        ax.set_ylim(0, 100)
        ax.set_ylabel("ADD-S AUC (%)")
        ax.set_title(f"The hard domain one group at a time ({record['frames']} test_hard frames each)")
    else:
        key = labels[0].split("=", 1)[0]
        x = [float(label.split("=", 1)[1]) for label in labels]
        for net, masks in series:
            rows = [record["networks"][net][masks][label] for label in labels]
            line = ax.plot(x, [r["adds_auc"] for r in rows], "o-", label=f"{name(net, masks)}: ADD-S")[0]
            ax.plot(
                x, [r["add_s_auc"] for r in rows], "s--", color=line.get_color(), label=f"{name(net, masks)}: ADD(S)"
            )
        ax.set_xlabel(key)
        ax.set_ylabel("AUC (%)")
        ax.set_title(f"The hard domain: {key} on every effect off ({record['frames']} test_hard frames each)")
    ax.legend(fontsize=8, loc="lower left")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", required=True, help="working folder (one dataset and evaluation per variant)")
    parser.add_argument("--checkpoint", required=True, help="a step-2 checkpoint")
    parser.add_argument("--seg-checkpoint", help="its step-1 checkpoint (Uni6Dv2)")
    parser.add_argument("--name", default="a", help="its name in the table")
    parser.add_argument("--checkpoint-b", help="a second step-2 checkpoint (e.g. Uni6D)")
    parser.add_argument("--seg-checkpoint-b", help="its step-1 checkpoint")
    parser.add_argument("--name-b", default="b")
    parser.add_argument("--scenes", type=int, default=8, help="test_hard scenes per variant (default 8)")
    parser.add_argument("--views", type=int, default=5, help="views per scene (default 5)")
    parser.add_argument(
        "--sweep", metavar="KEY=V1,V2,...", help="a curve of one HardDomainConfig value instead of the groups"
    )
    parser.add_argument(
        "--inputs",
        nargs="+",
        choices=("det", "gt"),
        default=["det", "gt"],
        help="step-1 detections, GT masks (default both)",
    )
    parser.add_argument("--results", help="write the record here (JSON)")
    parser.add_argument("--picture", help="write the bar chart here (PNG)")
    args = parser.parse_args(argv)
    from uni6d.evaluation.pose import evaluate_checkpoint

    out = Path(args.out)
    nets = [(args.name, args.checkpoint, args.seg_checkpoint)]
    if args.checkpoint_b:
        nets.append((args.name_b, args.checkpoint_b, args.seg_checkpoint_b))
    record = {
        "date": datetime.date.today().isoformat(),
        "command": "python benchmarks/study/hard_domain_effects.py " + " ".join(sys.argv[1:] if argv is None else argv),
        "frames": args.scenes * args.views,
        "variants": [],
        "networks": {name: {masks: {} for masks in args.inputs} for name, _, _ in nets},
    }
    for k, (label, hard) in enumerate(sweep_variants(args.sweep) if args.sweep else variants()):
        root = out / f"data_{k}"
        generate_dataset(root, variant_config(hard, args.scenes, args.views), workers=1, progress=False)
        record["variants"].append(label)
        for name, checkpoint, seg in nets:
            for masks, oracle in (("det", "none"), ("gt", "masks")):
                if masks not in args.inputs:
                    continue
                results = evaluate_checkpoint(
                    checkpoint,
                    out / f"eval_{k}_{name}_{masks}",
                    data_path=str(root),
                    split="test_hard",
                    seg_checkpoint=seg,
                    oracle=oracle,
                    progress=False,
                )
                record["networks"][name][masks][label] = summarise(results)
        print(
            f"{label}: "
            + ", ".join(
                f"{n} {m} {record['networks'][n][m][label]['adds_auc']:.1f}" for n, _, _ in nets for m in args.inputs
            ),
            flush=True,
        )
    print(format_table(record))
    if args.results:
        from uni6d.files import write_json_atomic

        write_json_atomic(Path(args.results), record)
    if args.picture:
        _picture(record, Path(args.picture))
    return 0


if __name__ == "__main__":
    sys.exit(main())
