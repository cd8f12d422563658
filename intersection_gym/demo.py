"""A short demonstration: scripted ego policies on the default scenario, their outcomes, and a GIF.

    python -m intersection_gym.demo --episodes 20 --out demo_output

Runs ``--episodes`` seeded episodes for each of four ego policies (always accelerate, always keep speed,
always decelerate, and SUMO's own driver as the ego), prints success / collision / timeout counts, and writes
``demo.gif`` of one episode of SUMO's driver and ``outcomes.json`` into ``--out``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import gymnasium as gym
from PIL import Image
from tqdm import tqdm

from intersection_gym import ENV_ID
from intersection_gym.actions import ACCELERATE, DECELERATE, KEEP
from intersection_gym.atomic_files import replacing, write_text
from intersection_gym.cli import help_description
from intersection_gym.rollout import rollout

POLICIES = {"accelerate": ACCELERATE, "keep": KEEP, "decelerate": DECELERATE, "sumo": KEEP}


def run_policy(name: str, episodes: int, first_seed: int) -> dict[str, int]:
    """Outcome counts of ``episodes`` episodes (seeds ``first_seed``...) with a constant action or SUMO's driver."""
    overrides = {"ego": {"control": "simulator"}} if name == "sumo" else {}
    env = gym.make(ENV_ID, **overrides)
    counts = {"success": 0, "collision": 0, "timeout": 0}
    try:
        for seed in tqdm(range(first_seed, first_seed + episodes), desc=f"{name:>10}", leave=False):
            info = rollout(env, seed, lambda observation, first: POLICIES[name])
            counts[info["episode_summary"]["outcome"]] += 1
    finally:
        env.close()
    return counts


def write_gif(path: Path, seed: int) -> int:
    """Render one episode of SUMO's driver as the ego into ``path`` (written atomically); return its frames."""
    env = gym.make(ENV_ID, render_mode="rgb_array", ego={"control": "simulator"})
    frames = []

    def draw(*_: object) -> None:
        frames.append(Image.fromarray(env.render()))

    try:
        rollout(env, seed, lambda observation, first: KEEP, on_reset=draw, on_step=draw)
        duration_ms = int(1000 / env.metadata["render_fps"])
    finally:
        env.close()
    with replacing(path) as tmp:
        frames[0].save(tmp, format="GIF", save_all=True, append_images=frames[1:], duration=duration_ms, loop=0)
    return len(frames)


def main(argv: list[str] | None = None, prog: str | None = None) -> int:
    """:param prog: the command's name in usage and error messages (``intersection-gym demo`` from the CLI)."""
    prog = prog or "python -m intersection_gym.demo"
    parser = argparse.ArgumentParser(prog=prog, description=help_description(__doc__, prog),
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=20, help="episodes per policy (default 20)")
    parser.add_argument("--seed", type=int, default=0, help="first episode seed (default 0)")
    parser.add_argument("--out", type=Path, default=Path("demo_output"), help="output folder (default demo_output)")
    args = parser.parse_args(argv)
    if args.episodes < 1:
        parser.error(f"--episodes must be at least 1, got {args.episodes}")
    args.out.mkdir(parents=True, exist_ok=True)
    results = {name: run_policy(name, args.episodes, args.seed) for name in POLICIES}
    print(f"{'policy':<12}{'success':>9}{'collision':>11}{'timeout':>9}   ({args.episodes} episodes each)")
    for name, counts in results.items():
        print(f"{name:<12}{counts['success']:>9}{counts['collision']:>11}{counts['timeout']:>9}")
    write_text(args.out / "outcomes.json", json.dumps(results, indent=2))
    frames = write_gif(args.out / "demo.gif", args.seed)
    print(f"wrote {args.out / 'demo.gif'} ({frames} frames) and {args.out / 'outcomes.json'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
