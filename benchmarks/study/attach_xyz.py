"""Graft a pre-trained XYZ rotation branch onto a trained Uni6Dv2 step-2 network, and publish it.

The step-2 network keeps everything (its RT head's translation included) and takes its rotation
from the branch (``model.rotation: xyz_branch``), with no further training:
:func:`uni6d.engine.xyz_task.attach_xyz_branch`, then
:func:`uni6d.engine.checkpoint.publish_weights` (no optimiser state, no machine path; the step-1
checkpoint recorded relative to ``--out``'s folder, where it must lie).

    python benchmarks/study/attach_xyz.py --pose weights/study/uni6dv2_lite.pth \\
        --xyz RUN/final.pth --seg weights/seg_lite.pth --out weights/uni6dv2_lite.pth

The fine-tuned alternative trains the whole network from the branch instead:
``uni6d train --step pose --config lite_xyz --set model.xyz_init=RUN/final.pth``.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

from uni6d.engine.checkpoint import publish_weights
from uni6d.engine.xyz_task import attach_xyz_branch


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--pose", required=True, help="a Uni6Dv2 step-2 checkpoint (training or published)")
    ap.add_argument("--xyz", required=True, help="the final.pth of uni6d train --step xyz")
    ap.add_argument("--seg", default=None, help="the step-1 checkpoint to record (beside or below --out)")
    ap.add_argument("--out", required=True, help="the published file")
    args = ap.parse_args(argv)
    out = Path(args.out)
    with tempfile.TemporaryDirectory(dir=out.parent if out.parent.exists() else None) as tmp:
        joined = attach_xyz_branch(args.pose, args.xyz, Path(tmp) / "joined.pth")
        publish_weights(joined, out, seg_checkpoint=args.seg)
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
