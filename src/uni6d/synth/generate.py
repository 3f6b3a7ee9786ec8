"""The synthetic benchmark generator: presets, the BOP writer loop, workers, resume (SPEC §6).

``generate_dataset(out_dir, synth_preset("lite"))`` writes a BOP dataset::

    OUT/synth_config.json                the resolved config and the objects (to rerun / resume)
    OUT/camera.json                      fx, fy, cx, cy, width, height, depth_scale (0.1 mm)
    OUT/models/obj_XXXXXX.ply            mm, + models_info.json (symmetries)
    OUT/test_targets_bop19.json          BOP19 targets of the test split (visib_fract >= 0.1)
    OUT/SPLIT/SSSSSS/scene_camera.json   cam_K, depth_scale, cam_R_w2c, cam_t_w2c (mm)
    OUT/SPLIT/SSSSSS/scene_gt.json       cam_R_m2c, cam_t_m2c (mm), obj_id
    OUT/SPLIT/SSSSSS/scene_gt_info.json  bbox_obj, bbox_visib, px_count_all/valid/visib, visib_fract
    OUT/SPLIT/SSSSSS/rgb|depth/IIIIII.png, mask|mask_visib/IIIIII_GGGGGG.png

One scene is one settled arrangement (:mod:`uni6d.synth.scene`) seen by ``views_per_scene``
random cameras. Each split has a domain: ``clean`` writes the exact render; ``sensor`` passes
depth through :func:`uni6d.synth.noise.apply_depth_noise` and RGB through
:func:`~uni6d.synth.noise.apply_photometric_noise`, while masks, poses and visibility still
come from the clean render (``px_count_valid`` counts the depth actually written). ``hard``
[ours, issue 24] is a harsher "real" domain that the clean renders do not cover: its own
scenes (:class:`HardDomainConfig`: other supports, more distractors, other light), materials
and cast shadows (:mod:`uni6d.synth.appearance`), and its own, harsher noise models.

Seeds. Scene ``s`` of split ``name`` draws everything from
``SeedSequence(seed, spawn_key=(crc32(name), s))`` (view ``k`` from its ``k + 1``-th child), so
it is the same whatever the worker, the order or the number of workers, and whether it was
made in one run or after a resume.

Atomic scenes and resume. A scene is written into ``SPLIT/.tmp-SSSSSS`` and renamed to
``SPLIT/SSSSSS`` once complete, so a scene folder either is complete or does not exist. A run
into a folder that already holds the same config (``synth_config.json``) skips complete scenes
and removes stale temporary folders; a config that only appends splits to the recorded one
(``lite_hard`` into a ``lite`` folder) generates just those and records the longer config; any
other config is refused.
"""

from __future__ import annotations

import dataclasses
import json
import math
import multiprocessing
import os
import re
import shutil
import time
import zlib
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from uni6d.files import write_text_atomic
from uni6d.geometry.checks import check_choice, is_int
from uni6d.synth.appearance import AppearanceConfig, SceneLooks, draw_scene_looks
from uni6d.synth.noise import (
    PhotometricNoiseConfig,
    SensorNoiseConfig,
    apply_depth_noise,
    apply_photometric_noise,
)
from uni6d.synth.objects import SynthObject
from uni6d.synth.scene import CameraConfig, LightConfig, SceneConfig, ViewConfig

__all__ = [
    "DOMAINS",
    "SYNTH_PRESETS",
    "CONFIG_FILE",
    "HardDomainConfig",
    "SplitConfig",
    "SynthConfig",
    "SplitSummary",
    "SynthSummary",
    "synth_preset",
    "config_to_dict",
    "scene_seed_sequence",
    "generate_dataset",
]

DOMAINS = ("clean", "sensor", "hard")
SYNTH_PRESETS = ("tiny", "demo", "lite", "lite_hard")
CONFIG_FILE = "synth_config.json"
_CONFIG_FORMAT = "uni6d-synth/1"

_TMP_PREFIX = ".tmp-"
_SPLIT_NAME = re.compile(r"^[a-z][a-z0-9_]*$")
_MAX_SCENE_ID = 999_999  # six digits


