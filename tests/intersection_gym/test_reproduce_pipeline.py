"""The reproduction end to end: the `quick` preset as shipped (what CI smoke-tests), stage reuse, a run killed
mid-training that resumes from its checkpoint without redoing finished stages, and a rerun from scratch that gives
the same numbers.

One run of the shipped `quick` preset (the session fixture ``quick_run``, tests/intersection_gym/conftest.py) serves
every test here that reads a finished run or needs demonstrations and pretrained GPTs; the tests that train copy
its pretraining stages (or read them) and train small."""

import contextlib
import csv
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import zipfile

import pytest
from PIL import Image

from intersection_gym.reproduce import PresetError, load_preset, reproduce
from intersection_gym.reproduce.training import HALT_AT_STEP_ENV
from tests.intersection_gym.conftest import copy_pretraining_stages

REPORT_FILES = ("report.md", "results.json", "table2.csv", "table3.csv", "transfer.csv", "training.csv",
                "fig7_safe_distance.png", "fig8_episode_return.png", "fig9_heatmaps.png", "learning_curves.png",
                "filmstrip.png", "crossing.gif")
# Training on the quick preset's demonstrations and GPTs (those of quick_run): one variant, 400 steps (DQN learns
# from step 200), checkpoints and validation every 200 steps, one episode per evaluation job, no transfer. One
# worker: the evaluations run in the main process, sparing the start of worker processes (whose results equal the
# serial ones: test_parallel_evaluation.py, and the side-by-side pretraining test below).
SMALL_TRAINING = ["train.variants=['drl_gpt']", "train.steps=400", "train.eval_every=200",
                  "train.checkpoint_every=200", "train.eval_episodes=2", "evaluate.episodes=1",
                  "evaluate.baselines=['rbs', 'expert']", "transfer.episodes=0", "run.workers=1"]
# Every stage from scratch, each as small as it can be and still do its work (DAgger, DQN updates, transfer).
TINY = ["demos.episodes=6", "pretrain.dagger_episodes=2", "train.variants=['drl_gpt']", "train.steps=400",
        "train.eval_every=200", "train.checkpoint_every=200", "train.eval_episodes=2", "evaluate.episodes=1",
        "evaluate.baselines=['rbs', 'expert']", "transfer.episodes=1", "transfer.methods=['drl_gpt']",
        "run.workers=1"]
HALT_AT = 300  # the killed run stops here: after its checkpoint at step 200, before the next one at 400


def test_the_quick_preset_writes_every_report_file_and_they_parse(quick_run):
    report = quick_run / "report"
    for name in REPORT_FILES:
        assert (report / name).stat().st_size > 0, name
    preset = load_preset("quick")
    results = json.loads((report / "results.json").read_text())
    for split in ("trs", "tes"):
        assert set(results["table2"][split]) >= {"drl_gpt", "rbs", "fls", "dijkstra", "expert"}
        for row in results["table2"][split].values():
            assert row["episodes"] == preset.evaluate.episodes
            assert row["success_rate"] + row["collision_rate"] + row["timeout_rate"] == pytest.approx(1.0)
    assert set(results["table2"]["tes"]) >= {"mlp", "gpt_scratch", "bc", "bc_no_attention"}  # the ablation
    assert results["table2"]["tes"]["expert"]["ade"] == 0.0
    assert set(results["transfer"]) == set(preset.transfer.settings)
    with open(report / "table2.csv") as handle:
        rows = list(csv.DictReader(handle))
    assert {(r["split"], r["method"]) for r in rows} >= {("tes", "drl_gpt"), ("trs", "rbs")}
    assert 0.0 <= float(rows[0]["success_rate"]) <= 1.0
    with open(report / "table3.csv") as handle:
        assert {r["method"] for r in csv.DictReader(handle)} == {"mlp", "bc_no_attention", "bc", "gpt_scratch",
                                                                 "drl_gpt"}
    for name in REPORT_FILES:
        if name.endswith((".png", ".gif")):
            with Image.open(report / name) as image:
                image.verify()
    text = (report / "report.md").read_text()
    assert "## Table 2 analogue: TES" in text and "## Table 3 analogue: ablation" in text
    # the quick preset's recipe: RBS demonstrations, one DAgger round, DQfD fine-tuning, each named in the report
    assert "40 successful episodes of `rbs`" in text and "DAgger (GPT with vehicle attention): 1 round of 6" in text
    assert "DQfD" in text
    assert json.loads((quick_run / "runs" / "drl_gpt_seed0" / "result.json").read_text())["steps"] == 1200
    with zipfile.ZipFile(quick_run / "runs" / "drl_gpt_seed0" / "model.zip") as archive:
        assert json.loads(archive.read("data"))["margin_weight"] == 1.0  # trained as DQfD
    curves = {r["variant"]: r for r in results["training"]}
    assert curves["drl_gpt"]["eval_steps"] == [0, 400, 800, 1200]
    for run in curves.values():  # the evaluated policy: the last one (quick's evaluate.model), so trained rows are
        chosen = run["evaluated_model"]  # trained: "best" on 4 validation episodes kept step 0 (DRL-GPT = its clone)
        assert chosen == {"which": "last", "step": 1200, "validation_success": run["eval_success"][-1]}
        folder = quick_run / "runs" / f"{run['variant']}_seed0"
        assert (folder / "last_model.zip").read_bytes() == (folder / "model.zip").read_bytes()
    assert "A toy-sized run" in text.splitlines()[2] and "Model selection picked untrained" not in text
    assert "step 1200 (last)" in text and "do not evaluate the expert" in text and "emergency deceleration" in text
    # the GPT checkpoint names its datasets relative to the run folder, so the folder can move
    metadata = json.loads((quick_run / "gpt" / "config.json").read_text())["metadata"]
    assert (metadata["dataset"], metadata["dagger_dataset"]) == ("demos", "gpt_dagger")
    from intersection_gym.reproduce.training import checkpoint_datasets

    assert checkpoint_datasets(quick_run / "gpt") == (quick_run / "demos", quick_run / "gpt_dagger")


