"""DQN training throughput on UnsignalisedIntersection-v0: env steps per second of ``DQN.learn`` (env stepping,
replay sampling and gradient steps together) for SB3's MlpPolicy and for GPTQPolicy at several sizes and
histories, and the replay memory per transition of each observation shape.

    python benchmarks/training_throughput.py [--steps 2000] [--rounds 3] [--threads 1] [--cases mlp,d64k1] [--compile]
        [--baseline DIR] [--batch-size 32]

Histories (K > 1) train with :class:`sb3_gpt.HistoryReplayBuffer` (one step stored per observation) unless the case
says "SB3 ReplayBuffer". Each round runs every case once (a fresh model and env each time, as libsumo runs one
simulation per process); a row shows the median over rounds, so that a change in the machine's load affects all
cases alike. ``--compile`` also runs each GPTQPolicy case with ``GPTQPolicy(torch_compile=True)``, the
compilation in the warm-up, which is timed apart. ``--baseline DIR`` also runs the GPTQPolicy cases with another
version of the package (DIR holds its ``sb3_gpt`` folder, as for ``benchmarks/gpt_train_step.py``), with SB3's
``ReplayBuffer``. Compare rows of one run (these machines are
shared and noisy).
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces
from stable_baselines3 import DQN
from stable_baselines3.common.buffers import ReplayBuffer

import intersection_gym  # noqa: F401
import sb3_gpt  # noqa: F401 - registers "GPTQPolicy"
from sb3_gpt import DQfD, HistoryReplayBuffer

CASES = {  # key: (name, policy, gpt_config overrides, history K, replay buffer class[, algorithm, policy kwargs])
    "mlp": ("MlpPolicy", "MlpPolicy", None, 1, None),
    "d64k1": ("GPTQPolicy d64 K1", "GPTQPolicy", {"d_model": 64}, 1, None),
    "d32k1": ("GPTQPolicy d32 K1", "GPTQPolicy", {"d_model": 32}, 1, None),
    "d64k4": ("GPTQPolicy d64 K4", "GPTQPolicy", {"d_model": 64}, 4, HistoryReplayBuffer),
    "d64k8": ("GPTQPolicy d64 K8", "GPTQPolicy", {"d_model": 64}, 8, HistoryReplayBuffer),
    "d64k8sb3": ("GPTQPolicy d64 K8, SB3 ReplayBuffer", "GPTQPolicy", {"d_model": 64}, 8, None),
    "d64k16": ("GPTQPolicy d64 K16", "GPTQPolicy", {"d_model": 64}, 16, HistoryReplayBuffer),
    # the fine-tuning loops: DQfD's (Double DQN target; no demonstrations, so no margin loss), and regularised
    # toward a frozen prior (sb3_gpt.prior_q) with a trainable backbone (a second, frozen one) or a frozen one
    "d64k8dqfd": ("GPTQPolicy d64 K8, DQfD loop", "GPTQPolicy", {"d_model": 64}, 8, HistoryReplayBuffer, DQfD, {}),
    "d64k8prior": ("GPTQPolicy d64 K8, regularised toward a prior", "GPTQPolicy", {"d_model": 64}, 8,
                   HistoryReplayBuffer, DQfD, {"prior_temperature": 0.3, "backbone_lr_scale": 0.1}),
    "d64k8priorfrozen": ("GPTQPolicy d64 K8, regularised toward a prior, frozen backbone", "GPTQPolicy",
                         {"d_model": 64}, 8, HistoryReplayBuffer, DQfD,
                         {"prior_temperature": 0.3, "freeze_backbone": True}),
    "d64k8priorfrozennocache": ("GPTQPolicy d64 K8, regularised toward a prior, frozen backbone, no feature cache",
                                "GPTQPolicy", {"d_model": 64}, 8, HistoryReplayBuffer, DQfD,
                                {"prior_temperature": 0.3, "freeze_backbone": True, "cache_features": False}),
}
DEFAULT_CASES = "mlp,d64k1,d32k1,d64k4,d64k8,d64k16"


def replay_bytes_per_transition(buffer: ReplayBuffer) -> float:
    """Bytes of every array the buffer holds, per transition it can keep."""
    arrays = [value for value in vars(buffer).values() if isinstance(value, np.ndarray)]
    return sum(a.nbytes for a in arrays) / (buffer.buffer_size * buffer.n_envs)


def memory_table(n: int, f: int) -> None:
    """Replay memory per transition by history K, for SB3's ReplayBuffer and HistoryReplayBuffer."""
    print("\n| K | SB3 ReplayBuffer bytes/transition | HistoryReplayBuffer bytes/transition | at 100k transitions |")
    print("| ---: | ---: | ---: | ---: |")
    for k in (1, 4, 8, 16):
        space = spaces.Box(-1.0, 1.0, (k, n, f), np.float32)
        plain = replay_bytes_per_transition(ReplayBuffer(100_000, space, spaces.Discrete(3), device="cpu"))
        history = replay_bytes_per_transition(HistoryReplayBuffer(100_000, space, spaces.Discrete(3), device="cpu"))
        print(f"| {k} | {plain:,.0f} | {history:,.0f} | {plain * 1e5 / 1e6:,.0f} MB vs {history * 1e5 / 1e6:,.0f} MB |")


