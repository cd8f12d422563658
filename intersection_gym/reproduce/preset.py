"""Presets: every setting of a reproduction run, as a TOML file users can copy and edit.

The shipped presets live in ``intersection_gym/presets/`` (``quick``: minutes, CI; ``paper``: the full
experiment). :func:`load_preset` takes a shipped name or a path, applies ``--set section.key=value`` overrides and
validates everything before any stage starts: an unknown key, a wrong type, a value out of range, an env override
that :class:`~intersection_gym.config.IntersectionConfig` refuses or a DQN argument that
:class:`stable_baselines3.DQN` does not take raises :class:`PresetError` naming the key, the value and what is
allowed. ``docs/reproduction.md`` documents the keys.
"""

from __future__ import annotations

import dataclasses
import inspect
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

from intersection_gym.config import ConfigError, IntersectionConfig

TRAINED_VARIANTS = ("drl_gpt", "gpt_scratch", "mlp")
BASELINES = ("rbs", "fls", "dijkstra", "expert")
DEMONSTRATORS = ("expert", "rbs", "fls", "dijkstra")  # expert: SUMO's driver; the others act through the actions
SPLITS = ("trs", "tes")


class PresetError(ValueError):
    """A preset file or override that cannot be run; the message names the key, the value and what is allowed."""


@dataclass(frozen=True)
class RunSection:
    seeds: tuple[int, ...] = (0,)
    workers: int = 1


@dataclass(frozen=True)
class DemosSection:
    episodes: int = 1000
    demonstrator: str = "expert"


@dataclass(frozen=True)
class PretrainSection:
    context_length: int = 1
    d_model: int = 64
    epochs: int = 6
    lr: float = 1e-3
    batch_size: int = 256
    dagger_rounds: int = 0
    dagger_episodes: int = 300
    dagger_epochs: int = 0


@dataclass(frozen=True)
class TrainSection:
    steps: int = 20_000
    n_envs: int = 1
    variants: tuple[str, ...] = TRAINED_VARIANTS
    eval_every: int = 4_000
    eval_episodes: int = 50
    checkpoint_every: int = 4_000
    margin_weight: float = 0.0
    margin: float = 0.8
    common: dict = field(default_factory=dict)
    finetune: dict = field(default_factory=dict)
    scratch: dict = field(default_factory=dict)


@dataclass(frozen=True)
class EvaluateSection:
    episodes: int = 1000
    model: str = "best"
    baselines: tuple[str, ...] = BASELINES
    ablation_splits: tuple[str, ...] = ("tes",)


@dataclass(frozen=True)
class TransferSection:
    episodes: int = 200
    methods: tuple[str, ...] = ("drl_gpt", "rbs")
    settings: dict = field(default_factory=dict)


@dataclass(frozen=True)
class ReportSection:
    clip_frames: int = 8


SECTIONS: dict[str, type] = {
    "run": RunSection, "demos": DemosSection, "pretrain": PretrainSection, "train": TrainSection,
    "evaluate": EvaluateSection, "transfer": TransferSection, "report": ReportSection,
}
_MINIMUM = {"run.workers": 1, "demos.episodes": 2, "pretrain.context_length": 1, "pretrain.d_model": 8,
            "pretrain.epochs": 1, "pretrain.batch_size": 1, "pretrain.dagger_rounds": 0, "pretrain.dagger_episodes": 1,
            "pretrain.dagger_epochs": 0,
            "train.margin_weight": 0.0, "train.steps": 1, "train.n_envs": 1, "train.eval_every": 1,
            "train.eval_episodes": 1, "train.checkpoint_every": 1, "evaluate.episodes": 1, "transfer.episodes": 0,
            "report.clip_frames": 1}


@dataclass(frozen=True)
class Preset:
    """A validated preset. ``env`` holds env overrides (as ``gym.make`` takes them) applied to every method."""

    name: str
    env: dict
    run: RunSection
    demos: DemosSection
    pretrain: PretrainSection
    train: TrainSection
    evaluate: EvaluateSection
    transfer: TransferSection
    report: ReportSection

    def env_config(self, **section_overrides: Any) -> IntersectionConfig:
        """The env config of this preset, with more overrides on top (e.g. ``observation={"history_length": 4}``)."""
        return IntersectionConfig.from_dict(self.env).updated(section_overrides)

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "env": self.env,
                **{name: dataclasses.asdict(getattr(self, name)) for name in SECTIONS}}


