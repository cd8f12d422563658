"""Recorded trajectories -> episodes in the env's format: what the INTERACTION and NGSIM converters share.

A converter reads its files into a *track table*, a ``pandas.DataFrame`` with one row per agent and frame, checked
and smoothed, in metres, seconds and radians in the recording's own frame, sorted by ``track`` then ``frame``,
frames consecutive within a track, with these columns:

=============  ===============================================================================
``track``      track key (str), unique within the recording
``frame``      frame number (int) on the recording's 10 Hz clock, shared by all its agents
``x``, ``y``   centre of the agent (m)
``heading``    rad, counter-clockwise from the recording's x axis
``speed``      smoothed speed (m/s); ``acceleration``: its time derivative (m/s^2), i.e. longitudinal
``length``     m; ``width``: m
``agent_type`` the source's agent class (``car``, ``truck``, ``pedestrian/bicycle``, ``auto`` ...)
``ego``        whether this agent may be an ego (cars only; everyone may be a neighbour)
=============  ===============================================================================

:func:`tracks_to_episodes` then makes one episode per ego track that crosses the junction: every frame of the
track becomes a :class:`~intersection_gym.snapshot.WorldSnapshot` in the intersection frame (junction centre at
the origin, arms along the axes: :class:`JunctionFrame`), its neighbours the agents recorded in the same frame,
and :class:`~intersection_gym.observation.ObservationBuilder` turns it into exactly the env's observation.
Actions are the decision period's mean acceleration (from the smoothed speed, sampled every ``decision_period``
from the 10 Hz frames) through :func:`~intersection_gym.actions.discretise_acceleration`, the rule the env uses to
label SUMO's driver. Rewards are the env's (Eq. 14) on the recorded states; no recorded episode collides, and the
last step of each is its arrival.
"""

from __future__ import annotations

import hashlib
import math
import numbers
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from intersection_gym.actions import discretise_acceleration
from intersection_gym.config import IntersectionConfig
from intersection_gym.data.dataset import Episode
from intersection_gym.gaps import nearest_gap
from intersection_gym.geometry import IntersectionGeometry
from intersection_gym.observation import ObservationBuilder
from intersection_gym.reward import reward_terms
from intersection_gym.snapshot import EgoState, Vehicles, WorldSnapshot

FRAME_PERIOD = 0.1  # s: both datasets are recorded at 10 Hz
ROUTE_THRESHOLD_DEG = 45.0  # |total heading change| above this is a turn (left if positive)
U_TURN_THRESHOLD_DEG = 135.0  # ... and above this a U-turn, which the env has no route for (track skipped)
DEFAULT_HALF_SIZE = 10.0  # m, when no turning track lets us estimate the junction's half size
HALF_SIZE_RANGE = (3.0, 40.0)  # m, the estimate is clipped to this
MIN_HEADING_SPEED = 0.5  # m/s: below this a heading from the velocity is noise; the last good one is kept
MIN_DIRECTION_SPEED = 2.0  # m/s: rows that vote for the arms' direction
LINE_LENGTH = 5.0  # m of path at each end of a track that gives its entry/exit line for the centre estimate


class TrajectoryFormatError(ValueError):
    """A trajectory file is not in the expected format: the message names the file, the column or line, and
    what was expected."""


