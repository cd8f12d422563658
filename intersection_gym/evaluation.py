"""Evaluation of decision-makers on seeded episodes: the paper's Table 2 metrics (docs/reproduction.md, "Metrics").

:func:`evaluate_decision_maker` runs one episode per seed (``env.reset(seed=s)``) with any object that has SB3's
``predict`` and returns one record per episode: the env's ``info["episode_summary"]`` plus the seed, the ego's
trajectory (its position after reset and after every decision, for ADE/FDE against the expert), the actions and
the time each ``predict`` call took. :func:`summarise` turns records into rates and means, :func:`markdown_table`
into the table of ``docs/baselines.md``.

Seeds: :mod:`intersection_gym.scenario_seeds` (TRS for training and tuning, TES for reported results only).

The command line, ``intersection-gym evaluate``, is :mod:`intersection_gym.evaluation_cli`; several simulator
processes, :mod:`intersection_gym.parallel_evaluation` (which builds on this module, not the other way round).

``expert`` is the simulator's own driver as the ego (:class:`SimulatorDriverPolicy`, ``ego.control="simulator"``:
SUMO's driver, or highway-env's IDM on the highway backend; the actions are ignored).
"""

from __future__ import annotations

import csv
import io
import json
import math
import statistics
import time
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from tqdm import tqdm

import intersection_gym  # noqa: F401  (registers the env)
from intersection_gym import ENV_ID
from intersection_gym.actions import KEEP
from intersection_gym.atomic_files import json_safe, write_text
from intersection_gym.config import IntersectionConfig
from intersection_gym.methods import DEFAULT_NAMES, NAMES
from intersection_gym.methods import method as registered_method
from intersection_gym.renamed import renamed_attributes
from intersection_gym.rollout import rollout
from intersection_gym.scenario_seeds import TEST_SEEDS, TRAIN_SEEDS, TUNING_SEEDS  # noqa: F401  (re-exported)

OUTCOMES = ("success", "collision", "timeout")
EPISODE_COLUMNS = ("method", "seed", "outcome", "route", "travel_time", "decisions", "episode_return", "min_gap",
                   "mean_gap", "mean_speed", "sudden_brakes", "max_deceleration", "predict_ms_mean")


class SimulatorDriverPolicy:
    """The ``expert`` method of the evaluation tables: the env drives the ego with the simulator's own driver
    (:attr:`config_overrides`, ``ego.control="simulator"``); this ``predict`` returns a placeholder action the env
    ignores. Unlike the baselines, the expert uses privileged simulator knowledge (SUMO's junction logic sees every
    vehicle's plan). The same driver records demonstrations as
    :class:`~intersection_gym.data.expert.SimulatorDriverDemonstrator`.
    """

    config_overrides = {"ego": {"control": "simulator"}}

    def __init__(self, config: IntersectionConfig | None = None) -> None:
        self.config = config

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        obs = np.asarray(observation)
        single = self.config is None or obs.ndim == (2 if self.config.observation.history_length == 1 else 3)
        return (np.int64(KEEP) if single else np.full(len(obs), KEEP, dtype=np.int64)), state


# the old name, importable until it goes
__getattr__ = renamed_attributes(__name__, {"SumoDriver": "SimulatorDriverPolicy"}, globals())


METHODS = NAMES  # every name make_decision_maker takes (intersection_gym.methods.REGISTRY)
DEFAULT_METHODS = DEFAULT_NAMES  # what the command line evaluates without --methods


def method_config(method: str, env_config_or_overrides: IntersectionConfig | Mapping[str, Any] | None = None
                  ) -> IntersectionConfig:
    """The env config a method is evaluated under: the class's ``config_overrides`` on top (the expert switches the
    ego to the simulator's own driver)."""
    config = IntersectionConfig.coerce(env_config_or_overrides)
    overrides = getattr(registered_method(method).load(), "config_overrides", None)
    return config.updated(overrides) if overrides else config


def make_decision_maker(method: str, config: IntersectionConfig):
    """The decision-maker ``method`` (one of :data:`METHODS`) for an env built from ``config``."""
    return registered_method(method).load()(config)


