"""The Dijkstra baseline's planning time, and its plans against another version of the planner, decision for decision.

    git worktree add /tmp/before <commit>     # (or: git archive <commit> intersection_gym | tar -x -C /tmp/before)
    python benchmarks/planner_speed.py --baseline /tmp/before [--preset paper] [--episodes 20] [--first-seed 1000000]

The baseline's ``intersection_gym/baselines/dijkstra_policy.py`` is loaded beside this checkout's (it imports the
rest of the package from this checkout). The baseline planner drives ``--episodes`` episodes of the preset's env
config; at every decision both planners plan the same scene with the same memory, and the table counts the decisions
where they disagree on the action, the plan's cost, its edge count or the graph's node count, with the milliseconds
each took (interleaved, so a change of the machine's load affects both alike). Seeds: from ``--first-seed``
(1,000,000 is TES's first; the check changes nothing that is evaluated).
"""

from __future__ import annotations

import argparse
import importlib.util
import time
from pathlib import Path

from intersection_gym.baselines.dijkstra_policy import DijkstraPolicy
from intersection_gym.evaluation import evaluate_decision_maker
from intersection_gym.reproduce.preset import load_preset


def load_baseline_planner(root: Path) -> type:
    """``DijkstraPolicy`` from the checkout at ``root``."""
    path = root / "intersection_gym" / "baselines" / "dijkstra_policy.py"
    if not path.is_file():
        raise SystemExit(f"--baseline {root}: no {path}")
    spec = importlib.util.spec_from_file_location("baseline_dijkstra_policy", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.DijkstraPolicy


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--baseline", type=Path, required=True, help="a checkout of the planner to compare with")
    parser.add_argument("--preset", default="paper", help="whose env config (paper: the default scenario)")
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--first-seed", type=int, default=1_000_000)
    args = parser.parse_args()
    config = load_preset(args.preset).env_config()
    baseline, current = load_baseline_planner(args.baseline)(config), DijkstraPolicy(config)
    plan_of_baseline = baseline.plan
    counts = {"decisions": 0, "action": 0, "cost": 0, "steps": 0, "nodes": 0}
    seconds = {"baseline": 0.0, "current": 0.0}

    def both(scene, memory):  # the baseline drives; the current planner plans the same scene beside it
        started = time.perf_counter()
        theirs = plan_of_baseline(scene, memory)
        seconds["baseline"] += time.perf_counter() - started
        started = time.perf_counter()
        ours = current.plan(scene, memory)
        seconds["current"] += time.perf_counter() - started
        counts["decisions"] += 1
        for key in ("action", "cost", "steps", "nodes"):
            counts[key] += theirs[key] != ours[key]
        return theirs

    baseline.plan = both
    evaluate_decision_maker(baseline, config, range(args.first_seed, args.first_seed + args.episodes), progress=False)
    n = counts["decisions"]
    print(f"{args.episodes} episodes of the {args.preset} preset's config, {n} decisions")
    print("| planner | ms per plan | decisions that differ: action / cost / edges / nodes |")
    print("| --- | ---: | --- |")
    print(f"| baseline ({args.baseline}) | {1e3 * seconds['baseline'] / n:.2f} | |")
    print(f"| this checkout | {1e3 * seconds['current'] / n:.2f} | {counts['action']} / {counts['cost']} / "
          f"{counts['steps']} / {counts['nodes']} |")
    print(f"speed-up x{seconds['baseline'] / seconds['current']:.2f}")


if __name__ == "__main__":
    main()
