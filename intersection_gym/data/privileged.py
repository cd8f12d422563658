"""A demonstrator that sees more than the learner: a baseline deciding from the full, exact view of the world.

Under partial observability (the ``occluded`` scenarios, docs/scenarios.md) a demonstrator that sees only what the
learner sees copies its own failures into the data: every collision with a vehicle hidden behind a corner becomes
a label. :class:`PrivilegedDemonstrator` wraps a classical decision-maker that decides from the observation the env
*would* give with full view (every vehicle within ``observation.range``, no buildings, noise or drop-outs), built
from the env's true world snapshot, while the episode is recorded through the env's own, partial observation. So
the labels are what a driver who saw everything would do, at the states the learner sees; it can label any state,
which DAgger needs (the clone's own rollouts, :func:`~intersection_gym.data.dagger.dagger`).

Privileged knowledge, by design: it reads ``env.unwrapped.snapshot``. It is for making demonstrations and for the
upper reference, never a baseline to compare with. Bind it to the env it labels before use (:meth:`bind`; the
functions of :mod:`~intersection_gym.data.dagger` do this for any demonstrator with a ``bind`` method).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from intersection_gym.config import IntersectionConfig
from intersection_gym.observation import ObservationBuilder

FULL_VIEW = {"perception_range": None, "occlusion": None, "occlusion_by_vehicles": False, "noise": {},
             "dropout": 0.0, "history_length": 1}


def full_view(config: IntersectionConfig) -> IntersectionConfig:
    """``config`` with every vehicle within ``observation.range`` seen exactly, one step at a time."""
    return config.updated({"observation": FULL_VIEW})


class PrivilegedDemonstrator:
    """``method`` (a name in :data:`intersection_gym.methods.REGISTRY`, e.g. ``"rbs"``) deciding from the full view of
    the env it is bound to; SB3's ``predict`` for one observation (the env's, which it ignores).

    :param method: the decision-maker that drives with full view.
    :param config: the env's config (partial observability and all); the decision-maker gets :func:`full_view` of it.
    """

    def __init__(self, method: str, config: IntersectionConfig) -> None:
        from intersection_gym.evaluation import make_decision_maker

        self.method = method
        self.full_config = full_view(config)
        self.policy = make_decision_maker(method, self.full_config)
        self._env: Any = None
        self._builder: ObservationBuilder | None = None

    def bind(self, env: gym.Env) -> None:
        """Label the states of ``env`` (a SUMO or highway env of the same scenario) from now on."""
        core = env.unwrapped
        if core.config.observation.range != self.full_config.observation.range:
            raise ValueError(f"the env's observation.range = {core.config.observation.range} differs from the "
                             f"demonstrator's {self.full_config.observation.range}: bind it to its own scenario's env")
        self._env = core
        self._builder = ObservationBuilder(self.full_config, core.geometry)

    def full_observation(self) -> np.ndarray:
        """The full-view ``(N, F)`` observation of the bound env's current state."""
        if self._env is None or self._env.snapshot is None:
            raise RuntimeError("PrivilegedDemonstrator: bind() it to an env and reset that env first")
        return self._builder.build(self._env.snapshot)

    def predict(self, observation: np.ndarray, state: Any = None, episode_start: np.ndarray | None = None,
                deterministic: bool = True) -> tuple[np.ndarray, Any]:
        """The wrapped decision-maker's action at the bound env's current state (one env: no batches)."""
        if self._env is None:
            raise RuntimeError("PrivilegedDemonstrator: bind() it to the env whose states it labels first")
        if np.ndim(observation) != len(self._env.observation_space.shape):
            raise ValueError(f"observation of shape {np.shape(observation)}: a PrivilegedDemonstrator labels one env's "
                             "current state, not a batch")
        return self.policy.predict(self.full_observation(), state, episode_start, deterministic)
