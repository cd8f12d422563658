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


@pytest.mark.parametrize(("argv", "message"), [
    (["evaluate", "--vehicles-per-hour", "-5", "--episodes", "1"],
     "traffic.vehicles_per_hour = -5.0 is out of range"),
    (["evaluate", "--first-seed", "-1", "--episodes", "1"], "--first-seed -1: expected a seed >= 0"),
    (["collect", "--out", "{tmp}/demos", "--set", "vehicles_per_hour=-5", "--episodes", "1"],
     "traffic.vehicles_per_hour = -5 is out of range"),
    (["collect", "--out", "{tmp}/demos", "--first-seed", "-3"], "--first-seed -3: expected a seed >= 0"),
    (["collect", "--out", "{tmp}/demos", "--config", "{tmp}/missing.json"], "--config {tmp}/missing.json: "),
    (["convert-interaction", "{tmp}", "--scenario", "DR_USA_Intersection_MA", "--out", "{tmp}/d", "--half-size",
      "-5"], "junction_half_size = -5.0 is invalid; expected a finite number > 0"),
    (["convert-ngsim", "{tmp}/trajectories.csv", "--out", "{tmp}/d", "--set", "history_length=2"],
     "observation.history_length must be 1"),
    (["evaluate", "--methods", "--model", "{tmp}", "--episodes", "1"], "--model {tmp}: "),
])
def test_bad_input_is_a_usage_error_not_a_traceback(tmp_path, capsys, argv, message):
    with pytest.raises(SystemExit) as exit_:
        cli.main([a.format(tmp=tmp_path) for a in argv])
    assert exit_.value.code == 2
    assert message.format(tmp=tmp_path) in capsys.readouterr().err
    assert not (tmp_path / "demos").exists() and not (tmp_path / "d").exists()


def test_a_later_section_mapping_merges_with_earlier_dotted_overrides():
    from intersection_gym.data.collect import parse_overrides

    assert parse_overrides(["traffic.sigma=0.2", 'traffic={"tau": 1.5}', "ego_route=left"]) == {
        "traffic": {"sigma": 0.2, "tau": 1.5}, "ego_route": "left"}
    # a field's mapping value replaces the field's earlier one (a demand mapping is the whole demand)
    assert parse_overrides(['vehicles_per_hour={"north": 100}', 'vehicles_per_hour={"east": 50}']) == {
        "vehicles_per_hour": {"east": 50}}
