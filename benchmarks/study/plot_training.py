"""Plot the loss terms and learning rate of a training run's log.jsonl as a PNG.

python benchmarks/study/plot_training.py outputs/seg_lite --out docs/images/seg_lite_losses.png
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from uni6d.engine import read_log
from uni6d.files import atomic_write


def main(argv=None) -> Path:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("run", type=Path, help="a run folder holding log.jsonl")
    parser.add_argument("--out", type=Path, required=True, help="PNG to write")
    args = parser.parse_args(argv)
    try:
        records = read_log(args.run, "train")
    except FileNotFoundError as error:
        raise SystemExit(str(error)) from None
    if not records:
        raise SystemExit(f"{args.run / 'log.jsonl'} has no training records")
    its = [r["iteration"] for r in records]
    fig, (ax, ax_lr) = plt.subplots(1, 2, figsize=(11, 3.8), gridspec_kw={"width_ratios": [3, 1]})
    for key in records[-1]["losses"]:
        ax.plot(its, [r["losses"].get(key, float("nan")) for r in records], label=key, lw=1.2 if key == "loss" else 0.8)
    ax.set_yscale("log")
    ax.set_xlabel("iteration")
    ax.set_title(f"{args.run.name}: loss terms (window means)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    ax_lr.plot(its, [r["lr"] for r in records])
    ax_lr.set_xlabel("iteration")
    ax_lr.set_title("learning rate")
    ax_lr.grid(alpha=0.3)
    fig.tight_layout()
    with atomic_write(args.out, "wb") as f:
        fig.savefig(f, format="png", dpi=90)
    print(f"wrote {args.out}")
    return args.out


if __name__ == "__main__":
    main()
