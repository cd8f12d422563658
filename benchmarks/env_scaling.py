"""Scaling of env steps/s with simulator processes: Gymnasium's async vector env (one libsumo simulation per
process) at 1, 2, ... workers, random actions, resets included; and parallel evaluation episodes/s with
``intersection_gym.parallel_evaluation`` at 1, 2, ... workers (RBS on the same TES seeds, identical records).

    python benchmarks/env_scaling.py [--steps 3000] [--workers 1 2] [--episodes 60]

Speed-ups are only meaningful within one run on an otherwise idle machine: with 2 cores, 2 processes is the
ceiling.
"""

from __future__ import annotations

import argparse
import os
import time

import gymnasium as gym
import numpy as np

ENV_ID = "intersection_gym:UnsignalisedIntersection-v0"


def vector_steps_per_s(workers: int, steps: int) -> float:
    """Env steps/s of ``make_vec(..., "async")`` with ``workers`` processes (sum over sub-envs)."""
    envs = gym.make_vec(ENV_ID, num_envs=workers, vectorization_mode="async")
    try:
        envs.reset(seed=0)
        rng = np.random.default_rng(0)
        for _ in range(50):  # warm up: every worker has loaded SUMO
            envs.step(rng.integers(0, 3, size=workers))
        started = time.perf_counter()
        for _ in range(steps // workers):
            envs.step(rng.integers(0, 3, size=workers))  # autoreset: resets are included
        return (steps // workers) * workers / (time.perf_counter() - started)
    finally:
        envs.close()


def evaluation_episodes_per_s(workers: int, episodes: int) -> tuple[float, list[dict]]:
    from intersection_gym.config import IntersectionConfig
    from intersection_gym.parallel_evaluation import DecisionMakerSpec, EvaluationJob, evaluate_jobs

    job = EvaluationJob(DecisionMakerSpec("baseline", name="rbs"), IntersectionConfig().to_dict(),
                        tuple(range(1_000_000, 1_000_000 + episodes)))
    started = time.perf_counter()
    records = evaluate_jobs({"rbs": job}, workers=workers, chunk_size=10, progress=False)["rbs"]
    return episodes / (time.perf_counter() - started), records


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--steps", type=int, default=3000)
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--episodes", type=int, default=60)
    args = parser.parse_args()
    print(f"{os.cpu_count()} CPUs; load average {os.getloadavg()[0]:.1f}")
    base = None
    for n in args.workers:
        rate = vector_steps_per_s(n, args.steps)
        base = base or rate
        print(f"async vector env, {n} process(es): {rate:7.0f} env steps/s  (x{rate / base:.2f})")
    base, reference = None, None
    for n in args.workers:
        rate, records = evaluation_episodes_per_s(n, args.episodes)
        base = base or rate
        same = [{k: v for k, v in r.items() if k not in ("predict_ms", "wall_time")} for r in records]
        reference = reference or same
        print(f"parallel evaluation, {n} process(es): {rate:6.1f} episodes/s  (x{rate / base:.2f}; records "
              f"{'identical to' if same == reference else 'DIFFERENT from'} the first row's)")


if __name__ == "__main__":
    main()
