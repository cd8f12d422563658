"""Presets: the shipped ones load, overrides apply, and bad values are refused with errors that name them."""

import pytest

from intersection_gym.reproduce import PresetError, load_preset, shipped_presets


def test_the_shipped_presets_load():
    assert {"quick", "paper"} <= set(shipped_presets())
    for name in shipped_presets():
        preset = load_preset(name)
        assert preset.name == name and "drl_gpt" in preset.train.variants
        preset.env_config()  # the env overrides are a valid IntersectionConfig


def test_overrides_use_toml_syntax():
    preset = load_preset("quick", ["train.steps=2000", "run.seeds=[3, 4]", "env.traffic.vehicles_per_hour=300.0",
                                   "train.finetune.learning_rate=1e-4"])
    assert preset.train.steps == 2000 and preset.run.seeds == (3, 4)
    assert preset.env_config().traffic.vehicles_per_hour == {arm: 300.0 for arm in ("north", "east", "south",
                                                                                      "west")}
    assert preset.train.finetune["learning_rate"] == 1e-4


def test_a_copied_and_edited_file_is_a_preset(tmp_path):
    from importlib import resources

    text = (resources.files("intersection_gym") / "presets" / "quick.toml").read_text()
    path = tmp_path / "mine.toml"
    path.write_text(text.replace("steps = 1200", "steps = 1600"))
    preset = load_preset(path)
    assert preset.name == "mine" and preset.train.steps == 1600


@pytest.mark.parametrize(("override", "message"), [
    ("train.stepz=5", r"unknown key\(s\) \['train.stepz'\]"),
    ("trian.steps=5", r"unknown preset section\(s\) \['trian'\]"),
    ("train.steps='many'", r"train.steps = 'many' has the wrong type; expected int"),
    ("train.steps=0", r"train.steps = 0 is out of range; expected at least 1"),
    ("run.seeds=[]", r"run.seeds = \[\] is empty"),
    ("train.variants=['drl_gpt', 'ppo']", r"\['ppo'\] not allowed"),
    ("train.variants=['mlp']", "lacks 'drl_gpt'"),
    ("evaluate.baselines=['rbs']", "must include 'expert'"),
    ("train.checkpoint_every=300", "must be a multiple of train.eval_every = 400"),
    ("train.common.learning_rat=0.1", r"\['learning_rat'\] that stable_baselines3.DQN does not take"),
    ("env.traffic.vehicles_per_hour=-5.0", r"\[env\]: .*vehicles_per_hour"),
    ("transfer.settings.bad={simulation={backend='carla'}}", "transfer.settings.bad"),
    ("train.steps", "not of the form section.key=value"),
    ("demos.demonstrator='human'", r"demos.demonstrator = \['human'\]: \['human'\] not allowed"),
    ("pretrain.dagger_rounds=-1", "pretrain.dagger_rounds = -1 is out of range; expected at least 0"),
    ("train.margin=0.0", r"train.margin = 0.0 is out of range; expected > 0"),
    ("train.margin_weight=-1.0", "train.margin_weight = -1.0 is out of range; expected at least 0.0"),
])
def test_bad_values_name_the_key_and_what_is_allowed(override, message):
    with pytest.raises(PresetError, match=message):
        load_preset("quick", [override])


def test_a_shipped_name_wins_over_a_folder_of_that_name(tmp_path, monkeypatch):
    (tmp_path / "paper").mkdir()  # e.g. an output folder called paper
    monkeypatch.chdir(tmp_path)
    assert load_preset("paper").name == "paper"


def test_unknown_presets_and_broken_files(tmp_path):
    with pytest.raises(PresetError, match=r"neither a TOML file nor a shipped preset \['paper', 'quick'\]"):
        load_preset("papr")
    with pytest.raises(PresetError, match="does not exist"):
        load_preset(tmp_path / "missing.toml")
    broken = tmp_path / "broken.toml"
    broken.write_text("[train\nsteps = 3")
    with pytest.raises(PresetError, match="not valid TOML"):
        load_preset(broken)


def test_dagger_needs_a_demonstrator_that_labels_any_state_and_one_step_of_context():
    with pytest.raises(PresetError, match=r"SUMO's driver \('expert'\) labels only its own episodes"):
        load_preset("quick", ["demos.demonstrator='expert'", "pretrain.dagger_rounds=1"])
    with pytest.raises(PresetError, match="need context_length = 1"):
        load_preset("quick", ["demos.demonstrator='rbs'", "pretrain.dagger_rounds=1", "pretrain.context_length=4"])
    preset = load_preset("quick", ["demos.demonstrator='fls'", "pretrain.dagger_rounds=2"])
    assert (preset.demos.demonstrator, preset.pretrain.dagger_rounds) == ("fls", 2)
