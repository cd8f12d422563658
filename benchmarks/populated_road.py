"""How far a populated start's traffic is from a warmed-up road: density, speed and queue per arm.

    python benchmarks/populated_road.py [--episodes 300] [--first-seed 2000000] [--variants ...]

Each variant is an ``initial_road`` and a ``warmup`` (seconds), e.g. ``empty:20`` (the default), ``empty:120`` (a
road close to steady state, the reference of what a long warm-up gives) or ``populated:5``. For every variant the
same validation seeds (``intersection_gym.scenario_seeds.VALIDATION_SEEDS`` from ``--first-seed``) are played with
SUMO's driver as the ego (``ego.control="simulator"``: no policy in the loop), and the true world (``env.snapshot``) is
read at the ego's insertion and at every decision of the first ``--window`` seconds. Per arm: vehicles per km on
the approach and exit lanes, their mean speed, and the queue (approach vehicles slower than 0.1 m/s, SUMO's halting
threshold); vehicles inside the junction box; then the ego's outcome. Each cell is the mean over episodes; the
comparison columns give each variant's difference to the first variant in standard errors of the difference
(|z| < 2: within sampling noise). Single process, deterministic for given seeds.
"""

from __future__ import annotations

import argparse
import math
import time

import gymnasium as gym
import numpy as np

import intersection_gym  # noqa: F401 - registers the env
from intersection_gym.config import ARMS
from intersection_gym.scenario_seeds import VALIDATION_SEEDS

HALTING_SPEED = 0.1  # m/s, SUMO's threshold for a halting vehicle


def road_state(snapshot, geometry) -> dict[str, float]:
    """One instant's statistics of the background vehicles: ``<arm>_in`` / ``<arm>_out`` vehicles per km,
    ``<arm>_in_speed`` / ``<arm>_out_speed`` mean speed (NaN on an empty lane), ``<arm>_queue`` halting approach
    vehicles, ``junction`` vehicles whose centre is inside the junction box."""
    lane_km = (geometry.arm_length - geometry.junction_half_size) / 1000.0
    speeds: dict[str, list[float]] = {f"{arm}_{way}": [] for arm in ARMS for way in ("in", "out")}
    junction = 0
    vehicles = snapshot.vehicles
    for (x, y), heading, speed in zip(vehicles.positions, vehicles.headings, vehicles.speeds):
        if max(abs(x), abs(y)) <= geometry.junction_half_size:
            junction += 1
            continue
        arm = ("east" if x > 0 else "west") if abs(x) > abs(y) else ("north" if y > 0 else "south")
        approaching = math.cos(heading) * -x + math.sin(heading) * -y > 0
        speeds[f"{arm}_{'in' if approaching else 'out'}"].append(float(speed))
    state: dict[str, float] = {"junction": float(junction)}
    for lane, values in speeds.items():
        state[lane] = len(values) / lane_km
        state[f"{lane}_speed"] = float(np.mean(values)) if values else math.nan
        if lane.endswith("_in"):
            state[f"{lane[:-3]}_queue"] = float(sum(v < HALTING_SPEED for v in values))
    return state


def measure(initial_road: str, warmup: float, seeds: range, window: float) -> dict[str, np.ndarray]:
    """Per episode: the road at insertion (``<key>@0``), its mean over the first ``window`` seconds
    (``<key>@window``), the ego's outcome and travel time (NaN unless it arrived) and the reset time (ms)."""
    env = gym.make("UnsignalisedIntersection-v0", ego={"control": "simulator"},
                   traffic={"initial_road": initial_road, "warmup": warmup})
    records: dict[str, list[float]] = {}
    try:
        env.reset(seed=seeds.start)  # libsumo's start, outside the timing
        for seed in seeds:
            t0 = time.perf_counter()
            env.reset(seed=seed)
            reset_ms = 1000 * (time.perf_counter() - t0)
            geometry = env.unwrapped.geometry
            states = [road_state(env.unwrapped.snapshot, geometry)]
            done, info = False, {}
            while not done:
                _, _, terminated, truncated, info = env.step(1)
                done = terminated or truncated
                if info["time"] <= window + 1e-9:
                    states.append(road_state(env.unwrapped.snapshot, geometry))
            row = {f"{key}@0": value for key, value in states[0].items()}
            for key in states[0]:
                values = [s[key] for s in states if not math.isnan(s[key])]
                row[f"{key}@window"] = float(np.mean(values)) if values else math.nan
            summary = info["episode_summary"]
            row["success"] = float(summary["outcome"] == "success")
            row["travel_time"] = info["time"] if summary["outcome"] == "success" else math.nan
            row["reset_ms"] = reset_ms
            for key, value in row.items():
                records.setdefault(key, []).append(value)
    finally:
        env.close()
    return {key: np.array(values) for key, values in records.items()}


