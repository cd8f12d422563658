"""Presets: every setting of a reproduction run, as a TOML file users can copy and edit.

The shipped presets live in ``intersection_gym/presets/`` (``quick``: minutes, CI; ``paper``: the full
experiment). :func:`load_preset` takes a shipped name or a path, applies ``--set section.key=value`` overrides and
validates everything before any stage starts: an unknown key, a wrong type, a value out of range (a float that is
not finite, more episodes than their seed range holds, a seed SB3 cannot take), an env override that
:class:`~intersection_gym.config.IntersectionConfig` refuses, a GPT that :class:`~sb3_gpt.GPTConfig` refuses or a
DQN argument that :class:`stable_baselines3.DQN` does not take (or takes with another type or range) raises
:class:`PresetError` naming the key, the value and what is allowed. ``docs/reproduction.md`` documents the keys.
"""

from __future__ import annotations

import dataclasses
import inspect
import json
import math
import sys
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

from intersection_gym.config import ConfigError, IntersectionConfig
from intersection_gym.data.dagger import default_max_seeds
from intersection_gym.methods import ACTING_NAMES, DEFAULT_NAMES, EXPERT, NAMES
from intersection_gym.offline_rl import ALGORITHMS as OFFLINE_ALGORITHMS
from intersection_gym.scenario_seeds import (
    DAGGER_FIRST_SEED,
    DAGGER_NO_ATTENTION_OFFSET,
    SELECTION_SEEDS,
    SPLIT_SEEDS,
    TEST_SEEDS,
    TRAIN_SEEDS,
    VALIDATION_SEEDS,
)

TRAINED_VARIANTS = ("drl_gpt", "gpt_scratch", "mlp")
SHORT_CONTEXT_PREFIX = "drl_gpt_k"  # + pretrain.ablation_context_length: DRL-GPT from the GPT with that context
BASELINES = NAMES  # what evaluate.baselines may name (intersection_gym.methods); DEFAULT_NAMES when left out
# SUMO's driver first, then the decision-makers that act through the agent's actions (and so can label any state)
DEMONSTRATORS = (*(name for name in NAMES if name not in ACTING_NAMES), *ACTING_NAMES)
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
    demonstrator: str = EXPERT
    privileged: bool = False  # a baseline demonstrator decides from the full view of the world (data/privileged.py)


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
    ablation_context_length: int = 0  # > 0: also a GPT with this context, cloned on the same data (gpt_k<K>/)
    attention_ablation: bool = True  # also the GPT without vehicle attention (gpt_no_attention/, bc_no_attention)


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
    huber_delta: float = 1.0
    common: dict = field(default_factory=dict)
    finetune: dict = field(default_factory=dict)
    scratch: dict = field(default_factory=dict)


@dataclass(frozen=True)
class EvaluateSection:
    episodes: int = 1000
    model: str = "best"
    splits: tuple[str, ...] = SPLITS  # where Table 2 (the baselines and DRL-GPT) is evaluated
    selection_episodes: int = 0  # > 0: "best" is chosen on this many fresh validation episodes (pipeline.stage_select)
    selection_candidates: int = 3  # ... among this many checkpoints, the best of the learning curve
    baselines: tuple[str, ...] = DEFAULT_NAMES
    ablation_splits: tuple[str, ...] = ("tes",)


@dataclass(frozen=True)
class TransferSection:
    episodes: int = 200
    methods: tuple[str, ...] = ("drl_gpt", "rbs")
    settings: dict = field(default_factory=dict)


@dataclass(frozen=True)
class OfflineSection:
    """Offline RL on the demonstrations (d3rlpy, an optional extra: ``pipeline.stage_offline``)."""

    algorithms: tuple[str, ...] = ()  # from offline_rl.ALGORITHMS ("cql", "bc"); empty: no offline-RL rows
    n_steps: int = 10_000  # gradient steps per policy
    seeds: tuple[int, ...] = ()  # one policy per algorithm and seed; empty: run.seeds


@dataclass(frozen=True)
class ReportSection:
    clip_frames: int = 8


