"""The reproduction: every stage of the paper's experiment, resumable, from one preset into one folder.

    intersection-gym reproduce --preset quick --out runs/quick      # minutes; CI runs it
    intersection-gym reproduce --preset paper --out runs/paper      # the full experiment (docs/results.md)

Stages, each reused by a later run with the same ``--out`` unless ``--force``:

1. ``demos/``: demonstrations by ``demos.demonstrator`` (SUMO's driver, or a baseline) on TRS seeds.
2. ``gpt/`` and ``gpt_no_attention/``: behaviour cloning of the GPT with and without vehicle (entity) attention
   (side by side in two processes when ``run.workers >= 2``).
   With ``offline.algorithms``: ``offline/<algorithm>_seed<k>/``, d3rlpy's DiscreteCQL / DiscreteBC on the same
   demonstrations (an optional extra: skipped, with a message, where d3rlpy is not installed).
3. ``runs/<variant>_seed<k>/``: DQN runs of every variant and seed (see :mod:`.training`; resumable mid-run).
4. ``eval/<split>/<method>.json``: every method on the first ``evaluate.episodes`` seeds of TRS and TES, and
   ``transfer/<setting>/<method>.json``: trained agents under other env settings (highway-env, denser traffic).
5. ``report/``: tables, CSV/JSON, figures and a clip, rebuilt from the artifacts above on every run.

With ``run.workers >= 2`` and a spare core (:func:`background_wanted`) the work that depends on nothing but the
preset (the baselines' evaluations, the DQN runs of ``mlp``) starts at once in a low-priority process beside the
stages (:mod:`.background`); the stages that would have done it take back what it has not started and wait for the
rest.

Every artifact is written under a temporary name and renamed when complete (:mod:`intersection_gym.atomic_files`),
so an interrupted run leaves nothing that a later run trusts half-written. ``preset.json`` records the preset an
output folder was made with; running a different preset into it is refused (use ``--force`` or a new ``--out``).
"""

from __future__ import annotations

import functools
import json
import multiprocessing
import os
import queue as queue_module
import shutil
import sys
import time
from collections.abc import Mapping
from concurrent.futures import ProcessPoolExecutor, wait
from pathlib import Path
from typing import Any

from tqdm.auto import tqdm

from intersection_gym.atomic_files import replace_dir, replacing, write_json
from intersection_gym.evaluation import make_decision_maker, method_config
from intersection_gym.methods import EXPERT
from intersection_gym.offline_rl import missing_d3rlpy
from intersection_gym.parallel_evaluation import DecisionMakerSpec, EvaluationJob, evaluate_jobs
from intersection_gym.reproduce.background import Background
from intersection_gym.reproduce.preset import SPLITS, Preset, PresetError, with_defaults
from intersection_gym.reproduce.training import (
    checkpoint_datasets,
    history_length,
    needs_pretraining,
    pretrained_folder,
    run_name,
)
from intersection_gym.scenario_seeds import DAGGER_FIRST_SEED, DAGGER_NO_ATTENTION_OFFSET, SELECTION_SEEDS, first_seeds

CLONED = {"bc": "gpt", "bc_no_attention": "gpt_no_attention"}  # cloned-policy method -> checkpoint folder
# Seeds per background evaluation item: when the evaluate stage begins it takes back the parts not started, so what
# the low-priority process still has to finish alone is at most a part or two, not a whole 1,000-episode job.
BACKGROUND_PART = 100
OFFLINE_PREFIX = "offline_"  # + <algorithm>_seed<k>: an offline-RL policy evaluated as a method


def cloned_methods(preset: Preset) -> dict[str, tuple[str, int]]:
    """The behaviour-cloned GPTs evaluated as methods: ``{method: (checkpoint folder, context length)}``: ``bc``,
    ``bc_no_attention`` (unless ``pretrain.attention_ablation = false``) and, with
    ``pretrain.ablation_context_length = K``, ``bc_k<K>``."""
    k, short = preset.pretrain.context_length, preset.pretrain.ablation_context_length
    methods = {method: (folder, k) for method, folder in CLONED.items()
               if method == "bc" or preset.pretrain.attention_ablation}
    if short:
        methods[f"bc_k{short}"] = (f"gpt_k{short}", short)
    return methods


