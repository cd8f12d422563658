"""The report folder: ``report.md``, CSV and JSON results, PNG figures and a clip, built from a run's artifacts.

Written into ``<out>/.report.partial`` and renamed to ``<out>/report`` when complete. Nothing here runs a
policy except the clip (one rendered TES episode of the first DRL-GPT seed).
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import platform
import shutil
from collections import defaultdict
from collections.abc import Mapping, Sequence
from datetime import date
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

from intersection_gym.actions import action_accelerations
from intersection_gym.atomic_files import replace_dir, replacing, write_json, write_text
from intersection_gym.episode_summary import SUDDEN_BRAKE_THRESHOLD
from intersection_gym.methods import EXPERT, REGISTRY
from intersection_gym.reproduce import figures
from intersection_gym.reproduce.metrics import over_seeds, run_metrics
from intersection_gym.reproduce.pipeline import (
    OFFLINE_PREFIX,
    cloned_methods,
    evaluation_jobs,
    load_job,
    offline_folder,
    offline_info,
    offline_methods,
    offline_skipped,
    runnable_jobs,
)
from intersection_gym.reproduce.preset import Preset, is_finetuned, prior_temperature
from intersection_gym.reproduce.training import history_length, run_name
from intersection_gym.rollout import rollout

LABELS = {  # the baselines' labels are the method registry's (intersection_gym.methods)
    "drl_gpt": "DRL-GPT (pretrained GPT + DQN)", **{name: method.label for name, method in REGISTRY.items()},
    "mlp": "DQN, MLP from scratch", "bc_no_attention": "GPT behaviour cloning, no vehicle attention",
    "bc": "GPT behaviour cloning, vehicle attention", "gpt_scratch": "DQN, GPT architecture from scratch",
    "offline_cql": "Offline RL: d3rlpy DiscreteCQL", "offline_bc": "Offline RL: d3rlpy DiscreteBC",
}
ABLATION = ("mlp", "bc_no_attention", "bc", "gpt_scratch", "drl_gpt")  # the paper's Table 3 order
OFFLINE_ROWS = ("offline_bc", "offline_cql")  # d3rlpy's rows (offline.algorithms), after the GPT clone


def ablation_rows(preset: Preset) -> tuple[str, ...]:
    """Table 3's rows: :data:`ABLATION`, with ``pretrain.ablation_context_length = K`` the clone and DRL-GPT at
    ``K`` steps of context (``bc_k<K>``, ``drl_gpt_k<K>``) next to their full-context rows, and with
    ``offline.algorithms`` d3rlpy's rows (``offline_bc``, ``offline_cql``) after the GPT clone."""
    short = preset.pretrain.ablation_context_length
    offline = tuple(row for row in OFFLINE_ROWS if row.removeprefix(OFFLINE_PREFIX) in preset.offline.algorithms)
    if not short:
        return (*ABLATION[:3], *offline, *ABLATION[3:])
    return ("mlp", "bc_no_attention", f"bc_k{short}", "bc", *offline, "gpt_scratch", f"drl_gpt_k{short}", "drl_gpt")


def label(method: str) -> str:
    """A method's name in the tables."""
    if method in LABELS:
        return LABELS[method]
    for prefix, text in (("bc_k", "GPT behaviour cloning, {} step(s) of context"),
                         ("drl_gpt_k", "DRL-GPT from the GPT with {} step(s) of context")):
        if method.startswith(prefix) and method.removeprefix(prefix).isdigit():
            return text.format(method.removeprefix(prefix))
    return method
# below these sizes a run is "toy-sized": the report says that its numbers show the pipeline runs, no more
TOY_EVALUATION_EPISODES = 100  # evaluate.episodes: a rate's standard error is up to 5 points at 100
TOY_TRAINING_STEPS = 5_000  # train.steps
TOY_DEMONSTRATIONS = 100  # demos.episodes
TOY_PRESETS = ("quick", "occluded_quick")  # shipped toy-sized presets, named so whatever their sizes
TABLE2_COLUMNS = (("success_rate", "success (%)", 100, 2), ("collision_rate", "collision (%)", 100, 2),
                  ("timeout_rate", "timeout (%)", 100, 2),
                  ("hidden_collision_share", "collisions with a vehicle hidden 1 s before (% of collisions)", 100, 0),
                  ("ade", "ADE (m)", 1, 2), ("fde", "FDE (m)", 1, 2),
                  ("travel_time", "travel time (s)", 1, 2), ("sudden_brakes_per_100", "sudden brakes / 100 ep", 1, 1),
                  ("safe_distance_median", "median safe distance (m)", 1, 2), ("mean_gap", "mean gap (m)", 1, 2),
                  ("episode_return", "episode return", 1, 2))
