"""benchmarks/study/hard_domain_effects.py: the variants' data and the record's table."""

import dataclasses

import pytest

from conftest import study_script  # tests/conftest.py


@pytest.fixture(scope="module")
def effects():
    with study_script("hard_domain_effects") as module:
        yield module


def _result(adds, add_s, acc, missed, n, res):
    return {
        "pooled": {"add_s_auc": adds, "add_or_add_s_auc": add_s, "n_missed": missed, "n_instances": n},
        "mean_of_objects": {"add_or_add_s_acc": acc},
        "per_object": [{"name": k, "median_re_or_re_sym_deg": v} for k, v in res.items()],
    }


def test_a_variant_is_the_first_test_hard_scenes_of_lite_hard(effects):
    from uni6d.synth.generate import HardDomainConfig, synth_preset

    hard = HardDomainConfig()
    config = effects.variant_config(hard, scenes=3, views=2)
    full = synth_preset("lite_hard").split("test_hard")
    (split,) = config.splits
    assert (split.name, split.n_scenes, split.views_per_scene) == ("test_hard", 3, 2)
    assert split.scene_ids[0] == full.scene_ids[0] and split.view == full.view and split.targets
    assert config.hard == hard and config.seed == synth_preset("lite_hard").seed


def test_the_table_lists_each_variant_per_network_and_input(effects):
    one = effects.summarise(_result(83.71, 63.94, 39.0, 10, 211, {"duck": 130.83, "mug": 97.4}))
    assert one == {
        "adds_auc": 83.71,
        "add_s_auc": 63.94,
        "add_s_01d": 39.0,
        "missed": 10,
        "instances": 211,
        "re_median": {"duck": 130.8, "mug": 97.4},
    }
    two = effects.summarise(_result(40.0, 30.0, 12.0, 98, 223, {}))
    record = {
        "variants": ["all off", "light"],
        "networks": {"v2": {"det": {"all off": one, "light": two}, "gt": {"all off": two, "light": one}}},
    }
    table = effects.format_table(record).splitlines()
    assert table[0] == "| variant | v2 det: ADD-S / ADD(S) AUC, missed | v2 gt: ADD-S / ADD(S) AUC, missed |"
    assert table[2] == "| all off | 83.7 / 63.9, 10/211 | 40.0 / 30.0, 98/223 |"
    assert table[3] == "| light | 40.0 / 30.0, 98/223 | 83.7 / 63.9, 10/211 |"


def test_a_sweep_sets_one_value_on_every_effect_off(effects):
    from hard_domain_grid import variants

    off = dict(variants())["all off"]
    swept = effects.sweep_variants("depth_noise.depth_scale_error=0,0.02")
    assert [label for label, _ in swept] == ["depth_noise.depth_scale_error=0", "depth_noise.depth_scale_error=0.02"]
    assert swept[0][1] == off and swept[1][1].depth_noise.depth_scale_error == 0.02
    assert dataclasses.replace(swept[1][1], depth_noise=off.depth_noise) == off
    with pytest.raises(SystemExit, match="KEY=V1,V2"):
        effects.sweep_variants("depth_noise.depth_scale_error")
