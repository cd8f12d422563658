"""intersection_gym.methods: the one list of decision-makers, and what reads it."""

from __future__ import annotations

import pytest

from intersection_gym import evaluation, methods
from intersection_gym.config import IntersectionConfig
from intersection_gym.reproduce import preset, report


def test_every_list_of_methods_is_the_registry():
    assert evaluation.METHODS == methods.NAMES == ("rbs", "fls", "dijkstra", "occlusion_aware", "expert")
    assert evaluation.DEFAULT_METHODS == methods.DEFAULT_NAMES == ("rbs", "fls", "dijkstra", "expert")
    assert preset.BASELINES == methods.NAMES and preset.EvaluateSection().baselines == methods.DEFAULT_NAMES
    assert preset.DEMONSTRATORS == ("expert", "rbs", "fls", "dijkstra", "occlusion_aware")
    assert methods.ACTING_NAMES == preset.DEMONSTRATORS[1:]
    assert all(report.label(name) == method.label for name, method in methods.REGISTRY.items())


@pytest.mark.parametrize("name", methods.NAMES)
def test_every_method_is_made_from_its_entry_point(name):
    config = evaluation.method_config(name, IntersectionConfig())
    decision_maker = evaluation.make_decision_maker(name, config)
    assert isinstance(decision_maker, methods.method(name).load())
    assert hasattr(decision_maker, "predict")
    assert (config.ego.control == "simulator") == (name == methods.EXPERT)  # the expert is SUMO's driver


def test_an_unknown_method_is_refused_naming_the_known_ones():
    with pytest.raises(ValueError, match=r"unknown method 'nope'; expected one of \['rbs', 'fls'"):
        evaluation.make_decision_maker("nope", IntersectionConfig())