ABLATION_COLUMNS = tuple(c for c in TABLE2_COLUMNS if c[0] in ("success_rate", "collision_rate", "timeout_rate",
                                                               "hidden_collision_share", "travel_time"))


def method_group(method: str) -> str:
    """``drl_gpt_seed3`` -> ``drl_gpt``; other method names are their own group."""
    head, sep, tail = method.rpartition("_seed")
    return head if sep and tail.isdigit() else method


def write_report(preset: Preset, out: Path, command: str | None = None) -> Path:
    """Build ``<out>/report`` from the saved artifacts of every stage; return its path."""
    partial = out / ".report.partial"
    shutil.rmtree(partial, ignore_errors=True)
    partial.mkdir()
    jobs = {key: load_job(out, key) for key in runnable_jobs(preset, out)}
    expert = {split: {r["seed"]: r for r in jobs[("eval", split, EXPERT)]} for split in preset.evaluate.splits}

    tables: dict[str, dict[str, dict[str, dict[str, float]]]] = {"eval": {}, "transfer": {}}
    per_seed: dict[tuple[str, str, str], list[dict[str, float]]] = defaultdict(list)
    for (group, where, method), records in jobs.items():
        reference = expert.get(where) if group == "eval" else None
        per_seed[(group, where, method_group(method))].append(run_metrics(records, reference))
    for (group, where, name), metrics in per_seed.items():
        tables[group].setdefault(where, {})[name] = over_seeds(metrics)

    runs = [json.loads((out / "runs" / run_name(v, s) / "result.json").read_text())
            for v in preset.train.variants for s in preset.run.seeds]
    pretraining = {folder: _checkpoint_summary(out / folder) for folder, _ in cloned_methods(preset).values()}
    timings = json.loads((out / "timings.json").read_text()) if (out / "timings.json").is_file() else {}
    selections = {f"{r['variant']}_seed{r['seed']}": json.loads(path.read_text()) for r in runs
                  if (path := out / "runs" / run_name(r["variant"], r["seed"]) / "selection.json").is_file()}
    offline = offline_summary(preset, out)

    table2 = ["drl_gpt", *preset.evaluate.baselines]
    _write_tables(partial, tables, table2, ablation_rows(preset), runs)
    _write_figures(partial, jobs, table2, preset.evaluate.splits, runs)
    clip = _write_clip(partial, preset, out, jobs)
    meta = _meta(preset, timings, command)
    meta["demonstrations"] = _demonstration_seeds(out / "demos")
    write_json(partial / "results.json", {"meta": meta, "table2": tables["eval"], "transfer": tables["transfer"],
                                          "training": runs, "pretraining": pretraining, "selection": selections,
                                          "offline": offline})
    write_text(partial / "report.md", _markdown(preset, meta, tables, table2, runs, pretraining, clip, selections,
                                                offline))
    return replace_dir(partial, out / "report")


# -- tables ---------------------------------------------------------------------------------------------------------
def _write_tables(folder: Path, tables: Mapping[str, Any], table2: Sequence[str], ablation: Sequence[str],
                  runs: Sequence[dict]) -> list[Path]:
    rows = []
    for split, methods in tables["eval"].items():
        for method, m in methods.items():
            rows.append({"split": split, "method": method, **m})
    paths = [write_csv(folder / "table2.csv", [r for r in rows if r["method"] in table2]),
             write_csv(folder / "table3.csv", [r for r in rows if r["method"] in ablation]),
             write_csv(folder / "transfer.csv", [{"setting": s, "method": m, **v}
                                                  for s, methods in tables["transfer"].items()
                                                  for m, v in methods.items()]),
             write_csv(folder / "training.csv", [{k: v for k, v in r.items() if not isinstance(v, list)}
                                                  for r in runs])]
    return paths


def write_csv(path: Path, rows: Sequence[Mapping[str, Any]]) -> Path:
    buffer = io.StringIO()
    fields = list(dict.fromkeys(k for r in rows for k in r))
    writer = csv.DictWriter(buffer, fieldnames=fields, lineterminator="\n")
    writer.writeheader()
    # a table in a cell (e.g. training's evaluated_model) as JSON, which a CSV reader can parse back
    writer.writerows({k: json.dumps(v) if isinstance(v, Mapping) else v for k, v in r.items()} for r in rows)
    return write_text(path, buffer.getvalue())


