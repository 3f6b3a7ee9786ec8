from dataclasses import dataclass, field
from typing import Literal

import pytest

from uni6d.config import ConfigError, SegConfig, apply_overrides, from_dict, load_config, save_config, to_dict


@dataclass(frozen=True)
class Inner:
    lr: float = 0.1
    steps: tuple[int, ...] = (1, 2)
    mode: Literal["a", "b"] = "a"


@dataclass(frozen=True)
class Outer:
    name: str = "x"
    inner: Inner = field(default_factory=Inner)
    path: str | None = None


def test_round_trip_and_types():
    cfg = from_dict(Outer, {"inner": {"lr": 1, "steps": [3, 4, 5]}})
    assert cfg.inner.lr == 1.0 and isinstance(cfg.inner.lr, float)
    assert cfg.inner.steps == (3, 4, 5)
    assert to_dict(cfg) == {"name": "x", "inner": {"lr": 1.0, "steps": [3, 4, 5], "mode": "a"}, "path": None}
    assert from_dict(Outer, to_dict(cfg)) == cfg


def test_unknown_key_suggests_the_nearest():
    with pytest.raises(ConfigError, match=r"unknown key 'inner\.lrr'; did you mean 'inner\.lr'\?"):
        from_dict(Outer, {"inner": {"lrr": 1}})
    with pytest.raises(ConfigError, match=r"unknown key 'inner\.stpes'; did you mean 'inner\.steps'\?"):
        apply_overrides(Outer, {}, ["inner.stpes=[1]"])


def test_wrong_types_and_literals():
    with pytest.raises(ConfigError, match="inner.lr must be a number"):
        from_dict(Outer, {"inner": {"lr": "fast"}})
    with pytest.raises(ConfigError, match=r"inner.mode must be one of \['a', 'b'\]"):
        from_dict(Outer, {"inner": {"mode": "c"}})
    with pytest.raises(ConfigError, match="must be a mapping"):
        from_dict(Outer, {"inner": 3})
    with pytest.raises(ConfigError, match="key.sub=value"):
        apply_overrides(Outer, {}, ["inner.lr"])
    with pytest.raises(ConfigError, match="is a value, not a section"):
        apply_overrides(Outer, {}, ["name.sub=1"])


def test_overrides_parse_yaml_values():
    cfg = apply_overrides(Outer, {"name": "base"}, ["inner.lr=0.5", "inner.steps=[7, 8]", "path=/tmp/x", "name="])
    assert cfg.inner.lr == 0.5 and cfg.inner.steps == (7, 8) and cfg.path == "/tmp/x" and cfg.name == ""
    # exponents without a dot are strings to YAML 1.1, numbers to a user: a float field takes them
    for text, value in (("1e-4", 1e-4), ("-2E3", -2000.0), ("+5e+0", 5.0)):
        assert apply_overrides(Outer, {}, [f"inner.lr={text}"]).inner.lr == value
    with pytest.raises(ConfigError, match="inner.lr must be a number, got '1e'"):
        apply_overrides(Outer, {}, ["inner.lr=1e"])
    assert apply_overrides(Outer, {}, ["name=1e-4"]).name == "1e-4"  # a string field keeps the text


def test_dataclass_validation_is_reported_with_the_section():
    with pytest.raises(ConfigError, match=r"^data.real_share must be a number in \[0, 1\], got 1.5$"):
        apply_overrides(SegConfig, {}, ["data.real_share=1.5"])
    with pytest.raises(ConfigError, match="optim: milestones must be increasing"):  # a rule across fields
        apply_overrides(SegConfig, {}, ["optim.milestones=[20, 10]"])


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("optim.max_iters=-5", r"optim.max_iters must be an integer >= 0 \(0 = count epochs\), got -5"),
        ("optim.lr=0", r"optim.lr must be a number > 0, got 0.0"),
        ("optim.lr=.nan", r"optim.lr must be a number > 0, got nan"),
        ("optim.lr=.inf", r"optim.lr must be a number > 0, got inf"),
        ("optim.batch_size=0", r"optim.batch_size must be an integer >= 1, got 0"),
        ("optim.epochs=0", r"optim.epochs must be an integer >= 1, got 0"),
        ("optim.momentum=1.5", r"optim.momentum must be a number in \[0, 1\), got 1.5"),
        ("optim.milestones=[10, -1]", r"optim.milestones\[1\] must be an integer >= 0, got -1"),
        ("train.checkpoint_every=-10", r"train.checkpoint_every must be an integer >= 0 \(0 = at every epoch end\)"),
        ("train.log_every=0", r"train.log_every must be an integer >= 1, got 0"),
        ("train.max_bad_steps=0", r"train.max_bad_steps must be an integer >= 1"),
        ("train.seed=-1", r"train.seed must be an integer in \[0, 2147483648\), got -1"),
        ("data.num_workers=-1", r"data.num_workers must be an integer >= 0"),
        ("model.trainable_layers=6", r"model.trainable_layers must be an integer in \[0, 5\] \(5 = all stages\)"),
        ("model.roi_size=1", r"model.roi_size must be an integer >= 2, got 1"),
        ("detector.box_score_thresh=2", r"detector.box_score_thresh must be a number in \[0, 1\], got 2.0"),
        ("instance.short_sides=[64, 0]", r"instance.short_sides\[1\] must be an integer >= 1, got 0"),
        ("aug.photometric_p=-0.1", r"aug.photometric_p must be a number in \[0, 1\]"),
        ("loss.n_points=2", r"loss.n_points must be an integer >= 3, got 2"),
        ("loss.lambda_abc=-1", r"loss.lambda_abc must be a number >= 0"),
    ],
)
def test_numeric_ranges_are_declared_once_and_name_the_full_key(override, message):
    from uni6d.config import PoseConfig

    with pytest.raises(ConfigError, match="^" + message) as info:
        load_config(PoseConfig, "pose", "tiny", [override])
    assert info.value.key == str(info.value).split(" must")[0]  # the dotted key, for the CLI's --set hint