def reproduce(preset: Preset, out: Path | str, *, force: bool = False, progress: bool = True,
              command: str | None = None) -> Path:
    """Run (or finish) every stage of ``preset`` into ``out``; return the report folder.

    :param command: how the run was started, for the report (default: the ``reproduce`` command of the preset).
    """
    import torch

    torch.set_num_threads(1)
    out = Path(out).absolute()  # run folders and model paths handed to worker processes stay valid
    out.mkdir(parents=True, exist_ok=True)
    check_same_preset(preset, out, force)
    timings = _read_json(out / "timings.json") or {}

    def timed(stage: str, done_before: bool, function: Any, *args: Any) -> Any:
        """Run a stage; record its wall time when it did work (a reused stage keeps its first timing)."""
        started = time.perf_counter()
        result = function(*args)
        if force or not done_before:
            timings[stage] = time.perf_counter() - started
            write_json(out / "timings.json", timings)
        return result

    runs = [out / "runs" / run_name(v, s) / "result.json" for v in preset.train.variants for s in preset.run.seeds]
    jobs_done = all(job_path(out, key).is_file() for key in runnable_jobs(preset, out))
    with Background(enabled=background_wanted(preset)) as background:
        queue_background(preset, out, force, background)
        demos = timed("demos", (out / "demos").exists(), stage_demos, preset, out, force, progress)
        timed("pretrain", all((out / folder).exists() for folder, _ in cloned_methods(preset).values()),
              stage_pretrain_all, preset, out, demos, force, progress)
        if preset.offline.algorithms:
            done = offline_skipped(preset) is not None or all(offline_folder(out, a, s).exists()
                                                              for a, s in offline_methods(preset).values())
            timed("offline", done, stage_offline, preset, out, force, progress)
        timed("train", all(p.is_file() for p in runs), stage_train, preset, out, force, progress, background)
        if preset.evaluate.selection_episodes:
            selections = [p.parent / "selection.json" for p in runs]
            timed("select", all(p.is_file() for p in selections), stage_select, preset, out, force, progress)
        timed("evaluate", jobs_done, stage_evaluate, preset, out, force, progress, background)
        done_there = background.summary()
    if done_there["items"]:  # its span: it overlaps the stages' times, which include waiting for it
        timings["background"] = done_there["seconds"]
        write_json(out / "timings.json", timings)
    from intersection_gym.reproduce.report import write_report

    return timed("report", False, write_report, preset, out, command)


def background_wanted(preset: Preset) -> bool:
    """Whether a run gets the background process (:mod:`.background`): with ``run.workers >= 2`` and a core more
    than the stages' ``run.workers`` (this process's CPU affinity). Without a spare core it does not pay: on the 2-core
    VM of docs/benchmarks.md its work on the core a one-process stage left idle slowed that stage by more than it
    saved (the two cores do not give twice one core's throughput)."""
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    return preset.run.workers >= 2 and cores > preset.run.workers


def queue_background(preset: Preset, out: Path, force: bool, background: Background) -> None:
    """Give ``background`` (when enabled) what depends on nothing but the preset and is not done yet (all of it with
    ``force``): first the DQN runs of variants that start from no pretrained network (:func:`needs_pretraining`),
    then the baselines' evaluation jobs, in parts (:func:`job_parts`). :func:`stage_train` and :func:`stage_evaluate`
    take back what it has not started and leave the rest to it."""
    if not background.enabled:
        return
    runs_dir = out / "runs"
    runs_dir.mkdir(exist_ok=True)
    from intersection_gym.reproduce.training import train_run

    for seed in preset.run.seeds:
        for variant in preset.train.variants:
            if needs_pretraining(variant):
                continue
            name = run_name(variant, seed)
            if force:
                for folder in (runs_dir / name, runs_dir / f".{name}.partial"):
                    shutil.rmtree(folder, ignore_errors=True)
            if not (runs_dir / name / "result.json").is_file():
                background.start(("run", variant, seed), train_run, preset, runs_dir, out / pretrained_folder(variant),
                                 variant, seed)
    for key, job in runnable_jobs(preset, out).items():
        if not in_parts(job, background):
            continue
        if force:
            shutil.rmtree(out.joinpath(*key), ignore_errors=True)
        elif job_path(out, key).is_file():
            continue
        for part_key, part in job_parts(key, job).items():
            if not job_path(out, part_key).is_file():  # (parts saved by an interrupted run count)
                background.start(part_key, evaluate_and_save, out, part_key, part)


def in_parts(job: EvaluationJob, background: Background | None) -> bool:
    """Whether ``job`` is evaluated in parts, starting in ``background``: a baseline's, with a background."""
    return background is not None and background.enabled and job.spec.kind == "baseline"


def job_parts(key: tuple[str, ...], job: EvaluationJob) -> dict[tuple[str, ...], EvaluationJob]:
    """``job`` cut into consecutive parts of :data:`BACKGROUND_PART` seeds, keyed ``(*key, "part<first index>")``
    (saved at :func:`job_path` of that key: in a folder named after the job, until :func:`merge_parts`)."""
    return {(*key, f"part{i}"): EvaluationJob(job.spec, job.config, job.seeds[i:i + BACKGROUND_PART])
            for i in range(0, len(job.seeds), BACKGROUND_PART)}


