"""An occlusion-aware RBS: phantom vehicles at the edge of what the ego can see, and creeping to the sight line.

The paper's baselines take an unseen road for an empty one. :class:`OcclusionAwarePolicy` is the standard
worst-case treatment of partial observability (phantom, or "virtual", vehicles at the boundary of the visible
region, as in Isele et al., ICRA 2018, and Orzechowski et al., ITSC 2018): RBS's rules (``rule_based_policy.py``)
on the observed vehicles, plus hypothetical vehicles wherever a vehicle could be without the ego seeing it. Like
the other baselines it decides from the observation alone, with the prior knowledge a production system has on
board: the map (the backend's, :func:`~intersection_gym.backends.maps.backend_map`), the corner buildings
(``config.observation.occlusion`` on the map's geometry) and its own sensors' range (``config.sensing_range``).

Every decision, with the ego decoded into a :class:`~.scene.Scene`:

1. **Sight edges.** For every approach arm with a movement whose path conflicts with the ego's, the sight edge is
   the first point of its in-lane centreline, from the stop line outward, that the ego's eye
   (:func:`~intersection_gym.visibility.eye_point` of the decoded ego pose) cannot see
   (:func:`~intersection_gym.visibility.line_of_sight` against the buildings); or, with the whole lane in sight,
   the point from which on a vehicle whose front is there has its centre beyond the sensing range. Searched in
   steps of :data:`SIGHT_STEP` m and refined by bisection to :data:`SIGHT_TOLERANCE` m. Without buildings
   (``occlusion`` unset) only the sensing range limits the view.
2. **Phantoms.** At each sight edge, one phantom vehicle per manoeuvre of that arm that conflicts with the ego's
   movement: its front at the edge, heading along the lane, driving at ``assumed_speed_factor`` times the lane's
   speed limit (from the map) under constant velocity. That is the nearest and fastest vehicle the sensors could
   miss (one that shows a corner is detected, so a hidden one is further out). An arm where an observed vehicle
   stands (slower than :data:`BLOCKED_SPEED`) between the stop line and the edge gets no phantom: nothing behind it
   can pass it on the single lane, and the rules handle the vehicle itself.
3. **Right of way and gaps.** Phantoms take the junction's right of way as observed vehicles do
   (:func:`~.decision_maker.right_of_way`): one that must yield to the ego and can still stop before the conflict
   zone (braking at the assumed ``braking_decel``) is trusted to; the ego yields to one with priority. A phantom is a
   stream of vehicles, not one that passes, so the ego never plans to go behind it: its go plan (accelerating at
   :data:`~.rule_based_policy.GO_ACCEL` up to the lane speed) must clear the zone ``phantom_gap`` s before a
   phantom with priority could enter it (:data:`~.rule_based_policy.OWN_RIGHT_GAP` s for one that should yield
   but can no longer stop), plus :data:`~.rule_based_policy.MERGE_HEADWAY` where the paths merge, unless a phantom
   with priority could still stop before the zone for an ego in its path: after ``phantom_reaction`` s at its
   speed, braking at ``phantom_decel`` (``phantom_reaction=None``: it never brakes, the pure worst case).
   Observed vehicles get RBS's rule 3 unchanged.
4. **Commitment.** The *creep limit* is ``creep_margin`` m before the ego path's first conflict zone with any
   movement. The ego is committed once it can no longer stop before it (braking at
   :data:`~.rule_based_policy.BRAKE`); committed, it drives as RBS (inside the box: clearing it), and inside the
   box it also stops for a standing vehicle in the box, of any movement, that its path runs into (a rectangle
   closer than :data:`OBSTACLE_CLEARANCE` m plus one position-noise std to its own along the next
   :data:`OBSTACLE_LOOKAHEAD` m). Not committed:

   - every gap accepted: it goes (RBS's car following and desired speed);
   - an observed vehicle's gap rejected (or, at an all-way stop, no stop made yet): it stops
     :data:`~.rule_based_policy.STOP_MARGIN` m before the stop line, or at the creep limit if it is past the line
     or can no longer stop at it (at :data:`~.rule_based_policy.BRAKE`);
   - only phantoms reject (**creeping**): it approaches so that it can slow (at
     :data:`~.rule_based_policy.COMFORT_BRAKE`) to ``creep_speed`` by the stop line, drives on past the line at no
     more than ``creep_speed`` and stops at the creep limit. Its eye passes the buildings' line, the sight edges
     and the phantoms move away, until the gaps are accepted.

   While not committed it does not take the right of way that RBS takes once inside the box (the ``committed``
   argument of :func:`~.decision_maker.right_of_way`): a creeping ego still yields.
5. **Yielding to the ego in the box.** Background drivers yield to a vehicle that has entered the junction, so a
   creeping ego can make a vehicle with priority wait for it. Once the ego has stood ``yield_wait`` s past its stop
   line, an observed vehicle that stands (slower than :data:`STANDING_SPEED`) is taken to wait for it if its
   rectangle leaves at least :data:`PASS_CLEARANCE` m to every pose of the ego on its path until the ego has
   cleared their zone (e.g. a major-road left-turner at its waiting point inside the box). Under measurement noise
   :data:`NOISE_SIGMAS` stds are added to both thresholds.
6. It picks the largest acceleration of the action set that keeps every constraint (the decelerate action if none
   does), as RBS does.

Parameters (constructor; defaults chosen on ``TUNING_SEEDS`` only):

- ``assumed_speed_factor``: the phantoms' speed over the lane's speed limit, a margin for speeding drivers;
- ``phantom_gap``: s between the ego clearing a zone and a phantom with priority entering it;
- ``phantom_reaction``, ``phantom_decel``: s and m/s^2 of a phantom driver's braking for an ego in its path;
- ``creep_speed``: m/s past the stop line while only phantoms block;
- ``creep_margin``: m between the creep limit and the first conflict zone;
- ``yield_wait``: s standing in the box before a standing vehicle is taken to wait for the ego;
- ``intersection_map``, ``assumptions``: as for every decision-maker (:class:`~.decision_maker.DecisionMaker`); the
  buildings stand on the map's geometry, phantoms and observed vehicles have the assumed size.

What it does not do: it keeps no memory of vehicles that went out of sight or dropped out of detection (each
decision starts from the observation, unseen is absent unless a phantom covers it), and a phantom behind a moving
observed vehicle is not held back by it. Deterministic.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from intersection_gym.baselines.decision_maker import EpisodeMemory
from intersection_gym.baselines.driver_assumptions import DriverAssumptions
from intersection_gym.baselines.rule_based_policy import (
    COMFORT_BRAKE,
    GO_ACCEL,
    MERGE_HEADWAY,
    OWN_RIGHT_GAP,
    STOP_MARGIN,
    RuleBasedPolicy,
)
from intersection_gym.baselines.scene import (
    SHARED_LANE,
    Conflict,
    Scene,
    Vehicle,
    ego_window,
    stopping_distance,
)
from intersection_gym.config import IntersectionConfig
from intersection_gym.geometry import ROUTE_CODE
from intersection_gym.intersection_map import IntersectionMap
from intersection_gym.visibility import corner_buildings, eye_point, line_of_sight

ASSUMED_SPEED_FACTOR = 1.0  # phantoms drive at this times the lane's speed limit
PHANTOM_GAP = 1.0  # s: the ego clears a zone this long before a phantom with priority could enter it
PHANTOM_REACTION = 1.0  # s: a phantom driver's response time before braking for an ego in its path
CREEP_SPEED = 2.0  # m/s: creeping past the stop line
CREEP_MARGIN = 0.0  # m: the creep limit before the ego path's first conflict zone
CREEP_TOLERANCE = 0.05  # m/s: creeping, a speed up to this over the creep speed is kept
YIELD_WAIT = 2.0  # s standing in the box after which a standing vehicle may be taken to wait for the ego
BLOCKED_SPEED = 1.0  # m/s: an observed vehicle slower than this on an approach holds back the phantoms behind it
STANDING_SPEED = 0.5  # m/s: slower than this counts as standing
PASS_CLEARANCE = 0.5  # m: room a vehicle waiting for the ego must leave to every pose of the ego's path
OBSTACLE_CLEARANCE = 0.2  # m: committed, the ego stops for a standing vehicle closer than this to its path
OBSTACLE_LOOKAHEAD = 25.0  # m of the ego's path searched for such a vehicle
NOISE_SIGMAS = 2.0  # measurement-noise stds added to PASS_CLEARANCE (position) and STANDING_SPEED (speed)
SIGHT_STEP = 2.0  # m: coarse step of the sight-edge search along an approach
SIGHT_TOLERANCE = 0.25  # m: the sight edge is refined to this
SWEEP_STEP = 0.5  # m between the ego's poses along its path checked against a standing vehicle
MANOEUVRES = ("right", "straight", "left")  # the order in which routes and an arm's phantoms are set up


def rectangle_clearances(centres: np.ndarray, headings: np.ndarray, length: float, width: float,
                         other: tuple[float, float, float, float, float]) -> np.ndarray:
    """Clearance (m; 0 where they overlap) between each of the rectangles ``centres[i]``, ``headings[i]`` of
    ``length`` x ``width`` and the rectangle ``other = (x, y, heading, length, width)``: vectorised
    :func:`~intersection_gym.gaps.rectangle_clearance` (separating axes of both boxes; nearest at a corner
    of one of them)."""
    ox, oy, oh, ol, ow = other
    signs = np.array([(1, 1), (-1, 1), (-1, -1), (1, -1)], dtype=np.float64)

    def against(cx, cy, ch, corners_x, corners_y, half_l, half_w):
        # corners (n, 4) in the frame of boxes centred (cx, cy) with heading ch (n,): separated?, distance
        c, si = np.cos(ch)[:, None], np.sin(ch)[:, None]
        dx, dy = corners_x - cx[:, None], corners_y - cy[:, None]
        u, v = dx * c + dy * si, dy * c - dx * si
        separated = (u.min(1) > half_l) | (u.max(1) < -half_l) | (v.min(1) > half_w) | (v.max(1) < -half_w)
        distance = np.hypot(np.maximum(np.abs(u) - half_l, 0.0), np.maximum(np.abs(v) - half_w, 0.0)).min(1)
        return separated, distance

    n = len(centres)
    cx, cy = centres[:, 0], centres[:, 1]
    # the other box's corners, and each of ours
    oc, osn = math.cos(oh), math.sin(oh)
    other_x = ox + signs[:, 0] * 0.5 * ol * oc - signs[:, 1] * 0.5 * ow * osn
    other_y = oy + signs[:, 0] * 0.5 * ol * osn + signs[:, 1] * 0.5 * ow * oc
    sep_a, dist_a = against(cx, cy, headings, np.broadcast_to(other_x, (n, 4)), np.broadcast_to(other_y, (n, 4)),
                            0.5 * length, 0.5 * width)
    c, si = np.cos(headings)[:, None], np.sin(headings)[:, None]
    ours_x = cx[:, None] + signs[:, 0] * 0.5 * length * c - signs[:, 1] * 0.5 * width * si
    ours_y = cy[:, None] + signs[:, 0] * 0.5 * length * si + signs[:, 1] * 0.5 * width * c
    sep_b, dist_b = against(np.full(n, ox), np.full(n, oy), np.full(n, oh), ours_x, ours_y, 0.5 * ol, 0.5 * ow)
    return np.where(sep_a | sep_b, np.minimum(dist_a, dist_b), 0.0)


@dataclass(frozen=True)
class Approach:
    """A conflicting approach: the arm's in-lane from its stop line (``stop``, m) outward (unit ``outward``) for
    ``length`` m, ``heading`` its direction of travel, ``manoeuvres`` its movements that conflict with the ego's,
    ``speed`` its phantoms' speed (m/s) and ``vehicle_length`` their length (m). The backends' in-lanes are
    straight."""

    arm: str
    stop: tuple[float, float]
    outward: tuple[float, float]
    length: float
    heading: float
    manoeuvres: tuple[str, ...]
    speed: float
    vehicle_length: float

    def point(self, d: float) -> tuple[float, float]:
        """The centreline point ``d`` m before the stop line."""
        return self.stop[0] + d * self.outward[0], self.stop[1] + d * self.outward[1]

    def range_edge(self, centre: np.ndarray, sensing_range: float) -> float:
        """The distance before the stop line from which on a vehicle whose front is there has its centre beyond
        ``sensing_range`` of ``centre`` (0 if even one at the stop line has; at most the lane's length)."""
        half = 0.5 * self.vehicle_length
        wx, wy = self.stop[0] - float(centre[0]), self.stop[1] - float(centre[1])
        b = wx * self.outward[0] + wy * self.outward[1]
        disc = b * b - (wx * wx + wy * wy) + sensing_range * sensing_range
        if disc <= 0.0:
            return 0.0
        root = math.sqrt(disc)
        if half < -b - root:  # the lane enters the range further out, past the point nearest to the ego
            return 0.0
        return min(max(-b + root - half, 0.0), self.length)


class OcclusionAwarePolicy(RuleBasedPolicy):
    """RBS with phantom vehicles at the sight edges, and creeping. See the module docstring for the rules.

    :param config: the env's config (``env.unwrapped.config``): buildings, sensing range, scales, noise.
    :param assumed_speed_factor: the phantoms' speed over the lane speed limit.
    :param phantom_gap: s the ego must have cleared a zone before a phantom with priority could enter it.
    :param phantom_reaction: s a phantom driver takes before braking for an ego in its path; ``None``: never brakes.
    :param phantom_decel: m/s^2 it brakes at then; ``None``: the assumed ``braking_decel`` of other drivers.
    :param creep_speed: m/s past the stop line while only phantoms block.
    :param creep_margin: m between the creep limit and the ego path's first conflict zone.
    :param yield_wait: s standing in the box before a standing vehicle may be taken to wait for the ego.
    :param intersection_map: the road's map (default: the backend's); ``assumptions``: about the other vehicles
        (default: :class:`~.driver_assumptions.DriverAssumptions`'s). See :class:`~.decision_maker.DecisionMaker`.
    """

    def __init__(self, config: IntersectionConfig, assumed_speed_factor: float = ASSUMED_SPEED_FACTOR,
                 phantom_gap: float = PHANTOM_GAP, phantom_reaction: float | None = PHANTOM_REACTION,
                 phantom_decel: float | None = None, creep_speed: float = CREEP_SPEED,
                 creep_margin: float = CREEP_MARGIN, yield_wait: float = YIELD_WAIT, *,
                 intersection_map: IntersectionMap | None = None, assumptions: DriverAssumptions | None = None
                 ) -> None:
        super().__init__(config, intersection_map=intersection_map, assumptions=assumptions)
        self.map = self.decoder.map
        occlusion = config.observation.occlusion
        self.buildings = () if occlusion is None else corner_buildings(self.map.geometry, occlusion)
        self.sensing_range = config.sensing_range
        self.assumed_speed_factor = assumed_speed_factor
        self.phantom_gap = phantom_gap
        self.phantom_reaction = phantom_reaction
        self.phantom_decel = self.assumptions.braking_decel if phantom_decel is None else phantom_decel
        self.vehicle_width = self.assumptions.vehicle_width
        self.half_diagonal = 0.5 * math.hypot(self.assumptions.vehicle_length, self.vehicle_width)
        self.creep_speed = creep_speed
        self.creep_margin = creep_margin
        self.yield_wait = yield_wait
        noise = config.observation.noise
        position_noise, speed_noise = float(noise.get("position", 0.0)), float(noise.get("speed", 0.0))
        self.pass_clearance = PASS_CLEARANCE + NOISE_SIGMAS * position_noise
        self.standing_speed = STANDING_SPEED + NOISE_SIGMAS * speed_noise
        self.obstacle_clearance = OBSTACLE_CLEARANCE + position_noise
        self.obstacle_speed = STANDING_SPEED + speed_noise
        self._approaches: dict[str, list[Approach]] = {}
        self._creep_limit: dict[str, float] = {}
        self._sweeps: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        for route in MANOEUVRES:
            ego_move = ("south", route)
            foes = [key[1] for key in self.map.zones if key[0] == ego_move]
            self._creep_limit[route] = min(self.map.zones[(ego_move, f)].ego_start for f in foes) - creep_margin
            self._approaches[route] = [self._approach(arm, foes) for arm in dict.fromkeys(f[0] for f in foes)]
            self._sweeps[route] = self._sweep(route)

    def _approach(self, arm: str, foes: list[tuple[str, str]]) -> Approach:
        lane = self.map.paths[(arm, "straight")]
        inside = lane.s <= lane.box_entry
        points = lane.points[inside]
        stop, start = points[-1], points[0]
        length = float(np.hypot(*(start - stop)))
        outward = (start - stop) / length
        return Approach(arm=arm, stop=(float(stop[0]), float(stop[1])),
                        outward=(float(outward[0]), float(outward[1])), length=length,
                        heading=math.atan2(-outward[1], -outward[0]),
                        manoeuvres=tuple(m for m in MANOEUVRES if (arm, m) in foes),
                        speed=self.assumed_speed_factor * float(lane.speed_limit[inside][-1]),
                        vehicle_length=self.assumptions.vehicle_length)

    def _sweep(self, route: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The ego's poses along its path every :data:`SWEEP_STEP` m of its front: (front arc-lengths, centres,
        headings)."""
        path = self.map.paths[("south", route)]
        length = self.config.ego.length
        s = np.arange(length, path.s[-1], SWEEP_STEP)
        fronts = np.stack([np.interp(s, path.s, path.points[:, 0]), np.interp(s, path.s, path.points[:, 1])], 1)
        backs = np.stack([np.interp(s - length, path.s, path.points[:, 0]),
                          np.interp(s - length, path.s, path.points[:, 1])], 1)
        d = fronts - backs
        return s, 0.5 * (fronts + backs), np.arctan2(d[:, 1], d[:, 0])

    # -- phantoms -------------------------------------------------------------------------------------------------
    def sight_edges(self, scene: Scene) -> list[tuple[Approach, float, bool]]:
        """Per conflicting approach: (approach, the sight edge's distance before its stop line, whether a building
        hides it (else the sensing range ends there))."""
        centre = scene.ego_position
        eye = eye_point(float(centre[0]), float(centre[1]), scene.ego_heading, scene.ego_length)
        edges = []
        for approach in self._approaches[scene.route]:
            reach = approach.range_edge(centre, self.sensing_range)
            hidden = self._first_hidden(eye, approach, reach) if self.buildings else None
            edges.append((approach, reach, False) if hidden is None else (approach, hidden, True))
        return edges

    def _first_hidden(self, eye: tuple[float, float], approach: Approach, reach: float) -> float | None:
        """The first distance before the stop line, short of ``reach``, whose lane point the eye cannot see."""
        def seen(d: float) -> bool:
            return line_of_sight(eye, approach.point(d), self.buildings)

        last_seen, d = None, 0.0
        while d < reach:
            if not seen(d):
                if last_seen is None:
                    return d
                lo, hi = last_seen, d
                while hi - lo > SIGHT_TOLERANCE:
                    mid = 0.5 * (lo + hi)
                    lo, hi = (mid, hi) if seen(mid) else (lo, mid)
                return hi
            last_seen, d = d, d + SIGHT_STEP
        return None

    def phantoms(self, scene: Scene) -> list[Vehicle]:
        """The phantom vehicles of this decision (rule 2 of the module docstring)."""
        vehicles = []
        for approach, d, _ in self.sight_edges(scene):
            if any(v.movement is not None and v.movement[0] == approach.arm and v.speed < BLOCKED_SPEED
                   and -SHARED_LANE < v.to_stop_line < d for v in scene.vehicles):
                continue
            fx, fy = approach.point(d)
            half = 0.5 * approach.vehicle_length
            position = np.array([fx + half * approach.outward[0], fy + half * approach.outward[1]])
            for manoeuvre in approach.manoeuvres:
                movement = (approach.arm, manoeuvre)
                vehicles.append(Vehicle(
                    position=position, heading=approach.heading, speed=approach.speed, accel=0.0, d_junction=d,
                    turn_signal=int(ROUTE_CODE[manoeuvre]), movement=movement,
                    s=self.map.paths[movement].box_entry - d, length=approach.vehicle_length, to_stop_line=d))
        return vehicles

    def phantom_conflicts(self, scene: Scene) -> list[Conflict]:
        """The phantoms' conflicts with the ego's movement."""
        conflicts = (self.decoder.conflict(scene, v) for v in self.phantoms(scene))
        return [c for c in conflicts if c is not None]

    def phantom_accepted(self, scene: Scene, conflict: Conflict, memory: EpisodeMemory) -> bool:
        """Rule 3 for a phantom: the ego clears the zone before it could enter, or it could stop for the ego."""
        ego_yields, window = self.foe_window(scene, conflict, memory, committed=False)
        if window is None:  # it must yield to the ego and still can
            return True
        if ego_yields and self.phantom_reaction is not None:
            v = conflict.vehicle.speed
            if conflict.vehicle_to_zone > v * self.phantom_reaction + stopping_distance(v, self.phantom_decel):
                return True
        _, te_out = ego_window(scene, conflict, GO_ACCEL)
        extra = MERGE_HEADWAY if conflict.zone.merge else 0.0
        return te_out + (self.phantom_gap if ego_yields else OWN_RIGHT_GAP) + extra <= window[0]

    # -- standing vehicles in the ego's way -----------------------------------------------------------------------
    def swept_hit(self, scene: Scene, vehicle: Vehicle, s_from: float, s_to: float, clearance: float
                  ) -> float | None:
        """The first front arc-length of the ego in ``[s_from, s_to]`` at which its rectangle on its path comes
        closer than ``clearance`` m to ``vehicle``'s (``None``: never)."""
        s, centres, headings = self._sweeps[scene.route]
        lo, hi = int(np.searchsorted(s, s_from)), int(np.searchsorted(s, s_to, side="right"))
        if lo >= hi:
            return None
        x, y = float(vehicle.position[0]), float(vehicle.position[1])
        reach = 0.5 * math.hypot(scene.ego_length, self.config.ego.width) + self.half_diagonal + clearance
        near = lo + np.flatnonzero(np.hypot(centres[lo:hi, 0] - x, centres[lo:hi, 1] - y) < reach)
        if len(near) == 0:
            return None
        gaps = rectangle_clearances(centres[near], headings[near], scene.ego_length, self.config.ego.width,
                                    (x, y, vehicle.heading, vehicle.length, self.vehicle_width))
        hits = np.flatnonzero(gaps < clearance)
        return float(s[near[hits[0]]]) if len(hits) else None

    def waits_for_ego(self, scene: Scene, conflict: Conflict, memory: EpisodeMemory) -> bool:
        """Rule 5: a standing vehicle taken to wait for the ego, which has stood in the box long enough, and that
        leaves it room to pass."""
        vehicle = conflict.vehicle
        if not (scene.in_or_after_box and memory.waiting >= self.yield_wait and vehicle.speed < self.standing_speed):
            return False
        return self.swept_hit(scene, vehicle, scene.ego_s, scene.ego_s + conflict.ego_to_clear,
                              self.pass_clearance) is None

    def obstacle_gap(self, scene: Scene) -> float:
        """Bumper gap (m) to the nearest standing vehicle inside the junction box, of any movement, that the ego's
        path runs into within :data:`OBSTACLE_LOOKAHEAD` m (``inf`` if none): a safety net for a vehicle that the
        movement inference places on another path (under noise, inside the box)."""
        nearest = math.inf
        for vehicle in scene.vehicles:
            if vehicle is scene.leader or vehicle.speed >= self.obstacle_speed or vehicle.d_junction != 0.0:
                continue
            hit = self.swept_hit(scene, vehicle, scene.ego_s, scene.ego_s + OBSTACLE_LOOKAHEAD,
                                 self.obstacle_clearance)
            if hit is not None:
                nearest = min(nearest, hit - scene.ego_s)
        return nearest

    # -- the rules ------------------------------------------------------------------------------------------------
    def committed(self, scene: Scene) -> bool:
        """Whether the ego can no longer stop (braking at :data:`~.rule_based_policy.BRAKE`) before the creep
        limit."""
        to_creep_limit = self._creep_limit[scene.route] - scene.ego_s
        return to_creep_limit < 0.0 or not self._can_still_stop(scene, to_creep_limit)

    def decide(self, scene: Scene, memory: EpisodeMemory) -> float:
        if self.committed(scene):
            if scene.in_or_after_box:
                obstacle = self.obstacle_gap(scene)
                if obstacle < scene.leader_gap:  # car following stops before it
                    scene.leader_gap, scene.leader_speed = obstacle, 0.0
            return super().decide(scene, memory)
        to_creep_limit = self._creep_limit[scene.route] - scene.ego_s
        to_line = scene.to_stop_line - STOP_MARGIN
        real_ok = (not (self.config.scenario.junction_type == "allway_stop" and not memory.stopped_at_line)
                   and all(self.gap_accepted(scene, c, memory, committed=False) or self.waits_for_ego(scene, c, memory)
                           for c in scene.conflicts))
        creeping = False
        if not real_ok:  # stop at the line if it still can, else at the creep limit
            at_line = scene.to_stop_line > 0.0 and self._can_still_stop(scene, max(to_line, 0.0))
            hold = max(to_line, 0.0) if at_line else to_creep_limit
        elif all(self.phantom_accepted(scene, c, memory) for c in self.phantom_conflicts(scene)):
            hold = None
        else:
            hold, creeping = to_creep_limit, True
        for accel, dist, v1 in self.following_actions(scene):
            if hold is not None and dist + stopping_distance(v1, COMFORT_BRAKE) > hold:
                continue
            if creeping and accel >= 0.0:  # no faster than the creep speed from the stop line on
                room = max(scene.to_stop_line - dist, 0.0)
                if v1 > math.sqrt(self.creep_speed ** 2 + 2.0 * COMFORT_BRAKE * room) + CREEP_TOLERANCE:
                    continue
            return float(accel)
        return float(min(self.accelerations))