def evaluate_decision_maker(policy: Any, env_config_or_overrides: IntersectionConfig | Mapping[str, Any] | None,
                            seeds: Iterable[int], *, progress: bool = True, desc: str | None = None) -> list[dict]:
    """Run one episode per seed with ``policy.predict`` (deterministic) and return one record per episode.

    :param policy: anything with SB3's ``predict(observation, state, episode_start, deterministic)``.
    :param env_config_or_overrides: an :class:`IntersectionConfig` or overrides as ``gym.make`` takes them.
    :param seeds: scenario seeds; episode ``i`` starts with ``env.reset(seed=seeds[i])``.
    :returns: per episode, ``info["episode_summary"]`` plus ``seed``, ``trajectory`` (ego positions, m, after
        reset and after each decision), ``speeds`` (m/s) and ``gaps`` (nearest-vehicle gap, m, ``inf`` on an
        empty road) at the same instants, ``actions``, ``predict_ms`` (per decision) and ``wall_time`` (s).
    """
    config = IntersectionConfig.coerce(env_config_or_overrides)
    env = gym.make(ENV_ID, config=config)
    try:
        return [_episode_record(env, policy, int(seed))
                for seed in tqdm(list(seeds), desc=desc, disable=not progress, unit="ep")]
    finally:
        env.close()