def _cell(m: Mapping[str, float], key: str, scale: float, digits: int) -> str:
    value = m.get(key, math.nan)
    if value is None or math.isnan(value):
        return "-"
    text = f"{scale * value:.{digits}f}"
    seeds = m.get("seeds", 1)
    if seeds > 1:
        std = m.get(f"{key}_std", math.nan)
        if std is not None and not math.isnan(std):
            text += f" ± {scale * std:.{digits}f}"
        runs = m.get(f"{key}_runs", seeds)
        if runs < seeds:  # some seeds had no value (e.g. no success for a travel time)
            text += f" ({runs} of {seeds} runs)"
    return text


def markdown_table(methods: Mapping[str, Mapping[str, float]], order: Sequence[str],
           columns: Sequence[tuple[str, str, float, int]]) -> list[str]:
    lines = ["| method | runs × episodes | " + " | ".join(c[1] for c in columns) + " |",
             "| --- | ---: | " + " | ".join("---:" for _ in columns) + " |"]
    for method in order:
        if method not in methods:
            continue
        m = methods[method]
        lines.append(f"| {label(method)} | {m['seeds']} × {int(m['episodes'])} | "
                     + " | ".join(_cell(m, key, scale, digits) for key, _, scale, digits in columns) + " |")
    return lines


# -- figures --------------------------------------------------------------------------------------------------------
def _write_figures(folder: Path, jobs: Mapping[tuple, list[dict]], table2: Sequence[str], splits: Sequence[str],
                   runs: Sequence[dict]) -> list[Path]:
    def pooled(split: str, group: str) -> list[list[dict]]:
        return [records for (g, s, m), records in jobs.items() if g == "eval" and s == split
                and method_group(m) == group]

    gaps = {title: {split: {group: [r[key] for rs in pooled(split, group) for r in rs] for group in table2}
                    for split in splits}
            for key, title in (("mean_gap", "time-averaged gap to the nearest vehicle per episode"),
                               ("min_gap", "smallest gap per episode"))}
    paths = [figures.safe_distance_boxplots(folder / "fig7_safe_distance.png", gaps)]
    returns = {group: np.mean([[r["episode_return"] for r in rs] for rs in pooled("tes", group)], axis=0)
               for group in table2}
    paths.append(figures.episode_return_curves(folder / "fig8_episode_return.png", returns))
    samples = {}
    for group in table2:
        steps = [(p, s, g) for rs in pooled("tes", group) for r in rs
                 for p, s, g in zip(r["trajectory"], r["speeds"], r["gaps"])]
        samples[group] = {"x": [p[0] for p, _, _ in steps], "y": [p[1] for p, _, _ in steps],
                          "speed": [s for _, s, _ in steps],
                          "gap": [math.inf if g is None else g for _, _, g in steps]}
    paths.append(figures.route_heatmaps(folder / "fig9_heatmaps.png", samples))
    curves: dict[str, dict[str, list]] = {}
    for r in runs:
        c = curves.setdefault(r["variant"], {"steps": [], "success": [], "collisions": []})
        c["steps"].append(r["eval_steps"])
        c["success"].append(r["eval_success"])
        c["collisions"].append(r["train_collisions"])
    paths.append(figures.learning_curves(folder / "learning_curves.png", curves))
    return paths


def _write_clip(folder: Path, preset: Preset, out: Path, jobs: Mapping[tuple, list[dict]]) -> dict[str, Any]:
    """Render the first TES episode that the first DRL-GPT seed completes successfully (the first episode if
    none): ``crossing.gif`` (every decision) and ``filmstrip.png`` (``report.clip_frames`` of them)."""
    import gymnasium as gym
    from PIL import Image

    import sb3_gpt  # noqa: F401
    from intersection_gym import ENV_ID
    from intersection_gym.training_callbacks import load_dqn

    name = run_name("drl_gpt", preset.run.seeds[0])
    records = jobs[("eval", "tes", name)]
    chosen = next((r for r in records if r["outcome"] == "success"), records[0])
    model = load_dqn(out / "runs" / name / "model.zip", device="cpu")
    config = preset.env_config(observation={"history_length": history_length(preset, "drl_gpt")})
    env = gym.make(ENV_ID, config=config, render_mode="rgb_array")
    frames, times = [], []

    def act(observation: np.ndarray, first: bool) -> int:
        action, _ = model.predict(observation, deterministic=True)
        return int(action)

    def draw(*_: object) -> None:  # after the reset (t = 0) and after every decision
        frames.append(env.render())
        times.append(times[-1] + config.simulation.decision_period if times else 0.0)

    try:
        info = rollout(env, chosen["seed"], act, on_reset=draw, on_step=draw)
        fps = env.metadata.get("render_fps", 2)
    finally:
        env.close()
    outcome = info["episode_summary"]["outcome"]
    picks = np.unique(np.linspace(0, len(frames) - 1, min(preset.report.clip_frames, len(frames))).round()
                      .astype(int))
    figures.filmstrip(folder / "filmstrip.png", [frames[i] for i in picks], [f"t = {times[i]:.1f} s" for i in picks])
    images = [Image.fromarray(f) for f in frames]
    with replacing(folder / "crossing.gif") as tmp:
        images[0].save(tmp, format="GIF", save_all=True, append_images=images[1:], duration=int(1000 / fps),
                       loop=0)
    return {"run": name, "seed": chosen["seed"], "outcome": outcome, "decisions": len(frames) - 1}