@dataclass(frozen=True)
class JunctionFrame:
    """Where the junction is in a recording's coordinates.

    :param centre: junction centre ``(x, y)`` in the recording's frame (m); it becomes the origin.
    :param rotation: direction of one pair of arms (rad, in ``(-pi/4, pi/4]``); the frame is rotated by
        ``-rotation`` so the arms lie along the axes (the observation's ``d_junction`` uses an axis-aligned box).
    :param half_size: half the side of the square junction box (m).
    :param method: how each value was obtained, e.g. ``{"centre": "given", "rotation": "estimated: ..."}``.
    """

    centre: tuple[float, float]
    rotation: float
    half_size: float
    method: Mapping[str, str]

    def to_local(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Points of the recording -> ``(M, 2)`` in the intersection frame."""
        c, s = math.cos(self.rotation), math.sin(self.rotation)
        dx, dy = np.asarray(x, dtype=np.float64) - self.centre[0], np.asarray(y, dtype=np.float64) - self.centre[1]
        return np.stack([c * dx + s * dy, -s * dx + c * dy], axis=-1)

    def to_dict(self) -> dict[str, Any]:
        return {"centre": [float(self.centre[0]), float(self.centre[1])], "rotation_deg": math.degrees(self.rotation),
                "half_size": float(self.half_size), "method": dict(self.method)}


# -- smoothing and kinematics ---------------------------------------------------------------------------------
def gaussian_smooth(values: np.ndarray, sigma_frames: float) -> np.ndarray:
    """Gaussian-weighted moving average (kernel truncated at 3 sigma). The series is extended past each end by
    point reflection (``2 v[0] - v[k]``), so a linear trend, e.g. positions at constant speed, is kept exactly at
    the ends instead of being pulled toward the interior."""
    values = np.asarray(values, dtype=np.float64)
    if sigma_frames <= 0 or len(values) < 2:
        return values.copy()
    radius = min(max(1, int(math.ceil(3 * sigma_frames))), len(values) - 1)
    kernel = np.exp(-0.5 * (np.arange(-radius, radius + 1) / sigma_frames) ** 2)
    kernel /= kernel.sum()
    head = 2 * values[0] - values[radius:0:-1]
    tail = 2 * values[-1] - values[-2:-radius - 2:-1]
    return np.convolve(np.concatenate([head, values, tail]), kernel, mode="valid")


def hold_heading(heading: np.ndarray, speed: np.ndarray, min_speed: float = MIN_HEADING_SPEED) -> np.ndarray:
    """``heading`` where ``speed >= min_speed``, else the last good heading (the first good one before that)."""
    heading = np.asarray(heading, dtype=np.float64).copy()
    good = (np.asarray(speed) >= min_speed) & np.isfinite(heading)
    if not good.any():
        return np.where(np.isfinite(heading), heading, 0.0)
    index = np.where(good, np.arange(len(heading)), -1)
    index = np.maximum.accumulate(index)
    index[index < 0] = np.flatnonzero(good)[0]
    return heading[index]


def speed_and_acceleration(speed: np.ndarray, sigma_frames: float) -> tuple[np.ndarray, np.ndarray]:
    """Smoothed speed (m/s) and its derivative (m/s^2) at 10 Hz."""
    smoothed = gaussian_smooth(speed, sigma_frames)
    if len(smoothed) < 2:
        return smoothed, np.zeros_like(smoothed)
    return smoothed, np.gradient(smoothed, FRAME_PERIOD)


def velocity_from_positions(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Velocity (per second) of positions sampled at 10 Hz, by central differences."""
    if len(x) < 2:
        return np.zeros(len(x)), np.zeros(len(x))
    return np.gradient(np.asarray(x, dtype=np.float64), FRAME_PERIOD), np.gradient(np.asarray(y, dtype=np.float64),
                                                                                   FRAME_PERIOD)


def track_blocks(track: np.ndarray) -> list[slice]:
    """Slices of consecutive rows with the same track key (the table is sorted by track)."""
    if len(track) == 0:
        return []
    starts = np.flatnonzero(np.r_[True, track[1:] != track[:-1]])
    ends = np.r_[starts[1:], len(track)]
    return [slice(int(a), int(b)) for a, b in zip(starts, ends)]


def file_digest(path: str | Path) -> str:
    """SHA-256 of a file (recorded in the dataset metadata)."""
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for chunk in iter(lambda: handle.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()


# -- the junction ---------------------------------------------------------------------------------------------
def route_of(heading_change: float) -> str | None:
    """``left`` / ``straight`` / ``right`` from a track's total heading change (rad); ``None`` for a U-turn."""
    degrees = math.degrees(heading_change)
    if abs(degrees) > U_TURN_THRESHOLD_DEG:
        return None
    if degrees > ROUTE_THRESHOLD_DEG:
        return "left"
    if degrees < -ROUTE_THRESHOLD_DEG:
        return "right"
    return "straight"


def estimate_junction(tracks: pd.DataFrame, centre: tuple[float, float] | None = None,
                      half_size: float | None = None, rotation: float | None = None,
                      centre_method: str | None = None) -> JunctionFrame:
    """The junction frame of a recording, estimating what is not given.

    * rotation: the arms' direction, ``arg(sum speed * exp(4i heading)) / 4`` over moving rows (speed above
      :data:`MIN_DIRECTION_SPEED`) of every agent: headings along any of four perpendicular arms agree modulo 90
      degrees.
    * centre: the least-squares point nearest to every vehicle track's entry and exit lines (through its first
      and last :data:`LINE_LENGTH` metres of path), twice dropping lines further than 3 median distances from the
      estimate. Opposite lanes of an arm lie on either side of its axis, so for traffic on crossing arms the point
      is the junction centre; with fewer than two directions (no crossing lines) the bounding-box centre of all
      positions is used.
    * half size: over ego tracks that turn, the largest distance (Chebyshev, in the rotated frame) from the centre
      of the rows between 10 % and 90 % of their heading change (where the turn happens, i.e. inside the junction),
      median over tracks, clipped to :data:`HALF_SIZE_RANGE`; :data:`DEFAULT_HALF_SIZE` without turning tracks.
      Turns begin at the box's edge, so this tends to fall 10-20 % short of the box: pass the half size measured
      on the map where it matters.
    """
    method: dict[str, str] = {}
    x, y = tracks["x"].to_numpy(np.float64), tracks["y"].to_numpy(np.float64)
    heading, speed = tracks["heading"].to_numpy(np.float64), tracks["speed"].to_numpy(np.float64)
    if rotation is None:
        moving = speed > MIN_DIRECTION_SPEED
        z = np.sum(speed[moving] * np.exp(4j * heading[moving])) if moving.any() else 0.0
        rotation = float(np.angle(z) / 4.0) if abs(z) > 0 else 0.0
        method["rotation"] = "estimated: speed-weighted mean of 4 x heading / 4"
    else:
        method["rotation"] = "given"
    vehicles = tracks["agent_type"].to_numpy() != "pedestrian/bicycle"
    blocks = track_blocks(tracks["track"].to_numpy())
    if centre is None:
        points, directions = _track_end_lines(x, y, [b for b in blocks if vehicles[b.start]])
        centre, how = _nearest_point_to_lines(points, directions)
        if centre is None:
            centre = (0.5 * (x.min() + x.max()), 0.5 * (y.min() + y.max()))
            how = "estimated: bounding-box centre of all positions (too few crossing track lines)"
        method["centre"] = how
    else:
        method["centre"] = centre_method or "given"
    frame = JunctionFrame((float(centre[0]), float(centre[1])), float(rotation), DEFAULT_HALF_SIZE, {})
    if half_size is None:
        local = frame.to_local(x, y)
        ego = tracks["ego"].to_numpy(bool)
        sizes = []
        for block in blocks:
            if not ego[block.start] or block.stop - block.start < 3:
                continue
            turn = np.unwrap(heading[block])
            change = np.abs(turn - turn[0])
            total = change.max()
            if math.degrees(total) < ROUTE_THRESHOLD_DEG:
                continue
            inside = (change >= 0.1 * total) & (change <= 0.9 * total)
            sizes.append(np.abs(local[block][inside]).max())
        if sizes:
            half_size = float(np.clip(np.median(sizes), *HALF_SIZE_RANGE))
            method["half_size"] = f"estimated: median turn extent of {len(sizes)} turning tracks"
        else:
            half_size = DEFAULT_HALF_SIZE
            method["half_size"] = f"default {DEFAULT_HALF_SIZE} m (no turning track to estimate it from)"
    else:
        method["half_size"] = "given"
    return JunctionFrame(frame.centre, frame.rotation, float(half_size), method)


def _track_end_lines(x: np.ndarray, y: np.ndarray, blocks: list[slice]) -> tuple[np.ndarray, np.ndarray]:
    points, directions = [], []
    for block in blocks:
        px, py = x[block], y[block]
        step = np.hypot(np.diff(px), np.diff(py))
        path = np.r_[0.0, np.cumsum(step)]
        if len(path) < 2 or path[-1] < 4 * LINE_LENGTH:
            continue
        first = int(np.searchsorted(path, LINE_LENGTH))
        last = int(np.searchsorted(path, path[-1] - LINE_LENGTH)) - 1
        for a, b in ((0, first), (max(last, 0), len(path) - 1)):
            d = np.array([px[b] - px[a], py[b] - py[a]])
            norm = np.linalg.norm(d)
            if norm > 0:
                points.append((px[a], py[a]))
                directions.append(d / norm)
    return np.asarray(points, dtype=np.float64).reshape(-1, 2), np.asarray(directions, dtype=np.float64).reshape(-1, 2)


def _nearest_point_to_lines(points: np.ndarray, directions: np.ndarray) -> tuple[tuple[float, float] | None, str]:
    keep = np.ones(len(points), dtype=bool)
    estimate = None
    for _ in range(3):
        if keep.sum() < 2:
            return None, ""
        p, d = points[keep], directions[keep]
        projectors = np.eye(2)[None] - d[:, :, None] * d[:, None, :]
        a, b = projectors.sum(axis=0), np.einsum("nij,nj->i", projectors, p)
        eigenvalues = np.linalg.eigvalsh(a)
        if eigenvalues[0] < 0.05 * eigenvalues[1]:  # (nearly) all lines parallel: no crossing traffic
            return None, ""
        estimate = np.linalg.solve(a, b)
        offsets = estimate - points
        distance = np.abs(offsets[:, 0] * directions[:, 1] - offsets[:, 1] * directions[:, 0])
        keep = distance <= 3.0 * max(np.median(distance[keep]), 0.5)
    return (float(estimate[0]), float(estimate[1])), (f"estimated: nearest point to {int(keep.sum())} track "
                                                      "entry/exit lines")


# -- tracks -> episodes ---------------------------------------------------------------------------------------
def check_conversion_arguments(*, junction_centre: Any = None, junction_half_size: Any = None,
                               junction_rotation_deg: Any = None, max_distance: Any = None,
                               **smoothing_sigmas: Any) -> None:
    """Refuse a converter argument that is not a finite number in range, naming it (an inf or a negative size
    would otherwise surface later as "no track crosses the junction" or a math domain error).

    :param smoothing_sigmas: ``sigma_speed``, ``sigma_position``: finite, >= 0 (0: no smoothing).
    """
    def number(name: str, value: Any, low: float | None = None, *, strict: bool = True) -> None:
        ok = isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_)) and math.isfinite(value)
        if ok and low is not None:
            ok = value > low if strict else value >= low
        if not ok:
            bound = "" if low is None else (f" > {low:g}" if strict else f" >= {low:g}")
            raise ValueError(f"{name} = {value!r} is invalid; expected a finite number{bound}")

    if junction_centre is not None:
        if isinstance(junction_centre, (str, bytes)) or not hasattr(junction_centre, "__len__") or \
                len(junction_centre) != 2:
            raise ValueError(f"junction_centre = {junction_centre!r} is invalid; expected (x, y) in metres")
        for axis, value in zip("xy", junction_centre):
            number(f"junction_centre {axis}", value)
    if junction_half_size is not None:
        number("junction_half_size", junction_half_size, 0.0)
    if junction_rotation_deg is not None:
        number("junction_rotation_deg", junction_rotation_deg)
    if max_distance is not None:
        number("max_distance", max_distance, 0.0)
    for name, value in smoothing_sigmas.items():
        number(name, value, 0.0, strict=False)