def shipped_presets() -> list[str]:
    """Names of the presets that come with the package."""
    folder = resources.files("intersection_gym") / "presets"
    return sorted(p.name.removesuffix(".toml") for p in folder.iterdir() if p.name.endswith(".toml"))


def load_preset(name_or_path: str | Path, overrides: Sequence[str] = ()) -> Preset:
    """Read a shipped preset (``"quick"``, ``"paper"``) or a TOML file, apply ``section.key=value`` overrides
    (values in TOML syntax, e.g. ``train.steps=2000``, ``run.seeds=[0, 1]``) and validate."""
    path = Path(name_or_path)
    if path.suffix == ".toml" or path.is_file():
        if not path.is_file():
            raise PresetError(f"preset file {str(path)!r} does not exist")
        text, name = path.read_text(), path.stem
    elif str(name_or_path) in shipped_presets():  # a shipped name, even if a folder of that name is here
        name = str(name_or_path)
        text = (resources.files("intersection_gym") / "presets" / f"{name}.toml").read_text()
    else:
        raise PresetError(f"preset {str(name_or_path)!r} is neither a TOML file nor a shipped preset "
                          f"{shipped_presets()}")
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as error:
        raise PresetError(f"preset {str(name_or_path)!r} is not valid TOML: {error}") from error
    for override in overrides:
        _apply_override(data, override)
    return preset_from_dict(data, name=name)


def preset_from_dict(data: Mapping[str, Any], name: str = "custom") -> Preset:
    """Validate a preset given as nested mappings (the parsed TOML)."""
    unknown = set(data) - set(SECTIONS) - {"env"}
    if unknown:
        raise PresetError(f"unknown preset section(s) {sorted(unknown)}; expected some of {['env', *SECTIONS]}")
    env = dict(data.get("env", {}))
    try:
        IntersectionConfig.from_dict(env)
    except ConfigError as error:
        raise PresetError(f"[env]: {error}") from error
    sections = {key: _section(key, cls, data.get(key, {})) for key, cls in SECTIONS.items()}
    preset = Preset(name=name, env=env, **sections)
    _check_choices(preset)
    return preset


# -- internals ------------------------------------------------------------------------------------------------------
def _section(name: str, cls: type, values: Any) -> Any:
    if not isinstance(values, Mapping):
        raise PresetError(f"[{name}] must be a table, got {values!r}")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = set(values) - set(fields)
    if unknown:
        raise PresetError(f"unknown key(s) {sorted(f'{name}.{k}' for k in unknown)}; [{name}] takes {sorted(fields)}")
    checked = {}
    for key, value in values.items():
        default = _default(fields[key])
        checked[key] = _check_type(f"{name}.{key}", value, default)
        minimum = _MINIMUM.get(f"{name}.{key}")
        if minimum is not None and checked[key] < minimum:
            raise PresetError(f"{name}.{key} = {value!r} is out of range; expected at least {minimum}")
    return cls(**checked)


def _default(f: dataclasses.Field) -> Any:
    return f.default_factory() if f.default_factory is not dataclasses.MISSING else f.default


def _check_type(key: str, value: Any, default: Any) -> Any:
    if isinstance(default, bool) or default is None:
        ok = isinstance(value, type(default))
    elif isinstance(default, float):
        ok = isinstance(value, (int, float)) and not isinstance(value, bool)
        value = float(value) if ok else value
    elif isinstance(default, int):
        ok = isinstance(value, int) and not isinstance(value, bool)
    elif isinstance(default, tuple):
        item = type(default[0]) if default else str
        ok = isinstance(value, list) and all(isinstance(v, item) and not isinstance(v, bool) for v in value)
        value = tuple(value) if ok else value
        if ok and not value:
            raise PresetError(f"{key} = [] is empty; give at least one {item.__name__}")
    elif isinstance(default, dict):
        ok = isinstance(value, Mapping)
        value = dict(value) if ok else value
    else:
        ok = isinstance(value, type(default))
    if not ok:
        raise PresetError(f"{key} = {value!r} has the wrong type; expected {_describe(default)}")
    return value


