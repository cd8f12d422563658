"""The NGSIM converter on a small file written here in NGSIM's format: feet, front-centre positions, noise,
duplicate rows, a reused vehicle id, rows out of order."""

from __future__ import annotations

import math

import numpy as np
import pytest

from intersection_gym.actions import ACCELERATE, DECELERATE, KEEP
from intersection_gym.data import ngsim
from intersection_gym.data.dataset import load_split, read_metadata
from intersection_gym.data.trajectories import TrajectoryFormatError
from intersection_gym.observation import FEATURES
from tests.intersection_gym.test_data_interaction import CENTRE, HALF, synthetic_track

FT = 0.3048
T0 = 1_113_433_135_300  # ms, a Global_Time in 2005
# (vehicle id, arm, route, v_Class, first frame): vehicle 7 appears twice, 40 s apart (NGSIM reuses ids)
VEHICLES = [(1, "south", "left", 2, 0), (2, "west", "straight", 2, 10), (3, "north", "right", 2, 20),
            (4, "east", "straight", 1, 30), (7, "south", "straight", 2, 5), (7, "west", "left", 2, 400)]


def write_ngsim(path, *, metres: bool = False, locations=("lankershim",), duplicates: int = 6, seed: int = 0):
    rng = np.random.default_rng(seed)
    unit = 1.0 if metres else 1 / FT
    rows = []
    for vehicle, arm, route, v_class, first in VEHICLES:
        track = synthetic_track(arm, route, first, noise=0.05, rng=rng)
        length, width = 4.6, 1.8
        speed = np.hypot(track["vx"], track["vy"])
        front_x = track["x"] + 0.5 * length * np.cos(track["heading"])
        front_y = track["y"] + 0.5 * length * np.sin(track["heading"])
        near = np.hypot(track["x"] - CENTRE[0], track["y"] - CENTRE[1]) < 30
        for i, frame in enumerate(track["frame"]):
            location = locations[i % len(locations)]
            rows.append([vehicle, frame + 1, len(track["frame"]), T0 + 100 * frame, front_x[i] * unit,
                         front_y[i] * unit, 6_451_000 + front_x[i] * unit, 1_873_000 + front_y[i] * unit,
                         length * unit, width * unit, v_class, speed[i] * unit, 0.0, 1, 101, 201,
                         1 if near[i] else 0, 0 if near[i] else 2, 2, 1, 0, 0, 0.0, 0.0, location])
    order = rng.permutation(len(rows))  # the public file is not sorted
    rows = [rows[i] for i in order]
    rows += [list(rows[i]) for i in range(duplicates)]  # exact duplicates
    conflicting = list(rows[duplicates])
    conflicting[4] += 0.5  # the same vehicle and time with another position
    rows.append(conflicting)
    lines = [",".join(ngsim.COLUMNS)] + [",".join(f"{v:.3f}" if isinstance(v, float) else str(v) for v in row)
                                         for row in rows]
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.fixture
def ngsim_file(tmp_path):
    return write_ngsim(tmp_path / "trajectories-0400pm-0415pm.csv")


def test_tracks_are_cleaned_and_split_at_reused_ids(ngsim_file):
    tracks, cleaning = ngsim.read_tracks(ngsim_file)
    assert cleaning["exact_duplicates_dropped"] == 6 and cleaning["conflicting_duplicates_dropped"] == 1
    assert cleaning["vehicle_ids"] == 5 and cleaning["tracks"] == 6
    assert {"7#0", "7#1"} <= set(tracks["track"])
    assert tracks["length"].iloc[0] == pytest.approx(4.6, abs=0.01)  # feet -> metres
    assert tracks["speed"].max() == pytest.approx(10.0, abs=0.3)  # recomputed from smoothed positions


def test_automobiles_crossing_become_episodes(ngsim_file):
    result = ngsim.convert(ngsim_file, int_id=1, junction_half_size=HALF)
    routes = sorted((e.metadata["track_id"], e.metadata["route"]) for e in result.episodes)
    assert routes == [("1#0", "left"), ("2#0", "straight"), ("3#0", "right"), ("7#0", "straight"), ("7#1", "left")]
    junction = result.metadata["recordings"][0]["junction"]
    assert np.hypot(junction["centre"][0] - CENTRE[0], junction["centre"][1] - CENTRE[1]) < 3.0
    assert abs(junction["rotation_deg"] - 20.0) < 2.0
    for episode in result.episodes:
        assert episode.observations.shape == (len(episode.actions) + 1, 8, len(FEATURES))
        assert episode.observations[0, 0, FEATURES.index("turn")] == {"left": 1, "straight": 0, "right": -1}[
            episode.metadata["route"]]


def test_actions_from_smoothed_noisy_positions(ngsim_file):
    result = ngsim.convert(ngsim_file, junction_centre=CENTRE, junction_half_size=HALF)
    episode = next(e for e in result.episodes if e.metadata["track_id"] == "1#0")
    actions, time = episode.actions, episode.infos["time"][:-1]
    assert np.all(actions[time < 1.0] == KEEP)
    assert np.all(actions[(time >= 2.5) & (time < 3.5)] == DECELERATE)
    assert np.all(actions[(time >= 7.0) & (time < 9.5)] == ACCELERATE)
    assert np.all(actions[time >= 12.5] == KEEP)


def test_converted_episodes_load_through_the_dataset_api(ngsim_file, tmp_path):
    out = tmp_path / "ngsim-ds"
    ngsim.convert(ngsim_file, out=out, int_id=1, junction_half_size=HALF)
    episodes = load_split(out, "train") + load_split(out, "test")
    assert len(episodes) == 5
    assert all(e.observations.dtype == np.float32 and e.actions.dtype == np.int64 for e in episodes)
    meta = read_metadata(out)
    assert meta["source"] == "ngsim" and meta["int_id"] == 1
    assert meta["recordings"][0]["cleaning"]["exact_duplicates_dropped"] == 6


def test_wrong_header_is_refused(tmp_path):
    path = write_ngsim(tmp_path / "t.csv")
    path.write_text(path.read_text().replace("v_Vel,", "", 1))
    with pytest.raises(TrajectoryFormatError, match=r"t.csv: header: 24 columns, missing \['v_Vel'\]; expected the "
                                                    r"25 NGSIM columns"):
        ngsim.read_tracks(path)


def test_metres_instead_of_feet_are_refused(tmp_path):
    path = write_ngsim(tmp_path / "t.csv", metres=True)
    with pytest.raises(TrajectoryFormatError, match=r"column v_length: the median vehicle length is 4.60 \(metres\?\)"
                                                    r"; expected feet"):
        ngsim.read_tracks(path)


def test_nan_names_the_line(tmp_path):
    path = write_ngsim(tmp_path / "t.csv")
    lines = path.read_text().splitlines()
    fields = lines[3].split(",")
    fields[4] = "NaN"
    lines[3] = ",".join(fields)
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(TrajectoryFormatError, match=r"line 4, column Local_X: value .* is not a finite number; "
                                                    r"expected feet"):
        ngsim.read_tracks(path)


def test_mixed_locations_need_a_choice(tmp_path):
    path = write_ngsim(tmp_path / "t.csv", locations=("lankershim", "peachtree"), duplicates=0)
    with pytest.raises(TrajectoryFormatError, match=r"column Location: the file mixes locations"):
        ngsim.read_tracks(path)
    tracks, _ = ngsim.read_tracks(path, location="peachtree")
    assert len(tracks) > 0 and math.isfinite(tracks["x"].sum())
