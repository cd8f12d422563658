"""Snapshot -> observation: the ego and its nearest vehicles as an ``(N, F)`` float32 array in the ego's frame.

Row 0 is the ego; rows 1..N-1 are the nearest background vehicles the ego's sensors detect (by centre distance,
nearest first): by default every vehicle within ``observation.range``; with partial observability (occlusion,
noise, drop-outs, a ``perception_range``; :mod:`intersection_gym.sensing`) the measured detections. Unused rows
are all zeros (presence 0). Every feature is scaled and clipped to ``[-1, 1]``. ``FEATURES`` names the columns;
the env docstring has the table.

Bad numbers: the observation is never NaN. A value that is not finite (NaN, +-inf) in the ego's state, in any
vehicle's position, or in the heading, speed, acceleration, length or turn signal of a vehicle the observation
shows raises ``ValueError`` naming the field (silently dropping or clipping it would hide a broken simulator or
converter); fields the observation does not use (widths, vehicles out of range) are not checked. Finite values,
however large, give a finite observation: the formulas avoid ``inf - inf`` and the result is clipped.
"""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np

from intersection_gym.config import IntersectionConfig
from intersection_gym.geometry import ROUTE_CODE, IntersectionGeometry
from intersection_gym.sensing import Sensor
from intersection_gym.snapshot import WorldSnapshot

FEATURES = ("presence", "x", "y", "vx", "vy", "cos_h", "sin_h", "d_junction", "speed", "accel", "turn", "d_exit")
ACCEL_SCALE = 5.0  # m/s^2


def observation_space(config: IntersectionConfig) -> gym.spaces.Box:
    """The per-step observation space ``Box(-1, 1, (N, F), float32)`` of ``config``."""
    return gym.spaces.Box(-1.0, 1.0, shape=(config.observation.vehicles, len(FEATURES)), dtype=np.float32)


def env_observation_space(config: IntersectionConfig) -> gym.spaces.Box:
    """The env's observation space: :func:`observation_space`, or with ``observation.history_length = K > 1`` the
    history ``Box(-1, 1, (K, N, F), float32)``."""
    step_space, history = observation_space(config), config.observation.history_length
    if history == 1:
        return step_space
    return gym.spaces.Box(-1.0, 1.0, shape=(history, *step_space.shape), dtype=np.float32)


