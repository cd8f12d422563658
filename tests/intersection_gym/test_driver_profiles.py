"""A mixed driver population (``traffic.drivers``, ``traffic.driver_profiles``): validation, the SUMO route file and
what SUMO does with it, and what the highway backend maps or refuses."""

from __future__ import annotations

import copy
import json
import pickle
from collections import Counter

import libsumo
import numpy as np
import pytest

from intersection_gym.backends.highway_backend import (
    DriverProfileIDMVehicle,
    HighwayBackend,
    IntersectionIDMVehicle,
    profile_idm_parameters,
)
from intersection_gym.backends.sumo_backend import SumoBackend
from intersection_gym.backends.sumo_demand import routes_xml
from intersection_gym.config import ConfigError, IntersectionConfig
from intersection_gym.driver_profiles import (
    ALLOWED_ATTRIBUTES,
    DRIVER_PROFILES,
    background_types,
    base_attributes,
    parse_speed_factor,
    profile_attributes,
)

MIXED = {"normal": 0.5, "cautious": 0.2, "aggressive": 0.3}
HURRIED = {"tau": 0.6, "accel": 3.5, "minGap": 1.5, "speedFactor": "normc(1.25,0.1,1.0,1.4)", "maxSpeed": 20.0}


# -- validation: every bad input is a ConfigError naming the key, when the config is built --------------------------
@pytest.mark.parametrize(("overrides", "message"), [
    ({"drivers": {"agressive": 1.0}},
     "unknown config key in traffic.drivers: 'agressive'; did you mean 'aggressive'? Allowed: aggressive, cautious, "
     "normal"),
    ({"drivers": {"mine": 1.0}, "driver_profiles": {"other": {}}}, "in traffic.drivers: 'mine'"),
    ({"driver_profiles": {"aggressive": {"tua": 0.5}}},
     "unknown config key in traffic.driver_profiles.aggressive: 'tua'; did you mean 'tau'? Allowed: accel, "
     "actionStepLength, decel, impatience, jmIgnoreFoeProb"),
    ({"drivers": {"normal": 0.5, "aggressive": 0.4}},
     "traffic.drivers = {'normal': 0.5, 'aggressive': 0.4}: the shares sum to 0.9; expected shares >= 0 that sum to 1"),
    ({"drivers": {"normal": 1.2, "aggressive": -0.2}},
     "traffic.drivers.aggressive = -0.2 is out of range; expected a number >= 0.0"),
    ({"drivers": {"normal": "all"}}, "traffic.drivers.normal = 'all' has type str; expected a number"),
    ({"drivers": "aggressive"},
     "traffic.drivers = 'aggressive' has type str; expected a mapping profile name -> share"),
    ({"driver_profiles": {"x": {"speedFactor": "normal(1.2,0.1)"}}},
     "traffic.driver_profiles.x.speedFactor = 'normal(1.2,0.1)' is not a speed factor SUMO takes; expected a number "
     "> 0, 'normc(mean,dev,min,max)'"),
    ({"driver_profiles": {"x": {"speedFactor": "normc(1.2,0.1,1.5,1.0)"}}},
     "traffic.driver_profiles.x.speedFactor = 'normc(1.2,0.1,1.5,1.0)' is not a speed factor SUMO takes"),
    ({"driver_profiles": {"x": {"speedFactor": "norm(2.5,0.1)"}}}, "with 0.2 <= mean <= 2"),
    ({"driver_profiles": {"x": {"speedFactor": -1.0}}},
     "traffic.driver_profiles.x.speedFactor = -1.0 is out of range; expected a number > 0.0"),
    ({"driver_profiles": {"x": {"tau": "short"}}}, "traffic.driver_profiles.x.tau = 'short' has type str"),
    ({"driver_profiles": {"x": {"jmIgnoreJunctionFoeProb": 1.5}}},
     "traffic.driver_profiles.x.jmIgnoreJunctionFoeProb = 1.5 is out of range; expected a number >= 0.0 and <= 1.0"),
    ({"driver_profiles": {"x": {"actionStepLength": 0.25}}},
     "traffic.driver_profiles.x.actionStepLength = 0.25 is not a multiple of simulation.step_length = 0.1"),
    ({"driver_profiles": {"x": 0.5}}, "traffic.driver_profiles.x = 0.5 has type float; expected a mapping"),
    ({"driver_profiles": {"ego": {"tau": 0.5}}}, "traffic.driver_profiles: profile name 'ego' is not allowed"),
    ({"driver_profiles": {"two words": {}}}, "profile name 'two words' is not allowed"),
    ({"backend": "highway", "drivers": {"normal": 0.9, "aggressive": 0.1}},
     "traffic.drivers draws profile 'aggressive' with jmTimegapMinor = 0.5 (shipped), impatience = 0.5 (shipped), "
     "jmIgnoreJunctionFoeProb = 0.8 (shipped), which simulation.backend = 'highway' cannot express"),
    ({"backend": "highway", "drivers": {"x": 1.0}, "driver_profiles": {"x": {"sigma": 0.2}}},
     "profile 'x' with sigma = 0.2 (set in traffic.driver_profiles), which simulation.backend = 'highway' cannot "
     "express (highway-env's IDM drives without Krauss' random dawdling); expected the normal driver's sigma = 0.5"),
])
def test_bad_input_is_refused_naming_the_key(overrides, message):
    with pytest.raises(ConfigError) as error:
        IntersectionConfig.from_dict(overrides)
    assert message in str(error.value)


