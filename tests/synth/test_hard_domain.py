"""The hard "real" domain (issue 24): each appearance and depth effect alone on a frame whose
exact answer is known, each one off leaves the frame as rendered and draws nothing, and the
``hard`` splits of the generator are seeded and extend a dataset."""

from __future__ import annotations

import dataclasses
import json
import math

import cv2
import numpy as np
import pytest
from test_generate import (  # tests/synth/test_generate.py
    NEAR,
    SCENE,
    small_config,
    tree_differences,
)

from uni6d.render import Light
from uni6d.synth.appearance import AppearanceConfig, MeshLook, apply_looks, cast_shadows, draw_scene_looks
from uni6d.synth.generate import (
    CONFIG_FILE,
    SYNTH_PRESETS,
    HardDomainConfig,
    SplitConfig,
    generate_dataset,
    synth_preset,
)
from uni6d.synth.noise import PhotometricNoiseConfig, SensorNoiseConfig, apply_depth_noise, concavity
from uni6d.synth.objects import default_object_set
from uni6d.synth.scene import LightConfig, sample_light

F = 200.0
H, W = 120, 160


def _K(f: float = F) -> np.ndarray:
    return np.array([[f, 0.0, (W - 1) / 2], [0.0, f, (H - 1) / 2], [0.0, 0.0, 1.0]])


def _pixels():
    u, v = np.meshgrid(np.arange(W, dtype=float), np.arange(H, dtype=float))
    return (u - (W - 1) / 2) / F, (v - (H - 1) / 2) / F  # x / z and y / z of each ray


def _state(rng: np.random.Generator):
    return rng.bit_generator.state