def as_config(config: IntersectionConfig | Mapping[str, Any] | None) -> IntersectionConfig:
    """The env config whose observation/action format the episodes follow (``observation.history_length`` 1)."""
    config = IntersectionConfig.coerce(config)
    if config.observation.history_length != 1:
        raise ValueError("observation.history_length must be 1: episodes store one (N, F) observation per step")
    stride = config.simulation.decision_period / FRAME_PERIOD
    if abs(stride - round(stride)) > 1e-6:
        raise ValueError(f"simulation.decision_period = {config.simulation.decision_period} s is not a multiple of "
                         f"the recordings' {FRAME_PERIOD} s frame period")
    return config


def tracks_to_episodes(
    tracks: pd.DataFrame,
    junction: JunctionFrame,
    config: IntersectionConfig,
    *,
    recording: str,
    group_by: str = "track",
    max_distance: float | None = None,
) -> tuple[list[Episode], dict[str, int]]:
    """One episode per ego track of ``tracks`` that crosses the junction (see the module docstring).

    A track crosses when, cut to the stretch around its junction visit within ``max_distance`` (default
    ``observation.range``) of the centre, it starts and ends outside the junction box and passes through it. The
    episode's steps are every ``decision_period`` of that stretch; ``route_progress`` is the path length driven,
    ``route_length`` the stretch's total, so ``d_exit`` reaches 0 at its end.

    :param recording: names the recording (a file) in the episodes' metadata and groups.
    :param group_by: the split unit: ``"track"`` (each ego track its own group) or ``"recording"``.
    :return: the episodes, and counts of ego tracks kept and skipped by reason
    """
    if group_by not in ("track", "recording"):
        raise ValueError(f"group_by = {group_by!r}; expected 'track' or 'recording'")
    max_distance = config.observation.range if max_distance is None else max_distance
    dp = config.simulation.decision_period
    stride = int(round(dp / FRAME_PERIOD))
    geometry = IntersectionGeometry(arm_length=max_distance, lane_width=3.5, junction_half_size=junction.half_size)
    builder = ObservationBuilder(config, geometry)

    keys = tracks["track"].to_numpy()
    frames = tracks["frame"].to_numpy(np.int64)
    local = junction.to_local(tracks["x"].to_numpy(), tracks["y"].to_numpy())
    heading = tracks["heading"].to_numpy(np.float64) - junction.rotation
    speed = tracks["speed"].to_numpy(np.float64)
    accel = tracks["acceleration"].to_numpy(np.float64)
    length = tracks["length"].to_numpy(np.float64)
    width = tracks["width"].to_numpy(np.float64)
    ego_ok = tracks["ego"].to_numpy(bool)
    agent_type = tracks["agent_type"].to_numpy()
    by_frame = np.argsort(frames, kind="stable")
    sorted_frames = frames[by_frame]
    chebyshev = np.abs(local).max(axis=1)
    distance = np.hypot(local[:, 0], local[:, 1])

    counts = {"ego_tracks": 0, "kept": 0, "not_crossing": 0, "u_turn": 0, "too_short": 0}
    episodes: list[Episode] = []
    for block in track_blocks(keys):
        if not ego_ok[block.start]:
            continue
        counts["ego_tracks"] += 1
        rows = np.arange(block.start, block.stop)
        inside = chebyshev[rows] <= junction.half_size
        if not inside.any():
            counts["not_crossing"] += 1
            continue
        first_in, last_in = int(np.argmax(inside)), len(rows) - 1 - int(np.argmax(inside[::-1]))
        far = distance[rows] > max_distance
        before = np.flatnonzero(far[:first_in])
        after = np.flatnonzero(far[last_in:])
        lo = int(before[-1]) + 1 if len(before) else 0
        hi = last_in + int(after[0]) - 1 if len(after) else len(rows) - 1
        segment = rows[lo:hi + 1]
        if chebyshev[segment[0]] <= junction.half_size or chebyshev[segment[-1]] <= junction.half_size:
            counts["not_crossing"] += 1
            continue
        turn = np.unwrap(heading[segment])
        route = route_of(turn[-1] - turn[0])
        if route is None:
            counts["u_turn"] += 1
            continue
        steps = segment[::stride]
        if len(steps) < 3:
            counts["too_short"] += 1
            continue
        path = np.r_[0.0, np.cumsum(np.hypot(*np.diff(local[segment], axis=0).T))]
        progress = path[::stride]
        route_length = float(progress[-1])
        observations, gaps = [], []
        for row, done in zip(steps, progress):
            lo_f, hi_f = np.searchsorted(sorted_frames, [frames[row], frames[row] + 1])
            others = by_frame[lo_f:hi_f]
            others = others[others != row]
            ego = EgoState(position=local[row].copy(), heading=float(heading[row]), speed=float(speed[row]),
                           acceleration=float(accel[row]), length=float(length[row]), width=float(width[row]),
                           route=route, route_progress=float(done), route_length=route_length)
            vehicles = Vehicles(ids=[str(keys[i]) for i in others], positions=local[others], headings=heading[others],
                                speeds=speed[others], accelerations=accel[others], lengths=length[others],
                                widths=width[others], turn_signals=np.zeros(len(others), dtype=np.int8))
            snapshot = WorldSnapshot(time=float((frames[row] - frames[steps[0]]) * FRAME_PERIOD), ego=ego,
                                     vehicles=vehicles)
            observations.append(builder.build(snapshot))
            gaps.append(nearest_gap(snapshot))
        step_speed = speed[steps]
        actions = discretise_acceleration(np.diff(step_speed) / dp, config.action).astype(np.int64)
        t = len(actions)
        rewards = np.array([sum(reward_terms(False, i == t - 1, float(step_speed[i + 1]), gaps[i + 1],
                                             config).values()) for i in range(t)])
        success = np.zeros(t + 1, dtype=bool)
        success[-1] = True
        track_key = str(keys[block.start])
        episodes.append(Episode(
            observations=np.stack(observations), actions=actions, rewards=rewards,
            terminations=success[1:].copy(), truncations=np.zeros(t, dtype=bool),
            infos={"speed": step_speed.copy(), "acceleration": accel[steps].copy(), "position": local[steps].copy(),
                   "nearest_gap": np.asarray(gaps, dtype=np.float64), "is_success": success,
                   "time": (frames[steps] - frames[steps[0]]) * FRAME_PERIOD, "frame": frames[steps].copy()},
            group=f"{recording}:{track_key}" if group_by == "track" else recording,
            metadata={"recording": recording, "track_id": track_key, "route": route, "outcome": "success",
                      "agent_type": str(agent_type[block.start]), "first_frame": int(frames[steps[0]]),
                      "heading_change_deg": float(math.degrees(turn[-1] - turn[0])),
                      "travel_time": float((frames[steps[-1]] - frames[steps[0]]) * FRAME_PERIOD)}))
        counts["kept"] += 1
    return episodes, counts


