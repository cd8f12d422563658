"""Export a trained policy of a finished reproduction run as an agent folder (the format of
:mod:`intersection_gym.agents.registry`).

What :func:`export_agent` reads in a run folder (``intersection-gym reproduce --out RUN``, docs/reproduction.md)::

    RUN/preset.json                    the preset the run was made with
    RUN/report/results.json            the report's numbers (its command; the Table 2 row of the method's group)
    RUN/eval/tes/<method>.json         the method's per-episode TES records, and the env config they were run with
    RUN/eval/tes/expert.json           (optional) the expert's, for ADE/FDE on the card
    RUN/runs/<variant>_seed<k>/        a DQN method: model.zip (the evaluated policy), result.json, selection.json
    RUN/gpt/, RUN/gpt_k<K>/, ...       a cloned method (bc, bc_no_attention, bc_k<K>): its sb3_gpt checkpoint

Methods: a DQN run's name (``drl_gpt_seed0``, ``mlp_seed1``, ``gpt_scratch_seed0``, ``drl_gpt_k1_seed0``) or a
clone (``bc``, ``bc_no_attention``, ``bc_k<K>``). ``model.zip`` is SB3's format, which holds pickles: it is read
here, from the run's own folder, and never shipped; the agent gets its weights as safetensors.

The folder is written under a hidden temporary name, checked (every file, the ONNX graph against PyTorch, and the
loaded agent replaying the first recorded TES episodes exactly), then renamed: it is complete or absent.
"""

from __future__ import annotations

import json
import re
import shutil
import uuid
from dataclasses import asdict
from datetime import date
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

from intersection_gym.agents import registry
from intersection_gym.agents.registry import AgentError
from intersection_gym.atomic_files import json_safe, replace_dir, write_json
from intersection_gym.scenario_seeds import TEST_SEEDS

OUTCOME_EPISODES = 100  # the first TES episodes whose outcomes the agent folder records (for the exactness test)
COMMIT_PATTERN = re.compile(r"[0-9a-f]{7,40}")
ONNX_CHECK_OBSERVATIONS = 16


def export_agent(run: str | Path, method: str, name: str, *, registry_dir: str | Path | None = None,
                 commit: str | None = None, overwrite: bool = False, verify_episodes: int = 5) -> Path:
    """Write ``method`` of the finished run folder ``run`` as the agent folder ``<registry_dir>/<name>``.

    :param run: a finished ``intersection-gym reproduce`` output folder (see the module docstring for what it reads)
    :param method: the evaluated method to export: a DQN run (``drl_gpt_seed0``, ``mlp_seed0``, ...) or a clone
        (``bc``, ``bc_no_attention``, ``bc_k<K>``), as named in ``eval/tes/``
    :param name: the agent's name (:func:`~intersection_gym.agents.registry.check_name`), e.g.
        ``"drl_gpt-occluded"``
    :param registry_dir: the folder of agent folders to write into (default: the package's own,
        ``intersection_gym/agents/``, i.e. the source tree in a development install)
    :param commit: the git commit the run was made at (7-40 hex digits); required when the run's report does not
        record one (``results.json``'s ``meta.commit``)
    :param overwrite: replace an existing agent of that name
    :param verify_episodes: replay this many of the recorded TES episodes with the exported agent before it is
        renamed into place; their outcomes, travel times and actions must be those recorded (0 skips it)
    :return: the agent folder
    :raises AgentError: a run folder without what is needed, an unknown method, a missing commit, an existing
        agent without ``overwrite``, or an exported agent that does not replay its recorded episodes
    """
    run = Path(run)
    registry.check_name(name)
    if verify_episodes < 0:
        raise AgentError(f"verify_episodes = {verify_episodes}: expected 0 or more")
    destination_root = Path(registry_dir) if registry_dir is not None else registry.SHIPPED
    destination = destination_root / name
    if destination.exists() and not overwrite:
        raise AgentError(f"agent folder {destination} already exists (pass overwrite=True, --overwrite, to replace it)")
    source = _RunSource(run, method)
    commit = _commit(commit, source.meta)

    staging = destination_root / f".{name}.partial-{uuid.uuid4().hex[:8]}"
    staging.mkdir(parents=True)
    try:
        manifest = source.write_policy(staging, name)
        records = source.records
        outcomes = [{"seed": int(r["seed"]), "outcome": r["outcome"], "travel_time": r["travel_time"],
                     "decisions": int(r["decisions"])} for r in records[:OUTCOME_EPISODES]]
        write_json(staging / registry.OUTCOMES, {"split": "tes", "episodes": outcomes})
        write_json(staging / registry.CARD, source.card(name, commit))
        manifest["files"] = {str(p.relative_to(staging)): registry.file_digest(p)
                             for p in sorted(staging.rglob("*")) if p.is_file()}
        write_json(staging / registry.MANIFEST, manifest)  # last: the folder is complete once it lists its files
        if verify_episodes:
            verify(staging, records[:verify_episodes], source.config)
        return replace_dir(staging, destination)
    finally:
        shutil.rmtree(staging, ignore_errors=True)


