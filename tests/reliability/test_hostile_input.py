"""Hostile and broken files: nothing in a dataset or checkpoint runs code, and damage is a clear error naming the file.

The GPT checkpoint's own test that a pickle payload planted as ``model.safetensors`` is never unpickled is
``tests/sb3_gpt/test_gpt_checkpoint.py::test_loading_never_unpickles`` (with truncated, garbage and empty weights);
this file adds datasets, converters' CSV files and checkpoint configs that ask for absurd models.
"""

from __future__ import annotations

import json
import pickle
import re
import shutil
from pathlib import Path

import h5py
import numpy as np
import pytest
from gymnasium import spaces

from intersection_gym.data import dataset as ds
from intersection_gym.data import interaction, ngsim
from intersection_gym.data.dataset import DatasetError
from intersection_gym.data.trajectories import TrajectoryFormatError
from sb3_gpt import GPT, CheckpointError, GPTConfig, load_checkpoint, save_checkpoint
from tests.intersection_gym.test_data_dataset import make_episodes, write
from tests.intersection_gym.test_data_interaction import write_interaction
from tests.intersection_gym.test_data_ngsim import write_ngsim
from tests.reliability.conftest import deadline


class Exploit:
    """Unpickling this runs ``Path(marker).touch()``."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (Path.touch, (self.marker,))


@pytest.fixture(scope="module")
def clean_dataset(tmp_path_factory) -> Path:
    return write(tmp_path_factory.mktemp("datasets") / "clean", make_episodes(4))


@pytest.fixture
def dataset(clean_dataset, tmp_path) -> Path:
    """A fresh copy of a 4-episode dataset to damage."""
    return Path(shutil.copytree(clean_dataset, tmp_path / "dataset"))


@pytest.fixture
def no_unpickling(monkeypatch):
    def refuse(*args, **kwargs):
        raise AssertionError("loading must not unpickle")

    monkeypatch.setattr(pickle, "load", refuse)
    monkeypatch.setattr(pickle, "loads", refuse)


def _edit_metadata(path: Path, change) -> None:
    file = path / "data" / "metadata.json"
    raw = json.loads(file.read_text())
    change(raw)
    file.write_text(json.dumps(raw))


def _attack_spec(marker: Path) -> str:
    """An env spec whose ``gym.make`` runs ``touch marker`` (``os.system(command=...)`` as the env creator)."""
    return json.dumps({"id": "Evil-v0", "entry_point": "os:system", "kwargs": {"command": f"touch {marker}"},
                       "additional_wrappers": [], "vector_entry_point": None})


def test_env_spec_without_spaces_is_refused_before_minari_would_run_it(dataset, tmp_path):
    import minari

    marker = tmp_path / "pwned"

    def plant(raw):
        del raw["observation_space"]  # Minari then gym.make()s env_spec to learn the space
        raw["env_spec"] = _attack_spec(marker)

    _edit_metadata(dataset, plant)
    for load in (ds.load_dataset, ds.load_episodes, ds.episode_metadata, lambda p: ds.load_split(p, "train")):
        with pytest.raises(DatasetError, match=re.escape(str(dataset / "data" / "metadata.json"))):
            load(dataset)
    assert not marker.exists()
    with pytest.raises(Exception):  # noqa: B017 - Minari itself makes the "env" (os.system returns an int) ...
        minari.MinariDataset(str(dataset / "data"))
    assert marker.exists()  # ... having run the attacker's command: the payload is live


def test_foreign_eval_env_spec_is_refused(dataset, tmp_path):
    """Spaces present, so Minari would load it, but ``recover_environment(eval_env=True)`` would run the spec."""
    import minari

    marker = tmp_path / "pwned"
    _edit_metadata(dataset, lambda raw: raw.__setitem__("eval_env_spec", _attack_spec(marker)))
    with pytest.raises(DatasetError, match=r"metadata.json: eval_env_spec = .*os:system.*refusing a dataset whose "
                                           r"env spec names other code"):
        ds.load_episodes(dataset)
    assert not marker.exists()
    with pytest.raises(Exception):  # noqa: B017
        minari.MinariDataset(str(dataset / "data")).recover_environment(eval_env=True)
    assert marker.exists()


def test_pickle_planted_as_the_hdf5_file(dataset, tmp_path, no_unpickling):
    marker = tmp_path / "pwned"
    hdf5 = dataset / "data" / "main_data.hdf5"
    hdf5.write_bytes(pickle.dumps({"observations": Exploit(marker)}))
    with pytest.raises(DatasetError, match=re.escape(str(hdf5)) + r" cannot be read .*file signature not found"):
        ds.load_episodes(dataset)
    assert not marker.exists()


def test_pickle_planted_inside_the_hdf5_file(dataset, tmp_path, no_unpickling):
    """h5py stores a pickle only as opaque bytes and never unpickles them: wrong arrays, a clear error."""
    marker = tmp_path / "pwned"
    payload = np.void(pickle.dumps(Exploit(marker)))
    hdf5 = dataset / "data" / "main_data.hdf5"
    with h5py.File(hdf5, "a") as handle:
        del handle["episode_1/observations"]
        handle["episode_1/observations"] = payload
        handle["episode_2"].attrs["route"] = payload
    with pytest.raises(DatasetError, match=re.escape(str(hdf5)) + ".*episode 1: observations have shape"):
        ds.load_episodes(dataset)
    with pytest.raises(DatasetError, match=re.escape(str(hdf5)) + ".*UnicodeDecodeError"):  # not text: refused
        ds.episode_metadata(dataset)
    assert not marker.exists()


def _truncate(file: Path) -> None:
    data = file.read_bytes()
    file.write_bytes(data[: len(data) // 2])


def _overwrite_middle(file: Path) -> None:
    data = bytearray(file.read_bytes())
    data[len(data) // 3: len(data) // 3 + 4096] = np.random.default_rng(0).bytes(4096)
    file.write_bytes(bytes(data))


def _delete_episode(file: Path) -> None:
    with h5py.File(file, "a") as handle:
        del handle["episode_3"]


HDF5_DAMAGE = {
    "truncated": _truncate,
    "empty": lambda f: f.write_bytes(b""),
    "overwritten middle": _overwrite_middle,
    "episode missing": _delete_episode,
}


@pytest.mark.parametrize("damage", HDF5_DAMAGE)
def test_damaged_hdf5_names_the_file(dataset, damage):
    hdf5 = dataset / "data" / "main_data.hdf5"
    HDF5_DAMAGE[damage](hdf5)
    with pytest.raises(DatasetError, match=re.escape(str(hdf5))):
        ds.load_episodes(dataset)


METADATA_DAMAGE = {
    "truncated": lambda f: f.write_text(f.read_text()[:300]),
    "utf-16": lambda f: f.write_bytes(f.read_text().encode("utf-16")),
    "latin-1": lambda f: f.write_bytes(f.read_text().replace("intersection-gym", "intersection-gým").encode("latin-1")),
    "not an object": lambda f: f.write_text("[1, 2, 3]"),
    "split not lists": lambda f: f.write_text(f.read_text().replace('"train": [', '"train": "x", "t": [')),
    "count a string": lambda f: f.write_text(re.sub(r'"total_episodes": 4', '"total_episodes": "4"', f.read_text())),
    "space garbage": lambda f: f.write_text(json.dumps({**json.loads(f.read_text()), "observation_space": "{"})),
}


@pytest.mark.parametrize("damage", METADATA_DAMAGE)
def test_damaged_metadata_names_the_file(dataset, damage):
    metadata = dataset / "data" / "metadata.json"
    METADATA_DAMAGE[damage](metadata)
    with pytest.raises(DatasetError, match=re.escape(str(metadata))):
        ds.load_episodes(dataset)


def _truncate_mid_row(path: Path) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: data.rindex(b",", 0, len(data) // 2)])  # ends inside a row, before its last fields


def _truncate_last_field(path: Path) -> None:
    data = path.read_bytes()
    path.write_bytes(data[:-3])  # "...,1.8\n" -> "...,1": every field there, the last one cut short


CSV_DAMAGE = {
    "truncated mid-row": (_truncate_mid_row, r"line \d+: the file does not end with a line break"),
    "truncated in the last field": (_truncate_last_field, r"line \d+: the file does not end with a line break"),
    "utf-16": (lambda p: p.write_bytes(p.read_text().encode("utf-16")), r"file: is not UTF-8 text"),
    "latin-1": (lambda p: p.write_bytes(p.read_text().replace("car", "cär").replace("lankershim", "lankershïm")
                                        .encode("latin-1")), r"file: is not UTF-8 text"),
    "binary junk": (lambda p: p.write_bytes(bytes(range(256)) * 8), r"file: is not UTF-8 text"),
}


@pytest.mark.parametrize("damage", CSV_DAMAGE)
@pytest.mark.parametrize("source", ["interaction", "ngsim"])
def test_damaged_csv_names_the_file(source, damage, tmp_path):
    if source == "interaction":
        path, read = write_interaction(tmp_path / "vehicle_tracks_000.csv"), interaction.read_tracks
    else:
        path, read = write_ngsim(tmp_path / "trajectories.csv"), ngsim.read_tracks
    change, message = CSV_DAMAGE[damage]
    change(path)
    with pytest.raises(TrajectoryFormatError, match=re.escape(str(path)) + ": " + message):
        read(path)


def test_csv_with_a_byte_order_mark_and_crlf_is_accepted(tmp_path):
    path = write_interaction(tmp_path / "vehicle_tracks_000.csv")
    clean = interaction.read_tracks(path)
    path.write_bytes(b"\xef\xbb\xbf" + path.read_bytes().replace(b"\n", b"\r\n"))  # as spreadsheet programs save
    assert interaction.read_tracks(path).equals(clean)


def test_extra_fields_in_a_row_name_the_file_and_line(tmp_path):
    path = write_interaction(tmp_path / "vehicle_tracks_000.csv")
    lines = path.read_text().splitlines()
    lines[5] += ",9.9"
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(TrajectoryFormatError, match=re.escape(str(path)) + r": rows: not readable as CSV .*line 6"):
        interaction.read_tracks(path)


@pytest.fixture
def checkpoint(tmp_path) -> Path:
    config = GPTConfig(n_entities=4, n_features=5, n_actions=3, context_length=2, d_model=16, n_heads=2, n_layers=1)
    return save_checkpoint(GPT(config), tmp_path / "ckpt", spaces.Box(-1, 1, (4, 5), np.float32), spaces.Discrete(3))


@pytest.mark.parametrize(("field", "value"), [("n_layers", 10**7), ("d_model", 2**20), ("mlp_ratio", 10**6),
                                              ("context_length", 10**9)])
def test_checkpoint_config_asking_for_a_huge_model_fails_fast(checkpoint, field, value):
    """A corrupt or hostile config.json must not make the loader build (allocate) a model the file cannot hold."""
    config = checkpoint / "config.json"
    info = json.loads(config.read_text())
    info["gpt_config"][field] = value
    if field == "d_model":
        info["gpt_config"]["n_heads"] = 1
    config.write_text(json.dumps(info))
    with deadline(10), pytest.raises(CheckpointError, match=re.escape(str(config)) + ".*does not describe"):
        load_checkpoint(checkpoint)


@pytest.mark.parametrize("damage", ["utf-16", "gpt_config a list", "action space missing"])
def test_damaged_checkpoint_config_names_the_file(checkpoint, damage):
    config = checkpoint / "config.json"
    info = json.loads(config.read_text())
    if damage == "utf-16":
        config.write_bytes(config.read_text().encode("utf-16"))
    else:
        info["gpt_config" if damage == "gpt_config a list" else "action_space"] = [1] if "list" in damage else None
        config.write_text(json.dumps(info))
    with pytest.raises(CheckpointError, match=re.escape(str(config))):
        load_checkpoint(checkpoint)


def test_sb3_zip_models_are_documented_as_pickles():
    root = Path(__file__).resolve().parents[2]
    assert "SB3 `.zip` models are pickles" in (root / "README.md").read_text()
    assert "pickle" in (root / "docs" / "reliability.md").read_text()