def test_finished_stages_are_reused_and_a_different_preset_is_refused(quick_run):
    model = quick_run / "runs" / "mlp_seed0" / "model.zip"
    before = model.stat().st_mtime_ns, (quick_run / "eval" / "tes" / "rbs.json").stat().st_mtime_ns
    table = (quick_run / "report" / "table2.csv").read_text()
    reproduce(load_preset("quick"), quick_run, progress=False)
    after = model.stat().st_mtime_ns, (quick_run / "eval" / "tes" / "rbs.json").stat().st_mtime_ns
    assert after == before  # nothing retrained or re-evaluated
    assert (quick_run / "report" / "table2.csv").read_text() == table  # same numbers from the same artifacts
    with pytest.raises(PresetError, match=r"different preset \(sections \['train'\] differ\)"):
        reproduce(load_preset("quick", ["train.steps=1600"]), quick_run, progress=False)


def test_a_run_killed_mid_training_resumes_from_its_checkpoint(quick_run, tmp_path, tmp_path_factory, monkeypatch):
    out = tmp_path / "killed"
    copy_pretraining_stages(quick_run, out)  # finished stages, which neither the killed run nor the resumed one redo
    demos_time = (out / "demos").stat().st_mtime_ns
    gpt_time = (out / "gpt" / "config.json").stat().st_mtime_ns
    # the temp folder of this run and its workers: SB3 would leave SB3-<time> here. A short path: the run's
    # multiprocessing Manager makes its AF_UNIX socket in it (pymp-*/listener-*, at most 107 bytes), which under
    # pytest-xdist's longer tmp_path (.../popen-gw0/test_a_run_killed_mid_training0/...) did not fit
    scratch = tmp_path_factory.mktemp("tmp")
    monkeypatch.setenv("TMPDIR", str(scratch))
    monkeypatch.setattr(tempfile, "tempdir", None)
    command = [sys.executable, "-m", "intersection_gym.reproduce", "--preset", "quick", "--out", str(out),
               "--no-progress", *(f"--set={o}" for o in SMALL_TRAINING)]
    # the training run halts itself at step HALT_AT (the test hook in reproduce/training.py) and is killed there:
    # the same kill point on any machine, however fast or busy
    process = subprocess.Popen(command, start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                               env={**os.environ, HALT_AT_STEP_ENV: str(HALT_AT)})
    partial = out / "runs" / ".drl_gpt_seed0.partial"
    try:
        deadline = time.monotonic() + 300
        while not (partial / "halted_at_step").exists():
            assert process.poll() is None, process.stderr.read().decode()[-2000:]
            assert time.monotonic() < deadline, f"the run did not reach step {HALT_AT} within 300 s"
            time.sleep(0.1)
    finally:
        with contextlib.suppress(ProcessLookupError):  # (all gone if the run failed)
            os.killpg(process.pid, signal.SIGKILL)  # the run and every worker it spawned
        process.wait()
    assert (partial / "halted_at_step").read_text() == str(HALT_AT)
    assert json.loads((partial / "checkpoint" / "checkpoint.json").read_text())["num_timesteps"] == 200
    assert not (out / "runs" / "drl_gpt_seed0").exists()  # nothing finished-looking was left half-done

    reproduce(load_preset("quick", SMALL_TRAINING), out, progress=False)
    result = json.loads((out / "runs" / "drl_gpt_seed0" / "result.json").read_text())
    assert result["steps"] == 400 and result["resumed_at"] == [200]  # the last checkpoint before the kill
    assert result["eval_steps"] == [0, 200, 400]  # earlier evaluations kept, the grid continued
    assert (out / "demos").stat().st_mtime_ns == demos_time  # finished stages not redone
    assert (out / "gpt" / "config.json").stat().st_mtime_ns == gpt_time
    assert not (out / "runs" / ".drl_gpt_seed0.partial").exists()
    assert (out / "report" / "report.md").is_file()
    # SB3's training log: the first segment and the resumed one, each with the DQN's loss; no stray temp folders
    logs = sorted(p.name for p in (out / "runs" / "drl_gpt_seed0").glob("progress*.csv"))
    assert logs == ["progress.csv", "progress_from_step200.csv"]
    with open(out / "runs" / "drl_gpt_seed0" / logs[1], newline="") as f:
        rows = list(csv.DictReader(f))
    assert rows and all(float(r["time/total_timesteps"]) > 200 for r in rows)
    assert "train/loss" in rows[-1]
    assert not list(scratch.glob("SB3-*"))


