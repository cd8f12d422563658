"""Recipe exploration on validation seeds only (never TES): docs/results.md, "How the recipe got here".

    python benchmarks/validation_study.py train NAME VARIANT SEED [section.key=value ...] [--preset P] [--gpt DIR]
                                                [--demos-in-replay DIR] [--hard-seeds FILE --hard-fraction 0.5]
    python benchmarks/validation_study.py clone DEMONSTRATOR OUT [section.key=value ...] [--episodes 1000] [--epochs 6]
                                                [--preset P] [--val-episodes 200]
    python benchmarks/validation_study.py select RUN_FOLDER CLONE [--preset P] [--methods NAME ...] [--episodes 500]
    python benchmarks/validation_study.py clones GPT_CHECKPOINT [GPT_CHECKPOINT ...] [--preset P] [--methods NAME ...]
                                                [--episodes 500] [--workers 2] [--out FILE.json]
    python benchmarks/validation_study.py refit GPT_CHECKPOINT OUT [--epochs 100] [--d-model 64] [--rollouts 0]
                                                [--rollout-seed 101500] [--keep all|hard] [--action-weights 1,1,1]
                                                [--preset P]
    python benchmarks/validation_study.py prior GPT_CHECKPOINT [GPT_CHECKPOINT ...] [--episodes 200]
    python benchmarks/validation_study.py baseline {rbs,fls,dijkstra,expert} [--episodes 200]
    python benchmarks/validation_study.py collisions MODEL.zip [MODEL.zip ...] [--episodes 300] [--seeds FILE]
    python benchmarks/validation_study.py commit OFFSET [OFFSET ...]

Overrides come before the options (``argparse`` ends the positional list at the first option).

``train``: one DQN run of a preset (``--preset``, default ``paper``) with overrides (as ``intersection-gym reproduce
--set`` takes them), through the reproduction's own ``train_run`` (learning curve on the validation seeds);
``--demos-in-replay`` first
adds every transition of a demonstration dataset to the replay buffer. ``--hard-seeds`` (a file of TRS seeds,
one per line) draws that fraction of the training episodes from those seeds (e.g. the ones the clone failed, as
``refit`` prints them), the rest from all of TRS as usual. ``--gpt`` names the pretrained checkpoint
(default ``runs/paper/gpt``). Output: ``runs/validation_study/NAME``.

``clone``: demonstrations from ``rbs`` (the rule-based baseline, acting through the agent's actions), another
baseline, or ``expert`` (SUMO's driver; ``env.*`` overrides go to its env, e.g. ``env.ego.max_decel=3.0``) on TRS
seeds, behaviour cloning of the GPT (plus DAgger with ``pretrain.dagger_rounds=N``) by the reproduction's own stages
on ``--preset``'s settings (default ``paper``; ``--episodes`` and ``--epochs`` replace its values), and the cloned
policy's outcomes on ``--val-episodes`` validation seeds. Demonstrations already in ``OUT/demos`` are reused.

``select``: a ``train`` run's selection candidates, the clone it started from and ``--methods`` (baselines) on the
first ``--episodes`` selection seeds (SELECTION_SEEDS, as the reproduction's model selection), with 95% intervals,
and each policy against the clone paired on the same episodes. The outcomes are saved in
``RUN_FOLDER/selection_outcomes.json``.

``clones``: pretrained GPTs' greedy policies (no DQN) and ``--methods`` on the first ``--episodes`` selection seeds
of ``--preset``'s env, each against the first checkpoint paired on the same episodes; ``--out`` saves the outcomes.

``refit``: behaviour cloning of a new GPT (the checkpoint's architecture, ``--d-model`` wide; ``--preset``'s batch
size and learning rate, default ``paper``'s) on the data the checkpoint was cloned on (its demonstrations'
training split plus its DAgger episodes), for other training lengths
and widths without redoing the DAgger rounds; prints accuracies every 5 epochs and saves the clone to ``OUT``.
``--rollouts N`` first adds one more DAgger round: the checkpoint's own clone drives N fresh TRS episodes (seeds
from ``--rollout-seed``, default 101,500, after the reproduction's rounds), RBS labels them (they join the
refit's data, not DQfD's pairs). ``--keep hard`` keeps only the hard ones of those episodes: each one the clone
failed (three times over), and each one in which it accelerated where RBS decelerates or the other way round.
``--action-weights`` weighs the cross-entropy per action (decelerate, keep, accelerate).

``prior``: a pretrained GPT's greedy policy (no DQN) on validation seeds; given several checkpoints, their
ensemble (the action with the largest mean of the GPTs' action probabilities).

``baseline``: a classical decision-maker (or SUMO's driver) on validation seeds, for comparison with ``prior``.

``collisions``: each DQN model's outcomes on validation seeds, and whom they collide with, by the other vehicle's
arm and manoeuvre; ``--seeds`` replays the seeds of a file instead (e.g. ``train``'s hard TRS seeds).

``commit``: for validation seeds 2,000,000 + OFFSET where RBS times out, whether a crossing existed: RBS decides
for the first t decisions, then the ego accelerates to the end, for every t RBS's episode lasted; prints the t
that arrive without contact (the other drivers, SUMO's, brake for an ego that takes their right of way).
"""

