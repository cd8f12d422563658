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
import sys
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

ROUTES = ("left", "straight", "right")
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
         low_open: bool = False, choices: tuple[Any, ...] | None = None) -> Any:
    """A dataclass field whose metadata drives validation and the reference docs."""
    meta = {"doc": doc, "low": low, "high": high, "low_open": low_open, "choices": choices}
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
    max_speed: float = _opt(13.89, "background vehicles' maximum speed (m/s); the road limit is 13.89",
                            low=0.0, low_open=True)
    accel: float = _opt(2.6, "background drivers' maximum acceleration (m/s^2)", low=0.0, low_open=True)
    decel: float = _opt(4.5, "background drivers' comfortable deceleration (m/s^2)", low=0.0, low_open=True)
    sigma: float = _opt(0.5, "Krauss driver imperfection in [0, 1]", low=0.0, high=1.0)
    tau: float = _opt(1.0, "desired time headway (s)", low=0.0, low_open=True)
    speed_factor_std: float = _opt(0.1, "std of the per-driver speed factor around 1", low=0.0, high=0.5)
    min_gap: float = _opt(2.5, "standstill gap to the leader (m)", low=0.0)


@dataclass(frozen=True)
class EgoConfig:
    control: str = _opt("agent", "`agent`: the action commands the ego, SUMO's safety checks and right-of-way "
                        "are off so it can collide; `sumo`: SUMO's driver model drives the ego (the expert) "
                        "and the action is ignored", choices=("agent", "sumo"))
    initial_speed: float = _opt(8.0, "speed at insertion (m/s)", low=0.0)
    max_speed: float = _opt(13.89, "maximum speed (m/s), also the efficiency reward's scale", low=0.0,
                            low_open=True)
    max_accel: float = _opt(3.0, "physical acceleration limit (m/s^2)", low=0.0, low_open=True)
    max_decel: float = _opt(4.5, "physical deceleration limit (m/s^2, positive)", low=0.0, low_open=True)
    emergency_decel: float = _opt(9.0, "SUMO backend: the ego's `emergencyDecel` (m/s^2), how hard SUMO's driver "
                                  "may brake in an emergency (`ego.control='sumo'`); at least `max_decel` is used",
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
    range: float = _opt(100.0, "sensing radius (m); also the position/distance normalisation", low=1.0)
    history_length: int = _opt(1, "K > 1 stacks the last K observations into (K, N, F), oldest first", low=1,
                               high=64)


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
    if meta.get("choices") is not None:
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


def _check_mapping(key: str, value: Any, allowed: tuple[str, ...], meta: Mapping[str, Any]) -> dict[str, float]:
    if not isinstance(value, Mapping):
        raise ConfigError(f"{key} = {value!r} has type {type(value).__name__}; expected a mapping over {list(allowed)}")
    for name in value:
        if name not in allowed:
            raise _unknown(str(name), list(allowed), f"in {key}: ")
    return {name: float(_check_number(f"{key}.{name}", value.get(name, 0.0), meta, integer=False)) for name in allowed}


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
        """The default config updated with ``overrides`` (see :meth:`updated`)."""
        return cls().updated({} if overrides is None else overrides)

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
        if sum(self.traffic.turning.values()) <= 0:
            raise ConfigError(f"traffic.turning = {self.traffic.turning!r}; expected at least one positive share")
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


def _copy(value: Any) -> Any:
    return dict(value) if isinstance(value, Mapping) else value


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
