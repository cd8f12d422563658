import re
import warnings

import numpy as np
import pytest

from intersection_gym.config import ConfigError, IntersectionConfig, reference_table


def test_defaults_validate_and_round_trip():
    config = IntersectionConfig()
    assert config.traffic.vehicles_per_hour == {"north": 200.0, "east": 200.0, "south": 200.0, "west": 200.0}
    assert IntersectionConfig.from_dict(config.to_dict()) == config
    assert config.substeps == 5


def test_section_overrides_merge_field_by_field():
    config = IntersectionConfig.from_dict({"traffic": {"sigma": 0.2}})
    assert config.traffic.sigma == 0.2
    assert config.traffic.tau == 1.0  # the rest of the section survives (deep merge)
    again = config.updated({"traffic": {"tau": 1.5}})
    assert (again.traffic.sigma, again.traffic.tau) == (0.2, 1.5)
    assert config.traffic.tau == 1.0  # updated() does not mutate


def test_coerce_takes_what_every_config_argument_takes(tmp_path):
    config = IntersectionConfig.from_dict({"ego_route": "left"})
    assert IntersectionConfig.coerce(config) is config  # a config as it is, not validated again
    assert IntersectionConfig.coerce({"ego_route": "left"}) == config
    assert IntersectionConfig.coerce(None) == IntersectionConfig()
    assert IntersectionConfig.coerce({"config": "occluded"}) == IntersectionConfig.from_scenario("occluded")
    assert IntersectionConfig.coerce("occluded") == IntersectionConfig.from_scenario("occluded")
    mine = tmp_path / "mine.toml"
    mine.write_text('base = "default"\n[scenario]\nego_route = "right"\n')
    assert IntersectionConfig.coerce(mine).scenario.ego_route == "right"
    with pytest.raises(ConfigError, match="expected a mapping"):
        IntersectionConfig.coerce(3)


def test_unique_field_names_work_without_section():
    config = IntersectionConfig.from_dict({"ego_route": "left", "history_length": 3})
    assert config.scenario.ego_route == "left"
    assert config.observation.history_length == 3


def test_per_arm_demand_mapping_fills_missing_arms_with_zero():
    config = IntersectionConfig.from_dict({"vehicles_per_hour": {"east": 300, "west": 300}})
    assert config.traffic.vehicles_per_hour == {"north": 0.0, "east": 300.0, "south": 0.0, "west": 300.0}


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        ({"trafic": {}}, "unknown config key 'trafic'; did you mean 'traffic'"),
        ({"traffic": {"vph": 3}}, "unknown config key in section 'traffic': 'vph'"),
        ({"ego_route": "u-turn"}, "scenario.ego_route = 'u-turn' is not allowed; expected one of"),
        ({"junction_type": "unregulated"}, "scenario.junction_type = 'unregulated' is not allowed"),
        ({"vehicles_per_hour": -5}, "traffic.vehicles_per_hour = -5 is out of range; expected a number >= 0.0"),
        ({"vehicles_per_hour": "many"}, "traffic.vehicles_per_hour = 'many' has type str; expected a number"),
        ({"vehicles_per_hour": {"northeast": 3}}, "unknown config key in traffic.vehicles_per_hour: 'northeast'"),
        ({"turning": {"left": 0, "straight": 0, "right": 0}}, "expected at least one positive share"),
        ({"vehicles": 2.5}, "observation.vehicles = 2.5 has type float; expected an integer"),
        ({"vehicles": True}, "observation.vehicles = True has type bool; expected an integer"),
        ({"time_limit": 0}, "scenario.time_limit = 0 is out of range; expected a number > 0.0"),
        ({"time_limit": float("nan")}, "scenario.time_limit = nan is not finite"),
        ({"ssm": "yes"}, "simulation.ssm = 'yes' has type str; expected true or false"),
        ({"decision_period": 0.25}, "simulation.decision_period = 0.25 is not a multiple of"),
        ({"ego": {"initial_speed": 20.0}}, "ego.initial_speed = 20.0 exceeds ego.max_speed"),
        ({"traffic": 3}, "config section 'traffic' = 3; expected a mapping"),
        ({"max_speed": 10}, "config key 'max_speed' is a field of sections ['traffic', 'ego']: give it with"),
        ({"ego_route": np.array(["left"])}, "scenario.ego_route = array(['left'], dtype='<U4') is not allowed"),
        ({"warmup": 1e12}, "traffic.warmup = 1000000000000.0 is out of range; expected a number >= 0.0 and <= 3600.0"),
        ({"vehicles": np.bool_(True)}, "observation.vehicles = np.True_ has type bool; expected an integer"),
        ({"ssm": 1}, "simulation.ssm = 1 has type int; expected true or false"),
        ({"backend": "highway", "ego": {"emergency_decel": 6.0}},
         "ego.emergency_decel = 6.0 is not supported by simulation.backend = 'highway'"),
    ],
)
def test_invalid_values_name_key_value_and_allowed(overrides, message):
    with pytest.raises(ConfigError) as error:
        IntersectionConfig.from_dict(overrides)
    assert message in str(error.value)