def mean_se(values: np.ndarray) -> tuple[float, float, int]:
    """Mean, its standard error and the count, over the non-NaN values."""
    values = values[~np.isnan(values)]
    if len(values) == 0:
        return math.nan, math.nan, 0
    return float(values.mean()), float(values.std(ddof=1) / math.sqrt(len(values))) if len(values) > 1 else 0.0, \
        len(values)


def z_score(a: np.ndarray, b: np.ndarray) -> float:
    """(mean b - mean a) in standard errors of the difference."""
    (ma, sa, _), (mb, sb, _) = mean_se(a), mean_se(b)
    spread = math.hypot(sa, sb)
    return (mb - ma) / spread if spread > 0 else (0.0 if mb == ma else math.inf)


def table(results: dict[str, dict[str, np.ndarray]], keys: list[tuple[str, str]], when: str) -> list[str]:
    names = list(results)
    header = "| quantity | " + " | ".join(names) + " | " + " | ".join(f"z {n}" for n in names[1:]) + " |"
    lines = [header, "|" + " --- |" * (1 + 2 * len(names) - 1)]
    reference = results[names[0]]
    for key, label in keys:
        column = f"{key}@{when}" if f"{key}@{when}" in reference else key
        cells = [f"{mean_se(results[n][column])[0]:.2f}" for n in names]
        zs = [f"{z_score(reference[column], results[n][column]):+.1f}" for n in names[1:]]
        lines.append(f"| {label} | " + " | ".join(cells) + " | " + " | ".join(zs) + " |")
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--episodes", type=int, default=300, help="episodes per variant (default 300)")
    parser.add_argument("--first-seed", type=int, default=VALIDATION_SEEDS.start,
                        help=f"first seed (default {VALIDATION_SEEDS.start}, the validation seeds)")
    parser.add_argument("--window", type=float, default=10.0,
                        help="seconds after insertion that the @window rows average over (default 10)")
    parser.add_argument("--variants", nargs="+", default=["empty:20", "empty:120", "populated:0", "populated:5",
                                                          "populated:10"],
                        help="initial_road:warmup pairs; the first is the reference (default empty:20 empty:120 "
                             "populated:0 populated:5 populated:10)")
    args = parser.parse_args()
    seeds = range(args.first_seed, args.first_seed + args.episodes)
    results = {}
    for variant in args.variants:
        road, _, warmup = variant.partition(":")
        t0 = time.perf_counter()
        results[variant] = measure(road, float(warmup or 0.0), seeds, args.window)
        print(f"{variant}: {time.perf_counter() - t0:.0f} s", flush=True)
    per_arm = []
    for arm in ARMS:
        per_arm += [(f"{arm}_in", f"{arm} approach, veh/km"), (f"{arm}_in_speed", f"{arm} approach, speed m/s"),
                    (f"{arm}_queue", f"{arm} approach, queue (veh)"), (f"{arm}_out", f"{arm} exit, veh/km"),
                    (f"{arm}_out_speed", f"{arm} exit, speed m/s")]
    per_arm.append(("junction", "in the junction box (veh)"))
    print(f"\nseeds {seeds.start}..{seeds.stop - 1}, SUMO's driver as the ego; z: difference to {args.variants[0]} in "
          "standard errors")
    for when, title in (("0", "at the ego's insertion"), ("window", f"mean over the first {args.window:g} s")):
        print(f"\n{title}\n")
        print("\n".join(table(results, per_arm, when)))
    print("\nthe ego (SUMO's driver)\n")
    print("\n".join(table(results, [("success", "success rate"), ("travel_time", "travel time, s (arrived)"),
                                    ("reset_ms", "reset, ms (median below)")], "")))
    print("reset ms, median: " + ", ".join(f"{n} {np.median(r['reset_ms']):.2f}" for n, r in results.items()))


if __name__ == "__main__":
    main()
