"""Fixtures shared by the reproduction's tests: one run of the shipped ``quick`` preset that several tests read."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import pytest

# The stages of a reproduction run that come before DQN training, as folders of its --out.
PRETRAINING_STAGES = ("demos", "gpt", "gpt_dagger", "gpt_no_attention", "gpt_no_attention_dagger")


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Under pytest-xdist (the README's test command, ``-n 2 --dist loadgroup``) a session fixture is made once per
    worker that uses it: every test that reads :func:`quick_run` goes to one worker (the group ``quick_run``), so the
    run is made once, not once per worker."""
    for item in items:
        if "quick_run" in getattr(item, "fixturenames", ()):
            item.add_marker(pytest.mark.xdist_group("quick_run"))


@pytest.fixture(scope="session")
def quick_run(tmp_path_factory) -> Path:
    """The README's main job, as written (the ``quick`` preset as shipped, a relative --out, from the folder it is run
    in): its run folder. Tests read it and never change it; one that needs its stages copies them
    (:func:`copy_pretraining_stages`)."""
    from intersection_gym.reproduce.__main__ import main

    folder = tmp_path_factory.mktemp("checkout")
    here = os.getcwd()
    os.chdir(folder)
    try:
        assert main(["--preset", "quick", "--out", "runs/quick", "--no-progress"]) == 0
    finally:
        os.chdir(here)
    return folder / "runs" / "quick"


def copy_pretraining_stages(run: Path, out: Path) -> None:
    """Copy ``run``'s demonstrations and pretrained GPTs into ``out`` (not its preset.json): a reproduction into
    ``out`` of a preset with the same ``[demos]``, ``[pretrain]`` and ``[env]`` reuses them instead of making them."""
    out.mkdir(parents=True, exist_ok=True)
    for name in PRETRAINING_STAGES:
        if (run / name).exists():
            shutil.copytree(run / name, out / name)