def measure(key: str, variant: str | type, steps: int, batch_size: int = 32) -> tuple[float, float, float, int]:
    """Train one case: ``(env steps/s, warm-up seconds, replay bytes per transition, Q-network parameters)``.

    :param variant: ``"eager"``, ``"compiled"``, or the baseline's ``GPTQPolicy`` class
    """
    _, policy, gpt_config, history, buffer_class, *fine_tuning = CASES[key]
    algorithm, extra_kwargs = fine_tuning or (DQN, {})
    compiled = variant == "compiled"
    if not isinstance(variant, str):
        policy, buffer_class = variant, None
    env = gym.make("UnsignalisedIntersection-v0", history_length=history)
    n, f = env.observation_space.shape[-2:]
    policy_kwargs = None if gpt_config is None else {"gpt_config": {
        "n_entities": n, "n_features": f, "n_actions": 3, "context_length": history, **gpt_config}, **extra_kwargs}
    if compiled:
        policy_kwargs["torch_compile"] = True
        torch._dynamo.reset()  # each case compiles afresh, as in a process of its own (the disk cache stays)
    started = time.perf_counter()
    model = algorithm(policy, env, learning_starts=500, train_freq=4, batch_size=batch_size, buffer_size=10_000, seed=0,
                policy_kwargs=policy_kwargs, replay_buffer_class=buffer_class)
    model.learn(600)  # warm up: fill past learning_starts, first gradient steps (and compilation)
    warm_up = time.perf_counter() - started
    started = time.perf_counter()
    model.learn(steps, reset_num_timesteps=False)
    rate = steps / (time.perf_counter() - started)
    env.close()
    params = sum(p.numel() for p in model.q_net.parameters())
    return rate, warm_up, replay_bytes_per_transition(model.replay_buffer), params


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--batch-size", type=int, default=32, help="replay batch of every case (the presets': 128)")
    parser.add_argument("--cases", default=DEFAULT_CASES, help=f"comma-separated, of {', '.join(CASES)}")
    parser.add_argument("--compile", action="store_true", help="also run the GPTQPolicy cases compiled")
    parser.add_argument("--baseline", help="a directory with another version's sb3_gpt folder, run alongside")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    print("| case | env steps/s, median (rounds) | vs MlpPolicy | replay bytes/transition | params |")
    print("| --- | ---: | ---: | ---: | ---: |")
    gpt_cases = [key for key in args.cases.split(",") if CASES[key][1] == "GPTQPolicy"]
    runs = [(key, "eager") for key in args.cases.split(",")]
    if args.compile:
        runs += [(key, "compiled") for key in gpt_cases]
    if args.baseline:
        from gpt_train_step import import_baseline  # the script beside this one

        runs += [(key, "baseline") for key in gpt_cases]
        baseline = import_baseline(args.baseline)
    results: dict[tuple[str, str], list[tuple[float, float, float, int]]] = {run: [] for run in runs}
    for _ in range(args.rounds):
        for key, variant in runs:
            results[key, variant].append(measure(key, baseline if variant == "baseline" else variant, args.steps,
                                                 args.batch_size))
    mlp_rate = float(np.median([r[0] for r in results["mlp", "eager"]])) if ("mlp", "eager") in results else None
    for (key, variant), rows in results.items():
        rate = float(np.median([r[0] for r in rows]))
        name = CASES[key][0]
        if variant == "compiled":
            name += f", torch_compile (warm-up {np.median([r[1] for r in rows]):.0f} s)"
        elif variant == "baseline":
            name = f"baseline {name.replace(', SB3 ReplayBuffer', '')}, SB3 ReplayBuffer"
        ratio = f"{rate / mlp_rate:.0%}" if mlp_rate else "-"
        rounds = " / ".join(f"{r[0]:.0f}" for r in rows)
        print(f"| {name} | {rate:.0f} ({rounds}) | {ratio} | {rows[0][2]:,.0f} | {rows[0][3]:,} |", flush=True)
    env = gym.make("UnsignalisedIntersection-v0")
    memory_table(*env.observation_space.shape)
    env.close()


if __name__ == "__main__":
    main()