# --------------------------------------------------------------------------------------
# config
# --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class SplitConfig:
    """One split of the generated dataset.

    Attributes:
        name: split folder name (``train_pbr``, ``train_real``, ``test``, ``test_far``).
        domain: ``"clean"`` (exact depth and colour), ``"sensor"`` (noise.py models) or
            ``"hard"`` (:class:`HardDomainConfig`).
        n_scenes: physics scenes.
        views_per_scene: camera views (images) per scene.
        first_scene_id: id of the first scene; the scenes are ``first_scene_id + 0 .. n - 1``.
            The id ranges of the splits of one config must not overlap.
        view: where the cameras look from (distance range etc.); a split beyond the training
            distances tests translation generalisation.
        targets: also write ``test_targets_bop19.json`` (split ``test``) or
            ``<name>_targets_bop19.json`` (other names).
    """

    name: str
    domain: str
    n_scenes: int
    views_per_scene: int
    first_scene_id: int = 0
    view: ViewConfig = field(default_factory=ViewConfig)
    targets: bool = False

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not _SPLIT_NAME.match(self.name):
            raise ValueError(
                f"SplitConfig.name must be a folder name like 'train_pbr' ([a-z][a-z0-9_]*), got {self.name!r}"
            )
        if self.domain not in DOMAINS:
            raise ValueError(f"SplitConfig.domain must be one of {DOMAINS}, got {self.domain!r}")
        for name, lo in (("n_scenes", 0), ("views_per_scene", 1), ("first_scene_id", 0)):
            value = getattr(self, name)
            if not (is_int(value) and lo <= value <= _MAX_SCENE_ID):
                raise ValueError(f"SplitConfig.{name} must be an int in [{lo}, {_MAX_SCENE_ID}], got {value!r}")
        if self.first_scene_id + self.n_scenes - 1 > _MAX_SCENE_ID:
            raise ValueError(f"SplitConfig {self.name!r}: scene ids must stay below {_MAX_SCENE_ID + 1} (six digits)")
        if not isinstance(self.view, ViewConfig):
            raise TypeError(f"SplitConfig.view must be a ViewConfig, got {type(self.view).__name__}")
        if not isinstance(self.targets, bool):
            raise TypeError(f"SplitConfig.targets must be a bool, got {self.targets!r}")

    @property
    def n_frames(self) -> int:
        """Images of the split: ``n_scenes * views_per_scene``."""
        return self.n_scenes * self.views_per_scene

    @property
    def scene_ids(self) -> range:
        """The split's scene ids."""
        return range(self.first_scene_id, self.first_scene_id + self.n_scenes)

    @property
    def targets_file(self) -> str:
        """The name of the split's targets file (in the dataset root)."""
        return "test_targets_bop19.json" if self.name == "test" else f"{self.name}_targets_bop19.json"


def _check_sections(config, sections: tuple[tuple[str, type], ...]) -> None:
    """Each ``(field, class)`` of ``sections`` holds an instance of that class (a
    ``SynthConfig(scene=LightConfig())`` is refused, naming the field)."""
    for name, cls in sections:
        value = getattr(config, name)
        if not isinstance(value, cls):
            raise TypeError(f"{type(config).__name__}.{name} must be a {cls.__name__}, got {type(value).__name__}")


def _harsh_depth() -> SensorNoiseConfig:
    return SensorNoiseConfig(
        edge_dropout_prob=0.6,
        hole_count=(1, 6),
        speckle_prob=0.005,
        quantisation="disparity",
        disparity_baseline_m=0.05,
        flying_pixel_prob=0.5,
        projector_offset_m=0.05,
        depth_bias_m=0.002,
        depth_scale_error=0.004,
        depth_bias_quadratic_per_m=0.003,
        dark_dropout_prob=0.8,
        dark_threshold_dn=50.0,
        multipath_gain=3.0,
    )


def _harsh_image() -> PhotometricNoiseConfig:
    return PhotometricNoiseConfig(
        read_noise_sigma=3.0,
        shot_noise_gain=0.08,
        channel_gain_sigma=0.05,
        defocus_sigma_px=0.7,
        motion_blur_px=3,
        jpeg_quality=75,
        exposure_ev=1.0,
        white_balance_shift=0.15,
        vignetting=0.3,
    )


def _harsh_light() -> LightConfig:
    return LightConfig(
        max_angle_rad=math.radians(80.0),
        ambient=(0.1, 0.9),
        diffuse=(0.2, 1.2),
        specular=(0.0, 0.5),
        tint=0.4,
        temperature_shift=0.3,
    )


def _harsh_scene() -> SceneConfig:
    return SceneConfig(n_distractors=(3, 8), support_cells=64, distractor_size_m=(0.02, 0.15))


def _harsh_looks() -> AppearanceConfig:
    return AppearanceConfig(
        hue_shift_deg=25.0,
        saturation_scale=(0.6, 1.3),
        value_scale=(0.6, 1.3),
        texture_prob=0.5,
        gloss_prob=0.5,
        gloss_dropout_prob=0.7,
        shadow_strength=(0.3, 0.7),
    )