from __future__ import annotations

import argparse
import collections
import os
import time
from pathlib import Path

import gymnasium as gym
import numpy as np

from intersection_gym import ENV_ID
from intersection_gym.methods import NAMES
from intersection_gym.reproduce.preset import TRAINED_VARIANTS
from intersection_gym.scenario_seeds import VALIDATION_SEEDS

OUT = Path("runs/validation_study")


def train(args: argparse.Namespace) -> None:
    import stable_baselines3

    from intersection_gym.data.dataset import load_episodes
    from intersection_gym.reproduce import training
    from intersection_gym.reproduce.preset import load_preset

    if args.demos_in_replay:
        demos = args.demos_in_replay

        class DemonstrationsInReplay(stable_baselines3.DQN):
            """DQN whose replay buffer starts with every transition of the demonstrations."""

            def _setup_model(self) -> None:
                super()._setup_model()
                for episode in load_episodes(demos):
                    obs = episode.observations
                    for t, action in enumerate(episode.actions):
                        done = bool(episode.terminations[t] or episode.truncations[t])
                        info = {"TimeLimit.truncated": bool(episode.truncations[t] and not episode.terminations[t])}
                        self.replay_buffer.add(obs[t][None], obs[t + 1][None], np.array([[action]]),
                                               np.array([episode.rewards[t]]), np.array([done]), [info])

        training.DQN = DemonstrationsInReplay
    if args.hard_seeds:
        from intersection_gym.scenario_seeds import TRAIN_SEEDS, TrainingScenarios

        hard = [int(line) for line in Path(args.hard_seeds).read_text().split()]
        if not hard or any(seed not in TRAIN_SEEDS for seed in hard):
            raise SystemExit(f"--hard-seeds {args.hard_seeds}: expected TRS seeds (0..699,999), one per line")
        fraction = args.hard_fraction
        if not 0.0 <= fraction <= 1.0:
            raise SystemExit(f"--hard-fraction {fraction}: expected a fraction in [0, 1]")

        class HardScenariosToo(TrainingScenarios):
            """TRS episodes, ``fraction`` of them from the hard seeds."""

            def reset(self, *, seed=None, options=None):
                if seed is not None:
                    self._draw = np.random.default_rng(seed)
                pool = hard if self._draw.random() < fraction else self.seeds
                scenario = int(pool[int(self._draw.integers(len(pool)))])
                observation, info = self.env.reset(seed=scenario, options=options)
                info["scenario_seed"] = scenario
                return observation, info

        training.TrainingScenarios = HardScenariosToo
    preset = load_preset(args.preset, args.overrides)
    out = OUT / args.name
    out.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()
    result = training.train_run(preset, out, Path(args.gpt), args.variant, args.seed)
    print(f"{args.name} {args.variant} seed {args.seed}: {time.perf_counter() - started:.0f} s; validation success at "
          f"{result['eval_steps']}: {[round(s, 3) for s in result['eval_success']]}; "
          f"{result['train_collisions_total']} training collisions in {result['train_episodes']} episodes")


