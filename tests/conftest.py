"""Shared test helpers."""

from __future__ import annotations

import gymnasium as gym

import intersection_gym  # noqa: F401 - registers the env


def run_episode(env: gym.Env, action: int | None = None, seed: int = 0, policy=None):
    """Run one episode with a constant ``action`` (or ``policy(obs) -> action``); return the step records."""
    obs, info = env.reset(seed=seed)
    records = [(obs, 0.0, False, False, info)]
    while True:
        chosen = policy(obs) if policy is not None else action
        obs, reward, terminated, truncated, info = env.step(chosen)
        records.append((obs, reward, terminated, truncated, info))
        if terminated or truncated:
            return records


def outcome_rates(env: gym.Env, action: int, seeds: range) -> dict[str, float]:
    counts = {"success": 0, "collision": 0, "timeout": 0}
    for seed in seeds:
        counts[run_episode(env, action, seed)[-1][4]["episode_summary"]["outcome"]] += 1
    return {k: v / len(seeds) for k, v in counts.items()}
