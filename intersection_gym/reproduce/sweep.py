"""The reproduction's training stage as Ray Tune trials: seeds x hyperparameters on a Ray cluster.

    intersection-gym sweep --preset quick --out runs/sweep \\
        --grid "train.finetune.learning_rate=[3e-5, 1e-4]" [--variant drl_gpt] [--address auto]

Each trial is one DQN run (:func:`~intersection_gym.reproduce.training.train_run`) of the preset with one point
of the grid, for one of ``run.seeds``; it then evaluates its greedy policy on the first ``evaluate.episodes`` TES
seeds and reports the Table 2 metrics to Tune. Demonstrations, pretraining and the expert's TES episodes (the
ADE/FDE reference) are made once, by the driver, exactly as :mod:`~intersection_gym.reproduce.pipeline` makes
them. The results land in the report format: ``<out>/sweep/report.md``, ``trials.csv`` (one row per trial) and
``results.json``, with one row per grid point (mean +- std over seeds).

A grid may vary only what a trial reads: keys of ``[train]`` that the swept variant uses (not ``train.variants``)
and ``evaluate.model``; a grid over a stage the driver runs once, a repeated value or a key given twice is refused
(:func:`check_grid`) before anything runs.

Ray runs locally unless ``--address`` names a cluster (``auto``: the one this machine is part of;
``ray://<head>:10001``: a remote head). Every trial needs the output folder, so on a cluster ``--out`` must be on
storage all nodes share. Needs the ``ray`` extra: ``pip install "intersection-gym[ray]"``.
"""

from __future__ import annotations

import argparse
import hashlib
import itertools
import json
import shlex
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from intersection_gym.atomic_files import write_json, write_text
from intersection_gym.methods import EXPERT
from intersection_gym.reproduce.metrics import over_seeds, run_metrics
from intersection_gym.reproduce.preset import (
    TRAINED_VARIANTS,
    Preset,
    PresetError,
    load_preset,
    preset_from_dict,
    tomllib,
)

TRIAL_CPUS = 1  # a trial runs one training simulation (its evaluation env adds a short-lived second one)
# What a trial takes from its grid point: the DQN run (train_run reads [train] and evaluate.model) and its TES
# evaluation. Demonstrations, pretraining (which fixes the env's observations) and the expert's TES episodes are
# made once from the base preset, and the variant and seeds come from --variant and run.seeds, so a grid over any
# other key would label rows with values they were not trained with.
GRID_SECTIONS = ("train",)
GRID_KEYS = ("evaluate.model",)
GRID_REFUSED = {"train.variants": "the trained variant is --variant"}
# [train] keys only drl_gpt's runs read (training.py's _dqn_kwargs, uses_margin_loss); train.scratch is the others'
FINETUNE_ONLY = ("train.finetune", "train.margin_weight", "train.margin")


def parse_grid(items: Sequence[str]) -> dict[str, list[Any]]:
    """``["train.finetune.learning_rate=[3e-5, 1e-4]", ...]`` -> ``{key: values}`` (TOML lists)."""
    grid: dict[str, list[Any]] = {}
    for item in items:
        key, sep, raw = item.partition("=")
        try:
            values = tomllib.loads(f"v = {raw.strip()}")["v"] if sep else None
        except tomllib.TOMLDecodeError:
            values = None
        if not isinstance(values, list) or not values:
            raise PresetError(f"--grid {item!r}: expected section.key=[value, ...], a non-empty TOML list")
        if key.strip() in grid:
            raise PresetError(f"--grid key {key.strip()!r} is given twice; expected one list of values per key")
        grid[key.strip()] = values
    return grid


def check_grid(preset: Preset, grid: Mapping[str, Sequence[Any]], variant: str = "drl_gpt") -> list[dict[str, Any]]:
    """Refuse a grid the trials of ``variant`` cannot honour (a key they do not use, a repeated value, a point that
    makes an invalid preset); return its points."""
    unused = ("train.scratch",) if variant == "drl_gpt" else FINETUNE_ONLY
    allowed = (f"allowed: keys of {', '.join(f'[{s}]' for s in GRID_SECTIONS)} (except {', '.join(GRID_REFUSED)}) "
               f"and {', '.join(GRID_KEYS)}")
    for key, values in grid.items():
        if key in GRID_REFUSED:
            raise PresetError(f"--grid key {key!r} cannot be swept: {GRID_REFUSED[key]}; {allowed}")
        if key.split(".")[0] not in GRID_SECTIONS and key not in GRID_KEYS:
            raise PresetError(f"--grid key {key!r} cannot be swept: the driver makes demonstrations, pretraining "
                              f"and the expert's reference episodes once, from the base preset; {allowed}")
        ignored = [u for u in unused if key == u or key.startswith(u + ".")]
        if ignored:
            raise PresetError(f"--grid key {key!r} cannot be swept with --variant {variant}: its runs do not read "
                              f"{ignored[0]} (train.finetune, margin and margin_weight are drl_gpt's; train.scratch "
                              "is gpt_scratch's and mlp's)")
        repeated = [v for i, v in enumerate(values) if v in values[:i]]
        if repeated:  # equal points share one point folder and would be one run reported twice
            raise PresetError(f"--grid {key!r} repeats {repeated}; expected distinct values")
    points = grid_points(grid)
    for point in points:
        with_point(preset, point)
    return points


