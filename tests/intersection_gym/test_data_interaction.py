"""The INTERACTION converter on small files written here in exactly INTERACTION's format."""

from __future__ import annotations

import math

import numpy as np
import pytest

from intersection_gym.actions import ACCELERATE, DECELERATE, KEEP
from intersection_gym.data import interaction
from intersection_gym.data.dataset import episode_metadata, load_split, read_metadata
from intersection_gym.data.trajectories import TrajectoryFormatError
from intersection_gym.observation import FEATURES

CENTRE = (512.0, 1003.0)  # m, the junction centre in the synthetic "map" frame
ROTATION = math.radians(20.0)  # the arms' direction
HALF, LANE = 8.0, 1.75  # junction half size, lane offset from the arm's axis (right-hand traffic)
ARM_HEADING = {"south": math.pi / 2, "west": 0.0, "north": -math.pi / 2, "east": math.pi}  # heading when entering


def crossing_path(route: str, entry: float = 60.0, exit_: float = 50.0):
    """``s -> (x, y, heading)`` of a lane-centre path entering from the south in the junction's own frame."""
    straight_in = entry - HALF

    def at(s: np.ndarray):
        s = np.asarray(s, dtype=float)
        x, y, h = np.full_like(s, LANE), s - entry, np.full_like(s, math.pi / 2)
        beyond = s > straight_in
        u = s[beyond] - straight_in
        if route == "straight":
            y[beyond] = -HALF + u
        else:
            radius = HALF + LANE if route == "left" else HALF - LANE
            arc = radius * math.pi / 2
            on_arc, v = u <= arc, np.minimum(u, arc) / radius
            if route == "left":  # centre (-HALF, -HALF), counter-clockwise from angle 0
                xa, ya, ha = -HALF + radius * np.cos(v), -HALF + radius * np.sin(v), v + math.pi / 2
                xb, yb, hb = -HALF - (u - arc), np.full_like(u, LANE), np.full_like(u, math.pi)
            else:  # centre (HALF, -HALF), clockwise from angle pi
                xa, ya, ha = HALF - radius * np.cos(v), -HALF + radius * np.sin(v), math.pi / 2 - v
                xb, yb, hb = HALF + (u - arc), np.full_like(u, -LANE), np.zeros_like(u)
            x[beyond], y[beyond] = np.where(on_arc, xa, xb), np.where(on_arc, ya, yb)
            h[beyond] = np.where(on_arc, ha, hb)
        return x, y, h

    length = straight_in + (2 * HALF + exit_ - HALF if route == "straight" else
                            (HALF + (LANE if route == "left" else -LANE)) * math.pi / 2 + exit_ - HALF)
    return at, length


def speed_profile(t: np.ndarray) -> np.ndarray:
    """8 m/s, brake at -2.5 m/s^2 to 3 m/s, hold, then accelerate at +1.5 m/s^2 to 10 m/s."""
    return np.select([t < 2, t < 4, t < 6], [8.0, 8.0 - 2.5 * (t - 2), 3.0], np.minimum(3.0 + 1.5 * (t - 6), 10.0))


def synthetic_track(arm: str, route: str, first_frame: int, noise: float = 0.0, rng=None) -> dict[str, np.ndarray]:
    """A track through the synthetic junction: map-frame centre positions, velocities, heading, at 10 Hz."""
    at, length = crossing_path(route)
    t = np.arange(0, 40, 0.1)
    v = speed_profile(t)
    s = np.r_[0.0, np.cumsum(0.5 * (v[1:] + v[:-1]) * 0.1)]
    keep = s <= length
    t, v, s = t[keep], v[keep], s[keep]
    x, y, h = at(s)
    turn = ARM_HEADING[arm] - math.pi / 2 + ROTATION
    c, si = math.cos(turn), math.sin(turn)
    gx, gy = CENTRE[0] + c * x - si * y, CENTRE[1] + si * x + c * y
    if noise:
        gx, gy = gx + rng.normal(0, noise, len(gx)), gy + rng.normal(0, noise, len(gy))
    heading = h + turn
    return {"frame": first_frame + np.arange(len(t)), "x": gx, "y": gy, "vx": v * np.cos(heading),
            "vy": v * np.sin(heading), "heading": np.arctan2(np.sin(heading), np.cos(heading))}


TRACKS = [("south", "left", "car"), ("west", "straight", "car"), ("north", "right", "car"),
          ("east", "straight", "car"), ("south", "straight", "truck")]