def test_ego_control_sumo_is_a_deprecated_name_of_simulator():
    with pytest.warns(DeprecationWarning, match=r"ego.control = 'sumo' is deprecated; use ego.control = 'simulator'"
                      ) as caught:
        old = IntersectionConfig.from_dict({"ego": {"control": "sumo"}})
    assert [w.filename for w in caught] == [__file__]  # points at the caller, so Python's default filters show it
    assert old == IntersectionConfig.from_dict({"ego": {"control": "simulator"}})
    assert old.ego.control == "simulator" and old.to_dict()["ego"]["control"] == "simulator"  # stored as the new name
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the new name, and a config derived from an old one, warn no more
        old.updated({"ego_route": "left"})
        IntersectionConfig.from_dict(old.to_dict())


def test_a_bad_ego_control_names_the_value_and_the_allowed_ones():
    with pytest.raises(ConfigError) as error:
        IntersectionConfig.from_dict({"ego": {"control": "simulater"}})
    assert str(error.value) == "ego.control = 'simulater' is not allowed; expected one of ['agent', 'simulator']"


@pytest.mark.parametrize("overrides", [[], 0, "", False, ()])
def test_a_config_that_is_not_a_mapping_is_refused_even_when_empty(overrides):
    expected = f"config = {overrides!r} has type {type(overrides).__name__}; expected a mapping"
    with pytest.raises(ConfigError, match=re.escape(expected)):
        IntersectionConfig.from_dict(overrides)


def test_numpy_scalars_are_accepted_and_stored_as_python_values():
    config = IntersectionConfig.from_dict({"vehicles": np.int64(6), "time_limit": np.float32(10.0),
                                           "ego_route": np.str_("left"), "ssm": np.bool_(True)})
    values = (config.observation.vehicles, config.scenario.time_limit, config.scenario.ego_route, config.simulation.ssm)
    assert values == (6, 10.0, "left", True)
    assert [type(v) for v in values] == [int, float, str, bool]
    assert IntersectionConfig.from_dict(config.to_dict()) == config


def test_config_error_is_a_value_error():
    assert issubclass(ConfigError, ValueError)


def test_reference_table_lists_every_key():
    table = reference_table()
    for key in ("scenario.junction_type", "traffic.vehicles_per_hour", "reward.collision", "simulation.isolation"):
        assert f"`{key}`" in table


def test_docs_env_page_has_the_current_reference_table():
    from pathlib import Path

    page = (Path(__file__).parents[2] / "docs" / "env.md").read_text()
    assert reference_table() in page, "docs/env.md is stale: regenerate its config table from reference_table()"


def test_docs_env_page_has_the_current_contract():
    import inspect
    from pathlib import Path

    from intersection_gym.env import UnsignalisedIntersectionEnv

    page = (Path(__file__).parents[2] / "docs" / "env.md").read_text()
    contract = inspect.cleandoc(UnsignalisedIntersectionEnv.__doc__).replace("## ", "### ")
    assert contract in page, "docs/env.md is stale: copy the env class docstring into its Contract section"


def test_a_validated_config_cannot_be_made_invalid_by_assignment():
    import dataclasses

    config = IntersectionConfig()
    with pytest.raises(dataclasses.FrozenInstanceError):
        config.scenario.time_limit = -5
    with pytest.raises(dataclasses.FrozenInstanceError):
        config.traffic = None
    with pytest.raises(TypeError, match="read-only; derive a changed config with config.updated"):
        config.traffic.turning["left"] = -1.0
    with pytest.raises(TypeError, match="read-only"):
        config.traffic.vehicles_per_hour.update(north=5000.0)
    import copy
    import json
    import pickle

    for twin in (pickle.loads(pickle.dumps(config)), copy.deepcopy(config)):
        assert twin == config
        with pytest.raises(TypeError, match="read-only"):
            twin.traffic.turning["left"] = 0.0
    assert json.loads(json.dumps(config.to_dict())) == config.to_dict()
    assert type(config.to_dict()["traffic"]["turning"]) is dict  # to_dict's copies are the caller's to change
    assert config.updated({"time_limit": 10}).scenario.time_limit == 10.0 and config.scenario.time_limit == 60.0


@pytest.mark.parametrize(("overrides", "limit"), [
    ({}, 120),  # 60 s at 0.5 s
    ({"scenario": {"time_limit": 7.2}}, 15),  # not a multiple: the env truncates at the first decision past it
    ({"scenario": {"time_limit": 0.3}, "simulation": {"decision_period": 0.1}}, 3),  # 0.3 / 0.1 < 3 in floats
    ({"scenario": {"time_limit": 10.0}, "simulation": {"decision_period": 1.0}}, 10),
])
def test_decision_limit_is_the_step_the_env_truncates_at(overrides, limit):
    assert IntersectionConfig.from_dict(overrides).decision_limit == limit