# -- markdown -------------------------------------------------------------------------------------------------------
def _markdown(preset: Preset, meta: Mapping[str, Any], tables: Mapping[str, Any], table2: Sequence[str],
              runs: Sequence[dict], pretraining: Mapping[str, Any], clip: Mapping[str, Any],
              selections: Mapping[str, Mapping[str, Any]], offline: Mapping[str, Any]) -> str:
    e = preset.evaluate
    lines = [f"# Reproduction report: preset `{preset.name}`", "", *toy_banner(preset),
             f"Command: `{meta['command']}`  ", f"Date: {meta['date']}; machine: {meta['machine']}; "
             f"commit: {meta.get('commit') or 'unknown'}  ",
             f"Stage wall times (s): {', '.join(f'{k} {v:.0f}' for k, v in meta['timings'].items()) or '-'}  ",
             f"Versions: {', '.join(f'{k} {v}' for k, v in meta['versions'].items())}", "",
             f"Scenario: `{preset.env.get('config', 'default')}`. Scenario seeds: "
             + ", ".join(f"{s.upper()} = the first {e.episodes} {'training' if s == 'trs' else 'test'} seeds "
                         f"({'0' if s == 'trs' else '1,000,000'}..)" for s in dict.fromkeys([*e.splits,
                                                                                          *e.ablation_splits]))
             + f"; DQN trained on TRS scenarios with seeds {list(preset.run.seeds)}. `a ± b` is the "
             "mean ± population std (ddof = 0) over training seeds (rows with one run show the value). ADE/FDE "
             "against the expert's trajectory in the same scenario.", "", *model_selection_notes(runs)]
    for split in e.splits:
        lines += [f"## Table 2 analogue: {split.upper()}", "",
                  *markdown_table(tables["eval"].get(split, {}), table2, TABLE2_COLUMNS), ""]
    lines += [sudden_brakes_note(preset), ""]
    tes = tables["eval"].get("tes", {})
    lines += ["## DRL-GPT against each method (TES)", "", *comparison_table(tes, "drl_gpt", table2[1:]), ""]
    lines += ["## Table 3 analogue: ablation", ""]
    ablation = ablation_rows(preset)
    for split in e.ablation_splits:
        lines += [f"{split.upper()}:", "", *markdown_table(tables["eval"][split], ablation, ABLATION_COLUMNS), ""]
    short = preset.pretrain.ablation_context_length
    offline_rows = [row for row in ablation if row in OFFLINE_ROWS]
    pairs = [("drl_gpt", ["bc", *offline_rows, *([f"drl_gpt_k{short}"] if short else []), "gpt_scratch", "mlp"])]
    if short:
        pairs.append(("bc", [f"bc_k{short}"]))
    # d3rlpy's rows against our clones: its one-step policies against the GPT clone (and the one-step clone)
    pairs += [(row, ["bc", *([f"bc_k{short}"] if short else [])]) for row in offline_rows]
    lines += offline_lines(offline)
    for subject, others in pairs:
        table = comparison_table(tes, subject, others)
        if table:  # not for a row left out (an offline-RL row without d3rlpy)
            lines += [f"{label(subject)} against the ablation's rows (TES):", "", *table, ""]
    accuracy = {k: v.get("val_accuracy") for k, v in pretraining.items()}
    lines += [f"Behaviour-cloning validation action accuracy: with vehicle attention {_pct(accuracy['gpt'])}"
              + (f", without {_pct(accuracy['gpt_no_attention'])}" if "gpt_no_attention" in accuracy else "")
              + (f", with {short} step(s) of context (same data) {_pct(accuracy[f'gpt_k{short}'])}" if short else "")
              + ".", ""]
    demonstrator = {EXPERT: "SUMO's driver (labels: its accelerations, discretised)"}.get(
        preset.demos.demonstrator, f"`{preset.demos.demonstrator}` acting through the agent's actions")
    if preset.demos.privileged:
        demonstrator += (", deciding from the full view of the world (privileged: no occlusion, noise or drop-outs) "
                         "while the episodes record the agent's own observation")
    lines += [f"Demonstrations: {preset.demos.episodes} successful episodes of {demonstrator} on TRS seeds"
              + demonstrator_outcomes(meta.get("demonstrations", {})) + "."]
    rounds = pretraining["gpt"].get("dagger_rounds") or []
    if rounds:
        outcomes = "; ".join(f"round {r['round']}: " + ", ".join(f"{k} {v}" for k, v in sorted(r["outcomes"].items()))
                             for r in rounds)
        lines += [f"DAgger (GPT with vehicle attention): {len(rounds)} round{'s' if len(rounds) != 1 else ''} of "
                  f"{preset.pretrain.dagger_episodes} "
                  f"episodes of the clone on fresh TRS seeds, labelled by the demonstrator ({outcomes})."]
    if preset.train.margin_weight > 0:
        lines += [f"DRL-GPT fine-tuning: DQfD (`sb3_gpt.DQfD`: Double DQN targets plus the large-margin loss on the "
                  f"pretraining pairs, margin {preset.train.margin}, weight {preset.train.margin_weight})."]
    beta = prior_temperature(preset)
    if beta > 0 and any(is_finetuned(variant) for variant in preset.train.variants):
        n_steps = int({**preset.train.common, **preset.train.finetune}.get("n_steps", 1))
        every = "at every step" if n_steps == 1 else f"once every {n_steps} steps (n-step returns, n = {n_steps})"
        lines += [f"DRL-GPT fine-tuning: Q-learning regularised toward the clone (`sb3_gpt.prior_q`: the return minus "
                  f"{beta:g} x the KL divergence from the frozen clone's policy, charged {every}; soft TD targets; "
                  f"the greedy action maximises Q + {beta:g} log pi_clone)."]
    lines += [""]
    if tables["transfer"]:
        lines += ["## Transfer: trained on the preset's env, evaluated elsewhere (TES seeds)", "",
                  "ADE and FDE are `nan` in `transfer.csv`: they compare the ego's trajectory with the expert's on the "
                  "same scenario, and the transfer settings do not evaluate the expert.", ""]
        for setting, methods in tables["transfer"].items():
            lines += [f"`{setting}`: {json.dumps(preset.transfer.settings[setting])}", "",
                      *markdown_table(methods, list(dict.fromkeys([*table2, *ablation])), ABLATION_COLUMNS), ""]
    lines += ["## Training", "", "| run | env steps | env steps/s | training episodes | training collisions | "
              "validation success, first -> last | evaluated model | resumed at |",
              "| --- | ---: | ---: | ---: | ---: | --- | --- | --- |"]
    for r in runs:
        speed = f"{r['env_steps_per_s']:.0f}" if r.get("env_steps_per_s") else "-"
        chosen = r.get("evaluated_model") or {}
        evaluated = f"step {chosen['step']} ({chosen['which']})" if chosen else "-"
        lines.append(f"| {r['variant']}_seed{r['seed']} | {r['steps']} | {speed} | {r['train_episodes']} | "
                     f"{r['train_collisions_total']} | {r['eval_success'][0]:.2f} -> {r['eval_success'][-1]:.2f} | "
                     f"{evaluated} | {r['resumed_at'] or '-'} |")
    if offline.get("policies"):
        lines += ["", "## Offline RL training (d3rlpy)", "", *offline_training_lines(offline)]
    if selections:
        lines += ["", "## Model selection", "", *selection_lines(selections)]
    which = ("the first TES episode it completes" if clip["outcome"] == "success"
             else "it completes no TES episode: the first one")
    lines += ["", "## Figures", "",
              "Learning curves (validation success on the same validation seeds; collisions during training):", "",
              "![learning curves](learning_curves.png)", "",
              "Figure 7 analogue, safe distance per episode (top: the gap to the nearest vehicle averaged over the "
              "episode; bottom: its minimum, which passing oncoming traffic caps at 1.4 m, the lane width minus a car "
              "width):", "", "![safe distance](fig7_safe_distance.png)", "",
              "Figure 8 analogue, return per episode:", "", "![episode return](fig8_episode_return.png)", "",
              "Figure 9 analogue, mean gap and speed along the route (TES):", "", "![heatmaps](fig9_heatmaps.png)",
              "", f"The trained agent ({clip['run']}) on TES seed {clip['seed']} ({clip['outcome']}, "
              f"{clip['decisions']} decisions; {which}): `crossing.gif`", "",
              "![filmstrip](filmstrip.png)", "",
              "Files: `table2.csv`, `table3.csv`, `transfer.csv`, `training.csv`, `results.json` (everything above)."]
    return "\n".join(lines) + "\n"


