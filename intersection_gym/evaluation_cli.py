"""``intersection-gym evaluate``: decision-makers on seeded episodes, the paper's Table 2 metrics, as a table and
files (``episodes.csv``, ``summary.csv`` and ``results.json`` in ``--out``, each written atomically)::

    intersection-gym evaluate --methods rbs fls dijkstra expert --episodes 200 --first-seed 1000000 \\
        --out results/baselines
    intersection-gym evaluate --model runs/paper/runs/drl_gpt_seed0/model.zip --model runs/paper/gpt
    intersection-gym evaluate --methods --model drl_gpt-occluded --scenario occluded_dense

(``--model``: a trained agent beside the baselines, on the same seeds: a shipped agent's name
(:mod:`intersection_gym.agents`), an agent folder, an SB3 DQN ``.zip``, an sb3_gpt checkpoint directory or an
offline-RL policy folder (:mod:`intersection_gym.offline_rl`; needs d3rlpy).
``--scenario``: the scenario every method is evaluated on. Without it: with agents (names or folders), the env
they were trained on, exactly as their folders record it (so their cards' TES numbers are reproduced on the same
seeds); else ``default``, with a note on stderr naming the models (a DQN ``.zip`` or a checkpoint directory) that
record no scenario: pass ``--scenario`` for a policy trained elsewhere. A trained agent's env takes its observation
and action settings whatever the scenario, which makes transfer studies one command.)
``python -m intersection_gym.evaluation_cli`` is the same command.
The episodes run through :func:`intersection_gym.parallel_evaluation.evaluate_jobs` (``--workers``), the metrics
are :mod:`intersection_gym.evaluation`'s.
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from collections.abc import Mapping, Sequence
from datetime import date
from pathlib import Path
from typing import Any

from intersection_gym.actions import action_space
from intersection_gym.config import ConfigError, IntersectionConfig
from intersection_gym.evaluation import (
    DEFAULT_METHODS,
    METHODS,
    TABLE_NOTE,
    markdown_table,
    method_config,
    summarise,
    write_results,
)
from intersection_gym.observation import FEATURES
from intersection_gym.parallel_evaluation import DecisionMakerSpec, EvaluationJob, evaluate_jobs
from intersection_gym.scenario_seeds import TEST_SEEDS


def main(argv: Sequence[str] | None = None, prog: str | None = None) -> int:
    """:param prog: the command's name in usage and error messages (``intersection-gym evaluate`` from the CLI)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = argparse.ArgumentParser(prog=prog or "python -m intersection_gym.evaluation_cli",
                                     description="Evaluate decision-makers on seeded episodes (Table 2 metrics).")
    parser.add_argument("--methods", nargs="*", default=list(DEFAULT_METHODS), choices=METHODS,
                        help=f"baselines to evaluate (default: {' '.join(DEFAULT_METHODS)}; none with a bare "
                             "--methods, e.g. for --model only)")
    parser.add_argument("--model", dest="models", action="append", default=[], metavar="NAME_OR_PATH",
                        help="also evaluate a trained agent (repeatable): a shipped agent's name (intersection-gym "
                             "agents list), an agent folder, an SB3 DQN .zip (a pickle: load only your own files), "
                             "an sb3_gpt checkpoint directory (its greedy policy, the cloned GPT) or an offline-RL "
                             "policy folder (intersection_gym.offline_rl; needs d3rlpy)")
    parser.add_argument("--scenario", default=None,
                        help="the scenario to evaluate on: a shipped one (default, occluded, ...) or a .toml file "
                             "(default: the env the --model agents were trained on, as recorded; else default)")
    parser.add_argument("--episodes", type=int, default=200, help="episodes per method, one per seed (default 200)")
    parser.add_argument("--first-seed", type=int, default=TEST_SEEDS.start,
                        help=f"first scenario seed (default: the test range TES, {TEST_SEEDS.start})")
    parser.add_argument("--backend", default=None, choices=("sumo", "highway"),
                        help="simulation.backend (default: the env's, sumo)")
    parser.add_argument("--junction-type", default=None, help="scenario.junction_type (default: the env's)")
    parser.add_argument("--vehicles-per-hour", type=float, default=None, help="traffic.vehicles_per_hour per arm")
    parser.add_argument("--ego-route", default=None, help="scenario.ego_route (default: random per episode)")
    parser.add_argument("--workers", type=int, default=1,
                        help="simulator processes (the numbers do not depend on it: each episode depends on its seed)")
    parser.add_argument("--out", default=None, help="folder for episodes.csv, summary.csv and results.json")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    args = parser.parse_args(argv)
    if args.episodes < 1:
        parser.error("--episodes must be at least 1")
    if args.first_seed < 0:
        parser.error(f"--first-seed {args.first_seed}: expected a seed >= 0")
    if args.workers < 1:
        parser.error(f"--workers {args.workers}: expected at least 1")
    if not args.methods and not args.models:
        parser.error("nothing to evaluate: give --methods or --model")
    overrides: dict[str, dict[str, Any]] = {}
    if args.backend:
        overrides.setdefault("simulation", {})["backend"] = args.backend
    if args.junction_type:
        overrides.setdefault("scenario", {})["junction_type"] = args.junction_type
    if args.ego_route:
        overrides.setdefault("scenario", {})["ego_route"] = args.ego_route
    if args.vehicles_per_hour is not None:
        overrides.setdefault("traffic", {})["vehicles_per_hour"] = args.vehicles_per_hour
    resolved = []
    for model in args.models:
        try:
            resolved.append((model, *_agent_spec(model)))
        except (ValueError, OSError) as error:  # CheckpointError and AgentError are ValueErrors
            parser.error(f"--model {model}: {error}")
    scenario, trained_env = args.scenario, None
    scenario_source = "--scenario"
    if scenario is None:  # the env the agents were trained on, exactly as recorded (else the default scenario)
        trained_on = {model: trained for model, _, _, trained in resolved if trained is not None}
        if len({json.dumps(env["base"], sort_keys=True) for env in trained_on.values()}) > 1:
            trained = ", ".join(f"{model}: {env['scenario']}" for model, env in trained_on.items())
            parser.error(f"the agents were trained on different envs ({trained}): pass --scenario")
        if trained_on:
            trained_env = next(iter(trained_on.values()))
            scenario = trained_env["scenario"]
            scenario_source = "recorded by the agents"
        else:
            scenario_source = "the default: --scenario not given and no model records one"
        unrecorded = [model for model, _, _, trained in resolved if trained is None]
        if unrecorded:  # a DQN .zip, a checkpoint or an offline policy: the command does not know their scenario
            print(f"note: {', '.join(unrecorded)} record{'s' if len(unrecorded) == 1 else ''} no scenario; "
                  f"evaluating on {scenario or 'default'!r} (pass --scenario to choose)", file=sys.stderr)
    try:
        if trained_env is not None:
            base = IntersectionConfig.from_dict(trained_env["base"]).updated(overrides)
        else:
            base = IntersectionConfig.from_dict({**({"config": scenario} if scenario else {}), **overrides})
    except ConfigError as error:
        parser.error(str(error))
    seeds = range(args.first_seed, args.first_seed + args.episodes)
    jobs = {method: EvaluationJob(DecisionMakerSpec("baseline", name=method), method_config(method, base).to_dict(),
                                  tuple(seeds)) for method in args.methods}
    models: dict[str, str] = {}
    notes = []
    for _, spec, env_settings, _ in resolved:
        location = Path(spec.path)
        if spec.kind == "agent":
            name = location.name
        else:
            name = location.name if location.is_dir() else f"{location.parent.name}/{location.stem}"
        name = name if name not in jobs else f"{name}_{len(jobs)}"  # a row per --model, even for equal names
        models[name] = str(location.resolve())
        config = base.updated(env_settings)
        jobs[name] = EvaluationJob(spec, config.to_dict(), tuple(seeds))
        if spec.kind == "agent":
            notes.append(f"{name}: {_transfer_note(location, config)}")
    records = evaluate_jobs(jobs, workers=args.workers, progress=not args.no_progress)
    summaries = {name: summarise(episodes) for name, episodes in records.items()}
    print(markdown_table(summaries))
    print(f"({TABLE_NOTE})")
    for note in notes:
        print(note)
    if args.out:
        meta = {"command": f"{parser.prog} {shlex.join(argv)}",
                "date": date.today().isoformat(), "seeds": [seeds.start, seeds.stop], "config": base.to_dict(),
                "scenario": scenario or "default",
                "scenario_source": scenario_source, "models": models}
        for path in write_results(args.out, records, summaries, meta):
            print(f"wrote {path}")
    return 0