def verify(path: Path, records: list[dict], config: dict) -> None:
    """Replay ``records``' seeds with the agent at ``path`` under ``config``; raise :class:`AgentError` naming the
    first seed whose outcome, travel time or actions differ from the record."""
    from intersection_gym.evaluation import evaluate_decision_maker

    agent = registry.load_folder(path)
    replayed = evaluate_decision_maker(agent, config, [r["seed"] for r in records], progress=False)
    for recorded, now in zip(records, replayed):
        fields = ("outcome", "travel_time", "decisions", "actions")
        differ = [f for f in fields if recorded.get(f) != now.get(f)]
        if differ:
            raise AgentError(f"the exported agent does not replay TES seed {recorded['seed']} as the run recorded it "
                             f"({', '.join(differ)} differ: recorded {recorded['outcome']} in "
                             f"{recorded['travel_time']} s, replayed {now['outcome']} in {now['travel_time']} s); "
                             "was the run's model changed after its evaluation?")


class _RunSource:
    """One method of a finished run folder: what it is, its records and the env they were run in."""

    def __init__(self, run: Path, method: str) -> None:
        from intersection_gym.reproduce.pipeline import cloned_methods
        from intersection_gym.reproduce.preset import PresetError, preset_from_dict
        from intersection_gym.reproduce.training import history_length

        self.run, self.method = run, method
        preset_data = _read(run / "preset.json", "the preset the run was made with")
        try:
            self.preset = preset_from_dict({k: v for k, v in preset_data.items() if k != "name"},
                                           name=preset_data.get("name", "custom"))
        except PresetError as error:
            raise AgentError(f"{run / 'preset.json'}: {error}") from error
        self.results = _read(run / "report" / "results.json", "the report's results (a finished run)")
        self.meta = self.results.get("meta", {})
        cloned = cloned_methods(self.preset)
        runs = {f"{v}_seed{s}": (v, s) for v in self.preset.train.variants for s in self.preset.run.seeds}
        if method in cloned:
            self.kind, self.variant, self.seed = "cloned", method, None
            folder, self.history = cloned[method]
            self.model_path = run / folder
        elif method in runs:
            self.kind = "dqn"
            self.variant, self.seed = runs[method]
            self.history = history_length(self.preset, self.variant)
            self.model_path = run / "runs" / method / "model.zip"
        else:
            raise AgentError(f"method {method!r} is not a trained policy of run {run} (preset "
                             f"{self.preset.name!r}); expected one of {sorted(runs) + sorted(cloned)}")
        if not self.model_path.exists():
            raise AgentError(f"{self.model_path} is missing: the run has not finished training {method!r}")
        job = _read(run / "eval" / "tes" / f"{method}.json", f"{method}'s TES evaluation")
        self.records, self.config = job["records"], job["config"]
        seeds = [int(r["seed"]) for r in self.records]
        if not seeds or seeds != list(range(TEST_SEEDS.start, TEST_SEEDS.start + len(seeds))):
            raise AgentError(f"{run / 'eval' / 'tes' / f'{method}.json'}: expected records of the first TES seeds "
                             f"({TEST_SEEDS.start}, {TEST_SEEDS.start + 1}, ...), got {seeds[:3]}...")
        recorded_history = self.config["observation"]["history_length"]
        if recorded_history != self.history:
            raise AgentError(f"{method} was evaluated with history_length {recorded_history}, but its policy observes "
                             f"{self.history} steps: the run folder is inconsistent")
        expert = run / "eval" / "tes" / "expert.json"
        self.expert = ({int(r["seed"]): r for r in json.loads(expert.read_text())["records"]}
                       if expert.is_file() else None)

    # -- the policy files --------------------------------------------------------------------------------------------
    def write_policy(self, staging: Path, name: str) -> dict[str, Any]:
        """Write the weights and the ONNX graph into ``staging``; return the manifest without its ``files``."""
        from intersection_gym.actions import action_space
        from intersection_gym.config import IntersectionConfig
        from intersection_gym.observation import env_observation_space

        env_config = IntersectionConfig.from_dict(self.config)
        obs_space, act_space = env_observation_space(env_config), action_space(env_config.action)
        if self.kind == "dqn":
            policy, dqn = self._write_dqn(staging, obs_space, act_space)
        else:
            policy, dqn = self._write_clone(staging, obs_space, act_space), None
        manifest: dict[str, Any] = {
            "format": registry.FORMAT_NAME, "format_version": registry.FORMAT_VERSION, "name": name,
            "kind": self.kind, "policy": policy,
            "observation_space": registry.box_summary(obs_space), "action_space": {"n": int(act_space.n)},
            "env": {"scenario": self.scenario, "history_length": self.history, "config": env_config.to_dict()},
            "weights": registry.DQN_WEIGHTS if self.kind == "dqn" else f"{registry.GPT_FOLDER}/model.safetensors",
            "onnx": registry.ONNX,
        }
        if dqn is not None:
            manifest["dqn"] = dqn
        return manifest

    def _write_dqn(self, staging: Path, obs_space: Any, act_space: Any) -> tuple[dict[str, Any], dict[str, Any]]:
        from safetensors.torch import save_file

        import sb3_gpt  # noqa: F401  (registers GPTQPolicy for the zip's policy class)
        from intersection_gym.reproduce.preset import is_finetuned
        from intersection_gym.reproduce.training import uses_dqfd
        from intersection_gym.training_callbacks import load_dqn

        model = load_dqn(self.model_path, device="cpu")  # the run's own file
        if model.observation_space.shape != obs_space.shape or int(model.action_space.n) != int(act_space.n):
            raise AgentError(f"{self.model_path} observes {model.observation_space} and acts in {model.action_space}, "
                             f"but it was evaluated in an env of {obs_space} and {act_space}")
        policy = _policy_record(model.policy, self.model_path)
        state = {k: v.detach().cpu().contiguous() for k, v in model.policy.q_net.state_dict().items()}
        save_file(state, str(staging / registry.DQN_WEIGHTS), metadata={"format": registry.FORMAT_NAME})
        train = self.preset.train
        recipe = {**train.common, **(train.finetune if is_finetuned(self.variant) else train.scratch)}
        recipe.pop("policy_kwargs", None)  # the policy's own record above has them
        dqn = {"kwargs": json_safe(recipe), "history_replay": self.history > 1,
               "trained_with": "DQfD" if uses_dqfd(self.preset, self.variant) else "DQN",
               "steps": int(train.steps)}
        _write_onnx(model.policy, staging / registry.ONNX)
        return policy, dqn

    def _write_clone(self, staging: Path, obs_space: Any, act_space: Any) -> dict[str, Any]:
        from sb3_gpt import GPTQPolicy, load_checkpoint, save_checkpoint

        model, info = load_checkpoint(self.model_path, obs_space, act_space)
        keep = {k: info["metadata"][k] for k in ("dagger_rounds", "pretrain_seconds") if k in info["metadata"]}
        history = info["metadata"].get("history") or [{}]
        save_checkpoint(model, staging / registry.GPT_FOLDER, obs_space, act_space,
                        metadata={**keep, "epochs": len(history), "val_accuracy": history[-1].get("val_accuracy"),
                                  "exported_from": f"{self.run.name}/{self.model_path.name}"})
        # the ONNX graph of the clone: its logits as the Q-values of a GPTQPolicy built from it (Q = 1 * logits)
        policy = GPTQPolicy(obs_space, act_space, lambda _: 0.0, gpt_checkpoint=staging / registry.GPT_FOLDER)
        _write_onnx(policy, staging / registry.ONNX)
        return {"class": "ClonedPolicy", "kwargs": {"gpt_config": asdict(model.config)}}

    # -- the card ------------------------------------------------------------------------------------------------
    @property
    def scenario(self) -> str:
        return str(self.preset.env.get("config", "default"))

    def card(self, name: str, commit: str) -> dict[str, Any]:
        from intersection_gym.reproduce.report import label, method_group

        group = method_group(self.method)
        n = len(self.records)
        return json_safe({
            "name": name, "method": self.method, "label": label(group), "kind": self.kind,
            "scenario": self.scenario, "preset": self.preset.name, "history_length": self.history,
            "commit": commit, "command": self.meta.get("command"), "report_date": self.meta.get("date"),
            "training_seed": self.seed if self.kind == "dqn" else 0,
            "seed_note": ("the DQN run's seed" if self.kind == "dqn" else
                          "behaviour cloning runs with seed 0 (fixed by the pipeline)"),
            "selected_on": self.selection(),
            "tes": tes_row(self.records, self.expert),
            "report_row": (self.results.get("table2", {}).get("tes", {}).get(group)),
            "evaluate_command": f"intersection-gym evaluate --methods --model {name} --episodes {n}",
            "exported": {"date": date.today().isoformat(), "from_run": self.run.name,
                         "versions": _versions()},
        })

    def selection(self) -> dict[str, Any]:
        """What the exported policy was chosen on (validation episodes, never TES), as data and as a sentence."""
        if self.kind == "cloned":
            folder = self.model_path.name
            summary = self.results.get("pretraining", {}).get(folder, {})
            rounds = summary.get("dagger_rounds")
            rounds = len(rounds) if isinstance(rounds, list) else rounds  # the pipeline records one entry per round
            text = (f"the final clone of behaviour cloning ({summary.get('epochs', '?')} epochs"
                    + (f", after {rounds} DAgger rounds" if rounds else "") + "); not chosen on any episodes "
                    f"(validation accuracy of its last epoch {_pct(summary.get('val_accuracy'))})")
            return {"which": "final", "text": text, **summary}
        result = _read(self.model_path.parent / "result.json", "the DQN run's result")
        evaluated = result["evaluated_model"]
        step, steps = evaluated["step"], result["steps"]
        if evaluated["which"] == "selected":
            selection = _read(self.model_path.parent / "selection.json", "the run's model selection")
            chosen = next(c for c in selection["candidates"] if c["step"] == step)
            first, last = selection["seeds"]
            text = (f"the checkpoint at step {step:,} of {steps:,}, chosen among {len(selection['candidates'])} "
                    f"candidates (the best of its learning curve) by success on {chosen['episodes']} fresh validation "
                    f"episodes (seeds {first:,}..{last:,}): {_pct(chosen['successes'] / chosen['episodes'])} "
                    f"[{_pct(chosen['success_ci95'][0])}, {_pct(chosen['success_ci95'][1])}]; never on TES")
            return {**evaluated, "text": text, "selection": selection}
        first, stop = result["eval_seeds"]
        if evaluated["which"] == "best":
            text = (f"the checkpoint at step {step:,} of {steps:,} with the best validation success over the learning "
                    f"curve ({stop - first} episodes, seeds {first:,}..{stop - 1:,}, earliest of ties): "
                    f"{_pct(evaluated['validation_success'])}; never on TES")
        else:
            text = (f"the final policy after {steps:,} steps (no selection); validation success at the end "
                    f"{_pct(evaluated['validation_success'])} ({stop - first} episodes)")
        return {**evaluated, "text": text, "eval_steps": result.get("eval_steps"),
                "eval_success": result.get("eval_success")}


