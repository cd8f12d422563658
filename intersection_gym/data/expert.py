"""The expert demonstrator and the collection of demonstrations.

The expert uses privileged simulator knowledge: SUMO's own driver model drives the ego (Krauss car following,
SUMO's right-of-way logic at the junction, the default speed mode 31 with its safety checks), through the env's
``ego.control="simulator"`` (on the highway backend highway-env's IDM drives instead). It does not look at the
observation; after every decision period the env labels what it did, ``info["expert_action"]``: the period's mean
acceleration discretised by :func:`intersection_gym.actions.discretise_acceleration`, the same rule the real-data
converters use. An episode of demonstration is then exactly what the agent's env records: observations
``(T+1, N, F)``, those labels ``(T,)``, the env's rewards, terminations, truncations and selected infos.

Seeds. Demonstrations come from the training scenario seeds (TRS, :data:`TRAIN_SEEDS` = 0 .. 699,999, from
:mod:`intersection_gym.scenario_seeds`); the evaluation's test scenarios (TES) start at :data:`TEST_SEED_START` =
1,000,000, so the two never share a scenario. :func:`collect` refuses seeds outside TRS unless asked
(``allow_test_seeds``, e.g. for expert reference trajectories in the test scenarios).

A label is not a command the agent can replay exactly: the expert's acceleration is continuous, the agent's three
commands are -3, 0 and +2 m/s^2. :func:`label_fit` measures the gap per step (the realised acceleration against
what the label's command would give from the same speed), :func:`replay` how an open-loop replay of the labels
in the agent-controlled env drifts from the expert. ``docs/datasets.md`` has the measured figures.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from tqdm.auto import tqdm

from intersection_gym import ENV_ID
from intersection_gym.actions import KEEP, action_accelerations, action_space
from intersection_gym.backends.base import BackendError
from intersection_gym.config import ConfigError, IntersectionConfig
from intersection_gym.data.dataset import INFO_KEYS, Episode, resolve_dataset_id, write_dataset
from intersection_gym.observation import observation_space
from intersection_gym.renamed import renamed_attributes
from intersection_gym.rollout import Step, rollout
from intersection_gym.scenario_seeds import TEST_SEEDS, TRAIN_SEEDS

TEST_SEED_START = TEST_SEEDS.start
FAR_FROM_COMMAND = 0.5  # m/s^2: a step whose realised acceleration is further than this from its label's command
EXPERT_NAME = "sumo-driver"


class SimulatorDriverDemonstrator:
    """The simulator's own driver as the demonstrator that records demonstrations (privileged: it sees the
    simulator, not the observation). The same driver as an evaluated method is
    :class:`~intersection_gym.evaluation.SimulatorDriverPolicy`.

    :param config: an :class:`~intersection_gym.config.IntersectionConfig` or nested mapping; ``overrides`` as for
        ``gym.make``. ``ego.control`` is set to ``"simulator"`` (asking for ``"agent"`` raises); observations are stored
        per step, so ``observation.history_length`` must be 1 (the pretraining builds histories itself).
    """

    name = EXPERT_NAME

    def __init__(self, config: IntersectionConfig | Mapping[str, Any] | None = None, **overrides: Any) -> None:
        base = IntersectionConfig.coerce(config)
        if _asks_for_agent(config, overrides):
            raise ConfigError("the expert drives with ego.control='simulator'; leave ego.control out of its config")
        self.config = base.updated(overrides).updated({"ego": {"control": "simulator"}})
        if self.config.observation.history_length != 1:
            raise ConfigError(f"observation.history_length = {self.config.observation.history_length}: "
                              "demonstrations store one (N, F) observation per step; use 1")

    def make_env(self) -> gym.Env:
        """The env the simulator's driver drives (``ego.control="simulator"``; actions passed to ``step`` are
        ignored)."""
        return gym.make(ENV_ID, config=self.config)

    def predict(self, observation: np.ndarray, state: Any = None, episode_start: Any = None,
                deterministic: bool = True) -> tuple[np.ndarray, Any]:
        """SB3's interface, so ``evaluate_policy(expert, expert.make_env())`` measures the expert. The returned
        action is a placeholder (``keep``): in the expert's env the simulator drives and the action is ignored; the
        label of what the expert did appears afterwards in ``info["expert_action"]``."""
        batch = np.asarray(observation).ndim > 2
        action = np.full(len(observation), KEEP) if batch else np.array(KEEP)
        return action, state

    def demonstrate(self, env: gym.Env, seed: int) -> tuple[Episode, dict[str, Any]]:
        """Run one episode of ``env`` (from :meth:`make_env`) from ``reset(seed=seed)``.

        :return: the episode (its ``metadata``: outcome, route, travel time, return) and the env's episode summary
        """
        return record_episode(env, seed, act=lambda obs, first: KEEP, label=lambda action, info: info["expert_action"])


def record_episode(env: gym.Env, seed: int, act: Callable[[np.ndarray, bool], int],
                   label: Callable[[int, dict[str, Any]], int] | None = None) -> tuple[Episode, dict[str, Any]]:
    """One episode of ``env`` from ``reset(seed=seed)`` as a demonstration in the dataset format.

    :param act: ``act(observation, first_decision_of_the_episode) -> action`` passed to ``env.step``.
    :param label: the action stored for a step, from the action taken and the step's ``info``; default: the action
        taken (a demonstrator that acts through the agent's actions, e.g. a baseline's ``predict``). The simulator's
        driver labels with ``info["expert_action"]`` instead (its env ignores the action).
    :return: the episode (its ``metadata``: outcome, route, travel time, return) and the env's episode summary
    """
    observations, actions, rewards, terminations, truncations = [], [], [], [], []
    infos: dict[str, list] = {key: [] for key in INFO_KEYS}

    def record(observation: np.ndarray, info: dict[str, Any]) -> None:
        observations.append(observation)
        for key in INFO_KEYS:
            infos[key].append(_info_value(info, key))

    def record_step(step: Step) -> None:
        record(step.observation, step.info)
        actions.append(step.action if label is None else label(step.action, step.info))
        rewards.append(step.reward)
        terminations.append(step.terminated)
        truncations.append(step.truncated)

    info = rollout(env, seed, lambda observation, first: int(act(observation, first)), record, record_step)
    summary = info["episode_summary"]
    episode = Episode(
        observations=np.stack(observations).astype(np.float32), actions=np.asarray(actions, dtype=np.int64),
        rewards=np.asarray(rewards, dtype=np.float64), terminations=np.asarray(terminations, dtype=bool),
        truncations=np.asarray(truncations, dtype=bool), infos={k: np.asarray(v) for k, v in infos.items()},
        seed=int(seed), group=f"seed:{seed}",
        metadata={"outcome": summary["outcome"], "route": summary["route"],
                  "travel_time": float(summary["travel_time"]), "episode_return": float(summary["episode_return"])})
    return episode, summary


@dataclass
class CollectionReport:
    """What :func:`collect` did and measured.

    :param outcomes: counts over every seed run (``success``, ``collision``, ``timeout``, ``error``).
    :param travel_time: seconds from insertion to arrival over successful episodes: mean, std, median, p95, max.
    :param label_fit: :func:`label_fit` over the kept episodes.
    :param replay: :func:`replay` aggregated over the first ``replay`` kept episodes (empty if none replayed).
    """

    path: str | None
    episodes: int
    seeds_tried: int
    first_seed: int
    last_seed: int
    outcomes: dict[str, int]
    rates: dict[str, float]
    travel_time: dict[str, float]
    travel_time_by_route: dict[str, float]
    steps: int
    collection_seconds: float
    write_seconds: float
    label_fit: dict[str, Any]
    replay: dict[str, Any] = field(default_factory=dict)
    failed_seeds: dict[str, str] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def collect(
    episodes: int,
    out: str | Path | None,
    *,
    first_seed: int = 0,
    keep_failures: bool = False,
    config: IntersectionConfig | Mapping[str, Any] | None = None,
    overrides: Mapping[str, Any] | None = None,
    max_seeds: int | None = None,
    allow_test_seeds: bool = False,
    replay_episodes: int = 0,
    progress: bool = True,
    overwrite: bool = False,
    dataset_id: str | None = None,
    split_seed: int = 0,
    command: str | None = None,
) -> CollectionReport:
    """Collect ``episodes`` demonstrations of SUMO's driver on successive seeds from ``first_seed``.

    :param episodes: episodes to keep (successful ones only, unless ``keep_failures``).
    :param out: dataset directory (see :func:`~intersection_gym.data.dataset.write_dataset`); ``None`` writes nothing.
    :param config: env config (mapping or :class:`IntersectionConfig`); ``overrides`` on top of it, as for
        ``gym.make``. Both go, resolved, into the dataset's metadata.
    :param max_seeds: give up after this many seeds (default ``2 * episodes + 100``).
    :param allow_test_seeds: permit seeds outside :data:`TRAIN_SEEDS` (e.g. the TES from :data:`TEST_SEED_START`).
    :param replay_episodes: replay this many kept episodes' labels open-loop in the agent-controlled env
        (:func:`replay`) and report the drift.
    :param command: how the collection was started, for the metadata.
    :return: the report (also stored in the dataset's metadata under ``figures``)
    """
    if episodes < 1:
        raise ValueError(f"episodes = {episodes!r}; expected >= 1")
    if first_seed < 0:
        raise ValueError(f"first_seed = {first_seed!r}; expected >= 0")
    if out is not None and Path(out).exists() and not overwrite:
        raise FileExistsError(f"{out} exists; choose another directory or pass overwrite=True")
    if out is not None:
        resolve_dataset_id(out, "sumo-expert", dataset_id)  # a bad id fails now, not after the collection
    max_seeds = 2 * episodes + 100 if max_seeds is None else max_seeds
    expert = SimulatorDriverDemonstrator(config, **dict(overrides or {}))
    kept: list[Episode] = []
    outcomes = {"success": 0, "collision": 0, "timeout": 0, "error": 0}
    failed: dict[str, str] = {}
    travel_times: dict[str, list[float]] = {"left": [], "straight": [], "right": []}
    seed = first_seed - 1
    env = expert.make_env()
    bar = tqdm(total=episodes, disable=not progress, desc="demonstrations", unit="episode")
    start = time.perf_counter()
    try:
        while len(kept) < episodes:
            seed += 1
            if seed - first_seed >= max_seeds:
                raise RuntimeError(f"only {len(kept)} of {episodes} episodes kept after {max_seeds} seeds "
                                   f"(outcomes {outcomes}); raise max_seeds or pass keep_failures")
            if seed not in TRAIN_SEEDS and not allow_test_seeds:
                raise ValueError(f"seed {seed} is not a training (TRS) seed {TRAIN_SEEDS.start}..{TRAIN_SEEDS.stop - 1}"
                                 f" (the evaluation's test seeds start at {TEST_SEED_START}); demonstrations use TRS "
                                 "seeds, or pass allow_test_seeds")
            try:
                episode, summary = expert.demonstrate(env, seed)
            except BackendError as error:
                outcomes["error"] += 1
                failed[str(seed)] = f"error: {error}"
                continue
            outcome = summary["outcome"]
            outcomes[outcome] += 1
            if outcome == "success":
                travel_times[summary["route"]].append(summary["travel_time"])
            else:
                failed[str(seed)] = outcome
            if outcome == "success" or keep_failures:
                kept.append(episode)
                bar.update()
            tried = seed - first_seed + 1
            bar.set_postfix(seeds=tried, success=f"{outcomes['success'] / tried:.3f}")
    finally:
        bar.close()
        env.close()
    collection_seconds = time.perf_counter() - start

    tried = seed - first_seed + 1
    successes = [t for times in travel_times.values() for t in times]
    fit = label_fit(kept, expert.config)
    replayed = replay(kept[:replay_episodes], expert.config) if replay_episodes > 0 else {}
    report = CollectionReport(
        path=None if out is None else str(out), episodes=len(kept), seeds_tried=tried, first_seed=first_seed,
        last_seed=seed, outcomes=outcomes, rates={k: v / tried for k, v in outcomes.items()},
        travel_time=_stats(successes),
        travel_time_by_route={route: float(np.mean(t)) if t else math.nan for route, t in travel_times.items()},
        steps=int(sum(len(e) for e in kept)), collection_seconds=collection_seconds, write_seconds=0.0,
        label_fit=fit, replay=replayed, failed_seeds=failed)
    if out is not None:
        start = time.perf_counter()
        write_dataset(
            out, kept, source="sumo-expert", observation_space=observation_space(expert.config),
            action_space=action_space(expert.config.action),
            env_config=expert.config.to_dict(), dataset_id=dataset_id, split_seed=split_seed, split_unit="seed",
            overwrite=overwrite,
            description="SUMO-driver demonstrations in UnsignalisedIntersection-v0",
            metadata={
                "algorithm": EXPERT_NAME,
                "expert": {"name": EXPERT_NAME, "privileged": True,
                           "description": "SUMO's own driver drives the ego (ego.control='simulator', speed mode 31: "
                                          "Krauss car following, SUMO's right-of-way logic); the label is the "
                                          "decision period's mean acceleration, discretised",
                           "label_rule": "intersection_gym.actions.discretise_acceleration",
                           "action_accelerations": action_accelerations(expert.config.action).tolist()},
                "seeds": {"train_range": [TRAIN_SEEDS.start, TRAIN_SEEDS.stop - 1], "test_start": TEST_SEED_START,
                          "first": first_seed, "last": seed, "tried": tried, "kept_episodes_seed": "per episode",
                          "failed": failed},
                "keep_failures": keep_failures,
                "command": command,
                "figures": {k: v for k, v in report.to_dict().items()
                            if k not in ("path", "failed_seeds", "write_seconds")},
            })
        report.write_seconds = time.perf_counter() - start
    return report


def label_fit(episodes: Sequence[Any], config: IntersectionConfig, far: float = FAR_FROM_COMMAND) -> dict[str, Any]:
    """How far the demonstrated labels are from accelerations the agent's commands can produce.

    Per step, the realised acceleration ``a = (v[t+1] - v[t]) / decision_period`` (from ``infos["speed"]``) is
    compared with what the label's command gives from the same speed, ``c = (clip(v[t] + a_label * dp, 0,
    max_speed) - v[t]) / dp`` (the agent's command, held for the period, within the speed limits).

    :param episodes: episodes with ``actions`` and ``infos["speed"]`` (:class:`Episode` or ``minari.EpisodeData``)
    :return: ``steps``; ``mean_abs_residual`` and ``p95_abs_residual`` (m/s^2); ``far_fraction``, the share of steps
        with ``|a - c| > far``; ``very_far_fraction`` (``> 2 * far``); per label: ``share``, ``far_fraction``,
        ``mean_realised``; ``arrival_keep_steps``: last steps of arrivals, labelled keep because the ego left the
        simulation (its speed no longer changes)
    """
    dp = config.simulation.decision_period
    table = action_accelerations(config.action)
    realised, commanded, labels, arrival_keep = [], [], [], 0
    for episode in episodes:
        speeds = np.asarray(episode.infos["speed"], dtype=np.float64)
        actions = np.asarray(episode.actions, dtype=np.int64)
        v0 = speeds[:-1]
        realised.append(np.diff(speeds) / dp)
        commanded.append((np.clip(v0 + table[actions] * dp, 0.0, config.ego.max_speed) - v0) / dp)
        labels.append(actions)
        if bool(np.asarray(episode.infos["is_success"])[-1]) and actions[-1] == KEEP and speeds[-1] == speeds[-2]:
            arrival_keep += 1
    if not labels:
        return {"steps": 0}
    a, c, lab = np.concatenate(realised), np.concatenate(commanded), np.concatenate(labels)
    residual = np.abs(a - c)
    per_label = {}
    names = ("decelerate", "keep", "accelerate", "hard_brake")
    for k in range(len(table)):
        mask = lab == k
        per_label[names[k]] = {
            "share": float(mask.mean()), "command": float(table[k]),
            "far_fraction": float((residual[mask] > far).mean()) if mask.any() else math.nan,
            "mean_realised": float(a[mask].mean()) if mask.any() else math.nan,
        }
    return {"steps": int(len(lab)), "far_threshold": far, "mean_abs_residual": float(residual.mean()),
            "p95_abs_residual": float(np.quantile(residual, 0.95)), "far_fraction": float((residual > far).mean()),
            "very_far_fraction": float((residual > 2 * far).mean()), "per_label": per_label,
            "arrival_keep_steps": arrival_keep}


def replay(episodes: Sequence[Any], config: IntersectionConfig) -> dict[str, Any]:
    """Replay each episode's labels open-loop, from the same seed, in the agent-controlled env.

    :param episodes: episodes with ``seed`` (from :meth:`SimulatorDriverDemonstrator.demonstrate`), ``actions`` and
        ``infos["position"]``
    :return: over the replays: ``episodes``; ``outcomes`` when the labels run out (``success``: arrived,
        ``collision``, ``timeout``, ``not_arrived``: still driving); ``ade``/``fde``: mean and max of the average
        and final distance (m) between the replayed and the expert's ego positions over their common steps;
        ``same_trajectory``: share replayed within 0.5 m of the expert throughout
    """
    agent_config = config.updated({"ego": {"control": "agent"}})
    env = gym.make(ENV_ID, config=agent_config)
    outcomes = {"success": 0, "collision": 0, "timeout": 0, "not_arrived": 0}
    ade, fde, close = [], [], 0
    try:
        for episode in episodes:
            _, info = env.reset(seed=int(episode.seed))
            positions = [info["position"]]
            outcome = "not_arrived"
            for action in np.asarray(episode.actions):
                _, _, terminated, truncated, info = env.step(int(action))
                positions.append(info["position"])
                if terminated or truncated:
                    outcome = info["episode_summary"]["outcome"]
                    break
            outcomes[outcome] += 1
            expert_positions = np.asarray(episode.infos["position"], dtype=np.float64)
            n = min(len(positions), len(expert_positions))
            errors = np.linalg.norm(np.asarray(positions[:n]) - expert_positions[:n], axis=1)
            ade.append(float(errors.mean()))
            fde.append(float(errors[-1]))
            close += bool(errors.max() <= 0.5)
    finally:
        env.close()
    count = len(ade)
    return {"episodes": count, "outcomes": outcomes,
            "rates": {k: v / count for k, v in outcomes.items()} if count else {},
            "ade_mean": float(np.mean(ade)) if ade else math.nan, "ade_max": float(np.max(ade)) if ade else math.nan,
            "fde_mean": float(np.mean(fde)) if fde else math.nan, "fde_max": float(np.max(fde)) if fde else math.nan,
            "same_trajectory": close / count if count else math.nan}


# the old name, importable until it goes
__getattr__ = renamed_attributes(__name__, {"SumoExpert": "SimulatorDriverDemonstrator"}, globals())


# -- internals ------------------------------------------------------------------------------------------------
def _asks_for_agent(config: Any, overrides: Mapping[str, Any]) -> bool:
    """Whether a mapping config or the overrides explicitly ask for ``ego.control='agent'``."""
    for source in (config if isinstance(config, Mapping) else {}, overrides):
        ego = source.get("ego", {})
        if source.get("control") == "agent" or (isinstance(ego, Mapping) and ego.get("control") == "agent"):
            return True
    return False


def _info_value(info: dict[str, Any], key: str) -> Any:
    value = info[key]
    return np.asarray(value, dtype=np.float64) if key == "position" else value


def _stats(values: Sequence[float]) -> dict[str, float]:
    if not values:
        return {"count": 0, "mean": math.nan, "std": math.nan, "median": math.nan, "p95": math.nan, "max": math.nan}
    v = np.asarray(values, dtype=np.float64)
    return {"count": int(len(v)), "mean": float(v.mean()), "std": float(v.std()), "median": float(np.median(v)),
            "p95": float(np.quantile(v, 0.95)), "max": float(v.max())}