def _agent_spec(model: str) -> tuple[Any, dict[str, dict[str, Any]], dict[str, Any] | None]:
    """What ``--model NAME_OR_PATH`` evaluates, the env settings its network takes (observation rows and history,
    and the action set: 3 actions the default, 4 ``with_hard_brake``) and, for an agent folder, the env it was
    trained on (``{"scenario": name, "base": its recorded config with the default history}``; else ``None``).

    :raises FileNotFoundError: neither an existing path nor a shipped agent's name
    """
    from intersection_gym.agents import registry
    from intersection_gym.offline_rl import is_saved_policy, missing_d3rlpy

    location, scenario = Path(model), None
    if not location.exists():
        shipped = registry.names()
        if model not in shipped:
            raise FileNotFoundError(f"no such file or directory, and no shipped agent of that name (shipped agents: "
                                    f"{', '.join(shipped) if shipped else 'none yet'})")
        location = registry.folder(model)
    if (location / registry.MANIFEST).is_file():
        manifest = registry.read_manifest(location)
        shape, actions = registry.observation_space(manifest).shape, registry.action_space(manifest).n
        base = json.loads(json.dumps(manifest["env"]["config"]))
        base.setdefault("observation", {})["history_length"] = IntersectionConfig().observation.history_length
        spec, scenario = DecisionMakerSpec("agent", path=str(location)), {"scenario": manifest["env"]["scenario"],
                                                                          "base": base}
    elif is_saved_policy(location):
        if missing_d3rlpy():
            raise ValueError(missing_d3rlpy())
        saved = json.loads((location / "config.json").read_text())
        spec, shape = DecisionMakerSpec("offline", path=str(location)), tuple(saved["observation_shape"])
        actions = int(action_space(IntersectionConfig.from_dict(saved["env_config"]).action).n)
    elif location.is_dir():
        from sb3_gpt import read_checkpoint_config

        gpt = read_checkpoint_config(location)["gpt_config"]
        spec, shape = DecisionMakerSpec("cloned", path=str(location)), (gpt.context_length, gpt.n_entities,
                                                                       gpt.n_features)
        actions = gpt.n_actions
    elif location.suffix == ".zip" and location.is_file():
        import sb3_gpt  # noqa: F401  (registers GPTQPolicy for agents that use it)
        from intersection_gym.training_callbacks import load_dqn

        agent = load_dqn(location, device="cpu")
        shape, actions = agent.observation_space.shape, int(agent.action_space.n)
        spec = DecisionMakerSpec("dqn", path=str(location))
    else:
        raise ValueError("expected an SB3 model .zip, an sb3_gpt checkpoint directory or an offline-RL policy folder "
                         f"(or an agent folder, with {registry.MANIFEST}, or a shipped agent's name)")
    if len(shape) not in (2, 3) or shape[-1] != len(FEATURES):
        raise ValueError(f"its observations are {tuple(shape)}; this env's are (N, {len(FEATURES)}) or "
                         f"(K, N, {len(FEATURES)})")
    action_sets = {3: "default", 4: "with_hard_brake"}
    if actions not in action_sets:
        raise ValueError(f"it chooses among {actions} actions; this env has 3 (default) or 4 (with_hard_brake)")
    history = shape[0] if len(shape) == 3 else 1
    return spec, {"observation": {"history_length": int(history), "vehicles": int(shape[-2])},
                  "action": {"action_set": action_sets[actions]}}, scenario


def _transfer_note(agent_folder: Path, config: IntersectionConfig) -> str:
    """Whether an agent is evaluated on the env it was trained on (its card's numbers apply on the same seeds) or
    on another one (which settings differ)."""
    from intersection_gym.agents import registry

    recorded = registry.read_manifest(agent_folder)["env"]
    differ = _differing_keys(recorded["config"], json.loads(json.dumps(config.to_dict())))
    if not differ:
        return (f"evaluated on the env it was trained on (scenario {recorded['scenario']!r}): its card's TES numbers "
                "apply")
    shown = ", ".join(differ[:6]) + (f" and {len(differ) - 6} more" if len(differ) > 6 else "")
    return f"transfer: trained on scenario {recorded['scenario']!r}; this env differs in {shown}"


def _differing_keys(a: Mapping[str, Any], b: Mapping[str, Any], prefix: str = "") -> list[str]:
    keys = []
    for key in sorted(set(a) | set(b)):
        left, right = a.get(key), b.get(key)
        if isinstance(left, Mapping) and isinstance(right, Mapping):
            keys += _differing_keys(left, right, f"{prefix}{key}.")
        elif left != right:
            keys.append(f"{prefix}{key}")
    return keys


if __name__ == "__main__":
    raise SystemExit(main())
