"""The reward of the paper's Eq. 14, ``w1*R_collision + w2*R_efficiency + w3*R_distance``, plus an arrival bonus."""

from __future__ import annotations

from intersection_gym.config import IntersectionConfig


def reward_terms(crashed: bool, arrived: bool, speed: float, gap: float,
                 config: IntersectionConfig) -> dict[str, float]:
    """The weighted terms of one decision step (their sum is the reward).

    :param gap: approximate bumper gap (m) to the nearest vehicle, ``inf`` on an empty road.
    """
    weights = config.reward
    r_collision = -1.0 if crashed else 0.0
    r_efficiency = min(max(speed / config.ego.max_speed, 0.0), 1.0)
    r_distance = -max(0.0, 1.0 - gap / weights.safe_distance)
    return {
        "collision": weights.collision * r_collision,
        "efficiency": weights.efficiency * r_efficiency,
        "distance": weights.distance * r_distance,
        "arrival": weights.arrival if arrived and not crashed else 0.0,
    }