def clone(args: argparse.Namespace) -> None:
    from intersection_gym.evaluation import evaluate_decision_maker
    from intersection_gym.reproduce.pipeline import stage_demos, stage_pretrain
    from intersection_gym.reproduce.preset import load_preset
    from sb3_gpt import ClonedPolicy, load_checkpoint

    # validated like --set; the reproduction's own stages: demonstrations, then cloning (and DAgger rounds if asked)
    # SUMO's driver can only label its own episodes: no DAgger rounds for it unless an override asks (and is refused)
    no_dagger = ["pretrain.dagger_rounds=0"] if args.demonstrator == "expert" else []
    preset = load_preset(args.preset, [f"demos.demonstrator='{args.demonstrator}'", f"demos.episodes={args.episodes}",
                                       f"pretrain.epochs={args.epochs}", *no_dagger, *args.overrides])
    out = Path(args.out).absolute()  # the checkpoint records the demonstrations' path for DQfD fine-tuning
    out.mkdir(parents=True, exist_ok=True)
    demos = stage_demos(preset, out, force=False, progress=False)
    checkpoint = stage_pretrain(preset, out, demos, vehicle_attention=True, force=True, progress=False)
    model, info = load_checkpoint(checkpoint)
    history = info["metadata"]["history"]
    for r in info["metadata"].get("dagger_rounds", []):
        print(f"DAgger round {r['round']}: the clone rolled out on TRS seeds {r['seeds']}: {r['outcomes']}")
    config = preset.env_config(observation={"history_length": preset.pretrain.context_length})
    records = evaluate_decision_maker(ClonedPolicy(model), config,
                                      range(VALIDATION_SEEDS.start, VALIDATION_SEEDS.start + args.val_episodes),
                                      progress=False)
    outcomes = collections.Counter((r["route"], r["outcome"]) for r in records)
    success = np.mean([r["outcome"] == "success" for r in records])
    collisions = np.mean([r["outcome"] == "collision" for r in records])
    print(f"clone of {args.demonstrator}: validation accuracy {history[-1]['val_accuracy']:.3f}; "
          f"validation success {success:.3f}, collisions {collisions:.3f} ({len(records)} episodes); "
          f"by route {sorted(outcomes.items())}")


def paired_difference(a: list[str], b: list[str], outcome: str) -> str:
    """The rate of ``outcome`` in ``a`` minus that in ``b`` (same episodes), in points, with its 95% interval
    (normal approximation of the paired differences)."""
    d = np.array([(x == outcome) - (y == outcome) for x, y in zip(a, b)], dtype=float)
    half = 1.96 * d.std(ddof=1) / np.sqrt(len(d))
    return f"{100 * d.mean():+.1f} [{100 * (d.mean() - half):+.1f}, {100 * (d.mean() + half):+.1f}]"


def print_paired(outcomes: dict[str, list[str]], reference: str, seeds: tuple[int, ...]) -> None:
    """Each policy's rates with Wilson 95% intervals, and its differences from ``reference``'s, paired."""
    from intersection_gym.evaluation import rate_interval

    print(f"{len(seeds)} selection episodes (seeds {seeds[0]}..{seeds[-1]})")
    for name, got in outcomes.items():
        n = len(got)
        rates = {k: (sum(o == k for o in got), rate_interval(sum(o == k for o in got), n))
                 for k in ("success", "collision", "timeout")}
        line = "; ".join(f"{k} {100 * c / n:.1f}% [{100 * lo:.1f}, {100 * hi:.1f}]"
                         for k, (c, (lo, hi)) in rates.items())
        ref = outcomes[reference]
        against = "" if name == reference else (
            f"; vs {reference}, paired: success {paired_difference(got, ref, 'success')}, "
            f"collisions {paired_difference(got, ref, 'collision')}")
        print(f"{name}: {line}{against}")