def comparison_table(methods: Mapping[str, Mapping[str, float]], subject: str, others: Sequence[str]) -> list[str]:
    """``subject`` minus each of ``others`` in success and collision rate, with 95% intervals of the difference
    (:func:`~intersection_gym.evaluation.difference_interval`), and in travel time on successful episodes.

    A row with several training seeds enters with its mean rate over them and the episodes of one seed: the seeds
    replay the same scenarios, so pooling their episodes as independent would overstate the evidence. A verdict
    ("higher", "fewer", ...) is given only where the interval excludes 0.
    """
    from intersection_gym.evaluation import difference_interval

    others = [other for other in others if other in methods]
    if subject not in methods or not others:
        return []
    lines = ["| against | success difference (points, 95% CI) | collision difference (points, 95% CI) | "
             "travel time difference (s) |", "| --- | --- | --- | ---: |"]
    a = methods[subject]
    for other in others:
        b = methods[other]
        cells = []
        for key, above, below in (("success_rate", "higher", "lower"), ("collision_rate", "more", "fewer")):
            n_a, n_b = int(a["episodes"]), int(b["episodes"])
            low, high = difference_interval(round(a[key] * n_a), n_a, round(b[key] * n_b), n_b)
            verdict = above if low > 0 else below if high < 0 else "not separated"
            cells.append(f"{100 * (a[key] - b[key]):+.2f} [{100 * low:+.2f}, {100 * high:+.2f}]: {verdict}")
        travel = a["travel_time"] - b["travel_time"]
        cells.append("-" if math.isnan(travel) else f"{travel:+.2f}")
        lines.append(f"| {label(other)} | " + " | ".join(cells) + " |")
    seeds = int(a.get("seeds", 1))
    lines += ["", f"{label(subject)}: the mean over {seeds} training seed{'s' if seeds != 1 else ''}, "
              f"entered as {int(a['episodes'])} episodes (one seed's; the seeds replay the same scenarios). "
              "Intervals: Newcombe's hybrid score interval of a difference of two rates."]
    return lines