def tes_row(records: list[dict], expert: dict[int, dict] | None = None) -> dict[str, Any]:
    """The card's TES row: outcome rates with their 95% Wilson intervals (:func:`~intersection_gym.evaluation.
    summarise`), travel time over successful episodes, and the report's other Table 2 metrics
    (:func:`~intersection_gym.reproduce.metrics.run_metrics`; ADE/FDE only with the expert's records)."""
    from intersection_gym.evaluation import OUTCOMES, summarise
    from intersection_gym.reproduce.metrics import run_metrics

    summary, metrics = summarise(records), run_metrics(records, expert)
    row: dict[str, Any] = {"episodes": len(records), "seeds": [records[0]["seed"], records[-1]["seed"]]}
    for outcome in OUTCOMES:
        row[f"{outcome}_rate"] = summary[f"{outcome}_rate"]
        row[f"{outcome}_rate_ci95"] = [summary[f"{outcome}_rate_ci95_low"], summary[f"{outcome}_rate_ci95_high"]]
    row["travel_time_mean"], row["travel_time_std"] = summary["travel_time_mean"], summary["travel_time_std"]
    for key in ("hidden_collision_share", "ade", "fde", "sudden_brakes_per_100", "safe_distance_median", "mean_gap",
                "episode_return"):
        row[key] = metrics[key]
    return row