def clones(args: argparse.Namespace) -> None:
    from intersection_gym.atomic_files import write_json
    from intersection_gym.evaluation import method_config
    from intersection_gym.parallel_evaluation import DecisionMakerSpec, EvaluationJob, evaluate_jobs
    from intersection_gym.reproduce.preset import load_preset
    from intersection_gym.scenario_seeds import SELECTION_SEEDS
    from sb3_gpt import read_checkpoint_config

    preset = load_preset(args.preset)
    seeds = tuple(range(SELECTION_SEEDS.start, SELECTION_SEEDS.start + args.episodes))
    jobs = {}
    for path in args.checkpoints:
        k = read_checkpoint_config(path)["gpt_config"].context_length
        agent = preset.env_config(observation={"history_length": k}).to_dict()
        jobs[path] = EvaluationJob(DecisionMakerSpec("cloned", path=str(Path(path).absolute())), agent, seeds)
    for name in args.methods:
        jobs[name] = EvaluationJob(DecisionMakerSpec("baseline", name=name),
                                   method_config(name, preset.env_config()).to_dict(), seeds)
    outcomes = {name: [r["outcome"] for r in records]
                for name, records in evaluate_jobs(jobs, workers=args.workers, progress=False).items()}
    print_paired(outcomes, args.checkpoints[0], seeds)
    if args.out:
        write_json(Path(args.out), {"seeds": [seeds[0], seeds[-1]], **outcomes})  # staged, renamed


def select(args: argparse.Namespace) -> None:
    import json

    from intersection_gym.atomic_files import write_json
    from intersection_gym.evaluation import method_config
    from intersection_gym.parallel_evaluation import DecisionMakerSpec, EvaluationJob, evaluate_jobs
    from intersection_gym.reproduce.preset import load_preset
    from intersection_gym.reproduce.training import history_length
    from intersection_gym.scenario_seeds import SELECTION_SEEDS

    preset = load_preset(args.preset)
    run = Path(args.run)
    result = json.loads((run / "result.json").read_text())
    seeds = tuple(range(SELECTION_SEEDS.start, SELECTION_SEEDS.start + args.episodes))
    agent = preset.env_config(observation={"history_length": history_length(preset, result["variant"])}).to_dict()
    jobs = {f"step{step}": EvaluationJob(DecisionMakerSpec("dqn", path=str(run / f"model_step{step}.zip")), agent,
                                         seeds) for step in result["selection_candidates"]}
    jobs["clone"] = EvaluationJob(DecisionMakerSpec("cloned", path=str(Path(args.clone).absolute())), agent, seeds)
    for name in args.methods:
        jobs[name] = EvaluationJob(DecisionMakerSpec("baseline", name=name),
                                   method_config(name, preset.env_config()).to_dict(), seeds)
    outcomes = {name: [r["outcome"] for r in records]
                for name, records in evaluate_jobs(jobs, workers=2, progress=False).items()}
    print_paired(outcomes, "clone", seeds)
    write_json(run / "selection_outcomes.json", {"seeds": [seeds[0], seeds[-1]], **outcomes})  # staged, renamed