def offline_summary(preset: Preset, out: Path) -> dict[str, Any]:
    """The offline-RL part of the report (``results.json``'s ``offline``): the algorithms, seeds and steps asked for,
    why the stage was skipped (``None`` when d3rlpy is there), the rows left out for it (``not_evaluated``: those
    without saved evaluations) and each saved policy's training info (read without d3rlpy); ``{}`` when
    ``offline.algorithms`` is empty."""
    if not preset.offline.algorithms:
        return {}
    policies = {method: offline_info(folder) for method, (algorithm, seed) in offline_methods(preset).items()
                if (folder := offline_folder(out, algorithm, seed)).is_dir()}
    left_out = set(evaluation_jobs(preset, out)) - set(runnable_jobs(preset, out))
    return {"algorithms": list(preset.offline.algorithms), "seeds": list(preset.offline_seeds),
            "n_steps": preset.offline.n_steps, "skipped": offline_skipped(preset),
            "not_evaluated": sorted({key[-1] for key in left_out}), "policies": policies}


def offline_lines(offline: Mapping[str, Any]) -> list[str]:
    """What Table 3's offline-RL rows are, or why (some of) them are missing: d3rlpy is not installed."""
    if not offline:
        return []
    algorithms = " and ".join(LABELS[f"{OFFLINE_PREFIX}{a}"].removeprefix("Offline RL: d3rlpy ")
                              for a in offline["algorithms"])
    if offline["not_evaluated"]:
        shown = " Rows evaluated before, by a run with d3rlpy, are shown." if offline["policies"] else ""
        return [f"**Offline-RL rows skipped** (`offline.algorithms = {offline['algorithms']}`; not evaluated: "
                f"{', '.join(offline['not_evaluated'])}): {offline['skipped']}.{shown}", ""]
    earlier = (" d3rlpy is not installed where this report was made; the rows are from an earlier run that had it."
               if offline["skipped"] else "")
    return [f"Offline-RL rows: d3rlpy's {algorithms}, trained for {offline['n_steps']:,} gradient steps per seed "
            f"(seeds {offline['seeds']}) on the demonstrations' training split, the GPT clone's, with one step of "
            "observation (flattened); evaluated on the same scenario seeds as the other rows. Their training: the "
            f"\"Offline RL training\" table.{earlier}", ""]


