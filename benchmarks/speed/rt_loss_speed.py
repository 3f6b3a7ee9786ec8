"""L_rt on one CPU thread: the symmetry search over each item's own set against the full padded set.

A batch that holds an object with many symmetries (the study's ring: 630 rotations) pads every
item's set to that size with the identity (:func:`uni6d.losses.pad_symmetries`). Searching the
padded rows costs as much as the ring's search for every item; the CPU search stops at each
item's own set instead (:func:`uni6d.losses.closest_symmetric_gt`, ``per_item_sets``). This measures both on
a batch of the study's seven objects (can 315, duck 1, mug 1, brick 4, bunny 1, ring 630,
wedge 2 symmetries), forward + backward, and checks that their losses are equal.

    python benchmarks/speed/rt_loss_speed.py [--items 20] [--points 500] [--repeats 10]
"""

from __future__ import annotations

import argparse
import time

import torch

from uni6d.apps.benchmark import cpu_name
from uni6d.geometry import random_rotations
from uni6d.losses import closest_symmetric_gt, pad_symmetries, rt_loss

STUDY_SYMMETRIES = (315, 1, 1, 4, 1, 630, 2)


def _time(args, inputs, per_item_sets: bool) -> tuple[float, float]:
    """ms per L_rt forward + backward, the symmetry search done one way or the other, and the loss."""
    pts, R_p, t_p, R_g, t_g, sym_R, sym_t = inputs
    start = time.perf_counter()
    for _ in range(args.repeats):
        R_ref, t_ref = closest_symmetric_gt(pts, R_p, t_p, R_g, t_g, sym_R, sym_t, per_item_sets=per_item_sets)
        loss = rt_loss(pts, R_p, t_p, R_ref, t_ref)
        loss.backward()
    return (time.perf_counter() - start) / args.repeats * 1000, float(loss.detach())


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--items", type=int, default=20, help="RoIs in the batch (20)")
    parser.add_argument("--points", type=int, default=500, help="model points per item (500, the lite preset)")
    parser.add_argument("--repeats", type=int, default=10)
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    f32 = torch.float32
    sizes = [STUDY_SYMMETRIES[i % len(STUDY_SYMMETRIES)] for i in range(args.items)]
    sets = [random_rotations(n, 10 + i, dtype=f32) if n > 1 else None for i, n in enumerate(sizes)]
    sym_R, sym_t = pad_symmetries(sets, None)
    gen = torch.Generator().manual_seed(0)
    points = torch.randn(args.items, args.points, 3, generator=gen) * 0.05
    R_pred = random_rotations(args.items, 1, dtype=f32).requires_grad_()
    t_pred = torch.randn(args.items, 3, requires_grad=True)
    R_gt, t_gt = random_rotations(args.items, 2, dtype=f32), torch.randn(args.items, 3, generator=gen)
    inputs = (points, R_pred, t_pred, R_gt, t_gt, sym_R, sym_t)
    per_set, loss_per_set = _time(args, inputs, per_item_sets=True)
    full, loss_full = _time(args, inputs, per_item_sets=False)
    if abs(loss_full - loss_per_set) > 1e-6 * max(1.0, abs(loss_full)):
        raise SystemExit(f"the two searches disagree: {loss_full} vs {loss_per_set}")
    print(
        f"{cpu_name()}, torch {torch.__version__}, one thread; {args.items} items of {args.points} points, "
        f"padded to {sym_R.shape[1]} symmetries: full padded search {full:.0f} ms, per item's set {per_set:.0f} ms "
        f"(forward + backward; loss {loss_full:.6f} both)"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
