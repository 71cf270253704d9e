"""A method's names and values are checked when it is made, not after a stage has trained."""

import pytest

from imanip.continual import PRESETS, Scenario, preset


def test_every_preset_is_valid():
    for name in PRESETS:
        assert preset(name).name == name


def test_heads_contrast_is_the_measured_composition_of_heads():
    # the continual benchmark's runs spelled it as heads plus two options
    spelled = preset("heads").configure(head_parts="encoder+language+decoder", contrast_weight=1)
    assert preset("heads_contrast").plugins == spelled.plugins
    assert preset("heads_contrast").option("contrast_samples") == 2


@pytest.mark.parametrize("change, message", [
    (dict(selector="herd"), "unknown selector 'herd'.*herding"),
    (dict(freeze="everything"), "unknown freezing policy"),
    (dict(freeze=("encoder", "head")), r"unknown parameter group\(s\) \['head'\].*decoder"),
    (dict(memory_fraction=1.5), "memory_fraction"),
    (dict(per_keyframe=0), "per_keyframe"),
    (dict(distill_weight=-1.0), "distill_weight"),
    (dict(prompt_length=-1), "prompt_length"),
])
def test_a_wrong_value_is_refused_at_once_with_the_allowed_ones(change, message):
    with pytest.raises(ValueError, match=message):
        preset("imanip").configure(**change)


def test_unknown_method_and_scenario_skill_are_named():
    with pytest.raises(ValueError, match="unknown method 'imanp'.*imanip"):
        preset("imanp")
    with pytest.raises(ValueError, match=r"unknown skill\(s\) \['open_drawr'\]"):
        Scenario.parse("B1-1N1", ["open_drawr", "turn_tap"], known=["open_drawer", "turn_tap"])