def offline_training_lines(offline: Mapping[str, Any]) -> list[str]:
    """Per saved offline-RL policy: gradient steps, batch size, the data it saw, its last epoch's losses and its
    training time."""
    lines = ["| policy | d3rlpy algorithm | gradient steps | batch size | episodes (transitions) | last epoch's loss | "
             "train seconds | d3rlpy |", "| --- | --- | ---: | ---: | ---: | --- | ---: | --- |"]
    for method, info in offline["policies"].items():
        settings = info["settings"]
        losses = info.get("losses") or [{}]
        loss = ", ".join(f"{k} {v:.4g}" for k, v in losses[-1].items()) or "-"
        batch = settings.get("batch_size") or "d3rlpy's default"
        lines.append(f"| {method} | {info['d3rlpy_algorithm']} | {settings['n_steps']:,} | {batch} | "
                     f"{info['episodes']} ({info['transitions']:,}) | {loss} | {info['train_seconds']:.1f} | "
                     f"{info.get('packages', {}).get('d3rlpy') or '-'} |")
    return lines


def selection_lines(selections: Mapping[str, Mapping[str, Any]]) -> list[str]:
    """The selection stage's table (``runs/<run>/selection.json``): each candidate checkpoint's validation success
    and collisions with 95% Wilson intervals, the chosen one in bold, and the margin over the runner-up."""
    if not selections:
        return []
    first = next(iter(selections.values()))
    lines = [f"Each run's evaluated policy: the best of its candidate checkpoints (the best of its learning curve) on "
             f"validation seeds {first['seeds'][0]:,}..{first['seeds'][1]:,} (neither TRS, TES nor the curves' "
             "seeds), highest success, then fewest collisions, then earliest.", "",
             "| run | candidates: step: success % [95% CI], collisions % | chosen | success margin over the runner-up "
             "(points, 95% CI) |", "| --- | --- | ---: | --- |"]
    for name, selection in selections.items():
        cells = []
        for c in selection["candidates"]:
            n = c["episodes"]
            low, high = c["success_ci95"]
            text = (f"{c['step']}: {100 * c['successes'] / n:.1f} [{100 * low:.1f}, {100 * high:.1f}], "
                    f"{100 * c['collisions'] / n:.1f}")
            cells.append(f"**{text}**" if c["step"] == selection["chosen_step"] else text)
        margin = selection.get("success_margin_ci95")
        margin_text = "-" if margin is None else f"[{100 * margin[0]:+.1f}, {100 * margin[1]:+.1f}]"
        lines.append(f"| {name} | {'; '.join(cells)} | {selection['chosen_step']} | {margin_text} |")
    return lines


def demonstrator_outcomes(seeds: Mapping[str, Any]) -> str:
    """What the demonstrator itself did on the TRS seeds it drove (``demonstrate``'s record in the dataset's metadata):
    the ceiling a clone of it aims at; empty when not recorded (SUMO's driver's datasets)."""
    outcomes = seeds.get("outcomes")
    if not outcomes:
        return ""
    n = sum(outcomes.values())
    parts = ", ".join(f"{outcome} {100 * outcomes.get(outcome, 0) / n:.1f}%" for outcome in ("success", "collision",
                                                                                           "timeout"))
    return (f" (on the {n} seeds {seeds['first_seed']}..{seeds['last_seed']} it drove to collect them, itself: "
            f"{parts}; the ceiling its clone aims at)")


def toy_banner(preset: Preset) -> list[str]:
    """The report's opening warning for a toy-sized run (the ``quick`` preset, or any run below the ``TOY_*`` sizes);
    no lines for a full-sized one."""
    small = []
    if preset.evaluate.episodes < TOY_EVALUATION_EPISODES:
        n = preset.evaluate.episodes
        small.append(f"{n} evaluation episodes per row (a rate moves in steps of {100 / n:.1f} points, so rows that "
                     "agree here are not shown to be equal)")
    if preset.train.steps < TOY_TRAINING_STEPS:
        small.append(f"{preset.train.steps:,} DQN steps per run (far too few for DQN to learn the task: the trained "
                     "rows show that training runs, not what it reaches)")
    if preset.demos.episodes < TOY_DEMONSTRATIONS:
        small.append(f"{preset.demos.episodes} demonstration episodes")
    if not small and preset.name not in TOY_PRESETS:
        return []
    return [f"> **A toy-sized run** (preset `{preset.name}`): its numbers show that every stage of the pipeline runs "
            "end to end, not what the method achieves. " + ("Sizes: " + "; ".join(small) + ". " if small else "")
            + "The measured experiments are `intersection-gym reproduce --preset occluded` (the occluded scenario) and "
            "`--preset paper` (the default scenario); their reports and the comparison with the paper: "
            "docs/results.md.", ""]


