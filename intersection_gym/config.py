"""The one configuration object of ``UnsignalisedIntersection-v0``.

:class:`IntersectionConfig` has seven sections (``scenario``, ``traffic``, ``ego``, ``action``, ``reward``,
``observation``, ``simulation``), each a dataclass whose fields carry their documentation, unit and allowed
range in ``metadata``. Every way of building a config goes through :meth:`IntersectionConfig.from_dict` /
:meth:`IntersectionConfig.updated`, which validate every value and raise :class:`ConfigError` naming the key,
the value and what is allowed. Overrides merge field by field (a deep merge, unlike highway-env's shallow
``configure``), and a field name that is unique across sections may be given without its section, e.g.
``gym.make("UnsignalisedIntersection-v0", ego_route="left", history_length=4)``.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import numbers
import os
import sys
import warnings
from collections.abc import Mapping
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

import numpy as np

from intersection_gym import driver_profiles

ROUTES = ("left", "straight", "right")
NOISE_QUANTITIES = ("position", "speed", "heading")  # observation.noise's keys (m, m/s, rad)
ARMS = ("north", "east", "south", "west")


class ConfigError(ValueError):
    """A configuration value is unknown, of the wrong type or out of range."""


class _ReadOnlyDict(dict):
    """A validated config's mapping (``traffic.vehicles_per_hour``, ``traffic.turning``): a dict to read, compare,
    pickle and serialise, but not to change in place (that would bypass validation)."""

    def _refuse(self, *args: Any, **kwargs: Any) -> None:
        raise TypeError("a validated config's mappings are read-only; derive a changed config with "
                        "config.updated({...})")

    __setitem__ = __delitem__ = __ior__ = update = pop = popitem = setdefault = clear = _refuse

    def __reduce__(self) -> tuple:
        return _ReadOnlyDict, (dict(self),)


def _opt(default: Any, doc: str, *, low: float | None = None, high: float | None = None,
         low_open: bool = False, choices: tuple[Any, ...] | None = None, optional: type | None = None,
         deprecated: Mapping[str, str] | None = None) -> Any:
    """A dataclass field whose metadata drives validation and the reference docs. ``optional=float`` (with a
    ``None`` default): ``None`` or a number within the bounds. ``deprecated`` maps an old name of a choice to the
    choice it now means: still accepted, with a ``DeprecationWarning``, and stored as the new name."""
    meta = {"doc": doc, "low": low, "high": high, "low_open": low_open, "choices": choices, "optional": optional,
            "deprecated": dict(deprecated or {})}
    if isinstance(default, dict):
        return field(default_factory=lambda: dict(default), metadata=meta)
    return field(default=default, metadata=meta)


@dataclass(frozen=True)
class ScenarioConfig:
    junction_type: str = _opt("priority", "SUMO junction type; in `priority` the east-west road is the major road "
                              "and the ego (from the south) must yield", choices=("priority", "right_before_left",
                                                                                 "allway_stop"))
    ego_route: str = _opt("random", "the ego's manoeuvre, entering from the south arm; `random` draws one per "
                          "episode from the env's seeded RNG", choices=(*ROUTES, "random"))
    time_limit: float = _opt(60.0, "simulated seconds from the ego's insertion before the episode is truncated",
                             low=0.0, low_open=True, high=3600.0)
    exit_length: float = _opt(30.0, "metres the ego drives on its exit arm before it counts as arrived",
                              low=1.0, high=90.0)


@dataclass(frozen=True)
class TrafficConfig:
    vehicles_per_hour: Any = _opt(200.0, "background demand per approach arm: one number for every arm or a "
                                  "mapping arm -> vehicles/hour (arms north, east, south, west; an arm not named "
                                  "gets 0: a mapping replaces the whole demand)", low=0.0, high=3600.0)
    turning: dict = _opt({"left": 0.25, "straight": 0.5, "right": 0.25},
                         "share of background vehicles per manoeuvre (normalised to sum 1)")
    warmup: float = _opt(20.0, "simulated seconds of background traffic before the ego is inserted", low=0.0,
                         high=3600.0)
    initial_road: str = _opt("empty", "the road when the episode's simulation begins, before `warmup`: `empty`, or "
                             "`populated` (SUMO backend): vehicles already on every arm as free-flowing traffic of "
                             "this demand, drawn from the episode's seed, so that a short `warmup` (a few seconds) "
                             "can replace the default 20 s (docs/benchmarks.md compares the two roads)",
                             choices=("empty", "populated"))
    max_speed: float = _opt(13.89, "background vehicles' maximum speed (m/s); the road limit is 13.89",
                            low=0.0, low_open=True)
    accel: float = _opt(2.6, "background drivers' maximum acceleration (m/s^2)", low=0.0, low_open=True)
    decel: float = _opt(4.5, "background drivers' comfortable deceleration (m/s^2)", low=0.0, low_open=True)
    sigma: float = _opt(0.5, "Krauss driver imperfection in [0, 1]", low=0.0, high=1.0)
    tau: float = _opt(1.0, "desired time headway (s)", low=0.0, low_open=True)
    speed_factor_std: float = _opt(0.1, "std of the per-driver speed factor around 1", low=0.0, high=0.5)
    min_gap: float = _opt(2.5, "standstill gap to the leader (m)", low=0.0)
    drivers: dict = _opt({}, "mixed driver population: a mapping profile name -> share (shares >= 0 summing to 1) "
                         "over the shipped profiles (`normal`, the driver the fields above describe; `cautious`; "
                         "`aggressive`) and those of `driver_profiles`; each background vehicle draws its profile; "
                         "an empty mapping: everyone drives `normal` (see docs/scenarios.md)")
    driver_profiles: dict = _opt({}, "profiles to add, or attributes to override in shipped ones: a mapping name -> "
                                 "{SUMO vType attribute: value} (tau, accel, speedFactor, jmTimegapMinor, impatience, "
                                 "jmIgnoreJunctionFoeProb, ...; see docs/scenarios.md)")


@dataclass(frozen=True)
class EgoConfig:
    control: str = _opt("agent", "`agent`: the action commands the ego (on SUMO its safety checks and right-of-way "
                        "are off, so it can collide); `simulator`: the simulator's own driver drives the ego (the "
                        "expert: SUMO's driver model, or highway-env's IDM on the highway backend) and the action "
                        "is ignored; `sumo`, this value's old name, is deprecated", choices=("agent", "simulator"),
                        deprecated={"sumo": "simulator"})
    initial_speed: float = _opt(8.0, "speed at insertion (m/s)", low=0.0)
    max_speed: float = _opt(13.89, "maximum speed (m/s), also the efficiency reward's scale", low=0.0,
                            low_open=True)
    max_accel: float = _opt(3.0, "physical acceleration limit (m/s^2)", low=0.0, low_open=True)
    max_decel: float = _opt(4.5, "physical deceleration limit (m/s^2, positive)", low=0.0, low_open=True)
    emergency_decel: float = _opt(9.0, "SUMO backend: the ego's `emergencyDecel` (m/s^2), how hard SUMO's driver "
                                  "may brake in an emergency (`ego.control='simulator'`); at least `max_decel` is used",
                                  low=0.0, low_open=True)
    length: float = _opt(5.0, "vehicle length (m)", low=1.0, high=20.0)
    width: float = _opt(1.8, "vehicle width (m)", low=0.5, high=4.0)


@dataclass(frozen=True)
class ActionConfig:
    action_set: str = _opt("default", "`default`: Discrete(3) decelerate/keep/accelerate; `with_hard_brake` "
                           "adds action 3, hard brake", choices=("default", "with_hard_brake"))
    decelerate: float = _opt(-3.0, "acceleration commanded by action 0 (m/s^2)", high=0.0)
    accelerate: float = _opt(2.0, "acceleration commanded by action 2 (m/s^2)", low=0.0)
    hard_brake: float = _opt(-4.5, "acceleration commanded by action 3 of `with_hard_brake` (m/s^2)", high=0.0)


@dataclass(frozen=True)
class RewardConfig:
    collision: float = _opt(10.0, "w1: weight of R_collision (-1 at a collision, else 0)", low=0.0)
    efficiency: float = _opt(0.1, "w2: weight of R_efficiency = ego speed / ego.max_speed, each decision",
                             low=0.0)
    distance: float = _opt(0.5, "w3: weight of R_distance = -max(0, 1 - gap / safe_distance), each decision",
                           low=0.0)
    arrival: float = _opt(5.0, "bonus when the ego arrives", low=0.0)
    safe_distance: float = _opt(2.0, "clearance (m) to the nearest vehicle under which R_distance is negative; the "
                           "lane layout leaves 1.4 m to oncoming traffic", low=0.0, low_open=True)


@dataclass(frozen=True)
class ObservationConfig:
    vehicles: int = _opt(8, "rows N of the observation: the ego plus the N-1 nearest vehicles", low=2, high=64)
    range: float = _opt(100.0, "normalisation scale of positions and distances (m); also the sensing radius "
                        "unless `perception_range` is set", low=1.0)
    history_length: int = _opt(1, "K > 1 stacks the last K observations into (K, N, F), oldest first", low=1,
                               high=64)
    perception_range: Any = _opt(None, "sensing radius (m) of the ego's sensors; `None`: `range`", low=0.0,
                                 low_open=True, optional=float)
    occlusion: Any = _opt(None, "corner buildings occlude: their setback (m) from both kerbs; `None`: no buildings "
                          "(see docs/scenarios.md)", low=0.0, optional=float)
    occlusion_by_vehicles: bool = _opt(False, "with `occlusion` set, other vehicles' rectangles block lines of "
                                       "sight too")
    noise: dict = _opt({}, "Gaussian sensing noise on other vehicles, std per quantity in physical units: "
                       "`position` (m, each axis), `speed` (m/s), `heading` (rad); an empty mapping: none")
    dropout: float = _opt(0.0, "probability that a vehicle in sight is missed at a decision (a detection "
                          "drop-out)", low=0.0, high=1.0)
    speed_scale: Any = _opt(None, "speed normalisation (m/s) of the speed and velocity features; `None`: "
                            "`ego.max_speed` (a faster vehicle then reads as the limit)", low=0.0, low_open=True,
                            optional=float)


@dataclass(frozen=True)
class SimulationConfig:
    backend: str = _opt("sumo", "`sumo`: SUMO through libsumo, in this process or a worker; `highway`: highway-env's "
                        "intersection road and IDM vehicles, in this process (see docs/backends.md for what each "
                        "supports)", choices=("sumo", "highway"))
    step_length: float = _opt(0.1, "simulator step (s)", low=0.01, high=1.0)
    decision_period: float = _opt(0.5, "seconds between agent decisions; a multiple of step_length", low=0.01,
                                  high=10.0)
    ssm: bool = _opt(False, "SUMO only: attach SUMO's SSM device to the ego and report TTC/DRAC/PET in info")
    isolation: str = _opt("auto", "SUMO only: `in_process` runs libsumo in this process (one simulation per "
                          "process, a second env raises); `subprocess` runs it in a worker process; `auto` uses "
                          "the process if it is free, else a worker", choices=("auto", "in_process", "subprocess"))


# Settings the highway-env backend cannot honour: key -> (the one value it accepts, why). SUMO's driver-model
# parameters are accepted at their defaults only: highway-env's vehicles drive with its intersection IDM.
_SUMO_DRIVER_KEYS = ("max_speed", "accel", "decel", "sigma", "tau", "speed_factor_std", "min_gap")
HIGHWAY_BACKEND_REQUIRES: dict[str, tuple[Any, str]] = {
    "scenario.junction_type": ("priority", "highway-env's intersection is a priority junction, east-west major"),
    "simulation.ssm": (False, "the surrogate safety measures come from SUMO's SSM device"),
    "simulation.isolation": ("auto", "highway-env runs in this process; isolation is about libsumo"),
    "ego.emergency_decel": (9.0, "SUMO's emergencyDecel of the ego's driver; highway-env's IDM has no such limit"),
    "traffic.initial_road": ("empty", "the populated road is built with SUMO's own insertion (departPos, "
                                      "departSpeed)"),
    **{f"traffic.{f.name}": (f.default, "a SUMO driver-model parameter; highway-env's vehicles use its "
                                        "intersection IDM") for f in dataclasses.fields(TrafficConfig)
       if f.name in _SUMO_DRIVER_KEYS},
}

SECTIONS: dict[str, type] = {
    "scenario": ScenarioConfig, "traffic": TrafficConfig, "ego": EgoConfig, "action": ActionConfig,
    "reward": RewardConfig, "observation": ObservationConfig, "simulation": SimulationConfig,
}


def _field_owner() -> dict[str, str]:
    """Map each field name that occurs in exactly one section to that section."""
    seen: dict[str, list[str]] = {}
    for section, cls in SECTIONS.items():
        for f in dataclasses.fields(cls):
            seen.setdefault(f.name, []).append(section)
    return {name: owners[0] for name, owners in seen.items() if len(owners) == 1}


_FIELD_OWNER = _field_owner()
# field names in several sections -> those sections (such a key needs its section)
_SHARED_FIELDS = {f.name: [name for name, c in SECTIONS.items() if f.name in {g.name for g in dataclasses.fields(c)}]
                  for cls in SECTIONS.values() for f in dataclasses.fields(cls) if f.name not in _FIELD_OWNER}


def _unknown(key: str, allowed: list[str], where: str) -> ConfigError:
    hint = difflib.get_close_matches(key, allowed, n=1)
    suggestion = f"; did you mean {hint[0]!r}?" if hint else ""
    return ConfigError(f"unknown config key {where}{key!r}{suggestion} Allowed: {', '.join(sorted(allowed))}")


_MAX_FLOAT = sys.float_info.max


def _check_number(key: str, value: Any, meta: Mapping[str, Any], integer: bool) -> float | int:
    kind = "an integer" if integer else "a number"
    # numbers.Integral / Real take numpy's scalars too (a sweep over np.arange); bools are not numbers here
    ok_type = isinstance(value, numbers.Integral) if integer else isinstance(value, numbers.Real)
    if isinstance(value, (bool, np.bool_)) or not ok_type:
        raise ConfigError(f"{key} = {value!r} has type {type(value).__name__}; expected {kind}")
    value = int(value) if isinstance(value, numbers.Integral) else float(value)
    if isinstance(value, float) and not math.isfinite(value):  # (ints are finite, and may exceed any float)
        raise ConfigError(f"{key} = {value!r} is not finite; expected {kind}")
    if not integer and abs(value) > _MAX_FLOAT:
        raise ConfigError(f"{key} = {value!r} is too large; expected {kind} that fits a float")
    low, high = meta.get("low"), meta.get("high")
    below = low is not None and (value <= low if meta.get("low_open") else value < low)
    if below or (high is not None and value > high):
        lo = "" if low is None else (f"> {low}" if meta.get("low_open") else f">= {low}")
        hi = "" if high is None else f"<= {high}"
        bounds = " and ".join(p for p in (lo, hi) if p)
        raise ConfigError(f"{key} = {value!r} is out of range; expected {kind} {bounds}")
    return value if integer else float(value)


_PER_ARM_FIELDS = {"traffic.vehicles_per_hour"}  # a number, or a mapping arm -> number


def _check_value(key: str, f: dataclasses.Field, value: Any) -> Any:
    meta = f.metadata
    default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
    if meta.get("optional") is not None:
        return None if value is None else _check_number(key, value, meta, integer=meta["optional"] is int)
    if meta.get("choices") is not None:
        if isinstance(value, str) and value in meta.get("deprecated", {}):
            new = meta["deprecated"][value]
            warnings.warn(f"{key} = {value!r} is deprecated; use {key} = {new!r}, which means the same",
                          DeprecationWarning, stacklevel=_outside_the_package())
            value = new
        # the choice itself is stored: a numpy string becomes a str, and an array of one string is refused
        matches = [choice for choice in meta["choices"] if isinstance(value, type(choice)) and value == choice]
        if not matches:
            raise ConfigError(f"{key} = {value!r} is not allowed; expected one of {list(meta['choices'])}")
        return matches[0]
    if isinstance(default, bool):
        if not isinstance(value, (bool, np.bool_)):
            raise ConfigError(f"{key} = {value!r} has type {type(value).__name__}; expected true or false")
        return bool(value)
    if isinstance(default, int):
        return _check_number(key, value, meta, integer=True)
    if isinstance(default, float) and not (key in _PER_ARM_FIELDS and isinstance(value, Mapping)):
        return _check_number(key, value, meta, integer=False)
    return value  # mappings are checked by _validate


def _outside_the_package() -> int:
    """The ``stacklevel`` of a warning raised by this module's caller that points at the first frame outside this
    package and Gymnasium (the user's ``gym.make`` or ``from_dict``), so that Python's default filters show it."""
    frame, level = sys._getframe(2), 2  # the frame that calls warnings.warn, then its callers
    while frame is not None and frame.f_globals.get("__name__", "").partition(".")[0] in ("intersection_gym",
                                                                                            "gymnasium"):
        frame, level = frame.f_back, level + 1
    return level


def _check_mapping(key: str, value: Any, allowed: tuple[str, ...], meta: Mapping[str, Any]) -> dict[str, float]:
    if not isinstance(value, Mapping):
        raise ConfigError(f"{key} = {value!r} has type {type(value).__name__}; expected a mapping over {list(allowed)}")
    for name in value:
        if name not in allowed:
            raise _unknown(str(name), list(allowed), f"in {key}: ")
    return {name: float(_check_number(f"{key}.{name}", value.get(name, 0.0), meta, integer=False)) for name in allowed}


def _check_driver_profiles(value: Any, step_length: float) -> _ReadOnlyDict:
    """``traffic.driver_profiles``: profile name -> {SUMO vType attribute: value}, validated, read-only."""
    key, allowed = "traffic.driver_profiles", list(driver_profiles.ALLOWED_ATTRIBUTES)
    if not isinstance(value, Mapping):
        raise ConfigError(f"{key} = {value!r} has type {type(value).__name__}; expected a mapping profile name -> "
                          f"{{attribute: value}} over the attributes {allowed}")
    profiles = {}
    for name, attributes in value.items():
        if (not isinstance(name, str) or not driver_profiles.PROFILE_NAME.match(name)
                or name in driver_profiles.RESERVED_NAMES):
            raise ConfigError(f"{key}: profile name {name!r} is not allowed; expected a letter, then letters, digits, "
                              f"'_' or '-', and none of {list(driver_profiles.RESERVED_NAMES)}")
        where = f"{key}.{name}"
        if not isinstance(attributes, Mapping):
            raise ConfigError(f"{where} = {attributes!r} has type {type(attributes).__name__}; expected a mapping "
                              f"attribute -> value over {allowed}")
        checked = {}
        for attribute, item in attributes.items():
            if attribute not in driver_profiles.ATTRIBUTES:
                raise _unknown(str(attribute), allowed, f"in {where}: ")
            checked[attribute] = _check_driver_attribute(f"{where}.{attribute}", attribute, item, step_length)
        profiles[name] = _ReadOnlyDict(checked)
    return _ReadOnlyDict(profiles)


def _check_driver_attribute(key: str, attribute: str, value: Any, step_length: float) -> float | str:
    if attribute == "speedFactor" and not isinstance(value, numbers.Real):
        if not isinstance(value, str) or driver_profiles.parse_speed_factor(value) is None:
            raise ConfigError(f"{key} = {value!r} is not a speed factor SUMO takes; expected "
                              f"{driver_profiles.SPEED_FACTOR_FORMS}")
        return "".join(value.split())
    number = _check_number(key, value, driver_profiles.ATTRIBUTES[attribute][1], integer=False)
    ratio = number / step_length
    if attribute == "actionStepLength" and abs(ratio - round(ratio)) > 1e-6:
        raise ConfigError(f"{key} = {value!r} is not a multiple of simulation.step_length = {step_length!r}")
    return number


def _check_drivers(value: Any, known: list[str]) -> _ReadOnlyDict:
    """``traffic.drivers``: profile name -> share, the shares summing to 1 (or no entry at all), read-only."""
    key = "traffic.drivers"
    if not isinstance(value, Mapping):
        raise ConfigError(f"{key} = {value!r} has type {type(value).__name__}; expected a mapping profile name -> "
                          f"share over {known}")
    for name in value:
        if name not in known:
            raise _unknown(str(name), known, f"in {key}: ")
    shares = {name: _check_number(f"{key}.{name}", share, {"low": 0.0}, integer=False) for name, share in value.items()}
    total = sum(shares.values())
    if shares and abs(total - 1.0) > 1e-6:
        raise ConfigError(f"{key} = {dict(value)!r}: the shares sum to {total!r}; expected shares >= 0 that sum to 1 "
                          "(within 1e-6), or an empty mapping for one population")
    return _ReadOnlyDict(shares)


def _check_drivers_on_highway(traffic: TrafficConfig, step_length: float) -> None:
    """Refuse a drawn profile whose attributes highway-env's vehicles cannot express (HIGHWAY_UNSUPPORTED)."""
    for name, _, attributes in driver_profiles.background_types(traffic):
        differing = [(attribute, attributes[attribute], driver_profiles.default_value(traffic, attribute, step_length))
                     for attribute in driver_profiles.HIGHWAY_UNSUPPORTED if attribute in attributes]
        differing = [(attribute, value, normal) for attribute, value, normal in differing if value != normal]
        if differing:
            own = traffic.driver_profiles.get(name, {})
            found = ", ".join(f"{a} = {value!r} ({'set in traffic.driver_profiles' if a in own else 'shipped'})"
                              for a, value, _ in differing)
            why = "; ".join(dict.fromkeys(driver_profiles.HIGHWAY_UNSUPPORTED[a] for a, _, _ in differing))
            expected = ", ".join(f"{attribute} = {normal!r}" for attribute, _, normal in differing)
            raise ConfigError(f"traffic.drivers draws profile {name!r} with {found}, which simulation.backend = "
                              f"'highway' cannot express ({why}); expected the normal driver's {expected} there (set "
                              f"in traffic.driver_profiles.{name}), or use simulation.backend = 'sumo'")


@dataclass(frozen=True)
class IntersectionConfig:
    """Every setting of the env, validated. Build it with :meth:`from_dict` or :meth:`updated`.

    Frozen, as are its sections and its two mappings: a validated value cannot be changed in place
    (``config.scenario.time_limit = -5`` raises ``FrozenInstanceError``, ``config.traffic.turning["left"] = -1``
    ``TypeError``); derive a changed config with :meth:`updated`.
    """

    scenario: ScenarioConfig = field(default_factory=ScenarioConfig)
    traffic: TrafficConfig = field(default_factory=TrafficConfig)
    ego: EgoConfig = field(default_factory=EgoConfig)
    action: ActionConfig = field(default_factory=ActionConfig)
    reward: RewardConfig = field(default_factory=RewardConfig)
    observation: ObservationConfig = field(default_factory=ObservationConfig)
    simulation: SimulationConfig = field(default_factory=SimulationConfig)

    def __post_init__(self) -> None:
        self._validate()

    @classmethod
    def from_dict(cls, overrides: Mapping[str, Any] | None = None) -> IntersectionConfig:
        """The default config updated with ``overrides`` (see :meth:`updated`). A top-level key ``config`` names a
        scenario (see :meth:`from_scenario`) to start from instead of the defaults, as a preset's ``[env]`` does."""
        overrides = {} if overrides is None else overrides
        if isinstance(overrides, Mapping) and "config" in overrides:
            rest = {key: value for key, value in overrides.items() if key != "config"}
            return cls.from_scenario(overrides["config"]).updated(rest)
        return cls().updated(overrides)

    @classmethod
    def coerce(cls, config: IntersectionConfig | Mapping[str, Any] | str | os.PathLike | None) -> IntersectionConfig:
        """What every function that takes an env config accepts: an :class:`IntersectionConfig` (returned as it is),
        a shipped scenario's name or a scenario file (:meth:`from_scenario`), or a mapping of overrides or ``None``
        (:meth:`from_dict`)."""
        if isinstance(config, IntersectionConfig):
            return config
        if isinstance(config, (str, os.PathLike)):
            return cls.from_scenario(config)
        return cls.from_dict(config)

    @classmethod
    def from_scenario(cls, scenario: str | os.PathLike) -> IntersectionConfig:
        """The config of a named scenario shipped in ``intersection_gym/scenarios/`` (see :func:`shipped_scenarios`)
        or of a scenario file (a path ending in ``.toml``): sections of this config as TOML tables, plus an optional
        top-level ``base = "name-or-path"`` whose settings it starts from (docs/scenarios.md)."""
        return cls().updated(_scenario_overrides(scenario, ()))

    def updated(self, overrides: Mapping[str, Any]) -> IntersectionConfig:
        """A new validated config: ``overrides`` maps a section name to a mapping of its fields, or a field name
        that is unique across sections to its value. ``self`` is not changed."""
        if isinstance(overrides, IntersectionConfig):
            overrides = overrides.to_dict()
        if not isinstance(overrides, Mapping):
            raise ConfigError(f"config = {overrides!r} has type {type(overrides).__name__}; expected a mapping")
        merged = self.to_dict()
        for key, value in overrides.items():
            if key in SECTIONS:
                if not isinstance(value, Mapping):
                    raise ConfigError(f"config section {key!r} = {value!r}; expected a mapping of its fields")
                allowed = [f.name for f in dataclasses.fields(SECTIONS[key])]
                for name, item in value.items():
                    if name not in allowed:
                        raise _unknown(str(name), allowed, f"in section {key!r}: ")
                    merged[key][name] = item
            elif key == "config":
                raise ConfigError(f"config = {value!r}: a scenario can only be the starting point of a config "
                                  "(IntersectionConfig.from_scenario or from_dict({'config': ...})), not an update")
            elif key in _FIELD_OWNER:
                merged[_FIELD_OWNER[key]][key] = value
            elif key in _SHARED_FIELDS:
                owners = _SHARED_FIELDS[key]
                raise ConfigError(f"config key {key!r} is a field of sections {owners}: give it with its section, "
                                  f"e.g. {{{owners[0]!r}: {{{key!r}: {value!r}}}}}")
            else:
                raise _unknown(str(key), [*SECTIONS, *_FIELD_OWNER], "")
        return IntersectionConfig(**{name: SECTIONS[name](**fields) for name, fields in merged.items()})

    def to_dict(self) -> dict[str, dict[str, Any]]:
        """A plain, JSON-serialisable nested dict (copies; safe to mutate)."""
        return {name: {f.name: _copy(getattr(getattr(self, name), f.name)) for f in dataclasses.fields(cls)}
                for name, cls in SECTIONS.items()}

    @property
    def sensing_range(self) -> float:
        """Metres within which the ego's sensors detect vehicles (``observation.perception_range`` or ``range``)."""
        o = self.observation
        return o.range if o.perception_range is None else o.perception_range

    @property
    def speed_scale(self) -> float:
        """The observation's speed normalisation (``observation.speed_scale`` or ``ego.max_speed``), m/s."""
        return self.ego.max_speed if self.observation.speed_scale is None else self.observation.speed_scale

    @property
    def partially_observed(self) -> bool:
        """Whether the observation hides or distorts anything within the sensing range (occlusion, noise,
        drop-outs)."""
        o = self.observation
        return o.occlusion is not None or any(v > 0 for v in o.noise.values()) or o.dropout > 0

    @property
    def decision_limit(self) -> int:
        """Decisions after which the env truncates an episode: the first ``k`` with ``k * simulation.decision_period``
        at least ``scenario.time_limit`` (120 by default: 60 s at 0.5 s). A dataset records it as its env spec's
        ``max_episode_steps`` (``docs/datasets.md``, "Episode limit")."""
        return max(1, math.ceil(self.scenario.time_limit / self.simulation.decision_period - 1e-9))

    @property
    def substeps(self) -> int:
        """Simulator steps per decision."""
        return int(round(self.simulation.decision_period / self.simulation.step_length))

    def _validate(self) -> None:
        for name, cls in SECTIONS.items():
            section = getattr(self, name)
            if not isinstance(section, cls):
                raise ConfigError(f"config section {name!r} has type {type(section).__name__}; expected {cls.__name__}")
            for f in dataclasses.fields(cls):  # frozen: validation alone stores the normalised values
                object.__setattr__(section, f.name, _check_value(f"{name}.{f.name}", f, getattr(section, f.name)))
        traffic_meta = {f.name: f.metadata for f in dataclasses.fields(TrafficConfig)}
        demand = self.traffic.vehicles_per_hour
        if isinstance(demand, Mapping):
            demand = _check_mapping("traffic.vehicles_per_hour", demand, ARMS, traffic_meta["vehicles_per_hour"])
        else:
            value = _check_number("traffic.vehicles_per_hour", demand, traffic_meta["vehicles_per_hour"], False)
            demand = {arm: value for arm in ARMS}
        object.__setattr__(self.traffic, "vehicles_per_hour", _ReadOnlyDict(demand))
        turning = _check_mapping("traffic.turning", self.traffic.turning, ROUTES, {"low": 0.0})
        object.__setattr__(self.traffic, "turning", _ReadOnlyDict(turning))
        noise = self.observation.noise
        if not isinstance(noise, Mapping):
            raise ConfigError(f"observation.noise = {noise!r} has type {type(noise).__name__}; expected a mapping "
                              f"over {list(NOISE_QUANTITIES)}")
        for name in noise:
            if name not in NOISE_QUANTITIES:
                raise _unknown(str(name), list(NOISE_QUANTITIES), "in observation.noise: ")
        noise = {name: _check_number(f"observation.noise.{name}", noise[name], {"low": 0.0}, integer=False)
                 for name in NOISE_QUANTITIES if name in noise}
        object.__setattr__(self.observation, "noise", _ReadOnlyDict(noise))
        if sum(self.traffic.turning.values()) <= 0:
            raise ConfigError(f"traffic.turning = {self.traffic.turning!r}; expected at least one positive share")
        profiles = _check_driver_profiles(self.traffic.driver_profiles, self.simulation.step_length)
        object.__setattr__(self.traffic, "driver_profiles", profiles)
        known = driver_profiles.known_profiles(self.traffic)
        object.__setattr__(self.traffic, "drivers", _check_drivers(self.traffic.drivers, known))
        sim = self.simulation
        ratio = sim.decision_period / sim.step_length
        if abs(ratio - round(ratio)) > 1e-6:
            raise ConfigError(f"simulation.decision_period = {sim.decision_period!r} is not a multiple of "
                              f"simulation.step_length = {sim.step_length!r}")
        if self.ego.initial_speed > self.ego.max_speed:
            raise ConfigError(f"ego.initial_speed = {self.ego.initial_speed!r} exceeds ego.max_speed = "
                              f"{self.ego.max_speed!r}")
        if sim.backend == "highway":
            for key, (required, why) in HIGHWAY_BACKEND_REQUIRES.items():
                section, name = key.split(".")
                value = getattr(getattr(self, section), name)
                if value != required:
                    raise ConfigError(f"{key} = {value!r} is not supported by simulation.backend = 'highway' ({why}); "
                                      f"expected {required!r} there, or use simulation.backend = 'sumo'")
            _check_drivers_on_highway(self.traffic, sim.step_length)


def shipped_scenarios() -> list[str]:
    """Names of the scenarios shipped with the package (``gym.make(..., config=name)``)."""
    folder = resources.files("intersection_gym.scenarios")
    return sorted(entry.name[: -len(".toml")] for entry in folder.iterdir() if entry.name.endswith(".toml"))


def _scenario_overrides(scenario: Any, seen: tuple[str, ...]) -> dict[str, Any]:
    """A scenario's settings as overrides of the defaults, its ``base`` chain resolved (cycles refused)."""
    if not isinstance(scenario, (str, os.PathLike)):
        raise ConfigError(f"scenario = {scenario!r} has type {type(scenario).__name__}; expected the name of a "
                          f"shipped scenario ({', '.join(shipped_scenarios())}) or the path of a .toml file")
    text_name = os.fspath(scenario)
    if text_name.endswith(".toml") or os.sep in text_name:
        path = Path(text_name)
        if not path.is_file():
            raise ConfigError(f"scenario file {text_name!r} does not exist")
        text, where = path.read_text(encoding="utf-8"), str(path.resolve())
    else:
        if text_name not in shipped_scenarios():
            hint = difflib.get_close_matches(text_name, shipped_scenarios(), n=1)
            suggestion = f"; did you mean {hint[0]!r}?" if hint else ""
            raise ConfigError(f"unknown scenario {text_name!r}{suggestion} Shipped: {', '.join(shipped_scenarios())} "
                              "(or give the path of a .toml file)")
        text = (resources.files("intersection_gym.scenarios") / f"{text_name}.toml").read_text(encoding="utf-8")
        where = f"scenario {text_name!r}"
    if where in seen:
        raise ConfigError(f"scenario {where} is its own base (through {' -> '.join(seen)})")
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as error:
        raise ConfigError(f"{where} is not valid TOML: {error}") from error
    base = data.pop("base", None)
    merged = {} if base is None else _scenario_overrides(base, (*seen, where))
    for key, value in data.items():
        if key not in SECTIONS or not isinstance(value, Mapping):
            raise ConfigError(f"{where}: unknown top-level key {key!r}; a scenario file has `base` and the tables "
                              f"{', '.join(SECTIONS)}")
        merged.setdefault(key, {}).update(value)
    try:
        IntersectionConfig().updated(merged)
    except ConfigError as error:
        raise ConfigError(f"{where}: {error}") from error
    return merged


def _copy(value: Any) -> Any:
    return {key: _copy(item) for key, item in value.items()} if isinstance(value, Mapping) else value


def reference_table() -> str:
    """Markdown table of every key, its default and its meaning (used to write docs/env.md)."""
    rows = ["| key | default | meaning |", "| --- | --- | --- |"]
    for name, cls in SECTIONS.items():
        for f in dataclasses.fields(cls):
            default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
            choices = f.metadata.get("choices")
            extra = f" (one of {', '.join(f'`{c}`' for c in choices)})" if choices else ""
            rows.append(f"| `{name}.{f.name}` | `{default!r}` | {f.metadata['doc']}{extra} |")
    return "\n".join(rows)
