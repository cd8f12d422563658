import importlib

import pytest

from intersection_gym import cli


def test_every_subcommand_module_has_main():
    for module in cli.COMMANDS.values():
        assert callable(importlib.import_module(module).main)


def test_unknown_subcommand_is_an_error(capsys):
    assert cli.main(["no-such-command"]) == 2
    assert "usage: intersection-gym" in capsys.readouterr().out
    assert cli.main([]) == 0


def test_demo_writes_outcomes_and_gif(tmp_path):
    assert cli.main(["demo", "--episodes", "2", "--out", str(tmp_path)]) == 0
    assert (tmp_path / "outcomes.json").is_file() and (tmp_path / "demo.gif").stat().st_size > 0


def test_demo_rejects_bad_episode_count(tmp_path):
    with pytest.raises(SystemExit):
        cli.main(["demo", "--episodes", "0", "--out", str(tmp_path)])