SECTIONS: dict[str, type] = {
    "run": RunSection, "demos": DemosSection, "pretrain": PretrainSection, "train": TrainSection,
    "evaluate": EvaluateSection, "transfer": TransferSection, "offline": OfflineSection, "report": ReportSection,
}
_MINIMUM = {"run.workers": 1, "demos.episodes": 2, "pretrain.context_length": 1, "pretrain.d_model": 8,
            "pretrain.epochs": 1, "pretrain.batch_size": 1, "pretrain.dagger_rounds": 0, "pretrain.dagger_episodes": 1,
            "pretrain.dagger_epochs": 0, "pretrain.ablation_context_length": 0,
            "train.margin_weight": 0.0, "train.steps": 1, "train.n_envs": 1, "train.eval_every": 1,
            "train.eval_episodes": 1, "train.checkpoint_every": 1, "evaluate.episodes": 1, "transfer.episodes": 0,
            "evaluate.selection_episodes": 0, "evaluate.selection_candidates": 1, "offline.n_steps": 1,
            "report.clip_frames": 1}
_ABOVE = {"pretrain.lr": 0.0, "train.margin": 0.0, "train.huber_delta": 0.0}  # exclusive lower bounds
# episode counts are the first seeds of a fixed range (scenario_seeds.py): more than it holds cannot be run
# demonstrations may try default_max_seeds(episodes) = 2 x episodes + 100 TRS seeds from 0, below DAgger's seeds
_MAXIMUM = {"demos.episodes": ((DAGGER_FIRST_SEED - default_max_seeds(0)) // 2,
                               "the demonstrations may try 2 x episodes + 100 TRS seeds from 0, which must stay below "
                               f"the DAgger rollouts' seeds from {DAGGER_FIRST_SEED:,}"),
            "train.eval_episodes": (len(VALIDATION_SEEDS), "the validation seeds of the learning curve"),
            "evaluate.selection_episodes": (len(SELECTION_SEEDS), "the validation seeds of model selection"),
            "evaluate.episodes": (min(len(SPLIT_SEEDS[s]) for s in SPLITS), "the seeds of the smaller split, TES"),
            "transfer.episodes": (len(TEST_SEEDS), "the TES seeds of the transfer evaluation")}
SEED_LIMIT = 2**32  # numpy (and so SB3's set_random_seed) takes seeds 0 <= seed < 2**32
_MAY_BE_EMPTY = {"offline.algorithms", "offline.seeds"}  # lists whose empty default means "none" / "run.seeds"
_ITEM_TYPE = {"offline.seeds": int}  # the item type of lists whose default is empty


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
    offline: OfflineSection
    report: ReportSection

    def env_config(self, **section_overrides: Any) -> IntersectionConfig:
        """The env config of this preset, with more overrides on top (e.g. ``observation={"history_length": 4}``)."""
        return IntersectionConfig.from_dict(self.env).updated(section_overrides)

    @property
    def offline_seeds(self) -> tuple[int, ...]:
        """The seeds of the offline-RL policies: ``offline.seeds``, or ``run.seeds`` when it is empty."""
        return self.offline.seeds or self.run.seeds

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
        above = _ABOVE.get(f"{name}.{key}")
        if above is not None and not checked[key] > above:
            raise PresetError(f"{name}.{key} = {checked[key]!r} is out of range; expected > {above:g}")
        maximum, why = _MAXIMUM.get(f"{name}.{key}", (None, ""))
        if maximum is not None and checked[key] > maximum:
            raise PresetError(f"{name}.{key} = {value!r} is out of range; expected at most {maximum} ({why})")
    return cls(**checked)


def _default(f: dataclasses.Field) -> Any:
    return f.default_factory() if f.default_factory is not dataclasses.MISSING else f.default


def _check_type(key: str, value: Any, default: Any) -> Any:
    if isinstance(default, bool) or default is None:
        ok = isinstance(value, type(default))
    elif isinstance(default, float):
        ok = isinstance(value, (int, float)) and not isinstance(value, bool)
        value = float(value) if ok else value
        if ok and not math.isfinite(value):  # TOML has nan and inf; no setting means either (nan > 0 is False)
            raise PresetError(f"{key} = {value!r} is not finite; expected a finite number")
    elif isinstance(default, int):
        ok = isinstance(value, int) and not isinstance(value, bool)
    elif isinstance(default, tuple):
        item = _item_type(key, default)
        ok = isinstance(value, list) and all(isinstance(v, item) and not isinstance(v, bool) for v in value)
        value = tuple(value) if ok else value
        if ok and not value and key not in _MAY_BE_EMPTY:
            raise PresetError(f"{key} = [] is empty; give at least one {item.__name__}")
    elif isinstance(default, dict):
        ok = isinstance(value, Mapping)
        value = dict(value) if ok else value
    else:
        ok = isinstance(value, type(default))
    if not ok:
        raise PresetError(f"{key} = {value!r} has the wrong type; expected {_describe(key, default)}")
    return value