def merge_parts(out: Path, key: tuple[str, ...], job: EvaluationJob) -> None:
    """Save ``job`` from its saved parts (records in seed order, as a whole job's), then remove the parts."""
    save_job(out, key, job, [r for part_key in job_parts(key, job) for r in load_job(out, part_key)])
    shutil.rmtree(out.joinpath(*key))


def stage_demos(preset: Preset, out: Path, force: bool, progress: bool) -> Path:
    """Demonstrations on TRS seeds from 0 (successful episodes only): SUMO's driver (``demos.demonstrator =
    "expert"``) or a baseline acting through the agent's actions."""
    final = out / "demos"
    if final.exists() and not force:
        return final
    partial = out / ".demos.partial"
    command = f"intersection-gym reproduce --preset {preset.name}"
    name = preset.demos.demonstrator
    if name == EXPERT:
        from intersection_gym.data.expert import collect

        collect(preset.demos.episodes, partial, first_seed=0, config=preset.env_config(), overwrite=True,
                progress=progress, command=command)
    else:
        from intersection_gym.data.dagger import demonstrate

        config = preset.env_config()
        episodes, seeds = demonstrate(_demonstrator(preset, config), config, preset.demos.episodes,
                                      progress=progress)
        _write_labelled(partial, episodes, config, name, {"seeds": seeds, "command": command})
    return replace_dir(partial, final)


def _demonstrator(preset: Preset, config: Any) -> Any:
    """The baseline ``demos.demonstrator`` for an env of ``config``; with ``demos.privileged`` deciding from the full
    view of the world while the episodes record the env's own observation."""
    if preset.demos.privileged:
        from intersection_gym.data.privileged import PrivilegedDemonstrator

        return PrivilegedDemonstrator(preset.demos.demonstrator, config)
    return make_decision_maker(preset.demos.demonstrator, config)


def _write_labelled(path: Path, episodes: list, config: Any, demonstrator: str, metadata: dict) -> None:
    """Episodes whose actions are ``demonstrator``'s labels, as a dataset (``source="sumo-baseline"``)."""
    from intersection_gym.actions import action_space
    from intersection_gym.data.dataset import write_dataset
    from intersection_gym.observation import observation_space

    write_dataset(path, episodes, source="sumo-baseline", observation_space=observation_space(config),
                  action_space=action_space(config.action), env_config=config.to_dict(), split_unit="seed",
                  overwrite=True, metadata={"algorithm": demonstrator, "demonstrator": demonstrator, **metadata})


def stage_pretrain(preset: Preset, out: Path, demos: Path, vehicle_attention: bool, force: bool,
                   progress: bool) -> Path:
    """Behaviour cloning of the GPT on the demonstrations' 7:3 split, then ``pretrain.dagger_rounds`` rounds of
    DAgger (the clone's own episodes on fresh TRS seeds, labelled by the demonstrator), saved as an sb3_gpt
    checkpoint. The DAgger episodes are kept next to it (``<checkpoint>_dagger/``): DQfD fine-tuning uses them.

    The checkpoint's metadata names both datasets by their paths relative to its parent folder (the run's ``--out``:
    ``"demos"``, ``"gpt_dagger"``), so a run folder can be moved or shared; :func:`~.training.checkpoint_datasets`
    resolves them."""
    from intersection_gym.data.dagger import StackedHistory
    from intersection_gym.data.dataset import load_split
    from sb3_gpt import ClonedPolicy, pretrain, save_checkpoint

    final = checkpoint_dir(out, vehicle_attention)
    if final.exists() and not force:
        return final
    cfg = preset.pretrain
    config, obs_space, act_space = _gpt_config(preset, cfg.context_length, vehicle_attention)
    validation = load_split(demos, "test")
    histories: list[list[dict]] = []

    models: list[Any] = []

    def fit(episodes: list, epochs: int = cfg.epochs) -> Any:
        """A clone of ``episodes``, as a learner that DAgger rolls out in an env of one step per observation."""
        model, history = pretrain(episodes, config, epochs=epochs, batch_size=cfg.batch_size, lr=cfg.lr,
                                  val_episodes=validation, seed=0, progress=progress)
        histories.append(history)
        models.append(model)
        clone = ClonedPolicy(model)
        return clone if cfg.context_length == 1 else StackedHistory(clone, cfg.context_length)

    started = time.perf_counter()
    metadata: dict[str, Any] = {"dataset": os.path.relpath(demos, final.parent)}
    if cfg.dagger_rounds:
        from intersection_gym.data.dagger import dagger

        demo_config = preset.env_config()
        name = preset.demos.demonstrator
        first_seed = DAGGER_FIRST_SEED + (0 if vehicle_attention else DAGGER_NO_ATTENTION_OFFSET)
        # the clones before the last only drive rollouts: pretrain.dagger_epochs (if set) trains them for less
        round_fit = functools.partial(fit, epochs=cfg.dagger_epochs or cfg.epochs)
        _, added, rounds = dagger(round_fit, _demonstrator(preset, demo_config), demo_config,
                                        load_split(demos, "train"), cfg.dagger_rounds, cfg.dagger_episodes,
                                        first_seed, final_fit=fit, progress=progress)
        rollouts = out / f"{final.name}_dagger"  # write_dataset is atomic: staged, then renamed into place
        _write_labelled(rollouts, added, demo_config, name, {"dagger_rounds": rounds})
        metadata.update(dagger_rounds=rounds, dagger_dataset=os.path.relpath(rollouts, final.parent))
    else:
        fit(load_split(demos, "train"))
    save_checkpoint(models[-1], final, obs_space, act_space, overwrite=True,
                    metadata={**metadata, "history": histories[-1], "round_histories": histories,
                              "pretrain_seconds": time.perf_counter() - started})
    return final


