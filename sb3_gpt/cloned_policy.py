"""A behaviour-cloned GPT as a decision-maker: SB3's ``predict`` interface without DQN."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from sb3_gpt.model import GPT


class ClonedPolicy:
    """Greedy action of a pretrained :class:`~sb3_gpt.model.GPT` at the last step of its input.

    ``predict`` takes one observation ``(N, F)`` / ``(K, N, F)`` or a batch of them (as SB3's ``predict``), so
    ``evaluate_policy`` and :func:`intersection_gym.evaluation.evaluate_decision_maker` accept it.
    """

    def __init__(self, model: GPT) -> None:
        self.model = model.eval()
        self._single_ndim = 2 if model.config.context_length == 1 else 3

    @torch.no_grad()
    def predict(self, observation: Any, state: Any = None, episode_start: Any = None,
                deterministic: bool = True) -> tuple[np.ndarray, Any]:
        obs = torch.as_tensor(np.asarray(observation, dtype=np.float32))
        single = obs.ndim == self._single_ndim
        logits = self.model(obs[None] if single else obs)
        actions = logits[:, -1].argmax(-1).numpy()
        return (actions[0] if single else actions), state
