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
    ("train.huber_delta=0.0", r"train.huber_delta = 0.0 is out of range; expected > 0"),
    # only a fine-tuned variant has a clone to be regularised toward
    ("train.common.policy_kwargs={prior_temperature=0.3}",
     r"train.common.policy_kwargs has prior_temperature.*put it in train.finetune.policy_kwargs"),
    ("train.finetune.policy_kwargs={prior_temperature=-0.3}",
     r"prior_temperature = -0.3 .*expected a finite number >= 0"),
])
def test_bad_values_name_the_key_and_what_is_allowed(override, message):
    with pytest.raises(PresetError, match=message):
        load_preset("quick", [override])


def test_a_huber_delta_that_no_run_would_use_is_refused():
    assert load_preset("quick", ["train.huber_delta=10.0"]).train.huber_delta == 10.0  # quick fine-tunes with DQfD
    with pytest.raises(PresetError, match=r"train.huber_delta = 10.0 sets the TD loss of the runs sb3_gpt.DQfD "
                                          r"trains .* this preset has none, so it would change nothing"):
        load_preset("quick", ["train.margin_weight=0.0", "train.huber_delta=10.0"])


def test_a_shipped_name_wins_over_a_folder_of_that_name(tmp_path, monkeypatch):
    (tmp_path / "paper").mkdir()  # e.g. an output folder called paper
    monkeypatch.chdir(tmp_path)
    assert load_preset("paper").name == "paper"


def test_unknown_presets_and_broken_files(tmp_path):
    with pytest.raises(PresetError, match=r"neither a TOML file nor a shipped preset "
                                          r"\['occluded', 'occluded_quick', 'paper', 'quick'\]"):
        load_preset("papr")
    with pytest.raises(PresetError, match="does not exist"):
        load_preset(tmp_path / "missing.toml")
    broken = tmp_path / "broken.toml"
    broken.write_text("[train\nsteps = 3")
    with pytest.raises(PresetError, match="not valid TOML"):
        load_preset(broken)


def test_dagger_needs_a_demonstrator_that_labels_any_state():
    with pytest.raises(PresetError, match=r"SUMO's driver \('expert'\) labels only its own episodes"):
        load_preset("quick", ["demos.demonstrator='expert'", "pretrain.dagger_rounds=1"])
    history = load_preset("quick", ["demos.demonstrator='rbs'", "pretrain.dagger_rounds=1",
                                    "pretrain.context_length=4"])
    assert history.pretrain.context_length == 4
    preset = load_preset("quick", ["demos.demonstrator='fls'", "pretrain.dagger_rounds=2"])
    assert (preset.demos.demonstrator, preset.pretrain.dagger_rounds) == ("fls", 2)


@pytest.mark.parametrize(("override", "message"), [
    # caught only after demonstrations and pretraining ran, or silently misbehaving, before these checks
    ("pretrain.lr=-1", r"pretrain.lr = -1.0 is out of range; expected > 0"),
    ("pretrain.lr=0.0", r"pretrain.lr = 0.0 is out of range; expected > 0"),
    ("pretrain.lr=nan", r"pretrain.lr = nan is not finite"),
    ("pretrain.lr=inf", r"pretrain.lr = inf is not finite"),
    ("train.margin_weight=nan", r"train.margin_weight = nan is not finite"),
    ("train.margin=inf", r"train.margin = inf is not finite"),
    ("run.seeds=[-1]", r"run.seeds = \[-1\]: \[-1\] out of range; expected 0 <= seed <= 4294966095"),
    ("run.seeds=[4294967000]", r"\[4294967000\] out of range; expected 0 <= seed <= 4294966095"),
    ("run.seeds=[0, 1, 0]", r"run.seeds = \[0, 1, 0\] repeats \[0\]"),
    ("pretrain.d_model=30", r"pretrain.d_model = 30 .*: d_model=30 must be divisible by n_heads=4"),
    ("train.common.tensorboard_log='tb'", r"train.common.tensorboard_log = 'tb' .*progress.csv"),
    ("train.common.buffer_size=-5", r"train.common.buffer_size = -5 is refused by stable_baselines3.DQN; "
                                    r"expected an int >= 1"),
    ("train.common.learning_rate='abc'", r"train.common.learning_rate = 'abc' .*expected a finite number > 0"),
    ("train.finetune.learning_rate=nan", r"train.finetune.learning_rate = nan .*expected a finite number > 0"),
    ("train.common.gamma=1.5", r"train.common.gamma = 1.5 .*expected a finite number in \[0, 1\]"),
    ("train.common.batch_size=2.5", r"train.common.batch_size = 2.5 .*expected an int >= 1"),
    ("train.common.train_freq=0", r"train.common.train_freq = 0 .*expected an int >= 1 or \[int >= 1, "),
    ("train.common.exploration_fraction=0.0", r"train.common.exploration_fraction = 0.0 .*in \(0, 1\]"),
    ("train.scratch.gradient_steps=0", r"train.scratch.gradient_steps = 0 .*expected -1 or an int >= 1"),
    ("train.common.verbose=1", r"\['verbose'\] that the pipeline sets itself"),
    ("train.common.policy_kwargs=3", r"train.common.policy_kwargs = 3 .*expected a table"),
    ("train.finetune.policy_kwargs={ q_init_scale = -1.0 }",
     r"train.finetune.policy_kwargs.q_init_scale = -1.0 .*expected a finite number > 0"),
    ("train.finetune.policy_kwargs={ q_init_offset = nan }",
     r"train.finetune.policy_kwargs.q_init_offset = nan .*expected a finite number"),
    ("train.scratch.policy_kwargs={ q_init_scale = 0.5 }",
     r"train.scratch.policy_kwargs has key\(s\) \['q_init_scale'\] that the policy of 'mlp' .*does not take"),
    ("evaluate.episodes=100000000", r"evaluate.episodes = 100000000 is out of range; expected at most 300000 "),
    ("transfer.episodes=300001", r"transfer.episodes = 300001 is out of range; expected at most 300000 "),
    ("train.eval_episodes=100001", r"train.eval_episodes = 100001 is out of range; expected at most 100000 "),
    ("demos.episodes=49951", r"demos.episodes = 49951 is out of range; expected at most 49950 \(the demonstrations"),
    ("pretrain.dagger_episodes=600000", r"pretrain.dagger_rounds x pretrain.dagger_episodes = 1 x 600000 "
                                        r"needs TRS seeds up to 749999"),
])
def test_values_that_would_fail_or_misbehave_after_stages_ran_are_refused(override, message):
    with pytest.raises(PresetError, match=message):
        load_preset("quick", [override])