def _item_type(key: str, default: tuple) -> type:
    return type(default[0]) if default else _ITEM_TYPE.get(key, str)


def _describe(key: str, default: Any) -> str:
    if isinstance(default, tuple):
        return f"a list of {_item_type(key, default).__name__}"
    if isinstance(default, dict):
        return "a table"
    return type(default).__name__


def trained_variants(pretrain: PretrainSection) -> tuple[str, ...]:
    """The variants ``train.variants`` may name: :data:`TRAINED_VARIANTS`, and with
    ``pretrain.ablation_context_length = K`` DRL-GPT from the GPT of context ``K`` (``drl_gpt_k<K>``)."""
    short = pretrain.ablation_context_length
    return (*TRAINED_VARIANTS, f"{SHORT_CONTEXT_PREFIX}{short}") if short else TRAINED_VARIANTS


def is_finetuned(variant: str) -> bool:
    """Whether ``variant`` fine-tunes a pretrained GPT (``drl_gpt``, ``drl_gpt_k<K>``) rather than learning from
    scratch."""
    return variant == "drl_gpt" or variant.startswith(SHORT_CONTEXT_PREFIX)


def prior_temperature(preset: Preset) -> float:
    """The fine-tuned variants' ``prior_temperature`` (``sb3_gpt.prior_q``; 0: none). Only ``train.finetune`` can
    give it (the preset check refuses it in the other tables)."""
    return float(preset.train.finetune.get("policy_kwargs", {}).get("prior_temperature", 0))


def with_defaults(preset_dict: Mapping[str, Any]) -> dict[str, Any]:
    """A preset as :meth:`Preset.to_dict` gives it (e.g. read back from a run's ``preset.json``) with every key it
    lacks set to its default: a preset recorded before a key existed ran with that key's default."""
    data = json.loads(json.dumps(preset_dict))
    for name, cls in SECTIONS.items():
        if isinstance(data.get(name), dict):
            for f in dataclasses.fields(cls):
                data[name].setdefault(f.name, _default(f))
    return json.loads(json.dumps(data))  # tuples -> lists, as in a JSON file