def test_a_bad_profile_is_refused_by_gym_make_before_any_simulation():
    import gymnasium as gym

    with pytest.raises(ConfigError, match="did you mean 'cautious'"):
        gym.make("UnsignalisedIntersection-v0", drivers={"cautios": 1.0})


def test_speed_factor_forms():
    assert parse_speed_factor("normc(1.25, 0.1, 1.0, 1.4)").mean == 1.25
    assert parse_speed_factor("norm(0.9,0.05)") == parse_speed_factor("normc(0.9,0.05,0.2,2)")
    assert parse_speed_factor(1.1).dev == 0.0
    for bad in ("uniform(1,2)", "normc(1,0.1,0.2)", "normc(1,-0.1,0.2,2)", "norm(0.1,0.1)", "normc(1,0.1,0,2)x"):
        assert parse_speed_factor(bad) is None, bad


# -- the validated config: frozen, serialisable, round-tripping ------------------------------------------------------
def test_config_with_drivers_is_read_only_and_round_trips():
    config = IntersectionConfig.from_dict({"drivers": {"normal": np.float64(0.7), "hurried": 0.3},
                                           "driver_profiles": {"hurried": HURRIED, "aggressive": {"tau": 0.5}}})
    assert config.traffic.drivers == {"normal": 0.7, "hurried": 0.3}
    assert type(config.traffic.drivers["normal"]) is float
    assert IntersectionConfig.from_dict(config.to_dict()) == config
    assert json.loads(json.dumps(config.to_dict())) == config.to_dict()
    plain = config.to_dict()["traffic"]["driver_profiles"]
    assert type(plain) is dict and type(plain["hurried"]) is dict  # to_dict's copies are the caller's to change
    with pytest.raises(TypeError, match="read-only"):
        config.traffic.drivers["normal"] = 0.5
    with pytest.raises(TypeError, match="read-only"):
        config.traffic.driver_profiles["aggressive"]["tau"] = 0.1
    for twin in (pickle.loads(pickle.dumps(config)), copy.deepcopy(config)):
        assert twin == config
        with pytest.raises(TypeError, match="read-only"):
            twin.traffic.driver_profiles["hurried"].update(tau=2.0)


def test_profiles_start_from_the_traffic_config_driver():
    traffic = IntersectionConfig.from_dict({"traffic": {"tau": 1.2, "speed_factor_std": 0.05},
                                            "driver_profiles": {"aggressive": {"tau": 0.5}}}).traffic
    assert profile_attributes(traffic, "normal") == base_attributes(traffic)
    assert base_attributes(traffic)["tau"] == 1.2 and base_attributes(traffic)["speedFactor"] == "normc(1,0.05,0.2,2)"
    aggressive = profile_attributes(traffic, "aggressive")
    assert aggressive["tau"] == 0.5  # the override
    assert aggressive["jmIgnoreJunctionFoeProb"] == DRIVER_PROFILES["aggressive"]["jmIgnoreJunctionFoeProb"]
    assert aggressive["decel"] == traffic.decel  # not in the profile: the TrafficConfig driver's
    assert list(aggressive) == [name for name in ALLOWED_ATTRIBUTES if name in aggressive]