def format_error(path: str | Path, where: str, problem: str, expected: str) -> TrajectoryFormatError:
    """``<file>: <where>: <problem>; expected <expected>``."""
    return TrajectoryFormatError(f"{path}: {where}: {problem}; expected {expected}")


# -- reading recordings ---------------------------------------------------------------------------------------
CSV_ENCODING = "utf-8-sig"  # UTF-8 (so ASCII), with or without the byte-order mark spreadsheet programs write


def read_header(path: str | Path) -> str:
    """The first line of a recording, or a :class:`TrajectoryFormatError` naming the file."""
    try:
        with open(path, encoding=CSV_ENCODING) as handle:
            return handle.readline()
    except UnicodeDecodeError as error:
        raise _not_utf8(path, error) from error
    except OSError as error:
        raise format_error(path, "file", f"cannot be read ({error})", "a readable CSV file") from error


def read_csv(path: str | Path, **kwargs: Any) -> pd.DataFrame:
    """``pandas.read_csv`` of a recording; undecodable text, rows that are not CSV and a last row cut short (no line
    break at the end of the file: truncated?) are :class:`TrajectoryFormatError` naming the file."""
    try:
        table = pd.read_csv(path, encoding=CSV_ENCODING, **kwargs)
    except UnicodeDecodeError as error:
        raise _not_utf8(path, error) from error
    except (pd.errors.ParserError, pd.errors.EmptyDataError) as error:
        raise format_error(path, "rows", f"not readable as CSV ({str(error).strip()})",
                           "comma-separated rows with the header's columns") from error
    with open(path, "rb") as handle:
        handle.seek(0, 2)
        size = handle.tell()
        handle.seek(max(size - 1, 0))
        last = handle.read(1)
    if len(table) and last not in (b"\n", b"\r"):
        raise format_error(path, f"line {len(table) + 1}", "the file does not end with a line break, so its last row "
                           "may be cut short (a truncated download or copy?)",
                           "complete rows, each ending with a line break (add one at the end if the file is complete)")
    return table


def _not_utf8(path: str | Path, error: UnicodeDecodeError) -> TrajectoryFormatError:
    return format_error(path, "file", f"is not UTF-8 text (byte {error.start}: {error.reason}; UTF-16 or Latin-1?)",
                        "a UTF-8 (or ASCII) CSV file: re-save it as UTF-8")


def check_finite(path: str | Path, frame: pd.DataFrame, columns: Mapping[str, str], *, allow_missing=None) -> None:
    """Every value of ``columns`` (name -> what it should be) is a finite number, else a
    :class:`TrajectoryFormatError` naming the first bad line. ``allow_missing``: a boolean row mask where empty
    (NaN) values are accepted."""
    for column, expected in columns.items():
        raw = frame[column]
        values = pd.to_numeric(raw, errors="coerce").to_numpy(np.float64)
        bad = ~np.isfinite(values)
        if allow_missing is not None:
            bad &= ~(np.asarray(allow_missing) & pd.isna(raw).to_numpy())
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise format_error(path, f"line {i + 2}, column {column}", f"value {raw.iloc[i]!r} is not a finite number",
                               expected)
        frame[column] = values
