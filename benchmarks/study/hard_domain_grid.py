"""The picture grid of the hard domain (docs/synthetic.md): one scene, each group of effects alone.

    python benchmarks/study/hard_domain_grid.py --out docs/images/hard_domain_grid.png

One ``test_hard`` scene of the ``lite_hard`` preset (same seed, scene id and camera, so the same
arrangement in every panel) is generated once per variant of :class:`HardDomainConfig`: every
effect off, then each group alone (colours, prints, gloss, cast shadows, light, depth model,
image model), then the whole domain. Each panel is the view's RGB over its depth (black: no
measurement). Two views of each variant are generated and the first is shown.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import tempfile
from pathlib import Path

import cv2
import numpy as np

from uni6d.synth.appearance import AppearanceConfig
from uni6d.synth.generate import HardDomainConfig, SynthConfig, generate_dataset, synth_preset
from uni6d.synth.noise import PhotometricNoiseConfig, SensorNoiseConfig
from uni6d.synth.scene import LightConfig

__all__ = ["LOOK_GROUPS", "variants", "variant_config", "main"]


# the groups of the hard domain's appearance, each drawn alone: its AppearanceConfig fields
LOOK_GROUPS = {
    "colours": ("hue_shift_deg", "saturation_scale", "value_scale"),
    "prints": ("texture_prob", "texture_contrast", "texture_period_m"),
    "gloss": ("gloss_prob", "gloss_strength", "gloss_shininess", "gloss_dropout_level", "gloss_dropout_prob"),
    "cast shadows": ("shadow_strength", "shadow_distance_m", "shadow_steps", "shadow_thickness_m"),
}


def variants(hard: HardDomainConfig | None = None) -> list[tuple[str, HardDomainConfig]]:
    """(label, config): every effect off, each group of ``hard`` alone, then ``hard`` whole."""
    hard = HardDomainConfig() if hard is None else hard
    off = dataclasses.replace(
        hard,
        light=LightConfig(),
        appearance=AppearanceConfig(),
        depth_noise=SensorNoiseConfig.off(quantisation="mm"),
        photometric_noise=PhotometricNoiseConfig.off(),
    )
    looks = [
        (label, dataclasses.replace(AppearanceConfig(), **{f: getattr(hard.appearance, f) for f in fields}))
        for label, fields in LOOK_GROUPS.items()
    ]
    return [
        ("all off", off),
        *((label, dataclasses.replace(off, appearance=alone)) for label, alone in looks),
        ("light", dataclasses.replace(off, light=hard.light)),
        ("depth model", dataclasses.replace(off, depth_noise=hard.depth_noise)),
        ("image model", dataclasses.replace(off, photometric_noise=hard.photometric_noise)),
        ("the hard domain", hard),
    ]


def variant_config(hard: HardDomainConfig, scenes: int, views: int, first_scene_id: int | None = None) -> SynthConfig:
    """``lite_hard`` with only its ``test_hard`` split, cut to ``scenes`` scenes of ``views``
    views from ``first_scene_id`` (default: the split's first), and ``hard`` as its domain."""
    lite = synth_preset("lite_hard")
    split = lite.split("test_hard")
    first = split.first_scene_id if first_scene_id is None else first_scene_id
    split = dataclasses.replace(split, n_scenes=scenes, views_per_scene=views, first_scene_id=first)
    return dataclasses.replace(lite, splits=(split,), hard=hard)


def _panel(scene_dir: Path, label: str) -> np.ndarray:
    rgb = cv2.imread(str(scene_dir / "rgb" / "000000.png"), cv2.IMREAD_COLOR)
    depth = cv2.imread(str(scene_dir / "depth" / "000000.png"), cv2.IMREAD_UNCHANGED).astype(np.float32) * 1e-4
    shown = np.where(depth > 0, np.clip((depth - 0.3) / 0.8, 0, 1) * 255, 0).astype(np.uint8)
    colour = cv2.applyColorMap(shown, cv2.COLORMAP_VIRIDIS)
    colour[depth == 0] = 0
    panel = np.concatenate([rgb, colour], axis=0)
    cv2.putText(panel, label, (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (0, 0, 0), 3, cv2.LINE_AA)
    cv2.putText(panel, label, (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (255, 255, 255), 1, cv2.LINE_AA)
    return panel


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", required=True, help="the picture (PNG)")
    parser.add_argument("--scene", type=int, default=5003, help="the test_hard scene id (default 5003)")
    parser.add_argument("--columns", type=int, default=3)
    args = parser.parse_args(argv)
    panels = []
    with tempfile.TemporaryDirectory(prefix="uni6d_hard_grid_") as tmp:
        for k, (label, hard) in enumerate(variants()):
            root = Path(tmp) / f"v{k}"
            generate_dataset(root, variant_config(hard, 1, 2, args.scene), workers=1, progress=False)
            panels.append(_panel(root / "test_hard" / f"{args.scene:06d}", label))
            print(f"{label}: done", file=sys.stderr)
    blank = np.zeros_like(panels[0])
    while len(panels) % args.columns:
        panels.append(blank)
    rows = [np.concatenate(panels[i : i + args.columns], axis=1) for i in range(0, len(panels), args.columns)]
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(out), np.concatenate(rows, axis=0))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