def _gpt_config(preset: Preset, context_length: int, vehicle_attention: bool) -> tuple[Any, Any, Any]:
    """The GPT architecture of ``preset`` at ``context_length``, and the env's observation and action spaces."""
    from intersection_gym.actions import action_space
    from intersection_gym.observation import observation_space
    from sb3_gpt import GPTConfig

    env_config = preset.env_config(observation={"history_length": context_length})
    obs_space, act_space = observation_space(env_config), action_space(env_config.action)
    config = GPTConfig(n_entities=obs_space.shape[-2], n_features=obs_space.shape[-1], n_actions=int(act_space.n),
                       context_length=context_length, d_model=preset.pretrain.d_model,
                       vehicle_attention=vehicle_attention)
    return config, obs_space, act_space


def stage_pretrain_short_context(preset: Preset, out: Path, demos: Path, force: bool, progress: bool) -> Path:
    """The context-length ablation: a GPT with ``pretrain.ablation_context_length`` steps of context, cloned on
    exactly the data of ``gpt/`` (the demonstrations' training split and ``gpt/``'s DAgger episodes, so it is
    given the same states and labels and the same epochs; it runs no DAgger rounds of its own), saved as
    ``gpt_k<K>/``. Run it after :func:`stage_pretrain` with attention."""
    from intersection_gym.data.dataset import load_episodes, load_split
    from sb3_gpt import pretrain, save_checkpoint

    cfg = preset.pretrain
    final = out / f"gpt_k{cfg.ablation_context_length}"
    if final.exists() and not force:
        return final
    started = time.perf_counter()
    config, obs_space, act_space = _gpt_config(preset, cfg.ablation_context_length, vehicle_attention=True)
    dagger = checkpoint_datasets(checkpoint_dir(out, True))[1]
    episodes = load_split(demos, "train") + (load_episodes(dagger) if dagger is not None else [])
    model, history = pretrain(episodes, config, epochs=cfg.epochs, batch_size=cfg.batch_size, lr=cfg.lr,
                              val_episodes=load_split(demos, "test"), seed=0, progress=progress)
    metadata: dict[str, Any] = {"dataset": os.path.relpath(demos, final.parent), "same_data_as": "gpt"}
    if dagger is not None:
        metadata["dagger_dataset"] = os.path.relpath(dagger, final.parent)
    save_checkpoint(model, final, obs_space, act_space, overwrite=True,
                    metadata={**metadata, "history": history, "pretrain_seconds": time.perf_counter() - started})
    return final


def checkpoint_dir(out: Path, vehicle_attention: bool) -> Path:
    """Where :func:`stage_pretrain` saves the GPT with (``gpt/``) or without (``gpt_no_attention/``) attention."""
    return out / CLONED["bc" if vehicle_attention else "bc_no_attention"]


def stage_pretrain_all(preset: Preset, out: Path, demos: Path, force: bool, progress: bool) -> None:
    """:func:`stage_pretrain` with and (unless ``pretrain.attention_ablation = false``) without vehicle attention,
    then (with ``pretrain.ablation_context_length``) :func:`stage_pretrain_short_context`. With ``run.workers >= 2``
    the one without attention runs side by side in a second process (pretraining runs on one thread, so the second
    core is otherwise idle; its progress bars are not shown, they would overwrite this process's)."""
    pending = [attention for attention in (True, False)[: 2 if preset.pretrain.attention_ablation else 1]
               if force or not checkpoint_dir(out, attention).exists()]
    short = preset.pretrain.ablation_context_length
    if preset.run.workers < 2 or len(pending) < 2:
        for attention in pending:
            stage_pretrain(preset, out, demos, attention, force, progress)
        if short:
            stage_pretrain_short_context(preset, out, demos, force, progress)
        return
    with ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn")) as pool:
        without_attention = pool.submit(_pretrain_in_process, preset, out, demos, False, force)
        stage_pretrain(preset, out, demos, True, force, progress)
        if short:  # it needs gpt/'s DAgger episodes, not the other process's
            stage_pretrain_short_context(preset, out, demos, force, progress)
        without_attention.result()  # raises its error here


