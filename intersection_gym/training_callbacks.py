"""Stable-Baselines3 callbacks for training on this env: seeded evaluation and counting unsafe exploration."""

from __future__ import annotations

from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback, EvalCallback


class SeededEvalCallback(EvalCallback):
    """SB3's :class:`EvalCallback`, but every evaluation replays the same episodes: the eval env is re-seeded with
    ``eval_seed`` before each one, so success rates at different training steps are measured on the same
    scenarios (and ``evaluations_successes`` is comparable across runs). With ``evaluate_at_start`` it also
    evaluates before the first update (step 0: the initial, e.g. pretrained, policy). Pass ``log_path``: SB3 keeps
    ``evaluations_timesteps`` / ``evaluations_successes`` (and writes ``evaluations.npz``) only then.
    """

    def __init__(self, eval_env: Any, eval_seed: int, evaluate_at_start: bool = True, **kwargs: Any) -> None:
        super().__init__(eval_env, **kwargs)
        self.eval_seed = int(eval_seed)
        self.evaluate_at_start = evaluate_at_start

    def _on_training_start(self) -> None:
        super()._on_training_start()
        if self.evaluate_at_start and self.n_calls == 0:
            self._on_step()  # n_calls == 0 is a multiple of eval_freq: evaluates now

    def _on_step(self) -> bool:
        if self.eval_freq > 0 and self.n_calls % self.eval_freq == 0:
            self.eval_env.seed(self.eval_seed)
        return super()._on_step()


class EpisodeOutcomeCallback(BaseCallback):
    """Records, for every training episode that ends, the env step at which it ended and its outcome, so
    collisions during training (the paper's "unsafe exploration") can be plotted against env steps.

    Reads ``info["episode_summary"]`` (set by the env at an episode's last step). Results in
    :attr:`episodes`: a list of ``(num_timesteps, outcome)``; :attr:`collisions` counts collisions so far.
    """

    def __init__(self, verbose: int = 0) -> None:
        super().__init__(verbose)
        self.episodes: list[tuple[int, str]] = []

    @property
    def collisions(self) -> int:
        return sum(outcome == "collision" for _, outcome in self.episodes)

    def _on_step(self) -> bool:
        for info in self.locals.get("infos", []):
            summary = info.get("episode_summary")
            if summary is not None:
                self.episodes.append((self.num_timesteps, summary["outcome"]))
                self.logger.record("train/collisions", self.collisions)
        return True

    def collision_curve(self, steps: np.ndarray) -> np.ndarray:
        """Cumulative training collisions at each of ``steps``."""
        ends = np.array([t for t, outcome in self.episodes if outcome == "collision"], dtype=np.int64)
        return np.searchsorted(np.sort(ends), np.asarray(steps), side="right")