# --------------------------------------------------------------------------------------
# multipath
# --------------------------------------------------------------------------------------
def test_concavity_is_zero_on_planes_and_ridges_and_positive_in_a_crease():
    x, y = _pixels()
    K = _K()
    tilted = (1.0 / (1.0 + 0.3 * y)).astype(np.float32)  # an exact tilted plane, z = 1 / (1 + 0.3 y/z)
    assert np.abs(concavity(tilted, K, 4)).max() < 1e-6
    ridge = (0.8 + 0.4 * np.abs(x)).astype(np.float32)  # the middle column nearest: convex
    assert concavity(ridge, K, 4).max() < 1e-6
    crease = (0.8 - 0.4 * np.abs(x)).astype(np.float32)  # the middle column farthest: an inner corner
    c = concavity(crease, K, 4)
    middle = c[:, W // 2 - 1 : W // 2 + 1]
    assert middle.min() > 1e-4 and c[:, :60].max() < 1e-6  # only near the fold
    # a box in front of a wall: an occluding edge is no crease
    box = np.full((H, W), 1.0, np.float32)
    box[40:80, 60:100] = 0.6
    assert concavity(box, K, 4).max() < 1e-6


def test_multipath_pushes_creases_back_by_gain_times_concavity_and_draws_nothing():
    x, _ = _pixels()
    K = _K()
    crease = (0.8 - 0.4 * np.abs(x)).astype(np.float32)
    off = SensorNoiseConfig.off()
    rng = np.random.default_rng(0)
    before = _state(rng)
    noisy = apply_depth_noise(crease, K, rng, SensorNoiseConfig.off(multipath_gain=5.0))
    assert _state(rng) == before
    np.testing.assert_allclose(noisy - crease, 5.0 * concavity(crease, K, 4), atol=1e-6)
    assert (noisy - crease).max() > 5e-4
    np.testing.assert_array_equal(apply_depth_noise(crease, K, rng, off), crease)
    with pytest.raises(ValueError, match="multipath_radius_px"):
        SensorNoiseConfig(multipath_radius_px=0)


# --------------------------------------------------------------------------------------
# looks
# --------------------------------------------------------------------------------------
def _facing_plane(z: float = 0.5):
    """A plane at depth z facing the camera, all one mesh (id 7) of one face whose normal is -z."""
    depth = np.full((H, W), z, np.float32)
    instance = np.zeros((H, W), np.int32)
    face = np.zeros((H, W), np.int32)
    posed = [(7, np.eye(3), np.array([0.0, 0.0, z]))]
    normals = {7: np.array([[0.0, 0.0, -1.0]])}
    return depth, instance, face, posed, normals


def _apply(rgb, look: MeshLook, config: AppearanceConfig, light: Light = Light(), rng=None, z: float = 0.5):
    depth, instance, face, posed, normals = _facing_plane(z)
    rng = np.random.default_rng(0) if rng is None else rng
    return apply_looks(rgb, depth, instance, face, posed, {7: look}, normals, _K(), light, rng, config)


def test_colour_change_turns_hue_and_scales_saturation_and_value():
    rgb = np.zeros((H, W, 3), np.uint8)
    rgb[...] = (200, 40, 40)  # red: hue 0, saturation 0.8, value 200
    out, dropout = _apply(rgb, MeshLook(hue_deg=120.0), AppearanceConfig(hue_shift_deg=120.0))
    assert tuple(out[0, 0]) == (40, 200, 40) and not dropout.any()  # red turned a third: green
    out, _ = _apply(rgb, MeshLook(saturation=0.5, value=0.5), AppearanceConfig(value_scale=(0.5, 0.5)))
    # value 100, saturation 0.4: min = 100 (1 - 0.4) = 60
    assert tuple(out[0, 0]) == (100, 60, 60)


def test_a_print_follows_the_surface_as_its_formula_says():
    rgb = np.full((H, W, 3), 100, np.uint8)
    waves = np.array([[1 / 0.02, 0.0, 0.0], [0.0, 1 / 0.03, 0.0], [0.0, 0.0, 1 / 0.05]])
    phases = np.array([0.1, 0.2, 0.3])
    weight = np.array([0.5, 0.25, 0.4])
    look = MeshLook(wave_vectors=waves, wave_phases=phases, texture_weight=weight)
    out, _ = _apply(rgb, look, AppearanceConfig(texture_prob=1.0))
    x, y = _pixels()
    model = np.stack([x * 0.5, y * 0.5, np.zeros_like(x)], -1)  # the plane's points in its frame (t = (0, 0, z))
    wave = np.sin(2 * math.pi * model @ waves.T + phases).mean(-1)
    expected = np.clip(np.rint(100 * (1 + wave[..., None] * weight)), 0, 255)
    np.testing.assert_allclose(out, expected, atol=1)
    # the same print on the plane moved 1 cm to the right: the pattern moves with it, 4 px at 0.5 m
    depth, instance, face, _, normals = _facing_plane()
    moved, _ = apply_looks(
        rgb,
        depth,
        instance,
        face,
        [(7, np.eye(3), np.array([0.01, 0.0, 0.5]))],
        {7: look},
        normals,
        _K(),
        Light(),
        np.random.default_rng(0),
        AppearanceConfig(texture_prob=1.0),
    )
    np.testing.assert_allclose(moved[:, 20:140].astype(int), out[:, 16:136].astype(int), atol=1)


def test_gloss_peaks_at_the_mirror_direction_and_loses_depth_there():
    rgb = np.full((H, W, 3), 50, np.uint8)
    config = AppearanceConfig(gloss_prob=1.0, gloss_dropout_level=0.5, gloss_dropout_prob=1.0)
    look = MeshLook(gloss_strength=0.6, gloss_shininess=200.0)
    out, dropout = _apply(rgb, look, config)  # headlight: the mirror direction is the optical axis
    # n . h is the cosine of half the angle between the view ray and the optical axis
    x, y = _pixels()
    cos_half = np.cos(np.arctan(np.hypot(x, y)) / 2)
    np.testing.assert_allclose(out[..., 0], np.rint(50 + 0.6 * 255 * cos_half**200), atol=1)
    assert out[H // 2, W // 2, 0] >= 50 + 0.6 * 255 - 1 and out[0, 0, 0] <= 51
    # depth lost exactly where the highlight passes 0.5, the middle of the plane
    np.testing.assert_array_equal(dropout, 0.6 * cos_half**200 > 0.5)
    assert 0 < dropout.sum() < 0.2 * H * W
    # a matte mesh (strength 0) of the same config: nothing added, nothing lost
    out, dropout = _apply(rgb, MeshLook(), config)
    assert (out == 50).all() and not dropout.any()


def test_cast_shadows_fall_where_the_ray_to_the_light_meets_the_occluder():
    # a square card 20 cm in front of a wall 1 m away, the light 40 deg to the right
    f = 100.0
    K = np.array([[f, 0.0, (W - 1) / 2], [0.0, f, (H - 1) / 2], [0.0, 0.0, 1.0]])
    x, y = np.meshgrid(np.arange(W, dtype=float), np.arange(H, dtype=float))
    x, y = (x - (W - 1) / 2) / f, (y - (H - 1) / 2) / f
    depth = np.ones((H, W), np.float32)
    card = (np.abs(x * 0.8) < 0.15) & (np.abs(y * 0.8) < 0.15)
    depth[card] = 0.8
    to_light = np.array([math.sin(math.radians(40)), 0.0, -math.cos(math.radians(40))])
    shadow = cast_shadows(depth, K, to_light, distance_m=0.4, steps=64)
    # exact: a wall point (x, y, 1) is in shadow when its ray to the light crosses z = 0.8 on the card
    s = 0.2 / math.cos(math.radians(40))
    hit_x, hit_y = x + s * to_light[0], y
    exact = ~card & (np.abs(hit_x) < 0.15) & (np.abs(hit_y) < 0.15)
    iou = (shadow & exact).sum() / (shadow | exact).sum()
    assert exact.sum() > 300 and iou > 0.8
    # within two pixels: the occluder's pixel footprint, seen from the farther march points
    grow = lambda m: cv2.dilate(m.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
    assert not (shadow & ~grow(exact)).any() and not (exact & ~grow(shadow)).any()
    assert not shadow[card].any()  # the card faces the light
    # darkening by the drawn strength, off leaves the image alone and draws nothing
    rgb = np.full((H, W, 3), 200, np.uint8)
    flat = np.zeros((H, W), np.int32)
    shade = lambda light, rng, config: apply_looks(  # noqa: E731  one mesh everywhere, no looks
        rgb, depth, flat, flat, [(7, np.eye(3), np.zeros(3))], {}, {}, K, light, rng, config
    )[0]
    out = shade(
        Light(direction=tuple(to_light)),
        np.random.default_rng(0),
        AppearanceConfig(shadow_strength=(0.5, 0.5), shadow_distance_m=0.4, shadow_steps=64),
    )
    assert abs(float(np.median(out[exact][:, 0])) - 100) <= 1 and (out[~shadow & ~card] == 200).mean() > 0.97
    rng = np.random.default_rng(0)
    before = _state(rng)
    same = shade(Light(), rng, AppearanceConfig())
    assert np.array_equal(same, rgb) and _state(rng) == before


def test_scene_looks_are_drawn_only_for_effects_that_are_on():
    rng = np.random.default_rng(3)
    before = _state(rng)
    looks = draw_scene_looks(rng, [1, 2, 2, -1000], AppearanceConfig())
    assert sorted(looks) == [-1000, 1, 2] and all(v == MeshLook() for v in looks.values())
    assert _state(rng) == before and not AppearanceConfig().active
    config = AppearanceConfig(hue_shift_deg=30.0, texture_prob=0.5, gloss_prob=0.5)
    many = draw_scene_looks(np.random.default_rng(0), list(range(400)), config)
    hues = np.array([v.hue_deg for v in many.values()])
    assert np.abs(hues).max() <= 30 and hues.std() > 15  # uniform in +-30: std 17.3
    printed = np.mean([v.wave_vectors is not None for v in many.values()])
    glossy = np.mean([v.gloss_strength > 0 for v in many.values()])
    assert 0.4 < printed < 0.6 and 0.4 < glossy < 0.6
    with pytest.raises(ValueError, match="texture_prob"):
        AppearanceConfig(texture_prob=1.5)


def test_light_temperature_tilts_red_against_blue_and_off_draws_nothing():
    config = LightConfig(tint=0.0, temperature_shift=0.3)
    colours = np.array([sample_light(np.random.default_rng(k), config).color for k in range(200)])
    ratio = colours[:, 0] / colours[:, 2]  # (1 + s) / (1 - s), s uniform in +-0.3
    assert np.all((ratio >= 0.7 / 1.3 - 1e-9) & (ratio <= 1.3 / 0.7 + 1e-9))
    assert ratio.min() < 0.65 and ratio.max() > 1.6 and np.allclose(colours.max(axis=1), 1.0)
    a = sample_light(np.random.default_rng(1), LightConfig())
    b = sample_light(np.random.default_rng(1), LightConfig(temperature_shift=0.0))
    assert a == b


# --------------------------------------------------------------------------------------
# the generator's hard splits
# --------------------------------------------------------------------------------------
ALL_OFF = HardDomainConfig(
    scene=SCENE,
    light=LightConfig(),
    appearance=AppearanceConfig(),
    depth_noise=SensorNoiseConfig.off(quantisation="mm"),
    photometric_noise=PhotometricNoiseConfig.off(),
)


def _hard_config(hard: HardDomainConfig = ALL_OFF):
    base = small_config()
    split = SplitConfig("test_hard", "hard", n_scenes=1, views_per_scene=2, first_scene_id=20, view=NEAR, targets=True)
    return dataclasses.replace(base, splits=(split,), hard=hard)


@pytest.fixture(scope="module")
def objects():
    return default_object_set()


def _read(root, kind, im=0):
    return cv2.imread(str(root / "test_hard" / "000020" / kind / f"{im:06d}.png"), cv2.IMREAD_UNCHANGED)


@pytest.fixture(scope="module")
def hard_off(tmp_path_factory, objects):
    root = tmp_path_factory.mktemp("hard") / "off"
    generate_dataset(root, _hard_config(), objects=objects, progress=False)
    return root


def test_each_hard_effect_changes_only_what_it_should(hard_off, objects, tmp_path):
    # all effects off: exact depth (every visible pixel measured), and the same scene whatever is switched on
    scene = hard_off / "test_hard" / "000020"
    for mask in (scene / "mask_visib").glob("000000_*.png"):
        assert (_read(hard_off, "depth")[cv2.imread(str(mask), cv2.IMREAD_UNCHANGED) > 0] > 0).all()
    looks = dataclasses.replace(ALL_OFF, appearance=dataclasses.replace(_hard_looks(), gloss_dropout_prob=0.0))
    noisy = dataclasses.replace(ALL_OFF, depth_noise=HardDomainConfig().depth_noise)
    image = dataclasses.replace(ALL_OFF, photometric_noise=HardDomainConfig().photometric_noise)
    light = dataclasses.replace(ALL_OFF, light=HardDomainConfig().light)
    for name, hard, changed in (
        ("looks", looks, {"rgb"}),
        ("depth", noisy, {"depth"}),
        ("image", image, {"rgb"}),
        ("light", light, {"rgb"}),
    ):
        root = tmp_path / name
        generate_dataset(root, _hard_config(hard), objects=objects, progress=False)
        for kind in ("rgb", "depth", "mask_visib"):
            differs = tree_differences(hard_off / "test_hard" / "000020" / kind, root / "test_hard" / "000020" / kind)
            assert bool(differs) == (kind in changed), (name, kind)
        assert (root / "test_hard" / "000020" / "scene_gt.json").read_text() == (
            hard_off / "test_hard" / "000020" / "scene_gt.json"
        ).read_text()
    # the depth model's bias and dropouts: farther on average, and pixels lost
    d_off = _read(hard_off, "depth").astype(float) * 1e-4
    d_noisy = _read(tmp_path / "depth", "depth").astype(float) * 1e-4
    both = (d_off > 0) & (d_noisy > 0)
    assert np.median(d_noisy[both] - d_off[both]) > 0.002 and ((d_off > 0) & (d_noisy == 0)).mean() > 0.01


def _hard_looks() -> AppearanceConfig:
    return HardDomainConfig().appearance


def test_hard_splits_are_seeded_and_extend_a_dataset(objects, tmp_path):
    base = small_config()
    root = tmp_path / "ds"
    generate_dataset(root, base, objects=objects, progress=False)
    record = (root / CONFIG_FILE).read_text()
    hard_split = SplitConfig("test_hard", "hard", n_scenes=1, views_per_scene=2, first_scene_id=20, view=NEAR)
    hard_cfg = dataclasses.replace(
        base, splits=base.splits + (hard_split,), hard=dataclasses.replace(HardDomainConfig(), scene=SCENE)
    )
    extended = generate_dataset(root, hard_cfg, objects=objects, progress=False)
    assert [s.frames_generated for s in extended.splits] == [0, 0, 2] and extended.complete
    assert (root / CONFIG_FILE).read_text() != record
    # the same hard split alone, in a new folder: the same files (seeded by split and scene)
    alone = tmp_path / "alone"
    generate_dataset(alone, dataclasses.replace(hard_cfg, splits=(hard_split,)), objects=objects, progress=False)
    assert tree_differences(root / "test_hard", alone / "test_hard") == []
    # a shorter config no longer matches, nor does one whose first splits differ
    with pytest.raises(ValueError, match="different config"):
        generate_dataset(root, base, objects=objects, progress=False)
    other = dataclasses.replace(
        hard_cfg, splits=(dataclasses.replace(base.splits[0], n_scenes=3),) + hard_cfg.splits[1:]
    )
    with pytest.raises(ValueError, match="different config"):
        generate_dataset(root, other, objects=objects, progress=False)


def test_the_lite_hard_preset_is_lite_and_two_hard_splits():
    assert SYNTH_PRESETS == ("tiny", "demo", "lite", "lite_hard")
    lite, hard = synth_preset("lite"), synth_preset("lite_hard")
    assert hard.splits[:4] == lite.splits and dataclasses.replace(hard, splits=lite.splits) == lite
    extra = {s.name: s for s in hard.splits[4:]}
    assert sorted(extra) == ["test_far_hard", "test_hard", "train_real_hard"]
    assert {s.domain for s in extra.values()} == {"hard"} and extra["test_hard"].targets
    assert (
        extra["test_hard"].view == lite.split("test").view
        and extra["test_far_hard"].view == lite.split("test_far").view
    )
    with pytest.raises(TypeError, match="HardDomainConfig.appearance"):
        HardDomainConfig(appearance=LightConfig())


def test_cli_synth_set_changes_the_recorded_config_and_names_a_bad_key(tmp_path, capsys):
    from uni6d.apps.cli import main

    out = tmp_path / "tiny"
    args = ["synth", "--preset", "tiny", "--out", str(out), "--set", "light.temperature_shift=0.2"]
    assert main([*args, "--set", "hard.appearance.hue_shift_deg=0"]) == 0
    config = json.loads((out / CONFIG_FILE).read_text())["config"]
    assert config["light"]["temperature_shift"] == 0.2 and config["hard"]["appearance"]["hue_shift_deg"] == 0
    assert config["hard"]["appearance"]["texture_prob"] == HardDomainConfig().appearance.texture_prob
    capsys.readouterr()
    for bad, words in (
        ("hard.appearance.hue=3", ["--set", "unknown key 'hard.appearance.hue'", "hue_shift_deg"]),
        ("depth_noise.speckle_prob=2", ["--set", "speckle_prob", "[0, 1]", "2.0"]),
    ):
        assert main(["synth", "--preset", "tiny", "--out", str(tmp_path / "bad"), "--set", bad]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and all(w in err for w in words), err
    assert not (tmp_path / "bad").exists()


def test_the_hard_scenes_have_their_own_pools_of_supports_and_distractors(objects):
    from uni6d.synth.scene import SceneAssets

    clean = SceneAssets(objects[:2], SCENE, seed=3)
    hard = SceneAssets(objects[:2], SCENE, seed=3, pool=1)
    again = SceneAssets(objects[:2], SCENE, seed=3, pool=1)
    ids = lambda a: [m.mesh_id for m in (*a.supports, *a.distractors)]  # noqa: E731
    assert not set(ids(clean)) & set(ids(hard)) and ids(hard) == ids(again)
    assert sorted(clean.objects) == sorted(hard.objects) == [1, 2]  # the same annotated objects
    # other colours and shapes, the same in every process
    assert not np.array_equal(clean.supports[0].colors, hard.supports[0].colors)
    assert not np.allclose(clean.distractors[0].vertices, hard.distractors[0].vertices)
    assert np.array_equal(hard.supports[0].colors, again.supports[0].colors)
    with pytest.raises(ValueError, match="pool"):
        SceneAssets(objects[:2], SCENE, seed=3, pool=-1)