def _pretrain_in_process(preset: Preset, out: Path, demos: Path, vehicle_attention: bool, force: bool) -> None:
    import torch

    torch.set_num_threads(1)
    stage_pretrain(preset, out, demos, vehicle_attention, force, progress=False)


def offline_methods(preset: Preset) -> dict[str, tuple[str, int]]:
    """The offline-RL policies evaluated as methods: ``{"offline_<algorithm>_seed<k>": (algorithm, seed)}`` for
    every ``offline.algorithms`` entry and seed (``offline.seeds``, else ``run.seeds``); empty when off."""
    return {f"{OFFLINE_PREFIX}{a}_seed{s}": (a, s) for a in preset.offline.algorithms for s in preset.offline_seeds}


def offline_folder(out: Path, algorithm: str, seed: int) -> Path:
    """Where :func:`stage_offline` saves one policy (:meth:`~intersection_gym.offline_rl.OfflinePolicy.save`)."""
    return out / "offline" / f"{algorithm}_seed{seed}"


def offline_skipped(preset: Preset) -> str | None:
    """Why the offline-RL stage and rows are skipped: :func:`~intersection_gym.offline_rl.missing_d3rlpy`'s message
    where ``offline.algorithms`` asks for them and d3rlpy cannot be imported; ``None`` otherwise (also when off)."""
    return missing_d3rlpy() if preset.offline.algorithms else None


def stage_offline(preset: Preset, out: Path, force: bool, progress: bool) -> list[Path]:
    """d3rlpy's DiscreteCQL / DiscreteBC (``offline.algorithms``) for ``offline.n_steps`` gradient steps per seed, on
    the demonstrations' training split (the one the GPT is cloned on; flattened one-step observations), each saved
    atomically as ``offline/<algorithm>_seed<k>/`` and reused by a later run. Retraining a policy removes its saved
    evaluations first, so they are redone with it.

    d3rlpy is optional (it pins gymnasium 1.0.0): without it the stage returns nothing, printing why where a policy
    or an evaluation of one is missing; the report says so and leaves out the rows it cannot evaluate.

    :raises PresetError: a saved policy trained with other ``n_steps`` (reusing it would mix settings)
    """
    skipped = offline_skipped(preset)
    if skipped is not None:
        untrained = [m for m, (a, s) in offline_methods(preset).items() if not offline_folder(out, a, s).is_dir()]
        if untrained or set(evaluation_jobs(preset, out)) != set(runnable_jobs(preset, out)):
            print(f"offline RL skipped (offline.algorithms = {list(preset.offline.algorithms)}): {skipped}",
                  file=sys.stderr)
        return []
    from intersection_gym.offline_rl import OfflineRLSettings, train_offline

    saved = []
    for method, (algorithm, seed) in offline_methods(preset).items():
        folder = offline_folder(out, algorithm, seed)
        if folder.exists() and not force:
            _check_offline_policy(preset, folder)
        else:
            for split in SPLITS:  # evaluations of the policy being replaced are not of the new one
                job_path(out, ("eval", split, method)).unlink(missing_ok=True)
            settings = OfflineRLSettings(n_steps=preset.offline.n_steps, seed=seed)
            train_offline(out / "demos", algorithm, settings, split="train", progress=progress).save(folder)
        saved.append(folder)
    return saved


def offline_info(folder: Path) -> dict[str, Any]:
    """How a saved offline-RL policy was trained (its ``info``: algorithm, settings, episodes, transitions, losses,
    seconds, versions), read without d3rlpy."""
    from intersection_gym.offline_rl import CONFIG_FILE

    return json.loads((folder / CONFIG_FILE).read_text())["info"]


def _check_offline_policy(preset: Preset, folder: Path) -> None:
    steps = offline_info(folder)["settings"]["n_steps"]
    if steps != preset.offline.n_steps:
        raise PresetError(f"{folder} was trained for offline.n_steps = {steps}, the preset asks for "
                          f"{preset.offline.n_steps}; reusing it would mix settings. Remove {folder.parent} to retrain "
                          "the offline policies (their evaluations are redone with them), use a new --out, or --force "
                          "to redo every stage")