def test_shipped_profiles_are_valid_and_as_documented():
    assert DRIVER_PROFILES["normal"] == {}
    config = IntersectionConfig.from_dict({"driver_profiles": DRIVER_PROFILES, "drivers": MIXED})
    cautious, aggressive = (profile_attributes(config.traffic, name) for name in ("cautious", "aggressive"))
    normal = profile_attributes(config.traffic, "normal")
    assert cautious["tau"] > normal["tau"] > aggressive["tau"]
    assert cautious["jmTimegapMinor"] > 1.0 > aggressive["jmTimegapMinor"]  # 1.0: SUMO's default, normal's
    speed = {name: parse_speed_factor(attrs["speedFactor"]) for name, attrs in
             (("cautious", cautious), ("normal", normal), ("aggressive", aggressive))}
    assert speed["cautious"].mean < speed["normal"].mean < speed["aggressive"].mean
    assert speed["aggressive"].high * config.traffic.max_speed <= aggressive["maxSpeed"]  # the factor is not capped
    assert aggressive["jmIgnoreJunctionFoeProb"] >= 0.5 and aggressive["impatience"] > 0


# -- the SUMO route file -------------------------------------------------------------------------------------------
def test_default_route_file_is_unchanged():
    text = routes_xml(IntersectionConfig())
    assert "vTypeDistribution" not in text
    assert ('  <vType id="background" accel="2.6" decel="4.5" sigma="0.5" tau="1.0" minGap="2.5" maxSpeed="13.89" '
            'speedFactor="normc(1,0.1,0.2,2)" color="0.2,0.4,0.9"/>\n') in text
    assert text.startswith("<routes>\n  <vType id=\"background\"")
    assert routes_xml(IntersectionConfig.from_dict({"drivers": {}, "driver_profiles": {"x": {"tau": 2.0}}})) == text


def test_route_file_with_drivers_has_one_member_type_per_drawn_profile():
    config = IntersectionConfig.from_dict({"drivers": {"normal": 0.6, "cautious": 0.0, "fixed": 0.4},
                                           "driver_profiles": {"fixed": {"speedFactor": 1.1}}})
    text = routes_xml(config)
    assert '  <vTypeDistribution id="background">\n    <vType id="normal" probability="0.6" accel="2.6"' in text
    assert 'id="cautious"' not in text  # share 0: not drawn
    assert 'id="fixed" probability="0.4"' in text and 'speedFactor="1.1" speedDev="0"' in text
    assert text.count('type="background"') == 12  # the flows draw from the distribution
    assert [name for name, _, _ in background_types(config.traffic)] == ["normal", "fixed"]


def test_the_egos_speed_factor_is_exactly_one_in_every_episode():
    """SUMO draws each vehicle's factor around ``speedFactor`` with its default deviation (0.1) unless ``speedDev``
    is given: the ego's type fixes it, so SUMO's driver as the ego (the expert) wants the same free speed in every
    episode."""
    config = IntersectionConfig.from_dict({"ego": {"control": "simulator"}})
    assert 'speedFactor="1" speedDev="0"' in routes_xml(config)
    backend = SumoBackend(config)
    try:
        factors = set()
        for seed in range(6):
            backend.reset(config, seed, "straight")
            factors.add(libsumo.vehicle.getSpeedFactor("ego"))
    finally:
        backend.close()
    assert factors == {1.0}


# -- SUMO: the types are used, with their attributes, in the configured shares, reproducibly -------------------------
def _departures(config: IntersectionConfig, seed: int, seconds: float) -> list[tuple[str, str]]:
    """(vehicle id, type id) of the background vehicles departed during the warm-up and ``seconds`` after it."""
    backend = SumoBackend(config)
    try:
        backend.reset(config, seed, "straight")
        present = [(v, libsumo.vehicle.getTypeID(v)) for v in sorted(libsumo.vehicle.getIDList()) if v != "ego"]
        departed = []
        for _ in range(int(round(seconds / config.simulation.step_length))):
            libsumo.simulationStep()
            departed += [(v, libsumo.vehicle.getTypeID(v)) for v in libsumo.simulation.getDepartedIDList()]
        return present + departed
    finally:
        backend.close()


