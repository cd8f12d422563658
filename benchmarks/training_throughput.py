"""DQN training throughput on UnsignalisedIntersection-v0: env steps per second of ``DQN.learn`` (env stepping,
replay sampling and gradient steps together) for SB3's MlpPolicy and for GPTQPolicy at several sizes.

    python benchmarks/training_throughput.py [--steps 4000] [--threads 2]

Also prints replay memory per transition for each observation shape. Compare rows of one run (these machines
are shared and noisy).
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3 import DQN
from stable_baselines3.dqn.policies import DQNPolicy

import intersection_gym  # noqa: F401
import sb3_gpt  # noqa: F401 - registers "GPTQPolicy"
from sb3_gpt import GPTQPolicy

fast_mode_switch = GPTQPolicy.set_training_mode

SB3_MODE_SWITCH = "GPTQPolicy d64 K1, SB3's set_training_mode (before the issue-7 fix)"
CASES = [  # (name, policy, policy_kwargs, history K, train_freq)
    ("MlpPolicy", "MlpPolicy", {}, 1, 4),
    ("GPTQPolicy d64 K1", "GPTQPolicy", {"gpt_config": {"d_model": 64}}, 1, 4),
    (SB3_MODE_SWITCH, "GPTQPolicy", {"gpt_config": {"d_model": 64}}, 1, 4),
    ("GPTQPolicy d32 K1", "GPTQPolicy", {"gpt_config": {"d_model": 32}}, 1, 4),
    ("GPTQPolicy d64 K1 train_freq 8", "GPTQPolicy", {"gpt_config": {"d_model": 64}}, 1, 8),
    ("GPTQPolicy d64 K4", "GPTQPolicy", {"gpt_config": {"d_model": 64, "context_length": 4}}, 4, 4),
]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--steps", type=int, default=4000)
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    print("| case | train_freq | env steps/s | replay bytes/transition | params |")
    print("| --- | ---: | ---: | ---: | ---: |")
    for name, policy, policy_kwargs, history, train_freq in CASES:
        env = gym.make("UnsignalisedIntersection-v0", history_length=history)
        n, f = env.observation_space.shape[-2:]
        if "gpt_config" in policy_kwargs:
            policy_kwargs = {"gpt_config": {"n_entities": n, "n_features": f, "n_actions": 3,
                                            **policy_kwargs["gpt_config"]}}
        # the ablation of GPTQPolicy.set_training_mode: SB3's own, which walks every submodule on every call
        GPTQPolicy.set_training_mode = DQNPolicy.set_training_mode if name == SB3_MODE_SWITCH else fast_mode_switch
        model = DQN(policy, env, learning_starts=500, train_freq=train_freq, batch_size=32, buffer_size=10_000,
                    seed=0, policy_kwargs=policy_kwargs or None)
        model.learn(600)  # warm up: fill past learning_starts, first gradient steps
        started = time.perf_counter()
        model.learn(args.steps, reset_num_timesteps=False)
        rate = args.steps / (time.perf_counter() - started)
        replay = 2 * int(np.prod(env.observation_space.shape)) * 4  # obs + next_obs, float32
        params = sum(p.numel() for p in model.q_net.parameters())
        print(f"| {name} | {train_freq} | {rate:.0f} | {replay} | {params} |")
        env.close()


if __name__ == "__main__":
    main()
