"""Is DQN training bitwise reproducible on CPU? Train twice with the same seed and compare the Q-network weights.

    python benchmarks/dqn_determinism.py                       # DQN MlpPolicy, 500 steps, 1 and 2 torch threads
    python benchmarks/dqn_determinism.py --net-arch 256 256 --batch-size 256 --steps 1000
    python benchmarks/dqn_determinism.py --policy GPTQPolicy

Each training runs in a fresh process (``torch.set_num_threads`` is per process and must come first) on
``UnsignalisedIntersection-v0`` (SUMO, in-process) with ``DQN(..., seed=0)``; optionally with
``torch.use_deterministic_algorithms(True)``. Prints, per setting, the largest absolute difference between the two
runs' final ``q_net`` weights (0 means bitwise identical), and between the 1-thread and the 2-thread weights.
"""

from __future__ import annotations

import argparse
import itertools
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np


def train(args: argparse.Namespace) -> None:
    import torch

    torch.set_num_threads(args.threads)
    if args.deterministic:
        torch.use_deterministic_algorithms(True)
    import gymnasium as gym
    from stable_baselines3 import DQN

    import intersection_gym  # noqa: F401
    import sb3_gpt  # noqa: F401 - registers "GPTQPolicy"

    env = gym.make("UnsignalisedIntersection-v0", isolation="in_process")
    policy_kwargs = {"net_arch": args.net_arch} if args.net_arch and args.policy == "MlpPolicy" else None
    model = DQN(args.policy, env, seed=args.seed, learning_starts=100, train_freq=4, batch_size=args.batch_size,
                buffer_size=10_000, policy_kwargs=policy_kwargs, device="cpu", verbose=0)
    model.learn(args.steps)
    state = {name: tensor.detach().cpu().numpy() for name, tensor in model.q_net.state_dict().items()}
    np.savez(args.out, **state)
    env.close()


def run(args: argparse.Namespace, threads: int, deterministic: bool, out: Path) -> dict[str, np.ndarray]:
    command = [sys.executable, __file__, "--worker", "--threads", str(threads), "--steps", str(args.steps),
               "--seed", str(args.seed), "--policy", args.policy, "--batch-size", str(args.batch_size),
               "--out", str(out)]
    if args.net_arch:
        command += ["--net-arch", *map(str, args.net_arch)]
    if deterministic:
        command.append("--deterministic")
    subprocess.run(command, check=True)
    with np.load(out) as data:
        return dict(data)


def max_difference(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> float:
    return max(float(np.abs(a[k].astype(np.float64) - b[k]).max()) for k in a)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--steps", type=int, default=500)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--policy", default="MlpPolicy")
    parser.add_argument("--net-arch", type=int, nargs="*", default=None)
    parser.add_argument("--batch-size", type=int, default=32)
    parser.add_argument("--threads", type=int, default=1, help=argparse.SUPPRESS)
    parser.add_argument("--deterministic", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--out", type=Path, default=None, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.worker:
        train(args)
        return 0
    print(f"DQN {args.policy} net_arch={args.net_arch or 'default'} batch {args.batch_size}, {args.steps} steps, "
          f"seed {args.seed}; max |difference| of the final q_net weights")
    print("| torch threads | use_deterministic_algorithms | run 1 vs run 2 | vs 1 thread |")
    print("| ---: | --- | ---: | ---: |")
    with tempfile.TemporaryDirectory() as tmp:
        results = {}
        for threads, deterministic in itertools.product((1, 2), (False, True)):
            a = run(args, threads, deterministic, Path(tmp) / f"{threads}-{deterministic}-a.npz")
            b = run(args, threads, deterministic, Path(tmp) / f"{threads}-{deterministic}-b.npz")
            results[threads, deterministic] = a
            versus = max_difference(a, results[1, deterministic]) if threads > 1 else 0.0
            print(f"| {threads} | {deterministic} | {max_difference(a, b):.3g} | {versus:.3g} |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
