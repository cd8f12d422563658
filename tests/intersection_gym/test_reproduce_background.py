"""The reproduction's background process (intersection_gym/reproduce/background.py): items run there, at lower
priority, in order, with their errors raised where the stage waits; the pipeline hands it the work that waits for
nothing and the stages do not do that work again."""

from __future__ import annotations

import json
import os
import time
from concurrent.futures import Future
from pathlib import Path

import pytest

from intersection_gym.reproduce import load_preset, pipeline, reproduce
from intersection_gym.reproduce.background import NICENESS, Background
from tests.intersection_gym.conftest import copy_pretraining_stages


def write_priority_and_pid(path: Path) -> None:
    """A background item: records the process it ran in, that process's scheduling policy and niceness."""
    policy = os.sched_getscheduler(0) if hasattr(os, "sched_getscheduler") else None
    path.write_text(json.dumps({"pid": os.getpid(), "policy": policy, "nice": os.nice(0)}))


def test_items_run_in_order_in_another_process_at_lower_priority_and_raise_where_waited_for(tmp_path):
    with Background() as background:
        for name in ("a", "b"):
            background.start(name, write_priority_and_pid, tmp_path / name)
        background.start("bad", int, "not a number")
        assert background.claims("a") and background.claims("bad") and not background.claims("c")
        with pytest.raises(ValueError, match="already queued"):
            background.start("a", write_priority_and_pid, tmp_path / "again")
        background.wait(["a", "b", "c"])  # "c" was never queued: nothing to wait for
        with pytest.raises(ValueError, match="invalid literal"):
            background.wait(["bad"])
        assert background.summary()["items"] == 3
    first, second = (json.loads((tmp_path / name).read_text()) for name in ("a", "b"))
    assert first["pid"] == second["pid"] != os.getpid()  # one worker process, not this one
    if hasattr(os, "SCHED_IDLE"):  # Linux: runs only where nothing else wants the core
        assert first["policy"] == os.SCHED_IDLE and first["nice"] == os.nice(0)
    else:
        assert first["nice"] == min(os.nice(0) + NICENESS, 19)
    assert not (tmp_path / "again").exists()


def test_what_has_not_started_can_be_taken_back():
    with Background() as background:
        background.start("slow", time.sleep, 3.0)
        for name in ("b", "c", "d"):
            background.start(name, time.sleep, 0.0)
        time.sleep(1.0)  # "slow" is running; the executor has handed the worker at most one more
        taken = background.take_back(["slow", "b", "c", "d", "never queued"])
        assert "slow" not in taken and {"c", "d"} <= set(taken) and "never queued" not in taken
        assert background.claims("slow") and not any(background.claims(k) for k in taken)
        background.wait(["slow", "b", "c", "d"])
        assert background.summary()["items"] == 4 - len(taken)  # the ones taken back did not run there


def test_a_disabled_background_claims_nothing_and_takes_nothing():
    background = Background(enabled=False)
    assert not background.enabled and not background.claims("anything")
    with pytest.raises(RuntimeError, match="disabled"):
        background.start("a", print)
    background.wait(["a"])
    assert background.summary() == {"items": 0, "seconds": 0.0}


class DeferredBackground(Background):
    """Always enabled; runs each item here, and only when a stage waits for it: so a stage that did an item itself
    (it found no artifact) is caught, since the item's artifact is then there before the item runs. The first
    ``running`` items count as started (they cannot be taken back); the others can."""

    def __init__(self, out: Path, running: int) -> None:
        super().__init__(enabled=False)
        self.out = out
        self.running = running
        self.started: list = []
        self.done_before_it_ran: list = []
        self._pending: dict = {}

    @property
    def enabled(self) -> bool:
        return True

    def start(self, key, function, *args) -> None:
        self._pending[key] = (function, args)
        self._items[key] = Future()
        if len(self.started) < self.running:
            self._items[key].set_running_or_notify_cancel()
        self.started.append(key)

    def take_back(self, keys):
        taken = super().take_back(keys)
        for key in taken:
            del self._pending[key]
        return taken

    def wait(self, keys) -> None:
        for key in keys:
            if key in self._pending:
                function, args = self._pending.pop(key)
                artifact = (self.out / "runs" / f"{key[1]}_seed{key[2]}" / "result.json" if key[0] == "run"
                            else pipeline.job_path(self.out, key))
                if artifact.exists():
                    self.done_before_it_ran.append(key)
                function(*args)
                self._items[key].set_result(None)
                self._finished[key] = 0.0