def grid_points(grid: Mapping[str, Sequence[Any]]) -> list[dict[str, Any]]:
    """Every combination of the grid's values (one empty point for an empty grid)."""
    keys = list(grid)
    return [dict(zip(keys, combination)) for combination in itertools.product(*(grid[k] for k in keys))]


def with_point(preset: Preset, point: Mapping[str, Any]) -> Preset:
    """``preset`` with the grid point's ``section.key`` values set (validated like any preset)."""
    data = json.loads(json.dumps(preset.to_dict()))
    name = data.pop("name")
    for key, value in point.items():
        *parents, last = parts = key.split(".")
        if len(parts) < 2 or not all(parts):
            raise PresetError(f"grid key {key!r} is not of the form section.key")
        node = data
        for depth, part in enumerate(parents):
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                where = ".".join(parts[:depth + 1])
                raise PresetError(f"grid key {key!r}: {where} = {node!r} is not a table")
        node[last] = value
    return preset_from_dict(data, name=name)


def point_folder(point: Mapping[str, Any]) -> str:
    """The folder of a grid point's runs, named by its values (a rerun with another grid never reuses a run of
    other hyperparameters)."""
    text = json.dumps(dict(sorted(point.items())))
    return "point-" + hashlib.sha1(text.encode()).hexdigest()[:10]


