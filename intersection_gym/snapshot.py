"""The world snapshot: what a backend hands the env after each decision step.

Everything above the backend (observation, reward, metrics, rendering, baselines) is computed from a
:class:`WorldSnapshot` alone, so both simulators share that code and it can be tested without a simulator.
Coordinates are metres in the intersection frame: junction centre at the origin, x east, y north.
Headings are radians, counter-clockwise from east. Positions are vehicle *centres*.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class EgoState:
    """The controlled vehicle at one instant.

    :param route_progress: metres driven since insertion; ``route_length`` is where it arrives.
    """

    position: np.ndarray  # (2,)
    heading: float
    speed: float
    acceleration: float
    length: float
    width: float
    route: str
    route_progress: float
    route_length: float


@dataclass
class Vehicles:
    """The background vehicles at one instant, one entry per vehicle (arrays of equal length M)."""

    ids: list[str]
    positions: np.ndarray  # (M, 2)
    headings: np.ndarray  # (M,)
    speeds: np.ndarray  # (M,)
    accelerations: np.ndarray  # (M,)
    lengths: np.ndarray  # (M,)
    widths: np.ndarray  # (M,)
    turn_signals: np.ndarray  # (M,) -1 right, 0 none, +1 left

    @classmethod
    def empty(cls) -> Vehicles:
        zeros = np.zeros(0)
        return cls([], np.zeros((0, 2)), zeros, zeros, zeros, zeros, zeros, np.zeros(0, dtype=np.int8))

    def __len__(self) -> int:
        return len(self.ids)


@dataclass
class WorldSnapshot:
    """The world after a decision step.

    :param time: simulated seconds since the ego was inserted.
    :param crashed: the ego collided during the last decision step; ``collision_with`` names the other party.
    :param arrived: the ego reached the end of its route during the last decision step.
    :param ssm: surrogate safety measures of the ego (SUMO's SSM device), e.g. ``{"minTTC": 3.2}``; empty when
        the device is off.
    """

    time: float
    ego: EgoState
    vehicles: Vehicles
    crashed: bool = False
    arrived: bool = False
    collision_with: str | None = None
    ssm: dict[str, float] = field(default_factory=dict)