def stage_train(preset: Preset, out: Path, force: bool, progress: bool,
                background: Background | None = None) -> list[dict]:
    """Every (variant, seed) DQN run, ``run.workers`` at a time, each in its own process, with those that
    ``background`` (:func:`queue_background`) has not started; then waits for the ones it has."""
    from intersection_gym.reproduce.training import train_run

    runs_dir = out / "runs"
    runs_dir.mkdir(exist_ok=True)
    todo = [(variant, seed) for seed in preset.run.seeds for variant in preset.train.variants]
    if background is not None:  # the background's runs, and (with force) their removal, are its own
        background.take_back(("run", v, s) for v, s in todo)  # ... but not those it has not started
        todo_here = [(v, s) for v, s in todo if not background.claims(("run", v, s))]
    else:
        todo_here = todo
    if force:
        for variant, seed in todo_here:
            for folder in (runs_dir / run_name(variant, seed), runs_dir / f".{run_name(variant, seed)}.partial"):
                shutil.rmtree(folder, ignore_errors=True)
    pending = [(v, s) for v, s in todo_here if not (runs_dir / run_name(v, s) / "result.json").is_file()]
    if pending:
        context = multiprocessing.get_context("spawn")
        manager = context.Manager()
        messages = manager.Queue()
        bar = tqdm(total=len(pending) * preset.train.steps, desc="train", unit="step", disable=not progress)
        done: dict[str, int] = {}  # run name -> env steps it reported
        try:
            with ProcessPoolExecutor(min(preset.run.workers, len(pending)), mp_context=context) as pool:
                futures = [pool.submit(train_run, preset, runs_dir, out / pretrained_folder(v), v, s, messages)
                           for v, s in pending]
                while not all(f.done() for f in futures):
                    wait(futures, timeout=0.5)
                    _drain(messages, bar, done, preset.train.steps)
                for future in futures:
                    future.result()  # raises a run's error here
                _drain(messages, bar, done, preset.train.steps)
        finally:
            bar.close()
            manager.shutdown()
    if background is not None:
        background.wait(("run", v, s) for v, s in todo)
    return [json.loads((runs_dir / run_name(v, s) / "result.json").read_text()) for v, s in todo]


def stage_select(preset: Preset, out: Path, force: bool, progress: bool) -> None:
    """Model selection on ``evaluate.selection_episodes`` validation episodes (:data:`SELECTION_SEEDS`, clear of the
    learning curves' seeds): every run's ``selection_candidates`` (its best checkpoints by the learning curve) are
    evaluated there, side by side over ``run.workers`` processes, and the one with the highest success (then fewest
    collisions, then the earliest) becomes the run's ``model.zip``. Each run gets ``selection.json`` (every
    candidate's outcomes with 95% intervals; written last, so a run that has it is done) and its ``result.json``'s
    ``evaluated_model`` says what was chosen.

    A learning curve of 50 episodes cannot rank policies a percent apart; 500 or more can, and the report shows the
    selection's own uncertainty (the intervals, and how far the runner-up is)."""
    seeds = tuple(range(SELECTION_SEEDS.start, SELECTION_SEEDS.start + preset.evaluate.selection_episodes))
    pending = {}
    for variant in preset.train.variants:
        for seed in preset.run.seeds:
            folder = out / "runs" / run_name(variant, seed)
            if force or not (folder / "selection.json").is_file():
                pending[folder] = variant
    jobs: dict[tuple[str, ...], EvaluationJob] = {}
    for folder, variant in pending.items():
        config = preset.env_config(observation={"history_length": history_length(preset, variant)}).to_dict()
        for step in json.loads((folder / "result.json").read_text())["selection_candidates"]:
            key = ("select", folder.name, f"step{step}")
            if force or not job_path(out, key).is_file():
                spec = DecisionMakerSpec("dqn", path=str(folder / f"model_step{step}.zip"))
                jobs[key] = EvaluationJob(spec, config, seeds)
    run_jobs(preset, out, jobs, progress, desc="select")
    for folder in pending:
        _write_selection(out, folder, seeds)