@dataclass(frozen=True)
class HardDomainConfig:
    """What the ``hard`` domain's splits use instead of the clean and sensor settings [ours].

    The defaults are the harsh domain of issue 24; each effect is switched off by its own
    value (0, or ``(1, 1)`` for a scale, as its config class documents), and
    ``HardDomainConfig(depth_noise=SensorNoiseConfig(), ...)`` gives the sensor domain's
    models back one by one.

    Attributes:
        scene: its scenes' supports, distractors and physics (own pools of supports and
            distractors: :class:`uni6d.synth.scene.SceneAssets` ``pool=1``). Default: 3-8
            distractors of 2-15 cm, supports of 64 x 64 cells (finer prints).
        light: its light. Default: up to 80 deg off the camera axis (long shadows), ambient
            0.1-0.9, diffuse 0.2-1.2, specular up to 0.5, tint 0.4, colour temperature +-0.3.
        appearance: materials, prints, gloss and cast shadows
            (:class:`uni6d.synth.appearance.AppearanceConfig`). Default: hue +-25 deg,
            saturation and value x0.6-1.3, prints on half the meshes, gloss on half (its
            highlights lose depth with p 0.7), shadows darkened by 0.3-0.7.
        depth_noise: its depth model. Default: the sensor model with disparity quantisation
            (5 cm baseline, 1/8 px), flying pixels (0.5), a projector shadow (5 cm), a bias of
            2 mm + 0.4 % + 3 mm/m^2, dark dropouts (p 0.8 under 50 DN), multipath (gain 3),
            1-6 holes, speckle 0.005, edge dropouts 0.6.
        photometric_noise: its image model. Default: read noise 3 DN, shot gain 0.08, colour
            gains 0.05, defocus 0.7 px, motion blur 3 px, exposure +-1 stop, white balance
            +-0.15, vignetting 0.3, JPEG quality 75.
    """

    scene: SceneConfig = field(default_factory=_harsh_scene)
    light: LightConfig = field(default_factory=_harsh_light)
    appearance: AppearanceConfig = field(default_factory=_harsh_looks)
    depth_noise: SensorNoiseConfig = field(default_factory=_harsh_depth)
    photometric_noise: PhotometricNoiseConfig = field(default_factory=_harsh_image)

    def __post_init__(self) -> None:
        _check_sections(
            self,
            (
                ("scene", SceneConfig),
                ("light", LightConfig),
                ("appearance", AppearanceConfig),
                ("depth_noise", SensorNoiseConfig),
                ("photometric_noise", PhotometricNoiseConfig),
            ),
        )


@dataclass(frozen=True)
class SynthConfig:
    """Everything that fixes a generated dataset (saved as ``synth_config.json``).

    Attributes:
        seed: the dataset seed (pools of supports and distractors, every scene).
        camera: intrinsics and image size (one ``camera.json`` for all splits).
        scene: objects per scene, support, distractors, physics.
        light: the random light of each frame.
        splits: the splits, written in this order.
        depth_noise: the sensor domain's depth model.
        photometric_noise: the sensor domain's image model.
        hard: what the ``hard`` domain's splits use (:class:`HardDomainConfig`).
        depth_scale_mm: mm per depth-PNG unit (0.1 like ycbv: 0.1 mm steps, up to 6.5 m).
        targets_min_visib_fract: instances at least this visible count in the targets files
            (BOP19: 0.1).
    """

    seed: int = 0
    camera: CameraConfig = field(default_factory=CameraConfig)
    scene: SceneConfig = field(default_factory=SceneConfig)
    light: LightConfig = field(default_factory=LightConfig)
    splits: tuple[SplitConfig, ...] = ()
    depth_noise: SensorNoiseConfig = field(default_factory=SensorNoiseConfig)
    photometric_noise: PhotometricNoiseConfig = field(default_factory=PhotometricNoiseConfig)
    hard: HardDomainConfig = field(default_factory=HardDomainConfig)
    depth_scale_mm: float = 0.1
    targets_min_visib_fract: float = 0.1

    def __post_init__(self) -> None:
        if not (is_int(self.seed) and 0 <= self.seed < 2**63):
            raise ValueError(f"SynthConfig.seed must be an int in [0, 2^63), got {self.seed!r}")
        _check_sections(
            self,
            (
                ("camera", CameraConfig),
                ("scene", SceneConfig),
                ("light", LightConfig),
                ("depth_noise", SensorNoiseConfig),
                ("photometric_noise", PhotometricNoiseConfig),
                ("hard", HardDomainConfig),
            ),
        )
        splits = tuple(self.splits)
        for k, split in enumerate(splits):
            if not isinstance(split, SplitConfig):
                raise TypeError(f"SynthConfig.splits[{k}] must be a SplitConfig, got {type(split).__name__}")
        names = [s.name for s in splits]
        if len(set(names)) != len(names):
            raise ValueError(f"SynthConfig.splits must have distinct names, got {names}")
        ranges = sorted((s.first_scene_id, s.first_scene_id + s.n_scenes, s.name) for s in splits if s.n_scenes)
        for (_, end, a), (start, _, b) in zip(ranges, ranges[1:]):
            if start < end:
                raise ValueError(
                    f"SynthConfig.splits {a!r} and {b!r} overlap in scene ids; give each split its own first_scene_id range"
                )
        object.__setattr__(self, "splits", splits)
        if not (
            isinstance(self.depth_scale_mm, (int, float))
            and not isinstance(self.depth_scale_mm, bool)
            and math.isfinite(self.depth_scale_mm)
            and self.depth_scale_mm > 0
        ):
            raise ValueError(
                f"SynthConfig.depth_scale_mm must be a finite number > 0 (mm per unit), got {self.depth_scale_mm!r}"
            )
        if not (isinstance(self.targets_min_visib_fract, (int, float)) and 0 <= self.targets_min_visib_fract <= 1):
            raise ValueError(
                f"SynthConfig.targets_min_visib_fract must be in [0, 1], got {self.targets_min_visib_fract!r}"
            )

    def split(self, name: str) -> SplitConfig:
        """The split called ``name``."""
        for split in self.splits:
            if split.name == name:
                return split
        raise KeyError(f"no split {name!r}; splits: {[s.name for s in self.splits]}")


