"""Milliseconds per behaviour-cloning step of ``sb3_gpt.pretrain``: its fused AdamW against the per-tensor one.

    python benchmarks/pretrain_step.py [--episodes 300] [--epochs 3] [--batch-size 256] [--histories 1,8]
        [--rounds 3] [--threads 1]

``pretrain`` builds ``torch.optim.AdamW(..., fused=True)``; the other case is the same call with ``fused`` off
(PyTorch's default on CPU, what ``pretrain`` did before), obtained by wrapping ``torch.optim.AdamW`` for that case
only. The data are synthetic episodes of the intersection env's shape (N = 8, F = 12, three actions, 30 steps each);
the model is the presets' (d_model 64). Each round runs every case once, so a change of the machine's load affects
all alike; the table gives the median over rounds and the last epoch's training loss of each (the two optimizers add
in another order: the losses agree to about 1e-7, not bit for bit).
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np
import torch

from sb3_gpt.model import GPTConfig
from sb3_gpt.pretrain import pretrain

N_ENTITIES, N_FEATURES, N_ACTIONS, STEPS = 8, 12, 3, 30


def episodes(n: int, seed: int = 0) -> list[dict[str, np.ndarray]]:
    """``n`` random episodes following the presence convention (column 0 is 1 for every row)."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        obs = rng.uniform(-1.0, 1.0, (STEPS + 1, N_ENTITIES, N_FEATURES)).astype(np.float32)
        obs[:, :, 0] = 1.0
        out.append({"observations": obs, "actions": rng.integers(0, N_ACTIONS, STEPS)})
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--episodes", type=int, default=300)
    parser.add_argument("--epochs", type=int, default=3)
    parser.add_argument("--batch-size", type=int, default=256)
    parser.add_argument("--histories", default="1,8")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    data = episodes(args.episodes)
    adamw = torch.optim.AdamW

    def per_tensor_adamw(*a, **k):  # what pretrain built before: fused off, PyTorch's CPU default
        return adamw(*a, **{**k, "fused": False})

    steps = args.epochs * math.ceil(args.episodes * STEPS / args.batch_size)
    times: dict[str, list[float]] = {}
    losses: dict[str, float] = {}
    for _ in range(args.rounds):
        for k in (int(h) for h in args.histories.split(",")):
            config = GPTConfig(N_ENTITIES, N_FEATURES, N_ACTIONS, context_length=k, d_model=64)
            for name, optimizer in (("per-tensor AdamW", per_tensor_adamw), ("fused AdamW", adamw)):
                torch.optim.AdamW = optimizer
                try:
                    started = time.perf_counter()
                    _, history = pretrain(data, config, epochs=args.epochs, batch_size=args.batch_size, lr=1e-3,
                                          progress=False)
                finally:
                    torch.optim.AdamW = adamw
                case = f"K{k}, {name}"
                times.setdefault(case, []).append((time.perf_counter() - started) / steps * 1e3)
                losses[case] = history[-1]["train_loss"]
    print(f"{steps} steps per case and round, batch {args.batch_size}, {args.threads} torch thread(s)")
    print("| case | ms per step, median (rounds) | last epoch's training loss |")
    print("| --- | ---: | ---: |")
    for case, values in times.items():
        rounds = " / ".join(f"{v:.2f}" for v in values)
        print(f"| {case} | {np.median(values):.2f} ({rounds}) | {losses[case]:.8f} |")


if __name__ == "__main__":
    main()