def _write_selection(out: Path, folder: Path, seeds: tuple[int, ...]) -> dict[str, Any]:
    """Choose among a finished run's evaluated candidates (see :func:`stage_select`) and record the choice."""
    from intersection_gym.evaluation import difference_interval, rate_interval

    result = json.loads((folder / "result.json").read_text())
    candidates = []
    for step in result["selection_candidates"]:
        records = load_job(out, ("select", folder.name, f"step{step}"))
        n = len(records)
        successes = sum(r["outcome"] == "success" for r in records)
        collisions = sum(r["outcome"] == "collision" for r in records)
        candidates.append({"step": step, "episodes": n, "successes": successes, "collisions": collisions,
                           "success_ci95": rate_interval(successes, n), "collision_ci95": rate_interval(collisions, n)})
    ranked = sorted(candidates, key=lambda c: (-c["successes"], c["collisions"], c["step"]))
    chosen = ranked[0]
    selection = {"seeds": [seeds[0], seeds[-1]], "candidates": candidates, "chosen_step": chosen["step"]}
    if len(ranked) > 1:  # how sure the choice is: the best minus the runner-up, with its interval
        runner_up, n = ranked[1], chosen["episodes"]
        selection["runner_up_step"] = runner_up["step"]
        selection["success_margin_ci95"] = difference_interval(chosen["successes"], n, runner_up["successes"], n)
    with replacing(folder / "model.zip") as tmp:
        shutil.copyfile(folder / f"model_step{chosen['step']}.zip", tmp)
    result["evaluated_model"] = {"which": "selected", "step": chosen["step"],
                                 "validation_success": chosen["successes"] / chosen["episodes"],
                                 "selection_episodes": chosen["episodes"]}
    write_json(folder / "result.json", result)
    write_json(folder / "selection.json", selection)  # last: its presence means the selection is complete
    return selection


def evaluation_jobs(preset: Preset, out: Path) -> dict[tuple[str, ...], EvaluationJob]:
    """Every evaluation of the report, keyed ``("eval", split, method)`` or ``("transfer", setting, method)``.

    Methods: the baselines and ``drl_gpt_seed<k>`` on both splits (Table 2); the ablation (``mlp_seed<k>``,
    ``gpt_scratch_seed<k>``, ``bc``, ``bc_no_attention``, and with ``offline.algorithms`` the offline-RL policies
    ``offline_<algorithm>_seed<k>`` at history length 1) on ``evaluate.ablation_splits`` (Table 3); the
    ``transfer.methods`` under every ``transfer.settings`` entry, on TES seeds. See :func:`runnable_jobs` for the ones
    a run without d3rlpy leaves out.
    """
    seeds = {split: tuple(first_seeds(split, preset.evaluate.episodes)) for split in SPLITS}
    base = preset.env_config()
    trained = {run_name(v, s): v for v in preset.train.variants for s in preset.run.seeds}

    def candidates(overrides: Mapping[str, Any] | None) -> dict[str, tuple[DecisionMakerSpec, dict]]:
        config = base.updated(overrides or {})
        found = {m: (DecisionMakerSpec("baseline", name=m), method_config(m, config).to_dict())
                 for m in preset.evaluate.baselines}
        for name, variant in trained.items():
            found[name] = (DecisionMakerSpec("dqn", path=str(out / "runs" / name / "model.zip")),
                           config.updated({"observation": {"history_length": history_length(preset, variant)}})
                           .to_dict())
        for method, (folder, context_length) in cloned_methods(preset).items():
            found[method] = (DecisionMakerSpec("cloned", path=str(out / folder)),
                             config.updated({"observation": {"history_length": context_length}}).to_dict())
        for method, (algorithm, seed) in offline_methods(preset).items():  # trained on one-step observations
            found[method] = (DecisionMakerSpec("offline", path=str(offline_folder(out, algorithm, seed))),
                             config.updated({"observation": {"history_length": 1}}).to_dict())
        return found

    jobs: dict[tuple[str, ...], EvaluationJob] = {}
    table2 = {*preset.evaluate.baselines, *(n for n, v in trained.items() if v == "drl_gpt")}
    for method, (spec, config) in candidates(None).items():
        splits = preset.evaluate.splits if method in table2 else preset.evaluate.ablation_splits
        for split in splits:
            jobs[("eval", split, method)] = EvaluationJob(spec, config, seeds[split])
    if preset.transfer.episodes:
        transfer_seeds = tuple(first_seeds("tes", preset.transfer.episodes))
        for setting, overrides in preset.transfer.settings.items():
            for method, (spec, config) in candidates(overrides).items():
                if method in preset.transfer.methods or trained.get(method) in preset.transfer.methods:
                    jobs[("transfer", setting, method)] = EvaluationJob(spec, config, transfer_seeds)
    return jobs


def runnable_jobs(preset: Preset, out: Path) -> dict[tuple[str, ...], EvaluationJob]:
    """:func:`evaluation_jobs` less the offline-RL ones that cannot be run here: without d3rlpy
    (:func:`offline_skipped`), an offline row not yet evaluated is left out of the evaluation and the report; one
    evaluated before (by a run that had d3rlpy) stays in the report."""
    jobs = evaluation_jobs(preset, out)
    if offline_skipped(preset) is None:
        return jobs
    offline = set(offline_methods(preset))
    return {key: job for key, job in jobs.items() if key[-1] not in offline or job_path(out, key).is_file()}