# -- internals ------------------------------------------------------------------------------------------------------
def _policy_record(policy: Any, where: Path) -> dict[str, Any]:
    """The policy class and the JSON kwargs that rebuild ``policy`` (a GPTQPolicy or SB3's MlpPolicy with Adam)."""
    import torch as th
    from stable_baselines3.common.torch_layers import FlattenExtractor
    from stable_baselines3.dqn.policies import DQNPolicy

    from sb3_gpt import GPTQPolicy

    params = policy._get_constructor_parameters()  # what SB3's own save records to rebuild the policy
    if params.get("optimizer_class") is not th.optim.Adam:
        raise AgentError(f"{where}: optimizer {params.get('optimizer_class')}; an agent records Adam only")
    extra = {"optimizer_kwargs": params["optimizer_kwargs"]} if params.get("optimizer_kwargs") else {}
    if isinstance(policy, GPTQPolicy):
        keys = ("gpt_config", "backbone_lr_scale", "freeze_backbone", "q_init_scale", "q_init_offset",
                "prior_temperature", "cost_threshold", "cost_gamma", "cost_lr_scale")
        return {"class": "GPTQPolicy", "kwargs": json_safe({**{k: params[k] for k in keys}, **extra})}
    if type(policy) is DQNPolicy and params.get("features_extractor_class") is FlattenExtractor:
        return {"class": "MlpPolicy", "kwargs": json_safe({
            "net_arch": list(params["net_arch"]), "activation_fn": params["activation_fn"].__name__,
            "normalize_images": params["normalize_images"], **extra})}
    raise AgentError(f"{where}: policy {type(policy).__name__}; an agent is a GPTQPolicy or SB3's MlpPolicy")