def synth_preset(name: str, seed: int | None = None) -> SynthConfig:
    """A preset config with a fixed seed (``seed`` overrides it).

    - ``tiny``: a few 320x240 frames in every split (under a minute on one core), for tests
      and the demo's quick mode.
    - ``lite``: the default benchmark, 320x240; ``train_pbr`` (clean), ``train_real`` and
      ``test`` (sensor) at camera distances 0.45-0.85 m, and ``test_far`` (sensor) at
      0.95-1.25 m, outside the training range (translation generalisation). Sized to generate
      in a few minutes on 2 cores (figures in ``docs/synthetic.md``).
    - ``demo``: the first scenes of ``lite`` (same seed, so the same frames): 400 ``train_pbr``,
      200 ``train_real`` and 100 ``test`` frames, no ``test_far``; the full ``uni6d demo``
      generates it in about a minute.
    - ``lite_hard``: ``lite`` (the same four splits and frames) followed by the ``hard``
      domain's ``train_real_hard`` (400 frames) and ``test_hard`` (200 frames, with targets)
      at ``lite``'s near distances, and ``test_far_hard`` (100 frames) at its far ones
      (:class:`HardDomainConfig`, issue 24). Generated into a ``lite`` folder it adds them.
    """
    check_choice(name, "preset", SYNTH_PRESETS)
    near = ViewConfig(distance_m=(0.45, 0.85))
    far = ViewConfig(distance_m=(0.95, 1.25))
    if name == "tiny":
        splits = (
            SplitConfig("train_pbr", "clean", n_scenes=2, views_per_scene=3, first_scene_id=0, view=near),
            SplitConfig("train_real", "sensor", n_scenes=1, views_per_scene=3, first_scene_id=100, view=near),
            SplitConfig("test", "sensor", n_scenes=1, views_per_scene=3, first_scene_id=200, view=near, targets=True),
            SplitConfig(
                "test_far", "sensor", n_scenes=1, views_per_scene=2, first_scene_id=300, view=far, targets=True
            ),
        )
        config = SynthConfig(seed=1, splits=splits)
    else:
        splits = (
            SplitConfig("train_pbr", "clean", n_scenes=150, views_per_scene=10, first_scene_id=0, view=near),
            SplitConfig("train_real", "sensor", n_scenes=40, views_per_scene=10, first_scene_id=1000, view=near),
            SplitConfig(
                "test", "sensor", n_scenes=20, views_per_scene=10, first_scene_id=2000, view=near, targets=True
            ),
            SplitConfig(
                "test_far", "sensor", n_scenes=10, views_per_scene=10, first_scene_id=3000, view=far, targets=True
            ),
        )
        if name == "demo":
            scenes = {"train_pbr": 40, "train_real": 20, "test": 10}
            splits = tuple(dataclasses.replace(s, n_scenes=scenes[s.name]) for s in splits if s.name in scenes)
        elif name == "lite_hard":
            splits += (
                SplitConfig("train_real_hard", "hard", n_scenes=40, views_per_scene=10, first_scene_id=4000, view=near),
                SplitConfig(
                    "test_hard", "hard", n_scenes=20, views_per_scene=10, first_scene_id=5000, view=near, targets=True
                ),
                SplitConfig(
                    "test_far_hard",
                    "hard",
                    n_scenes=10,
                    views_per_scene=10,
                    first_scene_id=6000,
                    view=far,
                    targets=True,
                ),
            )
        config = SynthConfig(seed=2, splits=splits)
    return config if seed is None else dataclasses.replace(config, seed=seed)


def config_to_dict(config: SynthConfig) -> dict[str, Any]:
    """The config as plain JSON data (tuples become lists, inf becomes None)."""
    if not isinstance(config, SynthConfig):
        raise TypeError(f"config must be a SynthConfig, got {type(config).__name__}")
    return _jsonable(dataclasses.asdict(config))


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    return obj


