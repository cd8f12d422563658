"""intersection_gym.rollout: reset, then step until the episode ends, with the hooks in order."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from intersection_gym.rollout import Step, rollout


class CountingEnv(gym.Env):
    """Observation: the step count; terminates after ``length`` steps, or is truncated there."""

    observation_space = gym.spaces.Box(0, 100, shape=(1,))
    action_space = gym.spaces.Discrete(3)

    def __init__(self, length: int, truncate: bool = False) -> None:
        self.length, self.truncate, self.t, self.seeds = length, truncate, 0, []

    def reset(self, *, seed=None, options=None):
        self.seeds.append(seed)
        self.t = 0
        return np.array([0.0]), {"t": 0}

    def step(self, action):
        self.t += 1
        done = self.t == self.length
        info = {"t": self.t, **({"episode_summary": {"outcome": "done"}} if done else {})}
        return np.array([float(self.t)]), float(action), done and not self.truncate, done and self.truncate, info


@pytest.mark.parametrize("truncate", [False, True])
def test_one_episode_with_its_hooks_in_order(truncate):
    env, calls = CountingEnv(3, truncate), []
    info = rollout(env, 7, lambda observation, first: calls.append(("act", float(observation[0]), first)) or 2,
                   on_reset=lambda observation, info: calls.append(("reset", info["t"])),
                   on_step=lambda step: calls.append(("step", step.action, step.info["t"], step.reward)))
    assert env.seeds == [7]
    assert info == {"t": 3, "episode_summary": {"outcome": "done"}}  # the last step's info
    assert calls == [("reset", 0), ("act", 0.0, True), ("step", 2, 1, 2.0), ("act", 1.0, False), ("step", 2, 2, 2.0),
                     ("act", 2.0, False), ("step", 2, 3, 2.0)]


def test_a_step_carries_what_the_env_returned():
    steps: list[Step] = []
    rollout(CountingEnv(1, truncate=True), 0, lambda observation, first: 1, on_step=steps.append)
    (step,) = steps
    assert (step.action, step.observation.tolist(), step.reward, step.terminated, step.truncated) == \
        (1, [1.0], 1.0, False, True)