class ObservationBuilder:
    """Builds the ``(N, F)`` observation of the env contract from a :class:`WorldSnapshot`."""

    def __init__(self, config: IntersectionConfig, geometry: IntersectionGeometry) -> None:
        self.n_rows = config.observation.vehicles
        self.range = config.observation.range
        self.sensing_range = config.sensing_range
        self.speed_scale = config.speed_scale
        self.geometry = geometry
        self.space = observation_space(config)
        # only partial observability needs the sensor model; otherwise every vehicle in range is seen exactly
        self.sensor = Sensor(config, geometry) if config.partially_observed else None
        self._detected: tuple[list[str], list[int]] = ([], [])

    def reset(self, simulator_seed: int) -> None:
        """Start an episode: seed the sensor's noise and drop-outs."""
        if self.sensor is not None:
            self.sensor.reset(simulator_seed)

    @property
    def hidden(self) -> int:
        """Vehicles within the sensing range that the last observation does not show because they were occluded
        or dropped out (not counting those beyond the N - 1 nearest)."""
        return 0 if self.sensor is None else self.sensor.hidden

    @property
    def detected(self) -> tuple[list[str], list[int]]:
        """The last :meth:`build`'s snapshot ids and the indices of the vehicles the sensors detected (shown or
        not), as kept: cheap to store every decision."""
        return self._detected

    def detected_ids(self) -> set[str]:
        """Ids of the vehicles the sensors detected at the last :meth:`build` (shown or not)."""
        ids, indices = self._detected
        return {ids[i] for i in indices}

    def build(self, snapshot: WorldSnapshot) -> np.ndarray:
        # Plain floats, row by row: with at most N rows this is several times faster than numpy on tiny arrays
        # (the env builds one observation per decision; see docs/benchmarks.md). Huge finite inputs may overflow to
        # +-inf (then clipped); non-finite ones raise in _check_finite.
        ego, vehicles = snapshot.ego, snapshot.vehicles
        ex, ey = float(ego.position[0]), float(ego.position[1])
        rows = [(ex, ey, float(ego.heading), float(ego.speed), float(ego.length), float(ego.acceleration),
                 ROUTE_CODE[ego.route])]
        chosen: list[int] = []
        check = 0.0  # the sum of all centre distances: every position decides who is in range
        if len(vehicles):
            positions = vehicles.positions.tolist()
            distances = [math.sqrt((x - ex) * (x - ex) + (y - ey) * (y - ey)) for x, y in positions]
            check = sum(distances)
            lengths, accelerations = vehicles.lengths.tolist(), vehicles.accelerations.tolist()
            turns = vehicles.turn_signals.tolist()
            if self.sensor is None:
                visible = [i for i, d in enumerate(distances) if d <= self.sensing_range]
                chosen = sorted(visible, key=distances.__getitem__)[: self.n_rows - 1]  # stable: ties keep the order
                headings, speeds = vehicles.headings.tolist(), vehicles.speeds.tolist()
                rows += [(*positions[i], headings[i], speeds[i], lengths[i], accelerations[i], float(turns[i]))
                         for i in chosen]
            else:  # measured poses; the nearest by measured distance
                detections = self.sensor.detect(snapshot, distances)
                visible = [d[0] for d in detections]
                detections.sort(key=lambda d: (d[1] - ex) * (d[1] - ex) + (d[2] - ey) * (d[2] - ey))
                chosen = [d[0] for d in detections[: self.n_rows - 1]]
                rows += [(x, y, heading, speed, lengths[i], accelerations[i], float(turns[i]))
                         for i, x, y, heading, speed in detections[: self.n_rows - 1]]
            self._detected = (vehicles.ids, visible)
        else:
            self._detected = ([], [])
        try:
            trig = [(math.cos(row[2]), math.sin(row[2])) for row in rows]
        except ValueError:  # math.cos(inf) or of nan: name the value that is not finite
            _check_finite(snapshot, np.asarray(chosen, dtype=np.int64))
            raise
        cos_e, sin_e = trig[0]
        v_ego = rows[0][3]
        scale, speed_scale = self.range, self.speed_scale
        obs = np.zeros((self.n_rows, len(FEATURES)), dtype=np.float64)
        total = 0.0
        for row, ((x, y, _, speed, length, accel, turn), (cos, sin)) in enumerate(zip(rows, trig)):
            cos_rel, sin_rel = cos * cos_e + sin * sin_e, sin * cos_e - cos * sin_e  # of heading - ego heading
            dx, dy = x - ex, y - ey
            fx, fy = x + 0.5 * length * cos, y + 0.5 * length * sin  # the front
            d_junction = self.geometry.distance_to_junction(fx, fy, cos, sin)
            values = (1.0,
                      (dx * cos_e + dy * sin_e) / scale,  # ego frame: x forward, y left
                      (dy * cos_e - dx * sin_e) / scale,
                      (speed * cos_rel - v_ego) / (2.0 * speed_scale),  # relative velocity, ego frame
                      speed * sin_rel / (2.0 * speed_scale),
                      cos_rel, sin_rel, d_junction / scale, speed / speed_scale, accel / ACCEL_SCALE, turn)
            obs[row, :11] = values
            total += sum(values)
        obs[0, 11] = (ego.route_length - ego.route_progress) / scale
        # One cheap test for the common case; the precise one (which raises) only when it fails.
        if not math.isfinite(total + obs[0, 11] + check):
            _check_finite(snapshot, np.asarray(chosen, dtype=np.int64))
        return np.clip(obs, -1.0, 1.0).astype(np.float32)


def _check_finite(snapshot: WorldSnapshot, shown: np.ndarray) -> None:
    """Raise ``ValueError`` for the first value the observation uses that is not finite (see the module docstring);
    return if there is none (the fast test failed on an overflow of huge finite values)."""
    ego, vehicles = snapshot.ego, snapshot.vehicles
    for name in ("position", "heading", "speed", "acceleration", "length", "route_progress", "route_length"):
        value = np.asarray(getattr(ego, name), dtype=np.float64)
        if not np.isfinite(value).all():
            raise ValueError(f"snapshot.ego.{name} = {getattr(ego, name)!r} is not finite; the observation "
                             "needs finite numbers (a simulator or converter produced NaN/inf)")
    fields = {"positions": np.arange(len(vehicles))}  # every position decides who is in range
    fields.update({name: shown for name in ("headings", "speeds", "accelerations", "lengths", "turn_signals")})
    for name, rows in fields.items():
        if len(rows) == 0:
            continue
        values = np.asarray(getattr(vehicles, name), dtype=np.float64)[rows]
        bad = ~np.isfinite(values.reshape(len(rows), -1)).all(axis=1)
        if bad.any():
            i = int(rows[np.flatnonzero(bad)[0]])
            raise ValueError(f"snapshot.vehicles.{name}[{i}] (vehicle {vehicles.ids[i]!r}) = "
                             f"{getattr(vehicles, name)[i]!r} is not finite; the observation needs finite numbers "
                             "(a simulator or converter produced NaN/inf)")
