"""GPTQPolicy cost on this machine: parameters, batch-1 Q-network latency (PyTorch and ONNX Runtime), and the
time of one DQN gradient step (online + target forward, backward, Adam step) at batch 32.

    python benchmarks/gpt_policy_latency.py [--threads 1] [--repeats 300]

Prints a Markdown table. Compare rows measured in one run (these machines are shared and noisy).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
import torch as th
import torch.nn.functional as F
from gymnasium import spaces

from sb3_gpt import GPTConfig, GPTQPolicy

CASES = [  # (N, F, K, d_model)
    (8, 12, 1, 64),  # UnsignalisedIntersection-v0's default observation
    (8, 12, 4, 64),
    (4, 5, 3, 32),
    (16, 10, 1, 64),
    (16, 10, 8, 64),
]


def percentiles_ms(fn, repeats: int) -> tuple[float, float]:
    for _ in range(20):
        fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(1e3 * (time.perf_counter() - start))
    return float(np.percentile(times, 50)), float(np.percentile(times, 99))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--repeats", type=int, default=300)
    args = parser.parse_args()
    th.set_num_threads(args.threads)
    print(f"torch {th.__version__}, {args.threads} thread(s), {args.repeats} repeats")
    print("| N | F | K | d_model | params | torch b=1 p50/p99 ms | onnx b=1 p50/p99 ms | DQN step b=32 p50 ms |")
    print("|---|---|---|---|---|---|---|---|")
    for n, f, k, d in CASES:
        print(measure(n, f, k, d, args.repeats))


def measure(n: int, f: int, k: int, d: int, repeats: int) -> str:
    """One table row for a freshly initialised GPTQPolicy of this size."""
    shape = (k, n, f) if k > 1 else (n, f)
    obs_space = spaces.Box(-1.0, 1.0, shape, np.float32)
    config = GPTConfig(n, f, 3, context_length=k, d_model=d, mlp_ratio=4)
    policy = GPTQPolicy(obs_space, spaces.Discrete(3), lambda _: 1e-4, gpt_config=config)
    params = sum(p.numel() for p in policy.q_net.parameters())
    obs1 = th.from_numpy(obs_space.sample()[None])
    with th.no_grad():
        torch_ms = percentiles_ms(lambda: policy.q_net(obs1), repeats)
    onnx_ms = onnx_latency(policy, obs1.numpy(), repeats)

    batch = th.from_numpy(np.stack([obs_space.sample() for _ in range(32)]))
    actions = th.randint(0, 3, (32, 1))

    def gradient_step() -> None:
        with th.no_grad():
            target = policy.q_net_target(batch).max(dim=1, keepdim=True).values
        loss = F.smooth_l1_loss(policy.q_net(batch).gather(1, actions), target)
        policy.optimizer.zero_grad()
        loss.backward()
        policy.optimizer.step()

    step_ms = percentiles_ms(gradient_step, max(50, repeats // 3))[0]
    onnx_text = "n/a" if onnx_ms is None else f"{onnx_ms[0]:.2f} / {onnx_ms[1]:.2f}"
    return (
        f"| {n} | {f} | {k} | {d} | {params:,} | {torch_ms[0]:.2f} / {torch_ms[1]:.2f} | {onnx_text} | {step_ms:.1f} |"
    )


def onnx_latency(policy: GPTQPolicy, obs: np.ndarray, repeats: int) -> tuple[float, float] | None:
    try:
        import onnxruntime
    except ImportError:
        return None
    from sb3_gpt import export_onnx

    with tempfile.TemporaryDirectory() as tmp:
        path = export_onnx(policy, Path(tmp) / "q.onnx")
        options = onnxruntime.SessionOptions()
        options.intra_op_num_threads = th.get_num_threads()
        session = onnxruntime.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
        return percentiles_ms(lambda: session.run(None, {"observation": obs}), repeats)


if __name__ == "__main__":
    main()
