"""Where the time goes: cProfile of the three hot paths, top functions by own time.

    python benchmarks/profile_hot_paths.py [--env-steps 3000] [--train-steps 3000] [--samples 2000]

1. env step (random actions, resets included): backend calls vs observation building;
2. ``DQN("GPTQPolicy").learn`` on the env: env stepping, action selection, gradient steps;
3. replay sampling of ``(K, N, F)`` observations (K = 4) from a filled buffer, batch 128.
"""

from __future__ import annotations

import argparse
import cProfile
import io
import pstats
import time

import gymnasium as gym
import numpy as np
import torch

import intersection_gym  # noqa: F401
import sb3_gpt  # noqa: F401


def profile(label: str, function, top: int = 14) -> None:
    profiler = cProfile.Profile()
    started = time.perf_counter()
    profiler.enable()
    function()
    profiler.disable()
    seconds = time.perf_counter() - started
    stream = io.StringIO()
    stats = pstats.Stats(profiler, stream=stream).sort_stats("tottime")
    stats.print_stats(top)
    lines = [line for line in stream.getvalue().splitlines() if line.strip()]
    start = next(i for i, line in enumerate(lines) if "ncalls" in line)
    print(f"\n## {label}: {seconds:.1f} s under the profiler\n")
    print("\n".join(lines[start:start + top + 1]))


def env_steps(n: int) -> None:
    env = gym.make("UnsignalisedIntersection-v0")
    rng = np.random.default_rng(0)
    env.reset(seed=0)
    for _ in range(n):
        _, _, terminated, truncated, _ = env.step(int(rng.integers(3)))
        if terminated or truncated:
            env.reset()
    env.close()


def dqn_learn(n: int) -> None:
    from stable_baselines3 import DQN

    env = gym.make("UnsignalisedIntersection-v0")
    model = DQN("GPTQPolicy", env, learning_starts=500, batch_size=128, train_freq=4, n_steps=3, seed=0,
                device="cpu")
    model.learn(n)
    env.close()


def replay_sampling(n: int) -> None:
    from stable_baselines3.common.buffers import ReplayBuffer

    space = gym.make("UnsignalisedIntersection-v0", history_length=4)
    obs_space, act_space = space.observation_space, space.action_space
    space.close()
    buffer = ReplayBuffer(50_000, obs_space, act_space, device="cpu")
    obs = np.zeros((1, *obs_space.shape), dtype=np.float32)
    for _ in range(50_000):
        buffer.add(obs, obs, np.array([[1]]), np.array([0.0]), np.array([False]), [{}])
    for _ in range(n):
        buffer.sample(128)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--env-steps", type=int, default=3000)
    parser.add_argument("--train-steps", type=int, default=3000)
    parser.add_argument("--samples", type=int, default=2000)
    args = parser.parse_args()
    torch.set_num_threads(1)
    profile(f"env step x {args.env_steps}", lambda: env_steps(args.env_steps))
    profile(f"DQN(GPTQPolicy).learn({args.train_steps})", lambda: dqn_learn(args.train_steps))
    profile(f"replay sampling (K=4, batch 128) x {args.samples}", lambda: replay_sampling(args.samples))


if __name__ == "__main__":
    main()