def _check_choices(preset: Preset) -> None:
    def within(key: str, values: Sequence[str], allowed: Sequence[str]) -> None:
        bad = [v for v in values if v not in allowed]
        if bad:
            raise PresetError(f"{key} = {list(values)!r}: {bad} not allowed; expected some of {list(allowed)}")

    within("train.variants", preset.train.variants, trained_variants(preset.pretrain))
    short = preset.pretrain.ablation_context_length
    if short == preset.pretrain.context_length:
        raise PresetError(f"pretrain.ablation_context_length = {short} equals pretrain.context_length: the ablation "
                          "compares two context lengths; give another one, or 0 for none")
    within("evaluate.model", (preset.evaluate.model,), ("best", "last"))
    if preset.train.huber_delta != 1.0 and not (preset.train.margin_weight > 0 or prior_temperature(preset) > 0):
        raise PresetError(f"train.huber_delta = {preset.train.huber_delta!r} sets the TD loss of the runs "
                          "sb3_gpt.DQfD trains (train.margin_weight > 0, or a prior_temperature in "
                          "train.finetune.policy_kwargs); this preset has none, so it would change nothing")
    if preset.evaluate.selection_episodes and preset.evaluate.model != "best":
        raise PresetError(f"evaluate.selection_episodes = {preset.evaluate.selection_episodes} selects the best "
                          f"checkpoint, but evaluate.model = {preset.evaluate.model!r}: set model = \"best\" or "
                          "selection_episodes = 0")
    within("evaluate.baselines", preset.evaluate.baselines, BASELINES)
    within("evaluate.ablation_splits", preset.evaluate.ablation_splits, SPLITS)
    within("evaluate.splits", preset.evaluate.splits, SPLITS)
    if "tes" not in preset.evaluate.splits:
        raise PresetError(f"evaluate.splits = {list(preset.evaluate.splits)!r} lacks 'tes': the report's comparisons "
                          "and figures are on the test scenarios")
    within("demos.demonstrator", (preset.demos.demonstrator,), DEMONSTRATORS)
    if not isinstance(preset.pretrain.attention_ablation, bool):
        raise PresetError(f"pretrain.attention_ablation = {preset.pretrain.attention_ablation!r}; expected true or "
                          "false")
    if not isinstance(preset.demos.privileged, bool):
        raise PresetError(f"demos.privileged = {preset.demos.privileged!r}; expected true or false")
    acts = preset.demos.demonstrator in ACTING_NAMES
    if preset.demos.privileged and not acts:
        raise PresetError(f"demos.privileged = true is for a baseline demonstrator ({', '.join(ACTING_NAMES)}): "
                          f"SUMO's driver (`{EXPERT}`) already decides from the simulator's full state")
    if preset.pretrain.dagger_rounds and not acts:
        raise PresetError(f"pretrain.dagger_rounds = {preset.pretrain.dagger_rounds} needs a demonstrator that can "
                          f"label any state; SUMO's driver ('{EXPERT}') labels only its own episodes: set "
                          f"demos.demonstrator to one of {list(ACTING_NAMES)} or dagger_rounds = 0")
    within("transfer.methods", preset.transfer.methods, (*TRAINED_VARIANTS, *BASELINES, "bc"))
    if "drl_gpt" not in preset.train.variants:
        raise PresetError(f"train.variants = {list(preset.train.variants)!r} lacks 'drl_gpt', the method reproduced")
    if EXPERT not in preset.evaluate.baselines:
        raise PresetError(f"evaluate.baselines must include '{EXPERT}': ADE/FDE are measured against its trajectories")
    train = preset.train
    _check_seeds(preset)
    _check_offline(preset)
    _check_gpt(preset)
    _check_dagger_seeds(preset)
    for key in ("eval_every", "checkpoint_every"):
        if getattr(train, key) % train.n_envs:
            raise PresetError(f"train.{key} = {getattr(train, key)} must be a multiple of train.n_envs = "
                              f"{train.n_envs} (each vector step is n_envs env steps)")
    if train.checkpoint_every % train.eval_every:
        raise PresetError(f"train.checkpoint_every = {train.checkpoint_every} must be a multiple of "
                          f"train.eval_every = {train.eval_every} (a resumed run keeps the evaluation grid)")
    _check_dqn_arguments(train)
    for setting, overrides in preset.transfer.settings.items():
        if not isinstance(overrides, Mapping):
            raise PresetError(f"transfer.settings.{setting} = {overrides!r} must be a table of env overrides")
        try:
            IntersectionConfig.from_dict(preset.env).updated(overrides)
        except ConfigError as error:
            raise PresetError(f"transfer.settings.{setting}: {error}") from error


def _check_seeds(preset: Preset) -> None:
    seeds = preset.run.seeds
    # SB3 seeds numpy with the run's seed and, after a resume, with seed + the steps done (at most train.steps +
    # n_envs - 1, the last vector step's overshoot): all of them must stay below 2**32
    limit = SEED_LIMIT - preset.train.steps - preset.train.n_envs
    bad = [s for s in seeds if not 0 <= s <= limit]
    if bad:
        raise PresetError(f"run.seeds = {list(seeds)!r}: {bad} out of range; expected 0 <= seed <= {limit} (SB3 "
                          f"seeds numpy with up to seed + train.steps + train.n_envs - 1, which must be < 2**32)")
    repeated = sorted({s for s in seeds if seeds.count(s) > 1})
    if repeated:  # the runs of a seed share one folder: a repeat would train twice into it
        raise PresetError(f"run.seeds = {list(seeds)!r} repeats {repeated}; expected distinct seeds")


def _check_offline(preset: Preset) -> None:
    cfg = preset.offline
    bad = [a for a in cfg.algorithms if a not in OFFLINE_ALGORITHMS]
    if bad:
        raise PresetError(f"offline.algorithms = {list(cfg.algorithms)!r}: {bad} not allowed; expected some of "
                          f"{list(OFFLINE_ALGORITHMS)} (d3rlpy's DiscreteCQL, DiscreteBC), or [] for none")
    for key, values in (("algorithms", cfg.algorithms), ("seeds", cfg.seeds)):
        repeated = sorted({v for v in values if values.count(v) > 1})
        if repeated:  # an algorithm and seed name one folder, offline/<algorithm>_seed<k>/
            raise PresetError(f"offline.{key} = {list(values)!r} repeats {repeated}; expected distinct values")
    bad_seeds = [s for s in cfg.seeds if not 0 <= s < SEED_LIMIT]
    if bad_seeds:  # the offline training seeds numpy's global generator with it
        raise PresetError(f"offline.seeds = {list(cfg.seeds)!r}: {bad_seeds} out of range; expected 0 <= seed < "
                          "2**32 (numpy's seeds)")