def write_interaction(path, first_frame: int = 1, *, tracks=TRACKS, parked: bool = True, km_h: bool = False):
    """A ``vehicle_tracks_XXX.csv``: the crossing tracks, staggered by 1 s, plus a car parked on an arm."""
    lines = [",".join(interaction.VEHICLE_COLUMNS)]
    for i, (arm, route, kind) in enumerate(tracks):
        track = synthetic_track(arm, route, first_frame + 10 * i)
        length, width = (12.0, 2.5) if kind == "truck" else (4.6, 1.8)
        scale = 3.6 if km_h else 1.0
        for f, x, y, vx, vy, h in zip(*(track[k] for k in ("frame", "x", "y", "vx", "vy", "heading"))):
            lines.append(f"{i + 1},{f},{100 * f},{kind},{x:.3f},{y:.3f},{vx * scale:.3f},{vy * scale:.3f},{h:.4f},"
                         f"{length},{width}")
    if parked:
        px, py = CENTRE[0] + 30 * math.cos(ROTATION) + 4, CENTRE[1] + 30 * math.sin(ROTATION) - 4
        for f in range(first_frame, first_frame + 200):
            lines.append(f"{len(tracks) + 1},{f},{100 * f},car,{px:.3f},{py:.3f},0.000,0.000,0.3,4.5,1.8")
    path.write_text("\n".join(lines) + "\n")
    return path


def write_pedestrians(path, first_frame: int = 1):
    """A ``pedestrian_tracks_XXX.csv``: one bicycle riding through the junction beside the first car."""
    track = synthetic_track("south", "straight", first_frame + 5)
    lines = [",".join(interaction.PEDESTRIAN_COLUMNS)]
    for f, x, y, vx, vy in zip(*(track[k] for k in ("frame", "x", "y", "vx", "vy"))):
        lines.append(f"P1,{f},{100 * f},pedestrian/bicycle,{x + 1.0:.3f},{y:.3f},{vx:.3f},{vy:.3f}")
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.fixture
def scenario_dir(tmp_path):
    folder = tmp_path / "DR_USA_Intersection_TEST"
    folder.mkdir()
    write_interaction(folder / "vehicle_tracks_000.csv", first_frame=1)
    write_pedestrians(folder / "pedestrian_tracks_000.csv", first_frame=1)
    write_interaction(folder / "vehicle_tracks_001.csv", first_frame=0)
    return folder


def test_car_tracks_that_cross_become_episodes_with_their_routes(scenario_dir):
    result = interaction.convert(scenario_dir, "DR_USA_Intersection_TEST", junction_half_size=HALF)
    assert result.counts == {"ego_tracks": 10, "kept": 8, "not_crossing": 2, "u_turn": 0, "too_short": 0}
    routes = [e.metadata["route"] for e in result.episodes]
    assert routes == ["left", "straight", "right", "straight"] * 2  # the truck and the parked car are not egos
    for episode in result.episodes:
        obs = episode.observations
        t = len(episode.actions)
        assert obs.shape == (t + 1, 8, len(FEATURES)) and obs.dtype == np.float32
        assert np.all(obs[:, 0, 0] == 1) and np.all(np.abs(obs) <= 1)
        assert obs[0, 0, FEATURES.index("turn")] == {"left": 1, "straight": 0, "right": -1}[episode.metadata["route"]]
        d_exit = obs[:, 0, FEATURES.index("d_exit")]
        assert d_exit[0] > 0.9 and d_exit[-1] == 0 and np.all(np.diff(d_exit) <= 0)
        d_junction = obs[:, 0, FEATURES.index("d_junction")]
        assert d_junction[0] > 0 and d_junction[-1] < 0  # approaches, crosses, leaves
        assert obs[:, 1:, 0].sum() > 0  # neighbours from the same frames
        assert episode.terminations[-1] and not episode.truncations.any() and episode.infos["is_success"][-1]


def test_actions_follow_the_smoothed_acceleration(scenario_dir):
    episode = interaction.convert(scenario_dir, "DR_USA_Intersection_TEST", junction_half_size=HALF).episodes[0]
    actions, time = episode.actions, episode.infos["time"][:-1]
    assert np.all(actions[time < 1.0] == KEEP)  # 8 m/s held
    assert np.all(actions[(time >= 2.5) & (time < 3.5)] == DECELERATE)  # -2.5 m/s^2
    assert np.all(actions[(time >= 6.5) & (time < 9.0)] == ACCELERATE)  # +1.5 m/s^2
    assert np.all(actions[time >= 12.0] == KEEP)  # 10 m/s held


def test_junction_is_estimated_from_the_tracks(scenario_dir):
    result = interaction.convert(scenario_dir / "vehicle_tracks_000.csv", "DR_USA_Intersection_TEST")
    junction = result.metadata["recordings"][0]["junction"]
    assert np.hypot(junction["centre"][0] - CENTRE[0], junction["centre"][1] - CENTRE[1]) < 1.5
    assert abs(junction["rotation_deg"] - 20.0) < 2.0
    assert 5.0 < junction["half_size"] < 9.0
    assert len(result.episodes) == 4


def test_pedestrians_are_neighbours_never_egos(scenario_dir):
    with_bike = interaction.convert(scenario_dir / "vehicle_tracks_000.csv", "DR_USA_Intersection_TEST",
                                    junction_half_size=HALF, junction_centre=CENTRE)
    without = interaction.convert(scenario_dir / "vehicle_tracks_000.csv", "DR_USA_Intersection_TEST",
                                  junction_half_size=HALF, junction_centre=CENTRE, pedestrians=False)
    assert len(with_bike.episodes) == len(without.episodes) == 4
    first_with, first_without = with_bike.episodes[0].observations, without.episodes[0].observations
    assert first_with[:, 1:, 0].sum() > first_without[:, 1:, 0].sum()
    assert with_bike.metadata["recordings"][0]["pedestrian_file"] == "pedestrian_tracks_000.csv"


