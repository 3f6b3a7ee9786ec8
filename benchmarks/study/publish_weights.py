"""Publish the study's ``lite`` weights (``weights/study/*.pth``) as files that travel.

Rewrites ``weights/study/seg_lite.pth``, ``uni6dv2_lite.pth`` and ``uni6d_lite.pth`` (or those of ``--weights``) in
place with :func:`uni6d.engine.checkpoint.publish_weights`: no optimiser state, no machine path
(the step-2 files record ``seg_checkpoint: seg_lite.pth``, found beside them at load time; the
training data path is dropped), and the step-2 files carry a summary of the seven objects (name,
diameter, box, 300 surface points), so ``uni6d predict --checkpoint weights/uni6dv2_lite.pth``
draws complete overlays without ``--seg-checkpoint`` or ``--models``.

The objects are those of the data the weights were trained on: ``--data`` (a dataset folder),
else the default synthetic objects (:func:`uni6d.synth.objects.default_object_set`), which is what
the ``lite`` benchmark is made of. Running it again gives the same files' content.

    python benchmarks/study/publish_weights.py                 # weights/study/ of this checkout
    python benchmarks/study/publish_weights.py --data outputs/repro/data
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile
from pathlib import Path

from uni6d.engine.checkpoint import load_checkpoint, publish_weights

WEIGHTS = Path(__file__).resolve().parents[2] / "weights" / "study"
SEG = "seg_lite.pth"
POSE = ("uni6dv2_lite.pth", "uni6d_lite.pth")


def object_models(data: str | None) -> dict:
    """{obj_id: ObjectModel} named as the dataset names them (the training data's objects)."""
    if data:
        from uni6d.data.detect import open_dataset

        dataset = open_dataset(data)
        names = dict(dataset.info.obj_names)
        return {i: dataclasses.replace(m, name=names.get(i, m.name)) for i, m in dataset.models().items()}
    from uni6d.models3d import load_bop_models
    from uni6d.synth.objects import default_object_set, write_bop_models

    objects = default_object_set()
    with tempfile.TemporaryDirectory() as tmp:
        models = load_bop_models(write_bop_models(objects, Path(tmp) / "models"))
    names = {o.obj_id: o.name for o in objects}
    return {i: dataclasses.replace(m, name=names[i]) for i, m in models.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--weights", default=str(WEIGHTS), help="the folder of the published files (default weights/study/)"
    )
    parser.add_argument("--data", help="the dataset the weights were trained on (default: the default objects)")
    args = parser.parse_args()
    folder = Path(args.weights)
    models = object_models(args.data)
    seg = folder / SEG
    publish_weights(seg, seg)
    for name in POSE:
        classes = load_checkpoint(folder / name)["extra_state"]["class_ids"]
        missing = sorted(set(classes) - set(models))
        if missing:
            raise SystemExit(f"{folder / name}: the objects {missing} have no model in the given data")
        publish_weights(folder / name, folder / name, seg_checkpoint=seg, models={i: models[i] for i in classes})
    for name in (SEG, *POSE):
        path = folder / name
        print(f"{path}: {path.stat().st_size / 1e6:.1f} MB")


if __name__ == "__main__":
    main()