def sweep(preset: Preset, out: Path | str, grid: Mapping[str, Sequence[Any]], *, variant: str = "drl_gpt",
          address: str | None = None, progress: bool = True, command: str | None = None) -> Path:
    """Run the trials (grid points x ``run.seeds``) on Ray Tune and write the report; return its folder."""
    points = check_grid(preset, grid, variant)  # before the output folder, Ray or any stage
    import ray
    from ray import tune

    from intersection_gym.reproduce.pipeline import (
        check_same_preset,
        evaluation_jobs,
        job_path,
        run_jobs,
        stage_demos,
        stage_pretrain,
    )

    out = Path(out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    check_same_preset(preset, out, force=False)  # the stages it shares with `reproduce` must match
    demos = stage_demos(preset, out, False, progress)
    stage_pretrain(preset, out, demos, True, False, progress)
    expert_key = ("eval", "tes", EXPERT)  # the ADE/FDE reference: the same job as the reproduction's
    if not job_path(out, expert_key).is_file():
        run_jobs(preset, out, {expert_key: evaluation_jobs(preset, out)[expert_key]}, progress, desc="expert")

    space = {"point": tune.grid_search(list(range(len(points)))), "seed": tune.grid_search(list(preset.run.seeds))}
    trainable = tune.with_parameters(_trial, preset=preset, points=points, out=str(out), variant=variant)
    if not ray.is_initialized():
        ray.init(address=address, num_cpus=None if address else preset.run.workers, include_dashboard=False,
                 log_to_driver=False, configure_logging=False)
    tuner = tune.Tuner(tune.with_resources(trainable, {"cpu": TRIAL_CPUS}), param_space=space,
                       tune_config=tune.TuneConfig(metric="success_rate", mode="max"),
                       run_config=tune.RunConfig(name="sweep", storage_path=str(out / "ray_results"),
                                                 verbose=1 if progress else 0))
    results = tuner.fit()
    errors = [str(r.error) for r in results if r.error is not None]
    if errors:
        raise RuntimeError(f"{len(errors)} trial(s) failed; the first: {errors[0]}")
    trials = [dict(r.metrics["trial"]) for r in results]
    return write_sweep_report(out, preset, points, trials, variant, command)


def _trial(config: Mapping[str, Any], preset: Preset, points: Sequence[dict], out: str, variant: str) -> None:
    """One Tune trial: train, evaluate on TES, report the metrics (and where its episode records are)."""
    import torch
    from ray import tune

    from intersection_gym.evaluation import evaluate_decision_maker
    from intersection_gym.reproduce.training import history_length, run_name, train_run
    from intersection_gym.scenario_seeds import first_seeds

    torch.set_num_threads(1)
    root = Path(out)
    point, seed = points[config["point"]], int(config["seed"])
    trial_preset = with_point(preset, point)
    runs_dir = root / "sweep" / "runs" / point_folder(point)
    runs_dir.mkdir(parents=True, exist_ok=True)
    result = train_run(trial_preset, runs_dir, root / "gpt", variant, seed)
    name = run_name(variant, seed)
    import sb3_gpt  # noqa: F401
    from intersection_gym.training_callbacks import load_dqn

    model = load_dqn(runs_dir / name / "model.zip", device="cpu")
    env_config = trial_preset.env_config(observation={"history_length": history_length(trial_preset, variant)})
    records = evaluate_decision_maker(model, env_config, first_seeds("tes", trial_preset.evaluate.episodes),
                                      progress=False)
    records_path = runs_dir / name / "tes.json"
    write_json(records_path, {"records": records})
    expert = {r["seed"]: r for r in json.loads((root / "eval" / "tes" / "expert.json").read_text())["records"]}
    metrics = run_metrics(records, expert)
    trial = {"point": config["point"], "params": point, "seed": seed, "records": str(records_path),
             "train_seconds": result["train_seconds"], "train_collisions": result["train_collisions_total"],
             "final_validation_success": result["eval_success"][-1], **metrics}
    tune.report({"success_rate": metrics["success_rate"], "collision_rate": metrics["collision_rate"],
                 "trial": trial})


def write_sweep_report(out: Path, preset: Preset, points: Sequence[dict], trials: Sequence[dict], variant: str,
                       command: str | None) -> Path:
    """``<out>/sweep/report.md``, ``trials.csv`` and ``results.json``: one row per grid point, mean +- std over
    seeds, in the columns of the reproduction's Table 2."""
    from intersection_gym.reproduce.report import TABLE2_COLUMNS, markdown_table, write_csv

    folder = out / "sweep"
    rows: dict[str, dict[str, float]] = {}
    for index, point in enumerate(points):
        per_seed = [{k: t[k] for k in t if isinstance(t[k], (int, float)) and k not in ("point", "seed")}
                    for t in trials if t["point"] == index]
        label = ", ".join(f"{k}={v}" for k, v in point.items()) or "preset"
        rows[label] = over_seeds(per_seed)
    lines = [f"# Sweep: `{variant}` on Ray Tune, preset `{preset.name}`", "",
             f"Command: `{command or 'intersection-gym sweep'}`  ",
             f"{len(trials)} trials = {len(points)} grid points x seeds {list(preset.run.seeds)}; each evaluated on "
             f"the first {preset.evaluate.episodes} TES seeds; `a ± b` is mean ± std over seeds.", "",
             *markdown_table(rows, list(rows), TABLE2_COLUMNS), ""]
    write_csv(folder / "trials.csv", [{k: v for k, v in t.items() if k != "params"} |
                                       {f"param:{k}": v for k, v in t["params"].items()} for t in trials])
    write_json(folder / "results.json", {"preset": preset.to_dict(), "variant": variant, "points": points,
                                         "rows": rows, "trials": list(trials)})
    write_text(folder / "report.md", "\n".join(lines) + "\n")
    return folder


def main(argv: list[str] | None = None, prog: str | None = None) -> int:
    """:param prog: the command's name in usage and error messages (``intersection-gym sweep`` from the CLI)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = argparse.ArgumentParser(prog=prog or "python -m intersection_gym.reproduce.sweep",
                                     description=__doc__.split("\n")[0].replace("``", ""))
    parser.add_argument("--preset", default="quick", help="a shipped preset or a TOML file (default: quick)")
    parser.add_argument("--out", type=Path, required=True, help="output folder of the sweep (reused by a later run)")
    parser.add_argument("--grid", action="append", default=[], metavar="SECTION.KEY=[V1, V2]",
                        help="a hyperparameter and its values (TOML list); repeatable: the grid is their product")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="SECTION.KEY=VALUE",
                        help="override a preset value for every trial, TOML syntax; repeatable")
    parser.add_argument("--variant", default="drl_gpt", choices=TRAINED_VARIANTS,
                        help="the trained variant whose hyperparameters are swept (default drl_gpt)")
    parser.add_argument("--address", default=None, help="Ray cluster address (default: start a local Ray)")
    parser.add_argument("--no-progress", action="store_true", help="no progress output")
    args = parser.parse_args(argv)
    try:
        preset = load_preset(args.preset, args.overrides)
        folder = sweep(preset, args.out, parse_grid(args.grid), variant=args.variant, address=args.address,
                       progress=not args.no_progress, command=f"{parser.prog} {shlex.join(argv)}")
    except PresetError as error:
        parser.error(str(error))
    print(f"report: {folder / 'report.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
