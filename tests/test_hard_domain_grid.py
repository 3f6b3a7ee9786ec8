"""benchmarks/study/hard_domain_grid.py: each panel switches on one group of the hard domain."""

import dataclasses

import pytest

from uni6d.synth.generate import HardDomainConfig

from conftest import study_script  # tests/conftest.py


@pytest.fixture(scope="module")
def grid():
    with study_script("hard_domain_grid") as module:
        yield module


def test_each_panel_is_all_off_but_one_group(grid):
    hard = HardDomainConfig()
    panels = dict(grid.variants(hard))
    off = panels.pop("all off")
    assert not off.appearance.active and off.scene == hard.scene  # the same scene in every panel
    assert panels.pop("the hard domain") == hard
    groups = {f.name: getattr(hard, f.name) for f in dataclasses.fields(hard)}
    looks = {f.name for f in dataclasses.fields(hard.appearance)}
    for label, config in panels.items():
        changed = {name for name in groups if getattr(config, name) != getattr(off, name)}
        assert len(changed) == 1, label
        (name,) = changed
        if name == "appearance":  # one kind of look: its fields are the hard domain's, the rest off
            on = {f for f in looks if getattr(config.appearance, f) != getattr(off.appearance, f)}
            assert on and all(getattr(config.appearance, f) == getattr(hard.appearance, f) for f in on), label
        else:
            assert getattr(config, name) == groups[name], label
    kinds = [label for label, c in grid.variants(hard) if c.appearance != hard.appearance and c.appearance.active]
    assert kinds == ["colours", "prints", "gloss", "cast shadows"]