def refit(args: argparse.Namespace) -> None:
    import dataclasses

    import torch

    from intersection_gym.actions import action_space
    from intersection_gym.data.dataset import load_episodes, load_split
    from intersection_gym.observation import observation_space
    from intersection_gym.reproduce.preset import load_preset
    from intersection_gym.reproduce.training import checkpoint_datasets
    from sb3_gpt import pretrain, read_checkpoint_config, save_checkpoint

    if args.keep == "hard" and not args.rollouts:
        raise SystemExit("--keep hard picks among the extra round's episodes: give --rollouts N too")
    if args.rollouts and args.preset != "paper":
        raise SystemExit(f"--rollouts labels with RBS on the paper preset's env; got --preset {args.preset!r}")
    torch.set_num_threads(1)  # as the reproduction pretrains
    source = read_checkpoint_config(args.checkpoint)
    preset = load_preset(args.preset)
    metadata, settings = source["metadata"], preset.pretrain
    demos, dagger = checkpoint_datasets(args.checkpoint)  # stored relative to the run folder
    episodes = load_split(demos, "train")
    if dagger is not None:
        episodes += load_episodes(dagger)
    if args.rollouts:
        added = extra_dagger_round(args.checkpoint, args.rollouts, args.rollout_seed)
        episodes += hard_episodes(args.checkpoint, added) if args.keep == "hard" else added
    config = dataclasses.replace(source["gpt_config"], d_model=args.d_model)
    started = time.perf_counter()
    weights = [float(w) for w in args.action_weights.split(",")] if args.action_weights else None
    model, history = pretrain(episodes, config, epochs=args.epochs, batch_size=settings.batch_size, lr=settings.lr,
                              val_episodes=load_split(demos, "test"), seed=0, action_weights=weights,
                              progress=False)
    print(f"{len(episodes)} episodes, d_model {args.d_model}, {args.epochs} epochs: "
          f"{time.perf_counter() - started:.0f} s")
    for h in history[::5] + ([history[-1]] if (len(history) - 1) % 5 else []):
        print(f"epoch {h['epoch']:.0f}: training accuracy {h['train_accuracy']:.3f}, "
              f"validation accuracy {h['val_accuracy']:.3f}")
    env_config = preset.env_config(observation={"history_length": config.context_length})
    parent = Path(args.out).absolute().parent  # the refit's metadata names the datasets relative to its own folder
    metadata = {**metadata, "dataset": os.path.relpath(demos, parent),
                "dagger_dataset": os.path.relpath(dagger, parent) if dagger else None}
    save_checkpoint(model, args.out, observation_space(env_config), action_space(env_config.action), overwrite=True,
                    metadata={**metadata, "history": history, "refit_of": str(args.checkpoint)})


def extra_dagger_round(checkpoint: str, rollouts: int, first_seed: int = 101_500) -> list:
    """One round of the library's DAgger with the checkpoint's clone as the learner: it drives ``rollouts`` TRS
    episodes from ``first_seed``, RBS labels every state; returns those episodes."""
    from intersection_gym.data.dagger import dagger
    from intersection_gym.evaluation import make_decision_maker
    from intersection_gym.reproduce.preset import load_preset
    from sb3_gpt import ClonedPolicy, load_checkpoint

    config = load_preset("paper").env_config()
    clone = ClonedPolicy(load_checkpoint(checkpoint)[0])
    # fit = "the clone we already have"; the refit on everything happens in refit() itself
    _, added, rounds = dagger(lambda episodes: clone, make_decision_maker("rbs", config), config, [], 1, rollouts,
                              first_seed, progress=False)
    failed = [episode.seed for episode in added if episode.metadata["outcome"] != "success"]
    print(f"extra DAgger round: the clone on TRS seeds {rounds[0]['seeds']}: {rounds[0]['outcomes']}; failed on "
          f"{' '.join(map(str, failed))}")
    return added


def hard_episodes(checkpoint: str, episodes: list) -> list:
    """The rollout episodes worth more data: those the checkpoint's clone failed (each three times), and those in
    which it accelerated where the labels decelerate or the other way round (once)."""
    from intersection_gym.actions import ACCELERATE, DECELERATE
    from sb3_gpt import ClonedPolicy, load_checkpoint

    clone = ClonedPolicy(load_checkpoint(checkpoint)[0])
    kept = []
    for episode in episodes:
        taken = np.asarray(clone.predict(episode.observations[:-1], deterministic=True)[0])
        opposite = ((taken == ACCELERATE) & (episode.actions == DECELERATE)) | \
            ((taken == DECELERATE) & (episode.actions == ACCELERATE))
        if episode.metadata["outcome"] != "success":
            kept += [episode] * 3
        elif opposite.any():
            kept.append(episode)
    print(f"--keep hard: {len(kept)} of {len(episodes)} rollout episodes kept (failed ones three times)")
    return kept


class Ensemble:
    """SB3's ``predict`` for several GPTs (context length 1): the action with the largest mean probability."""

    def __init__(self, models: list) -> None:
        self.models = models

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        import torch

        obs = torch.as_tensor(np.asarray(observation, dtype=np.float32))
        single = obs.ndim == 2
        with torch.no_grad():
            batch = obs[None] if single else obs
            probabilities = sum(torch.softmax(model(batch)[:, -1], -1) for model in self.models)
        actions = probabilities.argmax(-1).numpy()
        return (actions[0] if single else actions), state