def test_ranges_hold_for_python_built_configs_and_every_preset():
    from uni6d.config import OptimConfig, PoseConfig, TrainConfig, preset_names

    with pytest.raises(ConfigError, match=r"^max_iters must be an integer >= 0"):
        OptimConfig(max_iters=-5)
    with pytest.raises(ConfigError, match=r"^log_every must be an integer >= 1, got 0"):
        TrainConfig(log_every=0)
    with pytest.raises(ConfigError, match=r"^lr must be a number > 0, got 'fast'"):
        OptimConfig(lr="fast")
    for kind, cls in (("seg", SegConfig), ("pose", PoseConfig)):  # the defaults and presets lie in their ranges
        cls()
        for name in preset_names(kind):
            load_config(cls, kind, name)


def test_load_config_from_file_and_save(tmp_path):
    path = tmp_path / "seg.yaml"
    path.write_text("model:\n  backbone: resnet18\noptim:\n  lr: 0.02\n")
    cfg = load_config(SegConfig, "seg", str(path), ["optim.batch_size=2"])
    assert cfg.model.backbone == "resnet18" and cfg.optim.lr == 0.02 and cfg.optim.batch_size == 2
    saved = save_config(cfg, tmp_path / "resolved.yaml")
    assert load_config(SegConfig, "seg", str(saved)) == cfg
    with pytest.raises(ConfigError, match="unknown seg preset 'nope'"):
        load_config(SegConfig, "seg", "nope")
    with pytest.raises(ConfigError, match="not found"):
        load_config(SegConfig, "seg", str(tmp_path / "missing.yaml"))
    (tmp_path / "bad.yaml").write_text("model: [unclosed\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_config(SegConfig, "seg", str(tmp_path / "bad.yaml"))


@pytest.mark.parametrize("preset", ["tiny", "lite", "ycbv", "lm"])
def test_pose_presets_load_and_round_trip(preset):
    from uni6d.config import PoseConfig

    cfg = load_config(PoseConfig, "pose", preset)
    assert cfg.name == f"pose_{preset}" and cfg.method == "uni6dv2"
    assert cfg.input.spec().num_channels == 27  # all six groups (SPEC §2.1)
    assert from_dict(PoseConfig, to_dict(cfg)) == cfg
    if preset in ("ycbv", "lm"):  # the paper's settings
        assert cfg.model.backbone == "resnet50" and cfg.model.translation == "absolute"
        assert cfg.instance.short_sides == (180, 200, 224, 250, 270) and cfg.instance.test_short_side == 224
        assert cfg.loss.lambda0_milestones == (15, 25, 35) and cfg.loss.lambda0_values == (1.0, 5.0, 10.0, 20.0)
        assert cfg.optim.epochs == 40 and cfg.optim.milestones == (15, 25, 35) and cfg.optim.lr == 0.005


def test_pose_config_validation():
    from uni6d.config import PoseConfig

    with pytest.raises(ConfigError, match="denoising_level applies to uni6dv2 only"):
        load_config(PoseConfig, "pose", "tiny", ["method=uni6d", "model.denoising_level=feature"])
    with pytest.raises(ConfigError, match="lambda0_values must hold"):
        load_config(PoseConfig, "pose", "tiny", ["loss.lambda0_values=[1.0]"])
    with pytest.raises(ConfigError, match=r"model.aux_targets\[1\] must be one of"):
        load_config(PoseConfig, "pose", "tiny", ["model.aux_targets=[depth, uv]"])
    with pytest.raises(ConfigError, match="method must be one of"):
        load_config(PoseConfig, "pose", "tiny", ["method=uni6dv3"])


def test_field_choices_reads_a_literal_field_of_a_config_type():
    from uni6d.config import BACKBONES, PoseConfig
    from uni6d.config.core import field_choices
    from uni6d.config.pose import PoseModelConfig
    from uni6d.config.seg import SegModelConfig

    assert (
        field_choices(SegModelConfig, "backbone")
        == BACKBONES
        == ("resnet18", "resnet34", "resnet50", "mobilenet_v3_large")
    )
    assert field_choices(PoseConfig, "method") == ("uni6dv2", "uni6d")
    assert "xy" in field_choices(PoseModelConfig, "aux_targets")  # a tuple of literals: its items' values
    with pytest.raises(TypeError, match="is not a Literal field"):
        field_choices(PoseConfig, "seg_checkpoint")
