"""Shared test helpers."""

from __future__ import annotations

import os

# Under pytest-xdist (the README's test command, `-n 2`) each worker is a process of its own, one per core: one torch
# (OpenMP) thread each, in the worker and in the processes it starts, set before anything imports torch. With torch's
# default of one thread per core in each worker, the workers' spinning threads fight over the cores (the examples
# trained ~10x slower that way: tests/test_examples.py).
if "PYTEST_XDIST_WORKER" in os.environ:
    os.environ.setdefault("OMP_NUM_THREADS", "1")

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

import intersection_gym  # noqa: F401, E402 - registers the env


@pytest.fixture(autouse=True, scope="session")
def _sb3_logs_in_pytest_tmp(tmp_path_factory):
    """SB3's ``learn()`` without a logger of its own makes an empty tempdir/SB3-<time> folder per call; the tests'
    DQNs make theirs in pytest's temporary folder instead of the machine's."""
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("SB3_LOGDIR", str(tmp_path_factory.mktemp("sb3_logs")))
        yield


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


SCRIPTED_ACTIONS = [2, 2, 1, 0, 0, 1, 2, 2, 2, 1] * 10


def run_scripted(env: gym.Env, seed: int):
    """One episode with the fixed action sequence ``SCRIPTED_ACTIONS`` (cycled)."""
    step = iter(range(10_000))
    return run_episode(env, seed=seed, policy=lambda obs: SCRIPTED_ACTIONS[next(step) % len(SCRIPTED_ACTIONS)])


def assert_same_episode(a, b) -> None:
    """Two runs of :func:`run_episode` gave identical observations, rewards, flags and infos."""
    assert len(a) == len(b)
    for (obs_a, r_a, te_a, tr_a, info_a), (obs_b, r_b, te_b, tr_b, info_b) in zip(a, b):
        np.testing.assert_array_equal(obs_a, obs_b)
        assert (r_a, te_a, tr_a) == (r_b, te_b, tr_b)
        assert info_a.keys() == info_b.keys()
        for key in info_a:
            np.testing.assert_equal(info_a[key], info_b[key])