def prior(args: argparse.Namespace) -> None:
    from intersection_gym.evaluation import evaluate_decision_maker
    from sb3_gpt import ClonedPolicy, load_checkpoint

    loaded = [load_checkpoint(path) for path in args.checkpoints]
    if len(loaded) > 1 and any(model.config.context_length != 1 for model, _ in loaded):
        raise SystemExit("an ensemble of checkpoints takes GPTs with context_length 1 only")
    policy = ClonedPolicy(loaded[0][0]) if len(loaded) == 1 else Ensemble([model for model, _ in loaded])
    seeds = range(VALIDATION_SEEDS.start, VALIDATION_SEEDS.start + args.episodes)
    records = evaluate_decision_maker(policy, None, seeds, progress=False)
    outcomes = collections.Counter(r["outcome"] for r in records)
    failed = [seed for seed, r in zip(seeds, records) if r["outcome"] != "success"]
    print(f"{' + '.join(args.checkpoints)}: {args.episodes} validation episodes: {dict(outcomes)}; failed on "
          f"{failed}; DAgger rounds (the clone rolled out on TRS): "
          f"{[[r['outcomes'] for r in info['metadata'].get('dagger_rounds', [])] for _, info in loaded]}")


def baseline(args: argparse.Namespace) -> None:
    from intersection_gym.evaluation import evaluate_decision_maker, make_decision_maker, method_config
    from intersection_gym.reproduce.preset import load_preset

    config = method_config(args.name, load_preset("paper").env_config())
    seeds = range(VALIDATION_SEEDS.start, VALIDATION_SEEDS.start + args.episodes)
    records = evaluate_decision_maker(make_decision_maker(args.name, config), config, seeds, progress=False)
    outcomes = collections.Counter(r["outcome"] for r in records)
    failed = [seed for seed, r in zip(seeds, records) if r["outcome"] != "success"]
    print(f"{args.name}: {args.episodes} validation episodes: {dict(outcomes)}; failed on {failed}")


def collisions(args: argparse.Namespace) -> None:
    import sb3_gpt  # noqa: F401  (registers GPTQPolicy)
    from intersection_gym.training_callbacks import load_dqn

    def kind(route: str, other: str) -> str:
        arm, manoeuvre = other.split(".")[0].split("_")  # background vehicle ids are <arm>_<manoeuvre>.<n>
        if arm == "south":
            return "a vehicle of the ego's own arm"
        if arm == "north":
            return "north vehicle turning right (merging)" if route == "left" and manoeuvre == "right" else "oncoming"
        return "major road (east / west)"

    found, episodes = collections.Counter(), 0
    seeds = [int(line) for line in Path(args.seeds).read_text().split()] if args.seeds else \
        range(VALIDATION_SEEDS.start, VALIDATION_SEEDS.start + args.episodes)
    for path in args.models:
        model = load_dqn(path, device="cpu")
        env = gym.make(ENV_ID)
        outcomes: collections.Counter[str] = collections.Counter()
        for seed in seeds:
            obs, info = env.reset(seed=seed)
            episodes += 1
            done = False
            while not done:
                action, _ = model.predict(obs, deterministic=True)
                obs, _, terminated, truncated, info = env.step(int(action))
                done = terminated or truncated
            outcomes[info["episode_summary"]["outcome"]] += 1
            if info["crashed"]:
                found[(info["route"], kind(info["route"], info["collision_with"]))] += 1
        env.close()
        print(f"{path}: {dict(outcomes)}")
    print(f"{episodes} episodes, {sum(found.values())} collisions")
    for (route, other), count in found.most_common():
        print(f"  ego {route:8s} with {other}: {count}")