def scene_seed_sequence(seed: int, split_name: str, scene_id: int) -> np.random.SeedSequence:
    """The seed sequence of one scene: ``SeedSequence(seed, spawn_key=(crc32(split), scene_id))``."""
    return np.random.SeedSequence(int(seed), spawn_key=(zlib.crc32(split_name.encode("utf-8")), int(scene_id)))


# --------------------------------------------------------------------------------------
# summary
# --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class SplitSummary:
    """What one split holds after a run.

    Attributes:
        name, domain: the split.
        scenes, frames, instances: complete scenes in the folder and their images and
            annotated instances (also those of earlier runs).
        scenes_generated, frames_generated: made by this run.
        scenes_unsettled: scenes of this run whose physics hit the step budget.
        hidden_dropped: objects of this run's frames left out because fully hidden.
    """

    name: str
    domain: str
    scenes: int
    frames: int
    instances: int
    scenes_generated: int
    frames_generated: int
    scenes_unsettled: int
    hidden_dropped: int


@dataclass(frozen=True)
class SynthSummary:
    """The result of :func:`generate_dataset`.

    Attributes:
        root: the dataset folder. splits: one summary per split. seconds: wall time of the run.
        workers: worker processes used. complete: every scene of the config exists.
    """

    root: Path
    splits: tuple[SplitSummary, ...]
    seconds: float
    workers: int
    complete: bool

    @property
    def frames_generated(self) -> int:
        return sum(s.frames_generated for s in self.splits)

    @property
    def frames_per_s(self) -> float:
        """Frames generated by this run per second of wall time."""
        return self.frames_generated / self.seconds if self.seconds > 0 else 0.0

    def format(self) -> str:
        """A plain-text table of the run."""
        width = max([12, *(len(s.name) for s in self.splits)])
        lines = [
            f"synthetic dataset {self.root} ({'complete' if self.complete else 'INCOMPLETE'})",
            f"{'split':<{width}} domain  scenes  frames  instances  new frames",
        ]
        for s in self.splits:
            lines.append(
                f"{s.name:<{width}} {s.domain:<6} {s.scenes:>7} {s.frames:>7} {s.instances:>10} {s.frames_generated:>11}"
            )
        lines.append(
            f"{self.frames_generated} frames in {self.seconds:.1f} s = {self.frames_per_s:.2f} frames/s "
            f"({self.workers} worker{'s' if self.workers != 1 else ''})"
        )
        unsettled = sum(s.scenes_unsettled for s in self.splits)
        if unsettled:
            lines.append(f"{unsettled} scene(s) reached the physics step budget before settling")
        return "\n".join(lines)


# --------------------------------------------------------------------------------------
# one scene (runs in a worker)
# --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class _Task:
    split_index: int
    scene_id: int
    split_dir: str


@dataclass(frozen=True)
class _SceneResult:
    split_index: int
    scene_id: int
    frames: int
    instances: int
    settled: bool
    hidden: int