def test_training_on_two_simulator_processes(quick_run, tmp_path):
    from intersection_gym.data.dataset import load_episodes, load_split
    from intersection_gym.reproduce.training import demonstration_pairs, train_run

    preset = load_preset("quick", [*SMALL_TRAINING, "train.n_envs=2"])
    checkpoint = quick_run / "gpt"  # read only: the run is written into tmp_path
    # DQfD's pairs: the demonstrations' training split and the DAgger episodes, every step once, labels kept
    obs, labels = demonstration_pairs(checkpoint, context_length=1)
    episodes = load_split(quick_run / "demos", "train") + load_episodes(quick_run / "gpt_dagger")
    assert obs.shape == (sum(len(e) for e in episodes), 8, 12)
    assert labels.tolist() == [a for e in episodes for a in e.actions.tolist()]
    result = train_run(preset, tmp_path / "runs", checkpoint, "drl_gpt", seed=0)
    assert result["steps"] == 400 and result["eval_steps"] == [0, 200, 400]
    assert result["train_episodes"] >= 2
    with pytest.raises(PresetError, match="multiple of train.n_envs = 3"):
        load_preset("quick", ["train.n_envs=3"])


def test_the_same_preset_gives_the_same_report_numbers_on_a_rerun(tmp_path):
    """Issue 8's reproducibility: two runs from scratch (demonstrations, pretraining with DAgger, DQN, evaluation,
    transfer)."""
    tables = []
    for name in ("first", "second"):
        report = reproduce(load_preset("quick", TINY), tmp_path / name, progress=False)
        results = json.loads((report / "results.json").read_text())
        tables.append((results["table2"], results["transfer"],
                       [{k: v for k, v in r.items() if k not in ("train_seconds", "env_steps_per_s")}
                        for r in results["training"]]))
    table2, transfer, training = tables[0]
    assert set(table2["tes"]) >= {"drl_gpt", "rbs", "expert", "bc", "bc_no_attention"} and set(transfer) == {
        "highway_env", "dense_traffic"} and training[0]["eval_steps"] == [0, 200, 400]  # every stage had its rows
    assert tables[0] == tables[1]


def test_both_gpts_pretrained_one_after_the_other_equal_the_ones_pretrained_side_by_side(quick_run, tmp_path):
    """quick_run pretrained its two GPTs side by side (the preset's run.workers = 2); here the same, in turn."""
    import torch

    from intersection_gym.reproduce.pipeline import stage_pretrain_all

    out = tmp_path / "workers1"
    shutil.copytree(quick_run / "demos", out / "demos")
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # as the reproduction (and each side-by-side process) runs them
    try:
        stage_pretrain_all(load_preset("quick", ["run.workers=1"]), out, out / "demos", False, False)
    finally:
        torch.set_num_threads(threads)
    weights = {run: {name: (run / name / "model.safetensors").read_bytes() for name in ("gpt", "gpt_no_attention")}
               for run in (quick_run, out)}
    assert weights[out]["gpt"] != weights[out]["gpt_no_attention"]
    assert weights[out] == weights[quick_run]