def _check_gpt(preset: Preset) -> None:
    """Build the pretraining stage's :class:`~sb3_gpt.GPTConfig` now, so that its rules (e.g. ``d_model``
    divisible by the number of heads) refuse the preset before demonstrations are collected."""
    from intersection_gym.actions import action_space
    from intersection_gym.observation import observation_space
    from sb3_gpt import GPTConfig

    cfg = preset.pretrain
    try:
        env_config = preset.env_config(observation={"history_length": cfg.context_length})
    except ConfigError as error:  # e.g. more history than the env stacks
        raise PresetError(f"pretrain.context_length = {cfg.context_length} is refused by the env: {error}") from error
    obs_space = observation_space(env_config)
    try:  # the same arguments as pipeline.stage_pretrain (vehicle_attention does not change the rules)
        GPTConfig(n_entities=obs_space.shape[-2], n_features=obs_space.shape[-1],
                  n_actions=int(action_space(env_config.action).n), context_length=cfg.context_length,
                  d_model=cfg.d_model)
    except ValueError as error:
        raise PresetError(f"pretrain.d_model = {cfg.d_model} (with pretrain.context_length = {cfg.context_length})"
                          f" is refused by the GPT: {error}") from error


def _check_dagger_seeds(preset: Preset) -> None:
    cfg = preset.pretrain
    if not cfg.dagger_rounds:
        return
    # the GPT without vehicle attention rolls out from the higher first seed; every rollout seed must be a TRS one
    last = DAGGER_FIRST_SEED + DAGGER_NO_ATTENTION_OFFSET + cfg.dagger_rounds * cfg.dagger_episodes - 1
    if last >= TRAIN_SEEDS.stop:
        raise PresetError(f"pretrain.dagger_rounds x pretrain.dagger_episodes = {cfg.dagger_rounds} x "
                          f"{cfg.dagger_episodes} needs TRS seeds up to {last}; TRS ends at {TRAIN_SEEDS.stop - 1}: "
                          f"expected a product of at most "
                          f"{TRAIN_SEEDS.stop - DAGGER_FIRST_SEED - DAGGER_NO_ATTENTION_OFFSET}")


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def _is_train_freq(value: Any) -> bool:
    if _is_int(value):
        return value >= 1
    return (isinstance(value, list) and len(value) == 2 and _is_int(value[0]) and value[0] >= 1
            and value[1] in ("step", "episode"))


