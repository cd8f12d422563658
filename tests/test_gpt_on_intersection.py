"""sb3_gpt on the real env: DQN with GPTQPolicy learns (briefly) with and without a checkpoint, (N,F) and (K,N,F)."""

import gymnasium as gym
import numpy as np
import pytest
import torch
from stable_baselines3 import DQN

import intersection_gym  # noqa: F401
import sb3_gpt  # noqa: F401 - registers "GPTQPolicy"
from sb3_gpt import GPT, GPTConfig, gpt_policy_kwargs, save_checkpoint


@pytest.mark.parametrize("history", [1, 3])
@pytest.mark.parametrize("pretrained", [False, True])
def test_dqn_gptq_policy_learns_on_the_env(tmp_path, history, pretrained):
    env = gym.make("UnsignalisedIntersection-v0", history_length=history)
    try:
        kwargs = {}
        if pretrained:
            torch.manual_seed(0)
            model = GPT(GPTConfig(n_entities=8, n_features=12, n_actions=3, context_length=history, d_model=32))
            checkpoint = save_checkpoint(model, tmp_path / "gpt", env.observation_space, env.action_space)
            kwargs = {"policy_kwargs": gpt_policy_kwargs(checkpoint)}
        agent = DQN("GPTQPolicy", env, learning_starts=50, train_freq=4, buffer_size=1_000, seed=0, **kwargs)
        if pretrained:  # before any update the greedy action is the checkpoint's
            obs = np.stack([env.observation_space.sample() for _ in range(32)])
            obs[..., 0, 0] = 1.0
            with torch.no_grad():
                expected = model(torch.as_tensor(obs))[:, -1].argmax(-1).numpy()
            np.testing.assert_array_equal(agent.predict(obs, deterministic=True)[0], expected)
        agent.learn(200)
        assert agent.num_timesteps == 200
        action, _ = agent.predict(env.reset(seed=0)[0], deterministic=True)
        assert env.action_space.contains(int(action))
    finally:
        env.close()