def test_dqn_arguments_in_range_and_the_largest_seed_are_accepted():
    preset = load_preset("quick", ["run.seeds=[0, 4294966095]", "train.common.train_freq=[1, 'episode']",
                                   "train.common.gradient_steps=-1", "train.common.learning_rate=1",
                                   "train.finetune.policy_kwargs={ q_init_scale = 2, backbone_lr_scale = 0.0 }",
                                   "evaluate.episodes=300000", "pretrain.d_model=48"])
    assert preset.run.seeds == (0, 4294966095) and preset.train.common["train_freq"] == [1, "episode"]
    # without mlp the from-scratch recipe may carry GPTQPolicy arguments
    preset = load_preset("quick", ["train.variants=['drl_gpt', 'gpt_scratch']",
                                   "train.scratch.policy_kwargs={ freeze_backbone = true }"])
    assert preset.train.scratch["policy_kwargs"] == {"freeze_backbone": True}


def test_more_history_than_the_env_stacks_is_a_preset_error():
    with pytest.raises(PresetError, match="pretrain.context_length = 65 is refused by the env: observation.history"):
        load_preset("quick", ["pretrain.context_length=65", "pretrain.dagger_rounds=0"])


def test_a_privileged_demonstrator_is_a_baseline_seeing_the_full_view():
    from intersection_gym.data.privileged import PrivilegedDemonstrator
    from intersection_gym.reproduce.pipeline import _demonstrator
    from intersection_gym.reproduce.preset import PresetError, preset_from_dict

    preset = preset_from_dict({"env": {"config": "occluded"}, "demos": {"demonstrator": "rbs", "privileged": True}})
    demonstrator = _demonstrator(preset, preset.env_config())
    assert isinstance(demonstrator, PrivilegedDemonstrator) and not demonstrator.full_config.partially_observed
    with pytest.raises(PresetError, match="already decides from the simulator's full state"):
        preset_from_dict({"demos": {"demonstrator": "expert", "privileged": True}})
    with pytest.raises(PresetError, match="demos.privileged = 'yes'"):
        preset_from_dict({"demos": {"demonstrator": "rbs", "privileged": "yes"}})


def test_a_run_recorded_before_a_key_existed_reads_as_that_keys_default(tmp_path):
    """A run folder's preset.json written before ``train.huber_delta`` existed is the same preset as today's with the
    default (SB3's loss), and resuming it is not refused; one that recorded another value is."""
    import json

    from intersection_gym.reproduce.pipeline import check_same_preset
    from intersection_gym.reproduce.preset import with_defaults

    older = load_preset("quick").to_dict()
    del older["train"]["huber_delta"]
    assert with_defaults(older) == with_defaults(load_preset("quick").to_dict())
    (tmp_path / "preset.json").write_text(json.dumps(older))
    check_same_preset(load_preset("quick"), tmp_path, force=False)  # accepted, and recorded anew
    assert json.loads((tmp_path / "preset.json").read_text())["train"]["huber_delta"] == 1.0
    with pytest.raises(PresetError, match=r"sections \['train'\] differ"):
        check_same_preset(load_preset("quick", ["train.huber_delta=10.0"]), tmp_path, force=False)