def test_sumo_aggressive_vehicles_carry_the_profile():
    config = IntersectionConfig.from_dict({"traffic": {"drivers": {"aggressive": 1.0}, "vehicles_per_hour": 400,
                                                       "warmup": 30.0}})
    backend = SumoBackend(config)
    try:
        backend.reset(config, 0, "straight")
        vehicles = [v for v in libsumo.vehicle.getIDList() if v != "ego"]
        assert vehicles and {libsumo.vehicle.getTypeID(v) for v in vehicles} == {"aggressive"}
        assert {libsumo.vehicle.getTau(v) for v in vehicles} == {0.6}
        assert {libsumo.vehicle.getMaxSpeed(v) for v in vehicles} == {20.0}
        assert all(1.0 <= libsumo.vehicle.getSpeedFactor(v) <= 1.4 for v in vehicles)
        assert libsumo.vehicletype.getParameter("aggressive", "junctionModel.jmIgnoreJunctionFoeProb") == "0.8"
        assert libsumo.vehicletype.getImpatience("aggressive") == 0.5
        fastest = 0.0
        for _ in range(300):  # 30 s: they speed past the 13.89 m/s limit
            libsumo.simulationStep()
            fastest = max([fastest, *(libsumo.vehicle.getSpeed(v) for v in libsumo.vehicle.getIDList() if v != "ego")])
        assert fastest > 15.0
    finally:
        backend.close()


def test_sumo_mixed_population_shares_are_near_the_configured_ones():
    config = IntersectionConfig.from_dict({"traffic": {"drivers": {**MIXED, "unused": 0.0},
                                                       "driver_profiles": {"unused": {"tau": 3.0}},
                                                       "vehicles_per_hour": 600, "warmup": 10.0}})
    types = Counter(t for _, t in _departures(config, seed=1, seconds=400.0))
    n = sum(types.values())
    assert n > 150 and set(types) == set(MIXED)
    for name, share in MIXED.items():
        assert abs(types[name] / n - share) < 0.08, (name, types)


def test_sumo_population_is_reproducible_with_the_seed():
    config = IntersectionConfig.from_dict({"traffic": {"drivers": MIXED, "vehicles_per_hour": 400, "warmup": 5.0}})
    first, again, other = (_departures(config, seed, 60.0) for seed in (3, 3, 4))
    assert first == again and len(first) > 10
    assert first != other


# -- highway: what it maps, and that it changes nothing outside its own vehicles --------------------------------------
def test_highway_normal_profile_is_highway_envs_intersection_idm_exactly():
    traffic = IntersectionConfig.from_dict({"backend": "highway"}).traffic
    parameters = profile_idm_parameters(traffic, profile_attributes(traffic, "normal"))
    for name in ("TIME_WANTED", "COMFORT_ACC_MAX", "COMFORT_ACC_MIN", "DISTANCE_WANTED"):
        assert parameters[name] == getattr(IntersectionIDMVehicle, name), name
    assert parameters["speed_factor"] == 1.0


def test_highway_maps_a_hurried_profile_and_leaves_highway_env_classes_alone():
    from highway_env.vehicle.behavior import IDMVehicle

    classes = (IDMVehicle, IntersectionIDMVehicle, DriverProfileIDMVehicle)
    before = {cls: dict(vars(cls)) for cls in classes}
    config = IntersectionConfig.from_dict({"backend": "highway", "traffic": {
        "drivers": {"normal": 0.5, "hurried": 0.5}, "driver_profiles": {"hurried": HURRIED},
        "vehicles_per_hour": 600, "warmup": 10.0}})
    parameters = profile_idm_parameters(config.traffic, profile_attributes(config.traffic, "hurried"))
    assert parameters["TIME_WANTED"] == pytest.approx(IntersectionIDMVehicle.TIME_WANTED * 0.6)
    assert parameters["DISTANCE_WANTED"] == pytest.approx(IntersectionIDMVehicle.LENGTH + 2.0 * 1.5 / 2.5)
    assert parameters["speed_factor"] == 1.25 and parameters["max_speed"] == 20.0

    def run(seed):
        backend = HighwayBackend(config)
        backend.reset(config, seed, "straight")
        speeds, trace = {"normal": [], "hurried": []}, []
        for _ in range(30):
            snapshot = backend.step(0.0)
            trace.append((snapshot.vehicles.ids, snapshot.vehicles.positions.tolist()))
            for v in backend.road.vehicles:
                if isinstance(v, DriverProfileIDMVehicle):
                    speeds[v.driver].append(v.speed)
                    assert v.TIME_WANTED == (parameters["TIME_WANTED"] if v.driver == "hurried" else 1.5)
            if snapshot.crashed or snapshot.arrived:
                break
        return speeds, trace

    speeds, trace = run(0)
    assert speeds["normal"] and speeds["hurried"]
    assert max(speeds["normal"]) <= 10.0 + 1e-6  # highway-env's lane limit
    assert max(speeds["hurried"]) > 10.5  # 1.25 x the limit as the desired speed
    assert run(0)[1] == trace  # same seed, same episode
    assert {cls: dict(vars(cls)) for cls in classes} == before