def _describe(default: Any) -> str:
    if isinstance(default, tuple):
        return f"a list of {type(default[0]).__name__ if default else 'str'}"
    if isinstance(default, dict):
        return "a table"
    return type(default).__name__


def _check_choices(preset: Preset) -> None:
    def within(key: str, values: Sequence[str], allowed: Sequence[str]) -> None:
        bad = [v for v in values if v not in allowed]
        if bad:
            raise PresetError(f"{key} = {list(values)!r}: {bad} not allowed; expected some of {list(allowed)}")

    within("train.variants", preset.train.variants, TRAINED_VARIANTS)
    within("evaluate.model", (preset.evaluate.model,), ("best", "last"))
    within("evaluate.baselines", preset.evaluate.baselines, BASELINES)
    within("evaluate.ablation_splits", preset.evaluate.ablation_splits, SPLITS)
    within("demos.demonstrator", (preset.demos.demonstrator,), DEMONSTRATORS)
    if preset.pretrain.dagger_rounds and preset.demos.demonstrator == "expert":
        raise PresetError(f"pretrain.dagger_rounds = {preset.pretrain.dagger_rounds} needs a demonstrator that can "
                          "label any state; SUMO's driver ('expert') labels only its own episodes: set "
                          f"demos.demonstrator to one of {list(DEMONSTRATORS[1:])} or dagger_rounds = 0")
    if preset.pretrain.dagger_rounds and preset.pretrain.context_length != 1:
        raise PresetError(f"pretrain.dagger_rounds = {preset.pretrain.dagger_rounds} with pretrain.context_length = "
                          f"{preset.pretrain.context_length}: DAgger rollouts record one (N, F) observation per step "
                          "and run the clone on it, so they need context_length = 1")
    if not preset.train.margin > 0:
        raise PresetError(f"train.margin = {preset.train.margin!r} is out of range; expected > 0")
    within("transfer.methods", preset.transfer.methods, (*TRAINED_VARIANTS, *BASELINES, "bc"))
    if "drl_gpt" not in preset.train.variants:
        raise PresetError(f"train.variants = {list(preset.train.variants)!r} lacks 'drl_gpt', the method reproduced")
    if "expert" not in preset.evaluate.baselines:
        raise PresetError("evaluate.baselines must include 'expert': ADE/FDE are measured against its trajectories")
    train = preset.train
    for key in ("eval_every", "checkpoint_every"):
        if getattr(train, key) % train.n_envs:
            raise PresetError(f"train.{key} = {getattr(train, key)} must be a multiple of train.n_envs = "
                              f"{train.n_envs} (each vector step is n_envs env steps)")
    if train.checkpoint_every % train.eval_every:
        raise PresetError(f"train.checkpoint_every = {train.checkpoint_every} must be a multiple of "
                          f"train.eval_every = {train.eval_every} (a resumed run keeps the evaluation grid)")
    from stable_baselines3 import DQN

    taken = set(inspect.signature(DQN.__init__).parameters) - {"self", "policy", "env", "seed"}
    for table in ("common", "finetune", "scratch"):
        unknown = set(getattr(train, table)) - taken
        if unknown:
            raise PresetError(f"train.{table} has key(s) {sorted(unknown)} that stable_baselines3.DQN does not take")
    for setting, overrides in preset.transfer.settings.items():
        if not isinstance(overrides, Mapping):
            raise PresetError(f"transfer.settings.{setting} = {overrides!r} must be a table of env overrides")
        try:
            IntersectionConfig.from_dict(preset.env).updated(overrides)
        except ConfigError as error:
            raise PresetError(f"transfer.settings.{setting}: {error}") from error


def _apply_override(data: dict, override: str) -> None:
    key, sep, raw = override.partition("=")
    parts = key.strip().split(".")
    if not sep or not all(parts):
        raise PresetError(f"override {override!r} is not of the form section.key=value")
    try:
        value = tomllib.loads(f"value = {raw.strip()}")["value"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()  # a bare word: a string
    node = data
    for part in parts[:-1]:
        node = node.setdefault(part, {})
        if not isinstance(node, dict):
            raise PresetError(f"override {override!r}: {part!r} is not a table")
    node[parts[-1]] = value
