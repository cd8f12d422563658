"""One episode: ``env.reset(seed=...)``, then ``env.step`` until the episode terminates or is truncated.

:func:`rollout` is that loop, written once; the evaluation, the demonstrations (SUMO's driver, a baseline, DAgger's
rollouts), the demo and the report's clip call it and record what they need through its two hooks.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import gymnasium as gym


class Step(NamedTuple):
    """What one ``env.step(action)`` gave, with the action."""

    action: Any
    observation: Any
    reward: float
    terminated: bool
    truncated: bool
    info: dict[str, Any]


def rollout(env: gym.Env, seed: int, act: Callable[[Any, bool], Any],
            on_reset: Callable[[Any, dict[str, Any]], None] | None = None,
            on_step: Callable[[Step], None] | None = None) -> dict[str, Any]:
    """Play one episode of ``env`` from ``env.reset(seed=seed)`` until it terminates or is truncated.

    :param act: ``act(observation, first) -> action`` for ``env.step``; ``first`` is true at the episode's first
        decision (SB3's ``episode_start``)
    :param on_reset: called with the reset's ``(observation, info)``
    :param on_step: called with the :class:`Step` after every ``env.step``
    :return: the last step's ``info`` (the env puts the episode's summary in ``info["episode_summary"]``)
    """
    observation, info = env.reset(seed=seed)
    if on_reset is not None:
        on_reset(observation, info)
    first = True
    while True:
        action = act(observation, first)
        first = False
        observation, reward, terminated, truncated, info = env.step(action)
        if on_step is not None:
            on_step(Step(action, observation, reward, terminated, truncated, info))
        if terminated or truncated:
            return info