class _SceneWriter:
    """The per-process state: object/support/distractor meshes, one physics client, one renderer."""

    def __init__(self, config: SynthConfig, objects: Sequence[SynthObject]) -> None:
        from uni6d.render import PybulletRenderer
        from uni6d.synth.scene import SceneAssets, SceneSimulator, camera_matrix

        self.config = config
        self.K = camera_matrix(config.camera)
        self.assets = SceneAssets(objects, config.scene, config.seed)
        self.simulator = SceneSimulator(self.assets)
        self.renderer = PybulletRenderer()
        self.assets.register(self.renderer)
        self.hard_assets = self.hard_simulator = None
        if any(s.domain == "hard" for s in config.splits):  # its own supports and distractors
            self.hard_assets = SceneAssets(objects, config.hard.scene, config.seed, pool=1)
            self.hard_simulator = SceneSimulator(self.hard_assets)
            self.hard_assets.register(self.renderer)

    def close(self) -> None:
        self.simulator.close()
        if self.hard_simulator is not None:
            self.hard_simulator.close()
        self.renderer.close()

    def run(self, task: _Task) -> _SceneResult:
        from uni6d.data.bop import (
            bop_gt_info_entry,
            bop_image_path,
            bop_scene_camera_entry,
            bop_scene_gt_entry,
            write_scene_json,
        )
        from uni6d.data.image_io import write_depth_png, write_png
        from uni6d.synth.scene import render_view, sample_light, sample_view

        cfg = self.config
        split = cfg.splits[task.split_index]
        cam = cfg.camera
        metres_per_unit = cfg.depth_scale_mm * 1e-3
        seq = scene_seed_sequence(cfg.seed, split.name, task.scene_id)
        hard = split.domain == "hard"
        # a hard scene draws its materials from one more child, after its views' children
        children = seq.spawn(1 + split.views_per_scene + int(hard))
        simulator = self.hard_simulator if hard else self.simulator
        layout = simulator.simulate(np.random.default_rng(children[0]))
        looks = None
        if hard and cfg.hard.appearance.active:
            ids = [pm.mesh_id for pm in (*layout.objects, *layout.distractors, layout.support)]
            drawn = draw_scene_looks(np.random.default_rng(children[-1]), ids, cfg.hard.appearance)
            looks = SceneLooks(cfg.hard.appearance, drawn, self.hard_assets.face_normals())

        split_dir = Path(task.split_dir)
        final = split_dir / f"{task.scene_id:06d}"
        tmp = split_dir / f"{_TMP_PREFIX}{task.scene_id:06d}"
        if tmp.exists():
            shutil.rmtree(tmp)
        tmp.mkdir(parents=True)
        scene_camera, scene_gt, scene_gt_info = {}, {}, {}
        n_instances = hidden = 0
        for im_id, child in enumerate(children[1 : 1 + split.views_per_scene]):
            rng = np.random.default_rng(child)
            R_w2c, t_w2c = sample_view(rng, layout.centre_m, split.view)
            light = sample_light(rng, cfg.hard.light if hard else cfg.light)
            view = render_view(
                self.renderer, layout, self.K, cam.width, cam.height, R_w2c, t_w2c, light, rng, looks=looks
            )
            rgb, depth = view.rgb, view.depth_m
            if split.domain != "clean":
                depth_noise = cfg.hard.depth_noise if hard else cfg.depth_noise
                image_noise = cfg.hard.photometric_noise if hard else cfg.photometric_noise
                depth = apply_depth_noise(depth, self.K, rng, depth_noise, rgb=rgb)  # the noise-free image
                if view.depth_dropout is not None:
                    depth[view.depth_dropout] = 0.0  # specular highlights
                rgb = apply_photometric_noise(rgb, rng, image_noise)
            # what is written is what is read back: quantise once, count valid depth on it
            depth = (np.round(depth.astype(np.float64) / metres_per_unit) * metres_per_unit).astype(np.float32)
            write_png(bop_image_path(tmp, "rgb", im_id), rgb)
            write_depth_png(bop_image_path(tmp, "depth", im_id), depth, metres_per_unit)
            scene_camera[im_id] = bop_scene_camera_entry(self.K, cfg.depth_scale_mm, R_w2c, t_w2c)
            gts, infos = [], []
            for gt_id, inst in enumerate(view.instances):
                write_png(bop_image_path(tmp, "mask", im_id, gt_id), inst.mask_full)
                write_png(bop_image_path(tmp, "mask_visib", im_id, gt_id), inst.mask_visib)
                gts.append(bop_scene_gt_entry(inst.obj_id, inst.R_m2c, inst.t_m2c))
                infos.append(
                    bop_gt_info_entry(
                        inst.mask_visib, inst.mask_full, depth, px_count_all=inst.px_count_all, bbox_obj=inst.bbox_obj
                    )
                )
            scene_gt[im_id], scene_gt_info[im_id] = gts, infos
            n_instances += len(gts)
            hidden += view.n_hidden
        write_scene_json(tmp, scene_camera, scene_gt, scene_gt_info)
        os.rename(tmp, final)  # the scene appears complete or not at all
        return _SceneResult(task.split_index, task.scene_id, split.views_per_scene, n_instances, layout.settled, hidden)


_WORKER: _SceneWriter | None = None


def _init_worker(config: SynthConfig, objects: Sequence[SynthObject]) -> None:
    """Pool initializer: one writer (renderer + physics client) per process, one thread each."""
    global _WORKER
    import cv2
    import torch

    cv2.setNumThreads(1)
    torch.set_num_threads(1)
    _WORKER = _SceneWriter(config, objects)


def _run_task(task: _Task) -> _SceneResult:
    if _WORKER is None:  # pragma: no cover - the pool initializer always runs first
        raise RuntimeError("worker not initialised")
    return _WORKER.run(task)


# --------------------------------------------------------------------------------------
# the run
# --------------------------------------------------------------------------------------
def _objects_record(objects: Sequence[SynthObject]) -> list[dict[str, Any]]:
    return [
        {
            "obj_id": int(o.obj_id),
            "name": o.name,
            "source": o.source,
            "mass_kg": float(o.mass_kg),
            "n_vertices": int(len(o.model.vertices)),
            "diameter_m": float(o.model.diameter),
        }
        for o in objects
    ]


