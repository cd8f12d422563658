"""Calibration of the shipped scenarios: every classical decision-maker and the privileged expert on validation seeds.

    python benchmarks/scenario_calibration.py --episodes 1000 --workers 2 --out runs/calibration
    python benchmarks/scenario_calibration.py --table runs/calibration      # print the table of what is there

For each scenario (default: ``default``, ``occluded``, ``occluded_dense``) and method (default: ``rbs``, ``fls``,
``dijkstra``, ``occlusion_aware``, ``expert``) it plays the same ``--episodes`` validation seeds (2,000,000 + k:
never the test seeds) and writes ``OUT/<scenario>/<method>.json`` (the summary and each episode's outcome, travel
time and whether a collision partner had been detected a second before) through a temporary file and a rename. A
pair whose file exists is skipped, so an interrupted run resumes where it stopped. The Markdown table at the end
(docs/scenarios.md) gives each rate with its 95% Wilson interval.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

from intersection_gym.atomic_files import json_safe, write_text
from intersection_gym.config import IntersectionConfig
from intersection_gym.evaluation import method_config, summarise
from intersection_gym.methods import NAMES
from intersection_gym.parallel_evaluation import DecisionMakerSpec, EvaluationJob, evaluate_jobs
from intersection_gym.scenario_seeds import VALIDATION_SEEDS

SCENARIOS = ("default", "occluded", "occluded_dense")
METHODS = NAMES  # every classical decision-maker (intersection_gym.methods)
KEPT = ("seed", "outcome", "route", "travel_time", "collision_partner_detected_1s_before", "sudden_brakes")


def calibrate(scenario: str, method: str, episodes: int, workers: int, out: Path) -> Path:
    """Evaluate one pair (unless its file exists) and return the file."""
    path = out / scenario / f"{method}.json"
    if path.exists():
        return path
    config = method_config(method, IntersectionConfig.from_scenario(scenario))
    seeds = tuple(range(VALIDATION_SEEDS.start, VALIDATION_SEEDS.start + episodes))
    started = time.perf_counter()
    records = evaluate_jobs({method: EvaluationJob(DecisionMakerSpec("baseline", name=method), config.to_dict(),
                                                   seeds)}, workers=workers, progress=True)[method]
    payload = {"scenario": scenario, "method": method, "seeds": [seeds[0], seeds[-1] + 1],
               "wall_s": time.perf_counter() - started, "workers": workers, "summary": summarise(records),
               "episodes": [{key: r.get(key) for key in KEPT} for r in records]}
    path.parent.mkdir(parents=True, exist_ok=True)
    write_text(path, json.dumps(json_safe(payload), indent=0))
    return path


def _percent(s: dict, outcome: str) -> str:
    return (f"{100 * s[f'{outcome}_rate']:.1f} [{100 * s[f'{outcome}_rate_ci95_low']:.1f}, "
            f"{100 * s[f'{outcome}_rate_ci95_high']:.1f}]")


def table(out: Path, scenarios=SCENARIOS, methods=METHODS) -> str:
    """The Markdown table of every pair evaluated under ``out``."""
    rows = ["| scenario | method | episodes | success % [95% CI] | collision % [95% CI] | timeout % [95% CI] | "
            "travel time (s) | collisions with a vehicle undetected 1 s before |",
            "| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: |"]
    for scenario in scenarios:
        for method in methods:
            path = out / scenario / f"{method}.json"
            if not path.exists():
                continue
            data = json.loads(path.read_text())
            s = data["summary"]
            travel = s.get("travel_time_mean")
            collisions = [e for e in data["episodes"] if e["outcome"] == "collision"]
            undetected = sum(e["collision_partner_detected_1s_before"] is False for e in collisions)
            rows.append(f"| {scenario} | {method} | {s['episodes']} | {_percent(s, 'success')} | "
                        f"{_percent(s, 'collision')} | {_percent(s, 'timeout')} | "
                        f"{'-' if travel is None or math.isnan(travel) else f'{travel:.1f}'} | "
                        f"{undetected} of {len(collisions)} |")
    return "\n".join(rows)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--scenarios", nargs="+", default=list(SCENARIOS))
    parser.add_argument("--methods", nargs="+", default=list(METHODS))
    parser.add_argument("--episodes", type=int, default=1000)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--out", type=Path, default=Path("runs/calibration"))
    parser.add_argument("--table", type=Path, default=None, help="only print the table of a finished folder")
    args = parser.parse_args()
    if args.table is not None:
        print(table(args.table, args.scenarios, args.methods))
        return
    if args.episodes < 1 or args.workers < 1:
        parser.error("--episodes and --workers must be at least 1")
    for scenario in args.scenarios:
        for method in args.methods:
            print(f"{scenario} / {method}: {calibrate(scenario, method, args.episodes, args.workers, args.out)}",
                  flush=True)
    print(table(args.out, args.scenarios, args.methods))


if __name__ == "__main__":
    main()