def job_path(out: Path, key: tuple[str, ...]) -> Path:
    return out.joinpath(*key[:-1], f"{key[-1]}.json")


def stage_evaluate(preset: Preset, out: Path, force: bool, progress: bool,
                   background: Background | None = None) -> None:
    """Every evaluation job not yet saved (every one with ``force``), spread over ``run.workers`` processes; each job
    saved when complete, with those that ``background`` (:func:`queue_background`) has not started; then waits for
    the ones it has. Without
    d3rlpy no offline-RL job runs: those saved before are kept, with ``force`` too."""
    jobs = runnable_jobs(preset, out)
    cannot_run = set(offline_methods(preset)) if offline_skipped(preset) is not None else set()
    todo: dict[tuple[str, ...], EvaluationJob] = {}
    parted = {}  # the jobs that started in the background, in parts: the parts not started there are done here
    for key, job in jobs.items():
        if key[-1] in cannot_run or (not force and job_path(out, key).is_file()):
            continue
        if in_parts(job, background):
            parts = job_parts(key, job)
            background.take_back(parts)
            todo.update({k: part for k, part in parts.items()
                         if not background.claims(k) and not job_path(out, k).is_file()})
            parted[key] = job
        else:
            todo[key] = job
    run_jobs(preset, out, todo, progress)
    for key in todo:  # parts left by an interrupted run with a background, of a job now done whole
        if key in jobs:
            shutil.rmtree(out.joinpath(*key), ignore_errors=True)
    for key, job in parted.items():
        background.wait(job_parts(key, job))
        merge_parts(out, key, job)


def run_jobs(preset: Preset, out: Path, jobs: Mapping[tuple[str, ...], EvaluationJob], progress: bool,
             desc: str = "evaluate") -> None:
    """Evaluate ``jobs`` over ``run.workers`` processes, saving each (:func:`save_job`) as soon as it is complete."""
    if jobs:
        evaluate_jobs(jobs, workers=preset.run.workers, progress=progress, desc=desc,
                      on_done=lambda key, records: save_job(out, key, jobs[key], records))


def save_job(out: Path, key: tuple[str, ...], job: EvaluationJob, records: list[dict]) -> None:
    """Save an evaluation job's records at :func:`job_path`, with the spec and env config it was run with."""
    write_json(job_path(out, key), {"method": key[-1], "group": key[0], "split_or_setting": key[1],
                                    "spec": job.spec.__dict__, "config": job.config, "records": records})


def evaluate_and_save(out: Path, key: tuple[str, ...], job: EvaluationJob) -> None:
    """Run one job in this process and save it (the background's evaluation item)."""
    save_job(out, key, job, evaluate_jobs({key: job}, workers=1, progress=False)[key])


def load_job(out: Path, key: tuple[str, ...]) -> list[dict]:
    """The records of a saved evaluation job."""
    return json.loads(job_path(out, key).read_text())["records"]


def check_same_preset(preset: Preset, out: Path, force: bool) -> None:
    """Refuse to reuse ``out`` made with another preset (unless ``force``); record ``preset`` there."""
    recorded = _read_json(out / "preset.json")
    current = _comparable(preset.to_dict())
    if recorded is not None and _comparable(recorded) != current and not force:
        changed = sorted(k for k in set(current) | set(recorded)
                         if _comparable(recorded).get(k) != current.get(k))
        raise PresetError(f"{out} holds a run of a different preset (sections {changed} differ); reusing its stages "
                          "would mix settings. Use a new --out, or --force to redo every stage")
    write_json(out / "preset.json", preset.to_dict())


def _comparable(preset_dict: Mapping[str, Any]) -> dict[str, Any]:
    """The preset without what does not change the other stages' results: the name, the number of worker processes,
    and ``[offline]``, whose rows only add to a run (so they can be added to a finished one, or to one made before
    the section existed); :func:`stage_offline` checks its own policies' settings."""
    data = with_defaults(preset_dict)  # a key added since the run was recorded: the run had its default
    data.pop("name", None)
    data.pop("offline", None)
    data.get("run", {}).pop("workers", None)
    return data


def _read_json(path: Path) -> Any:
    return json.loads(path.read_text()) if path.is_file() else None


def _drain(messages: Any, bar: tqdm, done: dict[str, int], steps_per_run: int) -> None:
    """Move ``bar`` to the sum of the runs' latest step counts (``(run name, env steps done)`` messages), each
    capped at ``steps_per_run`` (a vectorised run may overshoot by a few steps)."""
    while True:
        try:
            name, steps = messages.get_nowait()
        except queue_module.Empty:
            break
        done[name] = min(max(steps, done.get(name, 0)), steps_per_run)
    total = sum(done.values())
    if total != bar.n:
        bar.update(total - bar.n)