# fields added to the configs after datasets were written without them (2026-12-22, issue 24's
# effects, each off by default, and the hard domain): a synth_config.json that lacks one holds
# its default
_ADDED_FIELDS = {
    SensorNoiseConfig: (
        "flying_pixel_prob",
        "projector_offset_m",
        "depth_bias_m",
        "depth_scale_error",
        "depth_bias_quadratic_per_m",
        "dark_dropout_prob",
        "dark_threshold_dn",
        "multipath_gain",
        "multipath_radius_px",
    ),
    PhotometricNoiseConfig: ("exposure_ev", "white_balance_shift", "vignetting"),
    LightConfig: ("temperature_shift",),
    SynthConfig: ("hard",),
}
_ADDED_DEFAULTS = {
    name: _jsonable(dataclasses.asdict(value) if dataclasses.is_dataclass(value) else value)
    for cls, names in _ADDED_FIELDS.items()
    for name in names
    for value in (getattr(cls(), name),)
}


def _same_record(old: Any, new: Any) -> bool:
    """``old == new`` for JSON records, except that a key of ``_ADDED_DEFAULTS`` missing from
    ``old`` (written before the field existed) matches its default in ``new``."""
    if isinstance(old, dict) and isinstance(new, dict):
        for key, value in new.items():
            if key in old:
                if not _same_record(old[key], value):
                    return False
            elif not (key in _ADDED_DEFAULTS and _ADDED_DEFAULTS[key] == value):
                return False
        return all(key in new for key in old)
    if isinstance(old, list) and isinstance(new, list):
        return len(old) == len(new) and all(_same_record(a, b) for a, b in zip(old, new))
    return old == new


def _adds_splits(old: Any, new: Any) -> bool:
    """Whether config record ``new`` is ``old`` with more splits after ``old``'s own (and, when
    ``old`` has no ``hard`` split, any ``hard`` settings: none of its frames used them)."""
    if not (isinstance(old, dict) and isinstance(new, dict)):
        return False
    old_splits, new_splits = old.get("splits"), new.get("splits")
    if not (isinstance(old_splits, list) and isinstance(new_splits, list) and len(old_splits) < len(new_splits)):
        return False
    trimmed = dict(new, splits=new_splits[: len(old_splits)])
    if not any(isinstance(s, dict) and s.get("domain") == "hard" for s in old_splits):
        old = {k: v for k, v in old.items() if k != "hard"}
        trimmed.pop("hard", None)
    return _same_record(old, trimmed)


def _check_config_file(root: Path, record: dict[str, Any]) -> None:
    """Refuse a folder holding another dataset; an empty or new folder is fine. A config written
    before a noise field existed matches when the field keeps its default (``_ADDED_FIELDS``),
    and a config that appends splits to the recorded one extends it (``lite_hard`` into ``lite``)."""
    path = root / CONFIG_FILE
    if path.is_file():
        try:
            old = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError) as exc:
            raise ValueError(f"out_dir {root} holds an unreadable {CONFIG_FILE} ({exc}); use a new folder") from None
        for key in ("config", "objects"):
            if not _same_record(old.get(key), record[key]) and not (
                key == "config" and _adds_splits(old[key], record[key])
            ):
                raise ValueError(
                    f"out_dir {root} holds a dataset generated with a different {key} ({path}); "
                    f"rerun with the same preset, seed and objects to resume, or use a new folder"
                )
    elif root.is_dir() and any(root.iterdir()):
        raise ValueError(f"out_dir {root} is not empty and holds no {CONFIG_FILE}; use a new or empty folder")


def _read_scene_counts(scene_dir: Path) -> tuple[int, int]:
    gt = json.loads((scene_dir / "scene_gt.json").read_text(encoding="utf-8"))
    return len(gt), sum(len(v) for v in gt.values())


def _write_targets(root: Path, split: SplitConfig, min_visib: float) -> Path:
    from uni6d.data.bop import BopTarget, write_bop_targets

    targets = []
    split_dir = root / split.name
    for scene_id in split.scene_ids:
        scene_dir = split_dir / f"{scene_id:06d}"
        if not scene_dir.is_dir():
            continue
        gt = json.loads((scene_dir / "scene_gt.json").read_text(encoding="utf-8"))
        info = json.loads((scene_dir / "scene_gt_info.json").read_text(encoding="utf-8"))
        for im in sorted(gt, key=int):
            counts: dict[int, int] = {}
            for g, i in zip(gt[im], info[im]):
                if i["visib_fract"] >= min_visib:
                    counts[g["obj_id"]] = counts.get(g["obj_id"], 0) + 1
            targets += [BopTarget(scene_id, int(im), obj_id, n) for obj_id, n in sorted(counts.items())]
    return write_bop_targets(root / split.targets_file, targets)