def test_converted_episodes_load_through_the_dataset_api(scenario_dir, tmp_path):
    from sb3_gpt.pretrain import make_windows

    out = tmp_path / "interaction-ds"
    interaction.convert(scenario_dir, "DR_USA_Intersection_TEST", out=out, junction_half_size=HALF)
    train, test = load_split(out, "train"), load_split(out, "test")
    assert len(train) + len(test) == 8 and train and test
    meta = read_metadata(out)
    assert meta["source"] == "interaction" and meta["scenario"] == "DR_USA_Intersection_TEST"
    assert meta["split"]["unit"] == "track"
    tracks = [(m["recording"], m["track_id"]) for m in episode_metadata(out)]
    train_tracks = {tracks[i] for i in meta["split"]["train"]}
    assert not train_tracks & {tracks[i] for i in meta["split"]["test"]}
    windows = make_windows(train, context_length=4)
    assert windows.obs.shape[1:] == (8, len(FEATURES))


def test_wrong_header_names_the_column(tmp_path):
    path = write_interaction(tmp_path / "vehicle_tracks_000.csv")
    text = path.read_text().replace("psi_rad", "psi", 1)
    path.write_text(text)
    with pytest.raises(TrajectoryFormatError, match=r"vehicle_tracks_000.csv: header: column 9 is 'psi' where "
                                                    r"'psi_rad' belongs"):
        interaction.read_tracks(path)


def test_speeds_in_km_per_hour_are_refused(tmp_path):
    path = write_interaction(tmp_path / "vehicle_tracks_000.csv", km_h=True)
    with pytest.raises(TrajectoryFormatError, match=r"columns vx,vy: .*(above 50 m/s|times the speed).*m/s"):
        interaction.read_tracks(path)


def test_unsorted_rows_name_the_line(tmp_path):
    path = write_interaction(tmp_path / "vehicle_tracks_000.csv")
    lines = path.read_text().splitlines()
    lines[5], lines[6] = lines[6], lines[5]
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(TrajectoryFormatError,
                       match=r"line 7, column frame_id: track 1's frame_id goes back or repeats \(6 -> 5\)"):
        interaction.read_tracks(path)


def test_nan_names_the_line_and_column(tmp_path):
    path = write_interaction(tmp_path / "vehicle_tracks_000.csv")
    lines = path.read_text().splitlines()
    fields = lines[9].split(",")
    fields[4] = "nan"
    lines[9] = ",".join(fields)
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(TrajectoryFormatError, match=r"line 10, column x: value .* is not a finite number; expected "
                                                    r"metres"):
        interaction.read_tracks(path)


def test_empty_file_and_non_crossing_tracks_are_errors(tmp_path):
    empty = tmp_path / "vehicle_tracks_000.csv"
    empty.write_text(",".join(interaction.VEHICLE_COLUMNS) + "\n")
    with pytest.raises(TrajectoryFormatError, match="no data rows"):
        interaction.read_tracks(empty)
    parked_only = write_interaction(tmp_path / "vehicle_tracks_001.csv", tracks=[])
    with pytest.raises(ValueError, match="no car track .* crosses the junction"):
        interaction.convert(parked_only, "DR_USA_Intersection_TEST", junction_centre=CENTRE, junction_half_size=HALF)


def test_scenario_must_be_an_unsignalised_intersection(scenario_dir):
    with pytest.raises(ValueError, match="DR_USA_Intersection_"):
        interaction.convert(scenario_dir, "DR_DEU_Roundabout_OF")


@pytest.mark.parametrize(("argument", "message"), [
    ({"junction_half_size": -5.0}, "junction_half_size = -5.0 is invalid; expected a finite number > 0"),
    ({"junction_half_size": float("nan")}, "junction_half_size = nan is invalid"),
    ({"junction_centre": (float("nan"), 0.0)}, "junction_centre x = nan is invalid; expected a finite number"),
    ({"junction_centre": (1.0,)}, r"junction_centre = \(1.0,\) is invalid; expected \(x, y\)"),
    ({"junction_centre": 5.0}, r"junction_centre = 5.0 is invalid; expected \(x, y\)"),
    ({"junction_rotation_deg": float("inf")}, "junction_rotation_deg = inf is invalid"),
    ({"max_distance": -1.0}, "max_distance = -1.0 is invalid; expected a finite number > 0"),
    ({"max_distance": float("nan")}, "max_distance = nan is invalid"),
    ({"sigma_speed": -1.0}, "sigma_speed = -1.0 is invalid; expected a finite number >= 0"),
])
def test_bad_converter_arguments_are_named(scenario_dir, argument, message):
    with pytest.raises(ValueError, match=message):
        interaction.convert(scenario_dir, "DR_USA_Intersection_TEST", **argument)
    from intersection_gym.data import ngsim

    with pytest.raises(ValueError, match=message):  # the NGSIM converter checks the same arguments the same way
        ngsim.convert(scenario_dir / "no_such_file.csv", **argument)