def commit(args: argparse.Namespace) -> None:
    from intersection_gym.actions import ACCELERATE
    from intersection_gym.evaluation import make_decision_maker
    from intersection_gym.reproduce.preset import load_preset

    config = load_preset("paper").env_config()
    env = gym.make(ENV_ID, config=config)
    rbs = make_decision_maker("rbs", config)

    def episode(seed: int, switch: float) -> tuple[str, int]:
        observation, _ = env.reset(seed=seed)
        for decision in range(1_000_000):
            action = (int(rbs.predict(observation, episode_start=np.array([decision == 0]))[0])
                      if decision < switch else ACCELERATE)
            observation, _, terminated, truncated, info = env.step(action)
            if terminated or truncated:
                return info["episode_summary"]["outcome"], decision + 1
        raise RuntimeError("unreachable: the env truncates at its time limit")

    for offset in args.offsets:
        seed = VALIDATION_SEEDS.start + offset
        outcome, decisions = episode(seed, float("inf"))
        arrive = [t for t in range(decisions) if episode(seed, t)[0] == "success"]
        print(f"seed {seed}: RBS alone: {outcome} after {decisions} decisions; RBS for t decisions, then "
              f"accelerating, arrives for {len(arrive)} of those t: {arrive}", flush=True)
    env.close()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    commands = parser.add_subparsers(dest="command", required=True)
    p = commands.add_parser("train")
    p.add_argument("name")
    p.add_argument("variant", choices=TRAINED_VARIANTS)
    p.add_argument("seed", type=int)
    p.add_argument("overrides", nargs="*")
    p.add_argument("--demos-in-replay", default=None)
    p.add_argument("--gpt", default="runs/paper/gpt")
    p.add_argument("--preset", default="paper", help="a shipped preset's name or a .toml file (default paper)")
    p.add_argument("--hard-seeds", default=None)
    p.add_argument("--hard-fraction", type=float, default=0.5)
    p = commands.add_parser("clone")
    p.add_argument("demonstrator", choices=NAMES)
    p.add_argument("out")
    p.add_argument("overrides", nargs="*")
    p.add_argument("--episodes", type=int, default=1000)
    p.add_argument("--epochs", type=int, default=6)
    p.add_argument("--preset", default="paper", help="a shipped preset's name or a .toml file (default paper)")
    p.add_argument("--val-episodes", type=int, default=200)
    p = commands.add_parser("select")
    p.add_argument("run")
    p.add_argument("clone")
    p.add_argument("--preset", default="paper")
    p.add_argument("--methods", nargs="*", default=[], choices=NAMES)
    p.add_argument("--episodes", type=int, default=500)
    p = commands.add_parser("clones")
    p.add_argument("checkpoints", nargs="+")
    p.add_argument("--preset", default="paper")
    p.add_argument("--methods", nargs="*", default=[], choices=NAMES)
    p.add_argument("--episodes", type=int, default=500)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--out", default=None)
    p = commands.add_parser("refit")
    p.add_argument("checkpoint")
    p.add_argument("out")
    p.add_argument("--epochs", type=int, default=100)
    p.add_argument("--d-model", type=int, default=64)
    p.add_argument("--rollouts", type=int, default=0)
    p.add_argument("--rollout-seed", type=int, default=101_500)
    p.add_argument("--keep", choices=["all", "hard"], default="all")
    p.add_argument("--action-weights", default=None)
    p.add_argument("--preset", default="paper", help="its pretraining settings (batch size, learning rate) and env")
    p = commands.add_parser("prior")
    p.add_argument("checkpoints", nargs="+")
    p.add_argument("--episodes", type=int, default=200)
    p = commands.add_parser("baseline")
    p.add_argument("name", choices=NAMES)
    p.add_argument("--episodes", type=int, default=200)
    p = commands.add_parser("collisions")
    p.add_argument("models", nargs="+")
    p.add_argument("--episodes", type=int, default=300)
    p.add_argument("--seeds", default=None)
    p = commands.add_parser("commit")
    p.add_argument("offsets", nargs="+", type=int)
    args = parser.parse_args()
    {"train": train, "clone": clone, "select": select, "clones": clones, "refit": refit, "prior": prior,
     "baseline": baseline, "collisions": collisions, "commit": commit}[args.command](args)


if __name__ == "__main__":
    main()
