"""sb3_gpt.cloned_policy: SB3's predict contract for single observations and batches, in both layouts."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from gymnasium import spaces
from gymnasium.wrappers import FrameStackObservation
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor

from sb3_gpt import GPT, ClonedPolicy, GPTConfig

from .conftest import N_ACTIONS, N_ENTITIES, N_FEATURES, ToyEntityEnv, _random_observations


def _model(context_length: int) -> GPT:
    model = GPT(GPTConfig(N_ENTITIES, N_FEATURES, N_ACTIONS, context_length=context_length, d_model=16, n_heads=2))
    with torch.no_grad():  # spread the logits so that the greedy actions differ between observations
        for p in model.parameters():
            p.add_(0.3 * torch.randn_like(p))
    return model.eval()


def _greedy(model: GPT, batch: np.ndarray) -> np.ndarray:
    with torch.no_grad():
        return model(torch.from_numpy(batch))[:, -1].argmax(-1).numpy()


def _box(*shape: int) -> spaces.Box:
    return spaces.Box(-1.0, 1.0, shape, np.float32)


@pytest.mark.parametrize("context_length", [1, 3])
@pytest.mark.parametrize("history", [None, 1, 2])
def test_single_observations_and_batches_follow_the_observation_space(context_length: int, history: int | None):
    model = _model(context_length)
    space = _box(N_ENTITIES, N_FEATURES) if history is None else _box(history, N_ENTITIES, N_FEATURES)
    if history is not None and history > context_length:
        with pytest.raises(ValueError, match="K <= 1"):
            ClonedPolicy(model, space)
        return
    policy = ClonedPolicy(model, space)
    batch = _random_observations(np.random.default_rng(0), 16, history)
    expected = _greedy(model, batch)
    assert len(np.unique(expected)) > 1
    actions, state = policy.predict(batch)
    assert state is None and actions.shape == (16,)
    np.testing.assert_array_equal(actions, expected)
    single, _ = policy.predict(batch[3])
    assert np.shape(single) == () and single == expected[3]
    one, _ = policy.predict(batch[:1])  # a batch of one stays a batch
    assert one.shape == (1,) and one[0] == expected[0]


def test_without_a_space_the_layout_is_guessed_from_context_length() -> None:
    """The documented default: 3-d input is a batch of (N, F) steps for context_length 1, else one (K, N, F)."""
    rng = np.random.default_rng(1)
    steps, histories = _random_observations(rng, 5), _random_observations(rng, 5, 3)
    flat, stacked = ClonedPolicy(_model(1)), ClonedPolicy(_model(3))
    assert flat.predict(steps)[0].shape == (5,) and np.shape(flat.predict(steps[0])[0]) == ()
    assert stacked.predict(histories)[0].shape == (5,) and np.shape(stacked.predict(histories[0])[0]) == ()
    assert np.shape(stacked.predict(steps[0])[0]) == ()  # (N, F) is always one observation


def test_observations_of_another_shape_are_refused() -> None:
    policy = ClonedPolicy(_model(3), _box(N_ENTITIES, N_FEATURES))
    with pytest.raises(ValueError, match=r"shape \(2, 3, 4, 5\).*\(4, 5\) or a batch \(B, 4, 5\)"):
        policy.predict(np.zeros((2, 3, N_ENTITIES, N_FEATURES), np.float32))
    with pytest.raises(ValueError, match=r"expects observations Box\(4, 5\).*got Box\(4, 6\)"):
        ClonedPolicy(_model(3), _box(N_ENTITIES, 6))


@pytest.mark.parametrize(("context_length", "history", "n_envs"), [(3, None, 1), (3, None, 3), (3, 2, 1), (3, 3, 2),
                                                                    (1, None, 2), (1, 1, 1)])
def test_evaluate_policy_accepts_it(context_length: int, history: int | None, n_envs: int) -> None:
    def make() -> Monitor:
        env = ToyEntityEnv(max_steps=5)
        return Monitor(env if history is None else FrameStackObservation(env, history, padding_type="reset"))

    env = make_vec_env(make, n_envs=n_envs)
    policy = ClonedPolicy(_model(context_length), env.observation_space)
    rewards, lengths = evaluate_policy(policy, env, n_eval_episodes=2 * n_envs, return_episode_rewards=True)
    assert lengths == [5] * (2 * n_envs) and all(0 <= r <= 5 for r in rewards)