def rate_interval(successes: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """Wilson score interval of a rate ``successes / n`` (scipy's ``binomtest``): unlike ``p +- 1.96 se`` it stays
    inside [0, 1] and is not empty at 0 or n successes."""
    from scipy.stats import binomtest

    interval = binomtest(int(successes), int(n)).proportion_ci(confidence_level=confidence, method="wilson")
    return float(interval.low), float(interval.high)


def difference_interval(successes_a: int, n_a: int, successes_b: int, n_b: int,
                        confidence: float = 0.95) -> tuple[float, float]:
    """Interval of the difference of two independent rates ``a - b``: Newcombe's hybrid score interval (Newcombe,
    Statistics in Medicine 1998, method 10), built from the two Wilson intervals of :func:`rate_interval`. It keeps
    good coverage near 0 and 1, where the Wald interval ``d +- 1.96 se`` does not (collision rates of a few percent).
    """
    p_a, p_b = successes_a / n_a, successes_b / n_b
    low_a, high_a = rate_interval(successes_a, n_a, confidence)
    low_b, high_b = rate_interval(successes_b, n_b, confidence)
    difference = p_a - p_b
    return (difference - math.hypot(p_a - low_a, high_b - p_b),
            difference + math.hypot(high_a - p_a, p_b - low_b))


def summarise(records: Sequence[Mapping[str, Any]]) -> dict[str, float]:
    """Rates and means over episode records (as :func:`evaluate_decision_maker` returns them).

    Rates come with their standard error ``sqrt(p (1 - p) / n)`` and 95% Wilson interval (``*_ci95_low`` /
    ``*_ci95_high``); ``collisions_with_undetected_share``: of the collisions, the share whose other party the ego's
    sensors had not detected a second before (``nan`` without collisions); travel time is over successful episodes;
    ``sudden_brakes`` is the total count of decisions at or below the env's sudden-braking threshold; gaps average
    the per-episode minimum / mean gap over episodes that saw a vehicle. Latency and throughput appear when the
    records carry ``predict_ms`` / ``wall_time``.
    """
    n = len(records)
    if n == 0:
        raise ValueError("no episode records to summarise")
    out: dict[str, float] = {"episodes": n}
    for outcome in OUTCOMES:
        k = sum(r["outcome"] == outcome for r in records)
        p = k / n
        out[f"{outcome}_rate"] = p
        out[f"{outcome}_rate_se"] = math.sqrt(p * (1.0 - p) / n)
        out[f"{outcome}_rate_ci95_low"], out[f"{outcome}_rate_ci95_high"] = rate_interval(k, n)
    collisions = [r for r in records if r["outcome"] == "collision"]
    undetected = [r for r in collisions if r.get("collision_partner_detected_1s_before") is False]
    out["collisions_with_undetected_share"] = len(undetected) / len(collisions) if collisions else math.nan
    times = [float(r["travel_time"]) for r in records if r["outcome"] == "success"]
    out["travel_time_mean"] = statistics.fmean(times) if times else math.nan
    out["travel_time_std"] = statistics.pstdev(times) if len(times) > 1 else (0.0 if times else math.nan)
    out["sudden_brakes"] = int(sum(int(r["sudden_brakes"]) for r in records))
    for key in ("min_gap", "mean_gap"):  # None: an inf gap read back from results.json (JSON has no inf)
        finite = [float(r[key]) for r in records if r[key] is not None and math.isfinite(float(r[key]))]
        out[f"{key}_mean"] = statistics.fmean(finite) if finite else math.nan
    out["episode_return_mean"] = statistics.fmean(float(r["episode_return"]) for r in records)
    latencies = [ms for r in records for ms in r.get("predict_ms", ())]
    if latencies:
        out["predict_ms_p50"] = float(np.percentile(latencies, 50))
        out["predict_ms_p99"] = float(np.percentile(latencies, 99))
    walls = [float(r["wall_time"]) for r in records if "wall_time" in r]
    if walls:
        out["episodes_per_s"] = len(walls) / sum(walls)
    return out


TABLE_NOTE = ("rates: % ± standard error over the episodes, sqrt(p (1 - p) / n); travel time: mean ± standard "
              "deviation over the successful episodes")


def markdown_table(summaries: Mapping[str, Mapping[str, float]]) -> str:
    """The comparison table: one row per method (what its ``±`` mean: :data:`TABLE_NOTE`)."""
    rows = ["| method | episodes | success (% ± s.e.) | collision (% ± s.e.) | timeout (% ± s.e.) | "
            "travel time (s ± std) | sudden brakes | mean min gap (m) | predict p50 / p99 (ms) | episodes/s |",
            "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]

    def number(value: float | None, digits: int) -> str:  # "-" where there is nothing to average (no success, ...)
        return "-" if value is None or math.isnan(value) else f"{value:.{digits}f}"

    for method, s in summaries.items():
        rates = [f"{100 * s[f'{o}_rate']:.1f} ± {100 * s[f'{o}_rate_se']:.1f}" for o in OUTCOMES]
        latency = (f"{s['predict_ms_p50']:.3f} / {s['predict_ms_p99']:.3f}" if "predict_ms_p50" in s else "-")
        speed = f"{s['episodes_per_s']:.1f}" if "episodes_per_s" in s else "-"
        travel = number(s["travel_time_mean"], 2)
        if travel != "-":
            travel += f" ± {s['travel_time_std']:.2f}"
        rows.append(f"| {method} | {s['episodes']} | {' | '.join(rates)} | {travel} | {s['sudden_brakes']} | "
                    f"{number(s['min_gap_mean'], 2)} | {latency} | {speed} |")
    return "\n".join(rows)


def write_results(out_dir: Path | str, records: Mapping[str, Sequence[Mapping[str, Any]]],
                  summaries: Mapping[str, Mapping[str, float]], meta: Mapping[str, Any]) -> list[Path]:
    """Write ``episodes.csv`` (one row per episode), ``summary.csv`` (one per method) and ``results.json``
    (everything, trajectories included) into ``out_dir``, each through a temporary file and a rename."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    episodes = io.StringIO()
    writer = csv.DictWriter(episodes, fieldnames=EPISODE_COLUMNS, extrasaction="ignore", lineterminator="\n")
    writer.writeheader()
    for method, rows in records.items():
        for r in rows:
            ms = r.get("predict_ms") or [math.nan]
            writer.writerow({**r, "method": method, "predict_ms_mean": statistics.fmean(ms)})
    summary = io.StringIO()
    keys = sorted({k for s in summaries.values() for k in s})
    writer = csv.DictWriter(summary, fieldnames=["method", *keys], lineterminator="\n")
    writer.writeheader()
    for method, s in summaries.items():
        writer.writerow({"method": method, **s})
    payload = {"meta": dict(meta), "summaries": summaries, "episodes": records}
    paths = [out / "episodes.csv", out / "summary.csv", out / "results.json"]
    texts = [episodes.getvalue(), summary.getvalue(), json.dumps(json_safe(payload), indent=1)]
    for path, text in zip(paths, texts):
        write_text(path, text)
    return paths


# -- internals ------------------------------------------------------------------------------------------------------
def _episode_record(env: gym.Env, policy: Any, seed: int) -> dict:
    """One episode's record of :func:`evaluate_decision_maker`."""
    started = time.perf_counter()
    trajectory, speeds, gaps, actions, predict_ms = [], [], [], [], []
    state = None

    def act(observation: np.ndarray, first: bool) -> int:
        nonlocal state
        t0 = time.perf_counter()
        action, state = policy.predict(observation, state=state, episode_start=np.array([first]), deterministic=True)
        predict_ms.append((time.perf_counter() - t0) * 1e3)
        actions.append(int(np.asarray(action).reshape(-1)[0]))
        return actions[-1]

    def measure(info: dict) -> None:
        trajectory.append(info["position"].tolist())
        speeds.append(float(info["speed"]))
        gaps.append(float(info["nearest_gap"]))

    info = rollout(env, seed, act, on_reset=lambda _, info: measure(info), on_step=lambda step: measure(step.info))
    return {"seed": seed, **info["episode_summary"], "trajectory": trajectory, "speeds": speeds, "gaps": gaps,
            "actions": actions, "predict_ms": predict_ms, "wall_time": time.perf_counter() - started}


if __name__ == "__main__":
    raise SystemExit("the evaluation's command line is `intersection-gym evaluate` "
                     "(or python -m intersection_gym.evaluation_cli)")