def model_selection_notes(runs: Sequence[Mapping[str, Any]]) -> list[str]:
    """A note per trained run whose evaluated policy is its step-0 one (``evaluate.model = "best"`` where no later
    validation beat the first, ties going to the earliest): its rows are then not what their names say."""
    untouched = {"drl_gpt": "the pretrained GPT before any fine-tuning (the same policy as the GPT behaviour-cloning "
                            "row)", "gpt_scratch": "an untrained, randomly initialised network",
                 "mlp": "an untrained, randomly initialised network"}
    notes = []
    for r in runs:
        chosen = r.get("evaluated_model") or {}
        if chosen.get("step") == 0 and r.get("steps", 0) > 0:
            notes.append(f"- `{r['variant']}_seed{r['seed']}`: the evaluated model is its step-0 policy, "
                         f"{untouched.get(r['variant'], 'the policy before training')}: with `evaluate.model = "
                         f"\"{chosen.get('which')}\"` no later validation success beat the first "
                         f"({chosen.get('validation_success', math.nan):.2f}; ties go to the earliest).")
    if not notes:
        return []
    return ["**Model selection picked untrained policies** (see the Training table's evaluated model; "
            "`evaluate.model = \"last\"` evaluates the final policies instead):", "", *notes, ""]


def sudden_brakes_note(preset: Preset) -> str:
    """What the sudden-brakes column counts, and why SUMO's driver (the expert) scores high on it."""
    config = preset.env_config()
    strongest = float(min(action_accelerations(config.action)))
    commands = (f"the agents' and baselines' strongest command, {strongest:g} m/s², is above it"
                if strongest > SUDDEN_BRAKE_THRESHOLD else
                f"the action set can command it ({strongest:g} m/s², `{config.action.action_set}`)")
    return (f"Sudden brakes count decisions whose realised ego acceleration is at or below "
            f"{SUDDEN_BRAKE_THRESHOLD:g} m/s²; {commands}. SUMO's driver (the expert) brakes hard by design: its "
            f"car-following model brakes at up to its deceleration limit ({config.ego.max_decel:g} m/s², "
            f"`ego.max_decel`) and, when it must, at up to its emergency deceleration "
            f"({max(config.ego.emergency_decel, config.ego.max_decel):g} m/s², `ego.emergency_decel`), so its count is "
            "high even in the episodes it completes without conflict.")


def _pct(value: float | None) -> str:
    return "-" if value is None else f"{100 * value:.1f}%"


def _demonstration_seeds(demos: Path) -> dict[str, Any]:
    """The seeds a baseline demonstrator drove and its outcomes on them, from the dataset's metadata (``{}`` if the
    dataset does not record them)."""
    from intersection_gym.data.dataset import read_metadata

    return dict(read_metadata(demos).get("seeds") or {})


def _checkpoint_summary(folder: Path) -> dict[str, Any]:
    from sb3_gpt import read_checkpoint_config

    info = read_checkpoint_config(folder)
    history = info["metadata"]["history"]
    return {"val_accuracy": history[-1].get("val_accuracy"), "epochs": len(history),
            "dagger_rounds": info["metadata"].get("dagger_rounds"),
            "pretrain_seconds": info["metadata"].get("pretrain_seconds"),
            "vehicle_attention": info["gpt_config"].vehicle_attention}


def _meta(preset: Preset, timings: Mapping[str, float], command: str | None) -> dict[str, Any]:
    versions = {}
    for package in ("intersection-gym", "torch", "stable-baselines3", "gymnasium", "libsumo", "highway-env"):
        try:
            versions[package] = metadata.version(package)
        except metadata.PackageNotFoundError:
            versions[package] = "not installed"
    return {"command": command or f"intersection-gym reproduce --preset {preset.name}",
            "date": date.today().isoformat(),
            "machine": f"{platform.machine()}, {os.cpu_count()} CPUs, {platform.system()} {platform.release()}, "
                       f"Python {platform.python_version()}",
            "timings": dict(timings), "versions": versions, "preset": preset.to_dict(), "commit": _source_commit()}


def _source_commit() -> str | None:
    """The git commit of the code that wrote the report, with ``+dirty`` for uncommitted changes; ``None`` outside a
    git checkout (an installed wheel)."""
    import subprocess

    folder = Path(__file__).resolve().parent
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=folder, capture_output=True, text=True,
                                check=True, timeout=10).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=folder,
                               capture_output=True, text=True, check=True, timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None
    return commit + ("+dirty" if dirty else "")