@pytest.mark.parametrize("running", [99, 1], ids=["all-started", "only-the-first-started"])
def test_the_background_gets_the_work_that_waits_for_nothing_and_the_stages_do_not_do_it(quick_run, tmp_path,
                                                                                         monkeypatch, running):
    """Each item is done once: by the background where it started there, else taken back by its stage; the
    baselines' jobs in parts (one seed each here), merged in seed order."""
    out = tmp_path / "background"
    copy_pretraining_stages(quick_run, out)
    monkeypatch.setattr(pipeline, "BACKGROUND_PART", 1)
    overrides = ["train.variants=['drl_gpt', 'mlp']", "train.steps=400", "train.eval_every=200",
                 "train.checkpoint_every=200", "train.eval_episodes=1", "evaluate.episodes=2",
                 "evaluate.baselines=['rbs', 'expert']", "transfer.episodes=0", "run.workers=1"]
    background = DeferredBackground(out, running)
    monkeypatch.setattr(pipeline, "Background", lambda enabled: background)
    saved: list[tuple] = []
    save_job = pipeline.save_job
    monkeypatch.setattr(pipeline, "save_job", lambda out, key, job, records: saved.append(key) or
                        save_job(out, key, job, records))
    reproduce(load_preset("quick", overrides), out, progress=False)
    baseline_jobs = {("eval", split, method) for split in ("trs", "tes") for method in ("rbs", "expert")}
    parts = {(*key, f"part{i}") for key in baseline_jobs for i in (0, 1)}
    assert set(background.started) == {("run", "mlp", 0), *parts}
    assert background.started[0] == ("run", "mlp", 0)  # the long items first
    assert background.done_before_it_ran == [] and not background._pending  # no item done twice, none left
    ran_there = set(background._finished)
    assert ran_there == (set(background.started) if running > 1 else {("run", "mlp", 0)})
    jobs = pipeline.runnable_jobs(load_preset("quick", overrides), out)
    assert sorted(saved) == sorted(set(saved))  # every evaluation and part saved once ...
    assert set(saved) == {*jobs, *parts}  # ... and every one
    for key in baseline_jobs:  # merged in seed order, the parts removed
        assert [r["seed"] for r in pipeline.load_job(out, key)] == list(jobs[key].seeds)
        assert not out.joinpath(*key).exists()
    assert (out / "runs" / "mlp_seed0" / "result.json").is_file()
    assert json.loads((out / "timings.json").read_text())["background"] == 0.0


def test_a_run_gets_the_background_only_with_two_workers_and_a_spare_core(quick_run, monkeypatch):
    """On the 2-core machine of the benchmarks the background slowed the stages it shared the cores with; it runs
    where there is a core beyond run.workers. quick_run ran on this machine at the preset's run.workers = 2."""
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    assert ("background" in json.loads((quick_run / "timings.json").read_text())) == (cores > 2)
    for n_cores, workers, wanted in ((2, 2, False), (3, 2, True), (16, 1, False), (16, 8, True), (8, 8, False)):
        monkeypatch.setattr(os, "sched_getaffinity", lambda pid, n=n_cores: set(range(n)), raising=False)
        assert pipeline.background_wanted(load_preset("quick", [f"run.workers={workers}"])) is wanted