def generate_dataset(
    out_dir: str | Path,
    config: SynthConfig,
    *,
    objects: Sequence[SynthObject] | None = None,
    workers: int = 1,
    progress: bool = True,
    max_new_scenes: int | None = None,
) -> SynthSummary:
    """Generate (or resume) a synthetic BOP dataset; see the module docstring for the layout.

    Args:
        out_dir: the dataset folder: new, empty, or holding an earlier (interrupted) run of the
            same config and objects.
        config: what to generate (:func:`synth_preset`).
        objects: the annotated objects (:class:`uni6d.synth.objects.SynthObject`, distinct
            ids); None: :func:`uni6d.synth.objects.default_object_set`.
        workers: processes (``spawn``; each has its own renderer and physics client); 1 runs
            in this process.
        progress: show a tqdm bar of the frames.
        max_new_scenes: stop after generating this many scenes (None: all); a later call
            resumes.

    Returns:
        A :class:`SynthSummary` (frames and instances per split, time, frames/s).

    Raises:
        ValueError: a bad argument, or ``out_dir`` holding something else.
    """
    from tqdm import tqdm

    from uni6d.data.bop import write_camera_json
    from uni6d.synth.objects import default_object_set, write_bop_models
    from uni6d.synth.scene import camera_matrix

    start = time.perf_counter()
    if not isinstance(config, SynthConfig):
        raise TypeError(f"config must be a SynthConfig (see synth_preset), got {type(config).__name__}")
    if not (is_int(workers) and workers >= 1):
        raise ValueError(f"workers must be an int >= 1, got {workers!r}")
    if max_new_scenes is not None and not (is_int(max_new_scenes) and max_new_scenes >= 0):
        raise ValueError(f"max_new_scenes must be None or an int >= 0, got {max_new_scenes!r}")
    objects = default_object_set() if objects is None else list(objects)
    for k, obj in enumerate(objects):
        if not isinstance(obj, SynthObject):
            raise TypeError(f"objects[{k}] must be a SynthObject, got {type(obj).__name__}")
    if not objects:
        raise ValueError("objects must hold at least one SynthObject")
    root = Path(out_dir)
    if root.exists() and not root.is_dir():
        raise ValueError(f"out_dir {root} exists and is not a folder")

    record = {"format": _CONFIG_FORMAT, "config": config_to_dict(config), "objects": _objects_record(objects)}
    record = json.loads(json.dumps(record))  # the form it takes on disk, for the comparison
    _check_config_file(root, record)
    root.mkdir(parents=True, exist_ok=True)
    write_text_atomic(root / CONFIG_FILE, json.dumps(record, indent=2) + "\n")
    write_bop_models(objects, root / "models")
    write_camera_json(
        root / "camera.json",
        camera_matrix(config.camera),
        config.camera.width,
        config.camera.height,
        config.depth_scale_mm,
    )

    # what is left to do; stale temporary scene folders go first
    tasks: list[_Task] = []
    for k, split in enumerate(config.splits):
        split_dir = root / split.name
        split_dir.mkdir(exist_ok=True)
        for stale in split_dir.glob(f"{_TMP_PREFIX}*"):
            shutil.rmtree(stale, ignore_errors=True)
        tasks += [_Task(k, s, str(split_dir)) for s in split.scene_ids if not (split_dir / f"{s:06d}").is_dir()]
    if max_new_scenes is not None:
        tasks = tasks[:max_new_scenes]

    results: list[_SceneResult] = []
    n_workers = min(workers, len(tasks)) if len(tasks) > 1 else 1
    bar = tqdm(
        total=sum(config.splits[t.split_index].views_per_scene for t in tasks),
        unit="frame",
        desc="synth",
        disable=not progress,
        dynamic_ncols=True,
    )
    try:
        if not tasks:
            pass
        elif n_workers == 1:
            writer = _SceneWriter(config, objects)
            try:
                for task in tasks:
                    results.append(writer.run(task))
                    bar.update(results[-1].frames)
            finally:
                writer.close()
        else:
            context = multiprocessing.get_context("spawn")
            with context.Pool(n_workers, initializer=_init_worker, initargs=(config, objects)) as pool:
                for result in pool.imap_unordered(_run_task, tasks, chunksize=1):
                    results.append(result)
                    bar.update(result.frames)
    finally:
        bar.close()

    for split in config.splits:
        if split.targets:
            _write_targets(root, split, config.targets_min_visib_fract)

    summaries = []
    complete = True
    for k, split in enumerate(config.splits):
        done = [r for r in results if r.split_index == k]
        frames = instances = scenes = 0
        for scene_id in split.scene_ids:
            scene_dir = root / split.name / f"{scene_id:06d}"
            if scene_dir.is_dir():
                f, i = _read_scene_counts(scene_dir)
                scenes, frames, instances = scenes + 1, frames + f, instances + i
        complete &= scenes == split.n_scenes
        summaries.append(
            SplitSummary(
                name=split.name,
                domain=split.domain,
                scenes=scenes,
                frames=frames,
                instances=instances,
                scenes_generated=len(done),
                frames_generated=sum(r.frames for r in done),
                scenes_unsettled=sum(not r.settled for r in done),
                hidden_dropped=sum(r.hidden for r in done),
            )
        )
    return SynthSummary(
        root=root, splits=tuple(summaries), seconds=time.perf_counter() - start, workers=n_workers, complete=complete
    )
