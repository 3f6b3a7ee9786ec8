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

__all__ = ["variants", "main"]


def variants(hard: HardDomainConfig | None = None) -> list[tuple[str, HardDomainConfig]]:
    """(label, config): every effect off, each group of ``hard`` alone, then ``hard`` whole."""
    hard = HardDomainConfig() if hard is None else hard
    looks = hard.appearance
    off = dataclasses.replace(
        hard,
        light=LightConfig(),
        appearance=AppearanceConfig(),
        depth_noise=SensorNoiseConfig.off(quantisation="mm"),
        photometric_noise=PhotometricNoiseConfig.off(),
    )
    alone = lambda **fields: dataclasses.replace(AppearanceConfig(), **fields)  # noqa: E731
    return [
        ("all off", off),
        (
            "colours",
            dataclasses.replace(
                off,
                appearance=alone(
                    hue_shift_deg=looks.hue_shift_deg,
                    saturation_scale=looks.saturation_scale,
                    value_scale=looks.value_scale,
                ),
            ),
        ),
        (
            "prints",
            dataclasses.replace(
                off,
                appearance=alone(
                    texture_prob=looks.texture_prob,
                    texture_contrast=looks.texture_contrast,
                    texture_period_m=looks.texture_period_m,
                ),
            ),
        ),
        (
            "gloss",
            dataclasses.replace(
                off,
                appearance=alone(
                    gloss_prob=looks.gloss_prob,
                    gloss_strength=looks.gloss_strength,
                    gloss_shininess=looks.gloss_shininess,
                    gloss_dropout_level=looks.gloss_dropout_level,
                    gloss_dropout_prob=looks.gloss_dropout_prob,
                ),
            ),
        ),
        (
            "cast shadows",
            dataclasses.replace(
                off,
                appearance=alone(
                    shadow_strength=looks.shadow_strength,
                    shadow_distance_m=looks.shadow_distance_m,
                    shadow_steps=looks.shadow_steps,
                    shadow_thickness_m=looks.shadow_thickness_m,
                ),
            ),
        ),
        ("light", dataclasses.replace(off, light=hard.light)),
        ("depth model", dataclasses.replace(off, depth_noise=hard.depth_noise)),
        ("image model", dataclasses.replace(off, photometric_noise=hard.photometric_noise)),
        ("the hard domain", hard),
    ]


def _scene_config(hard: HardDomainConfig, scene_id: int) -> SynthConfig:
    lite = synth_preset("lite_hard")
    split = dataclasses.replace(lite.split("test_hard"), n_scenes=1, views_per_scene=2, first_scene_id=scene_id)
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
            generate_dataset(root, _scene_config(hard, args.scene), workers=1, progress=False)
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