_Rule = tuple[Callable[[Any], bool], str]  # (accepts the value, what is expected)
# the DQN arguments a preset can give, checked here rather than by SB3 once pretraining is done (an argument a
# newer SB3 adds passes unchecked)
_DQN_ARGUMENTS: dict[str, _Rule] = {
    "learning_rate": (lambda v: _is_number(v) and v > 0, "a finite number > 0"),
    "buffer_size": (lambda v: _is_int(v) and v >= 1, "an int >= 1"),
    "learning_starts": (lambda v: _is_int(v) and v >= 0, "an int >= 0"),
    "batch_size": (lambda v: _is_int(v) and v >= 1, "an int >= 1"),
    "tau": (lambda v: _is_number(v) and 0 < v <= 1, "a finite number in (0, 1]"),
    "gamma": (lambda v: _is_number(v) and 0 <= v <= 1, "a finite number in [0, 1]"),
    "train_freq": (_is_train_freq, "an int >= 1 or [int >= 1, 'step' or 'episode']"),
    "gradient_steps": (lambda v: _is_int(v) and (v == -1 or v >= 1), "-1 or an int >= 1"),
    "n_steps": (lambda v: _is_int(v) and v >= 1, "an int >= 1"),
    "target_update_interval": (lambda v: _is_int(v) and v >= 1, "an int >= 1"),
    "exploration_fraction": (lambda v: _is_number(v) and 0 < v <= 1, "a finite number in (0, 1]"),
    "exploration_initial_eps": (lambda v: _is_number(v) and 0 <= v <= 1, "a finite number in [0, 1]"),
    "exploration_final_eps": (lambda v: _is_number(v) and 0 <= v <= 1, "a finite number in [0, 1]"),
    "max_grad_norm": (lambda v: _is_number(v) and v > 0, "a finite number > 0"),
    "stats_window_size": (lambda v: _is_int(v) and v >= 1, "an int >= 1"),
    "optimize_memory_usage": (lambda v: isinstance(v, bool), "true or false"),
    # the pipeline gives every run its own logger (SB3's statistics in the run folder's progress.csv)
    "tensorboard_log": (lambda v: False, "nothing: each run logs SB3's statistics to its folder's progress.csv"),
    "replay_buffer_kwargs": (lambda v: isinstance(v, Mapping), "a table"),
    "replay_buffer_class": (lambda v: False, "a class, which a preset cannot give: leave it out"),
    "policy_kwargs": (lambda v: isinstance(v, Mapping), "a table"),
}
_GPT_POLICY_ARGUMENTS: dict[str, _Rule] = {  # sb3_gpt.GPTQPolicy's numbers (it checks them only once built)
    "q_init_scale": (lambda v: _is_number(v) and v > 0, "a finite number > 0 (it keeps the greedy action)"),
    "q_init_offset": (_is_number, "a finite number"),
    "backbone_lr_scale": (lambda v: _is_number(v) and v >= 0, "a finite number >= 0"),
    "freeze_backbone": (lambda v: isinstance(v, bool), "true or false"),
    "prior_temperature": (lambda v: _is_number(v) and v >= 0, "a finite number >= 0"),
}
_SET_BY_PIPELINE = {"self", "policy", "env", "seed", "verbose", "device", "_init_setup_model"}


def _check_dqn_arguments(train: TrainSection) -> None:
    from stable_baselines3 import DQN
    from stable_baselines3.dqn.policies import DQNPolicy

    from sb3_gpt import GPTQPolicy

    parameters = set(inspect.signature(DQN.__init__).parameters)
    for table in ("common", "finetune", "scratch"):
        arguments = getattr(train, table)
        unknown = set(arguments) - parameters
        if unknown:
            raise PresetError(f"train.{table} has key(s) {sorted(unknown)} that stable_baselines3.DQN does not take")
        fixed = set(arguments) & _SET_BY_PIPELINE
        if fixed:
            raise PresetError(f"train.{table} has key(s) {sorted(fixed)} that the pipeline sets itself "
                              f"({sorted(_SET_BY_PIPELINE - {'self'})})")
        _check_rules(f"train.{table}", arguments, _DQN_ARGUMENTS, "stable_baselines3.DQN")
        _check_rules(f"train.{table}.policy_kwargs", arguments.get("policy_kwargs", {}), _GPT_POLICY_ARGUMENTS,
                     "sb3_gpt.GPTQPolicy")
        if table != "finetune" and arguments.get("policy_kwargs", {}).get("prior_temperature", 0):
            raise PresetError(f"train.{table}.policy_kwargs has prior_temperature, which regularises toward the "
                              "pretrained clone: only the fine-tuned variants have one; put it in "
                              "train.finetune.policy_kwargs")
    # a variant's policy_kwargs are its recipe's, else common's (the tables are merged one level deep)
    for variant in train.variants:
        recipe = "finetune" if is_finetuned(variant) else "scratch"
        table = recipe if "policy_kwargs" in getattr(train, recipe) else "common"
        policy = DQNPolicy if variant == "mlp" else GPTQPolicy  # "MlpPolicy" is DQNPolicy
        taken = set(inspect.signature(policy.__init__).parameters) - {"self", "observation_space", "action_space",
                                                                     "lr_schedule"}
        unknown = set(getattr(train, table).get("policy_kwargs", {})) - taken
        if unknown:
            raise PresetError(f"train.{table}.policy_kwargs has key(s) {sorted(unknown)} that the policy of "
                              f"{variant!r} ({policy.__name__}) does not take; it takes {sorted(taken)}")


def _check_rules(table: str, values: Mapping[str, Any], rules: Mapping[str, _Rule], owner: str) -> None:
    for key, value in values.items():
        accepts, expected = rules.get(key, (lambda v: True, ""))
        if not accepts(value):
            raise PresetError(f"{table}.{key} = {value!r} is refused by {owner}; expected {expected}")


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