def _write_onnx(policy: Any, path: Path) -> None:
    """sb3_gpt's ONNX export of ``policy``'s online Q-network, checked against PyTorch on random observations."""
    from sb3_gpt import check_onnx, export_onnx

    export_onnx(policy, path)
    space = policy.observation_space
    rng = np.random.default_rng(0)
    observations = rng.uniform(space.low, space.high, size=(ONNX_CHECK_OBSERVATIONS, *space.shape))
    check_onnx(path, policy, observations.astype(np.float32))


def _commit(commit: str | None, meta: dict[str, Any]) -> str:
    value = commit if commit is not None else meta.get("commit")
    if value is None:
        raise AgentError("the run's report does not record the commit it was made at: pass commit=... (--commit SHA: "
                         "`git rev-parse HEAD` in the checkout that ran it)")
    if not isinstance(value, str) or not COMMIT_PATTERN.fullmatch(value):
        raise AgentError(f"commit {value!r}: expected a git commit hash, 7 to 40 lower-case hex digits")
    return value


def _read(path: Path, what: str) -> Any:
    if not path.is_file():
        raise AgentError(f"{path} is missing ({what}): expected a finished `intersection-gym reproduce` run folder")
    return json.loads(path.read_text(encoding="utf-8"))


def _pct(value: float | None) -> str:
    return "-" if value is None else f"{100 * value:.1f}%"


def _versions() -> dict[str, str]:
    found = {}
    for package in ("intersection-gym", "torch", "stable-baselines3", "libsumo"):
        try:
            found[package] = metadata.version(package)
        except metadata.PackageNotFoundError:
            found[package] = "not installed"
    return found
