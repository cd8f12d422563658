"""The highway-env backend: highway-env 1.12's intersection road and vehicle models, in this process.

The road network is the one ``highway_env.envs.IntersectionEnv._make_road`` builds (four 100 m arms, one 4 m lane
each way, turning arcs of 9 m (right) and 13 m (left) radius, the east-west road has priority); the vehicles are
highway-env's IDM vehicles, with the parameters its intersection env uses and the yielding rules of its
``RegulatedRoad``. No highway-env env object is created and nothing process-wide is changed: the IDM parameters
live on :class:`IntersectionIDMVehicle`, a subclass, so stock ``intersection-v0`` / ``highway-v0`` behave as
before in the same process.

Frames. highway-env draws with the screen's y axis pointing down: its south arm (node suffix 0) lies at
``y = +111``. Our snapshot frame has y north, so ``(x, y)_ours = (x, -y)_highway`` and ``heading_ours =
-heading_highway``; its arms 0, 1, 2, 3 are our south, west, north, east. Positions are vehicle centres in both.

Per episode: an empty road, ``traffic.warmup`` seconds of background traffic, then the ego at the start of the
south arm (its rear on the arm's first metre) as soon as nothing is within :data:`SPAWN_CLEARANCE` of that spot;
then ``decision_period / step_length`` steps of ``road.act(); road.step(step_length)`` per decision.

- Ego, ``ego.control="agent"``: highway-env's lane-following steering along its route's lanes, longitudinal
  acceleration exactly the command within ``[-ego.max_decel, ego.max_accel]`` and speed within
  ``[0, ego.max_speed]``. No yielding: the agent is responsible.
- Ego, ``ego.control="simulator"`` (the simulator's own driver): an :class:`IntersectionIDMVehicle` on the route, with
  highway-env's yielding rules, within ``ego.max_accel`` and ``[0, ego.max_speed]``; it brakes as the IDM does (up
  to 6 m/s^2), not only to ``ego.max_decel``.
- Background traffic: per arm and simulator step, a new vehicle with probability
  ``vehicles_per_hour * step_length / 3600`` and a manoeuvre from ``traffic.turning``; it queues until its spawn
  spot is clear (nothing within :data:`SPAWN_CLEARANCE`), enters at ``8 + N(0, 1)`` m/s (highway-env's intersection
  spawn speed) and leaves when its front reaches the end of its exit arm. Background vehicles that collided are
  removed :data:`WRECK_CLEARANCE_TIME` after the crash unless the ego is involved (highway-env stops wrecks for
  good), so a wreck cannot block an arm all episode.
- Driver profiles (``traffic.drivers``): each background vehicle draws its profile from the spawn generator when it
  is queued (no draw without ``traffic.drivers``) and drives as a :class:`DriverProfileIDMVehicle` whose IDM
  parameters :func:`profile_idm_parameters` derives from the profile, relative to the TrafficConfig (``normal``)
  driver; profiles whose SUMO-only attributes differ from ``normal``'s are refused when the config is built.
- Turn signals: highway-env has no blinkers; each background vehicle's signal is its planned manoeuvre (+1 left,
  -1 right, 0 straight) until it reaches its exit arm, then 0 (what SUMO's blinkers show in the SUMO backend).
- Collision: highway-env's ``crashed`` flag on the ego (its polygon test, which also flags contact predicted within
  one step); ``collision_with`` is the nearest vehicle that crashed in the same step.
- Arrival: the ego's front ``scenario.exit_length`` metres along its exit arm. ``route_progress`` is measured along
  the route's lanes (metres from insertion), ``route_length`` where it arrives.

The randomness of an episode (spawns, manoeuvres, speeds, highway-env's per-vehicle IDM exponent) comes from
``numpy`` generators seeded from ``seed`` alone.
"""

from __future__ import annotations

import itertools
from collections import deque
from functools import cache
from types import SimpleNamespace

import numpy as np
from highway_env import utils
from highway_env.envs.intersection_env import IntersectionEnv
from highway_env.road.lane import AbstractLane, CircularLane, StraightLane
from highway_env.road.regulation import RegulatedRoad
from highway_env.road.road import RoadNetwork
from highway_env.vehicle.behavior import IDMVehicle
from highway_env.vehicle.controller import ControlledVehicle, MDPVehicle
from highway_env.vehicle.kinematics import Vehicle

from intersection_gym.backends.base import Backend, BackendError
from intersection_gym.config import ARMS, ROUTES, IntersectionConfig, TrafficConfig
from intersection_gym.driver_profiles import background_types, parse_speed_factor
from intersection_gym.geometry import EGO_ENTRY_ARM, EGO_EXIT_ARM, ROUTE_CODE, IntersectionGeometry, exit_arm
from intersection_gym.intersection_map import (
    CONFLICT_WIDTH,
    SAMPLE_STEP,
    IntersectionMap,
    build_map,
    closest_approach,
    lane_path,
)
from intersection_gym.snapshot import EgoState, Vehicles, WorldSnapshot

# highway-env's node suffixes ("o0", "ir0", "il0"): 0 south, 1 west, 2 north, 3 east (in our north-up frame).
HIGHWAY_ARM = {"south": 0, "west": 1, "north": 2, "east": 3}
SPAWN_CLEARANCE = 15.0  # m: highway-env's intersection spawn rule, no vehicle centre this close to the spot
SPAWN_SPEED, SPAWN_SPEED_STD = 8.0, 1.0  # m/s: highway-env's intersection spawn speed
MAX_INSERTION_WAIT = 60.0  # s of simulated time to wait for a free spot to insert the ego
# Leaders are searched on the vehicle's own lane only, as in highway-env's intersection-v0, not also on the connected
# lanes as in its intersection-v2 (docs/backends.md, "How the highway backend builds the scenario", says why).
CONNECTED_LANES = False
WRECK_CLEARANCE_TIME = 1.0  # s after which crashed background vehicles are removed (while the ego is unharmed)
EGO_NAME = "ego"


class IntersectionIDMVehicle(IDMVehicle):
    """highway-env's IDM vehicle with the parameters of its intersection env, set on this subclass only.

    ``IntersectionEnv`` assigns ``DISTANCE_WANTED = 7``, ``COMFORT_ACC_MAX = 6`` and ``COMFORT_ACC_MIN = -3`` on
    the shared ``IDMVehicle`` class; here they (and the other longitudinal parameters, at highway-env 1.12's
    defaults) are pinned on a subclass, so neither does this backend change stock envs nor do they change it.
    """

    ACC_MAX = 6.0
    COMFORT_ACC_MAX = 6.0
    COMFORT_ACC_MIN = -3.0
    DISTANCE_WANTED = 7.0
    TIME_WANTED = 1.5
    DELTA = 4.0
    DELTA_RANGE = (3.5, 4.5)

    name: str = ""
    manoeuvre: str = "straight"
    wreck_time: float = 0.0  # s since it crashed
    speed_factor: float = 1.0  # desired speed / the lane's limit (DriverProfileIDMVehicle changes it)


class DriverProfileIDMVehicle(IntersectionIDMVehicle):
    """A background vehicle of one ``traffic.drivers`` profile: :class:`IntersectionIDMVehicle` with the IDM
    parameters of :func:`profile_idm_parameters` set on the instance, and a desired speed of up to
    ``speed_factor`` times the lane's limit, at most ``max_speed`` (SUMO's ``speedFactor`` and ``maxSpeed``).
    highway-env's IDM clips the desired speed to the lane's limit; where this driver's own limit differs,
    :meth:`acceleration` is highway-env's IDM with that limit in place of the lane's."""

    driver: str = "normal"
    max_speed: float = float("inf")

    def acceleration(self, ego_vehicle, front_vehicle=None, rear_vehicle=None) -> float:
        lane = getattr(ego_vehicle, "lane", None)
        if ego_vehicle is not self or lane is None or lane.speed_limit is None:
            return super().acceleration(ego_vehicle, front_vehicle, rear_vehicle)
        limit = min(lane.speed_limit * self.speed_factor, self.max_speed)
        if limit == lane.speed_limit:
            return super().acceleration(ego_vehicle, front_vehicle, rear_vehicle)
        target = float(np.clip(self.target_speed, 0, limit))  # IDMVehicle.acceleration from here, own limit
        acceleration = self.COMFORT_ACC_MAX * (
            1 - np.power(max(self.speed, 0) / abs(utils.not_zero(target)), self.DELTA))
        if front_vehicle:
            gap = self.lane_distance_to(front_vehicle)
            acceleration -= self.COMFORT_ACC_MAX * np.power(
                self.desired_gap(self, front_vehicle) / utils.not_zero(gap), 2)
        return acceleration


def profile_idm_parameters(traffic: TrafficConfig, attributes: dict[str, float | str]) -> dict[str, float]:
    """A driver profile's parameters for :class:`DriverProfileIDMVehicle`, from its SUMO attributes (see
    :func:`intersection_gym.driver_profiles.profile_attributes`) relative to the TrafficConfig driver ``traffic``
    describes, which is :class:`IntersectionIDMVehicle` as it is: ``tau``, ``accel`` and ``decel`` scale
    ``TIME_WANTED``, ``COMFORT_ACC_MAX`` and ``-COMFORT_ACC_MIN`` by their ratio to the TrafficConfig value,
    ``minGap`` scales the standstill gap in ``DISTANCE_WANTED`` (highway-env's is centre to centre: length + gap),
    ``speedFactor``'s mean is the speed factor (the per-driver spread stays highway-env's spawn-speed spread) and
    ``maxSpeed`` caps the desired speed. ``ACC_MAX`` (6 m/s^2) still bounds every acceleration. The normal
    profile gives :class:`IntersectionIDMVehicle`'s own values exactly."""
    base = IntersectionIDMVehicle
    standstill_gap = base.DISTANCE_WANTED - base.LENGTH
    return {
        "TIME_WANTED": base.TIME_WANTED * (attributes["tau"] / traffic.tau),
        "COMFORT_ACC_MAX": base.COMFORT_ACC_MAX * (attributes["accel"] / traffic.accel),
        "COMFORT_ACC_MIN": base.COMFORT_ACC_MIN * (attributes["decel"] / traffic.decel),
        "DISTANCE_WANTED": base.LENGTH + standstill_gap * (attributes["minGap"] / traffic.min_gap),
        "speed_factor": parse_speed_factor(attributes["speedFactor"]).mean,
        "max_speed": float(attributes["maxSpeed"]),
    }


class _EgoLimits:
    """The ego's physical limits: acceleration in [-max_decel, max_accel], speed in [0, max_speed]."""

    def __init__(self, config: IntersectionConfig) -> None:
        ego = config.ego
        self.max_accel, self.max_decel, self.max_speed = ego.max_accel, ego.max_decel, ego.max_speed
        self.dt = config.simulation.step_length

    def clip(self, acceleration: float, speed: float, max_decel: float | None = None) -> float:
        """``acceleration`` within the limits (``max_decel`` replaces ``ego.max_decel`` where given)."""
        max_decel = self.max_decel if max_decel is None else max_decel
        acceleration = min(max(acceleration, -max_decel), self.max_accel)
        return min(max(acceleration, -speed / self.dt), (self.max_speed - speed) / self.dt)


class CommandedEgo(ControlledVehicle):
    """The agent's ego: highway-env's lane-following steering on its route, longitudinal acceleration = command."""

    def __init__(self, road, position, heading: float, speed: float, length: float, width: float,
                 limits: _EgoLimits) -> None:
        self.LENGTH, self.WIDTH = length, width  # before RoadObject.__init__ derives the diagonal from them
        super().__init__(road, position, heading=heading, speed=speed)
        self.limits = limits
        self.command = 0.0
        self.name = EGO_NAME

    def act(self, action=None) -> None:
        self.follow_road()
        steering = float(np.clip(self.steering_control(self.target_lane_index), -self.MAX_STEERING_ANGLE,
                                 self.MAX_STEERING_ANGLE))
        Vehicle.act(self, {"steering": steering, "acceleration": self.limits.clip(self.command, self.speed)})


class DriverEgo(IntersectionIDMVehicle):
    """The ego under ``ego.control="simulator"``: highway-env's IDM and yielding rules, with ``ego.max_accel`` and
    ``ego.max_speed`` as limits and no reversing. Braking stays the IDM's own (up to ``ACC_MAX`` = 6 m/s^2), as
    SUMO's driver may brake beyond ``decel`` in an emergency: held to ``ego.max_decel`` (4.5) it rear-ends
    leaders that the yielding rule stops at 6 m/s^2."""

    def __init__(self, road, position, heading: float, speed: float, length: float, width: float,
                 limits: _EgoLimits) -> None:
        self.LENGTH, self.WIDTH = length, width
        super().__init__(road, position, heading=heading, speed=speed)
        self.limits = limits
        self.name = EGO_NAME

    def act(self, action=None) -> None:
        super().act()
        if not self.crashed:
            self.action["acceleration"] = self.limits.clip(float(self.action["acceleration"]), self.speed,
                                                           max_decel=self.ACC_MAX)


class IntersectionRoad(RegulatedRoad):
    """highway-env's ``RegulatedRoad``, making the same decisions with fewer Python-level pair tests.

    - ``enforce_road_rules``: ``RegulatedRoad`` predicts both vehicles' constant-speed trajectories again for every
      pair; here each vehicle's prediction is made once per call and the spherical pre-check is screened for all
      pairs at once, then highway-env's own tests (pre-check, rectangle test, priority rule) decide, pair by pair
      in the same order.
    - ``step``: ``Road.step`` calls ``handle_collisions`` on every pair; here only on the pairs that can pass its
      spherical pre-check (screened in one array operation with a 1e-6 m margin, so no pair it would test is
      skipped).
    - The regulation period (2 Hz) is rounded to at least one step, so any ``step_length`` works (highway-env's
      ``int(1 / dt / 2)`` is 0, a division by zero, above 0.5 s).
    """

    TIMES = np.arange(0.25, 3, 0.25)  # RegulatedRoad.is_conflict_possible's defaults (horizon 3 s, step 0.25 s)
    MARGIN = 1e-6  # m, so that rounding in the array screens never drops a pair highway-env would test

    def step(self, dt: float) -> None:
        self.steps += 1
        if self.steps % max(1, round(1 / dt / self.REGULATION_FREQUENCY)) == 0:
            self.enforce_road_rules()
        vehicles = self.vehicles
        for vehicle in vehicles:
            vehicle.step(dt)
        if len(vehicles) > 1:
            positions = np.array([v.position for v in vehicles], dtype=np.float64)
            diagonals = np.array([v.diagonal for v in vehicles], dtype=np.float64)
            reach = (diagonals[:, None] + diagonals[None, :]) / 2 + np.array([v.speed for v in vehicles])[:, None] * dt
            distances = np.linalg.norm(positions[:, None] - positions[None, :], axis=-1)
            for i, j in zip(*np.nonzero(np.triu(distances <= reach + self.MARGIN, 1))):
                vehicles[i].handle_collisions(vehicles[j], dt)
        for vehicle in vehicles:
            for other in self.objects:
                vehicle.handle_collisions(other, dt)

    def enforce_road_rules(self) -> None:
        vehicles = self.vehicles
        for v in vehicles:  # unfreeze the previous yielding vehicles (as RegulatedRoad does)
            if getattr(v, "is_yielding", False):
                if v.yield_timer >= self.YIELD_DURATION * self.REGULATION_FREQUENCY:
                    v.target_speed = v.lane.speed_limit * getattr(v, "speed_factor", 1.0)
                    delattr(v, "color")
                    v.is_yielding = False
                else:
                    v.yield_timer += 1
        n = len(vehicles)
        if n < 2:
            return
        predictions = [v.predict_trajectory_constant_speed(self.TIMES) for v in vehicles]
        positions = np.array([p for p, _ in predictions], dtype=np.float64)  # (n, T, 2)
        lengths = np.array([v.LENGTH for v in vehicles], dtype=np.float64)
        distances = np.linalg.norm(positions[:, None] - positions[None, :], axis=-1)  # (n, n, T)
        candidates = distances <= lengths[:, None, None] + self.MARGIN  # the pre-check uses the first one's length
        for i, j in zip(*np.nonzero(np.triu(candidates.any(axis=-1), 1))):
            times = np.flatnonzero(candidates[i, j])
            if self._conflict(vehicles[i], vehicles[j], predictions[i], predictions[j], times):
                yielding = self.respect_priorities(vehicles[i], vehicles[j])
                if isinstance(yielding, ControlledVehicle) and not isinstance(yielding, MDPVehicle):
                    yielding.color = self.YIELDING_COLOR
                    yielding.target_speed = 0
                    yielding.is_yielding = True
                    yielding.yield_timer = 0

    @staticmethod
    def _conflict(v1, v2, prediction_1, prediction_2, times: np.ndarray) -> bool:
        """``RegulatedRoad.is_conflict_possible`` on precomputed predictions, at the screened time indices."""
        (positions_1, headings_1), (positions_2, headings_2) = prediction_1, prediction_2
        for t in times:
            if np.linalg.norm(positions_2[t] - positions_1[t]) > v1.LENGTH:
                continue
            if utils.rotated_rectangles_intersect((positions_1[t], 1.5 * v1.LENGTH, 0.9 * v1.WIDTH, headings_1[t]),
                                                  (positions_2[t], 1.5 * v2.LENGTH, 0.9 * v2.WIDTH, headings_2[t])):
                return True
        return False


class IntersectionNetwork(RoadNetwork):
    """A ``RoadNetwork`` whose closest-lane search is one vectorised pass over its lanes.

    ``Vehicle.on_state_update`` looks up every vehicle's closest lane after every step, calling each lane's
    ``distance_with_heading`` in turn; that was half of this backend's time. The same distance (lateral offset, plus
    distance beyond either end, plus heading error), over the same lanes in the same order, is computed here in a
    few array operations. The graph is fixed when the network is built.
    """

    def __init__(self, graph: dict) -> None:
        super().__init__()
        self.graph = graph
        self._indices = [(a, b, i) for a, tos in graph.items() for b, lanes in tos.items() for i in range(len(lanes))]
        lanes = [self.get_lane(index) for index in self._indices]
        self._straight = np.array([isinstance(lane, StraightLane) for lane in lanes])
        if any(type(lane) not in (StraightLane, CircularLane) for lane in lanes):
            raise BackendError("IntersectionNetwork supports straight and circular lanes only")
        straight = [lane for lane in lanes if isinstance(lane, StraightLane)]
        circular = [lane for lane in lanes if isinstance(lane, CircularLane)]
        self._s_start = np.array([lane.start for lane in straight], dtype=np.float64).reshape(-1, 2)
        self._s_dir = np.array([lane.direction for lane in straight], dtype=np.float64).reshape(-1, 2)
        self._s_lat = np.array([lane.direction_lateral for lane in straight], dtype=np.float64).reshape(-1, 2)
        self._s_length = np.array([lane.length for lane in straight], dtype=np.float64)
        self._s_heading = np.array([lane.heading for lane in straight], dtype=np.float64)
        self._c_center = np.array([lane.center for lane in circular], dtype=np.float64).reshape(-1, 2)
        self._c_radius = np.array([lane.radius for lane in circular], dtype=np.float64)
        self._c_phase = np.array([lane.start_phase for lane in circular], dtype=np.float64)
        self._c_dir = np.array([lane.direction for lane in circular], dtype=np.float64)
        self._c_length = np.array([lane.length for lane in circular], dtype=np.float64)
        self._distances = np.empty(len(lanes))

    def get_closest_lane_index(self, position: np.ndarray, heading: float | None = None) -> tuple[str, str, int]:
        position = np.asarray(position, dtype=np.float64)
        delta = position - self._s_start
        s = delta[:, 0] * self._s_dir[:, 0] + delta[:, 1] * self._s_dir[:, 1]
        r = delta[:, 0] * self._s_lat[:, 0] + delta[:, 1] * self._s_lat[:, 1]
        d_straight = np.abs(r) + np.maximum(s - self._s_length, 0) + np.maximum(-s, 0)
        delta = position - self._c_center
        phi = self._c_phase + _wrap(np.arctan2(delta[:, 1], delta[:, 0]) - self._c_phase)
        s = self._c_dir * (phi - self._c_phase) * self._c_radius
        r = self._c_dir * (self._c_radius - np.hypot(delta[:, 0], delta[:, 1]))
        d_circular = np.abs(r) + np.maximum(s - self._c_length, 0) + np.maximum(-s, 0)
        if heading is not None:
            d_straight += np.abs(_wrap(heading - self._s_heading))
            lane_heading = self._c_dir * s / self._c_radius + self._c_phase + np.pi / 2 * self._c_dir
            d_circular += np.abs(_wrap(heading - lane_heading))
        distances = self._distances
        distances[self._straight] = d_straight
        distances[~self._straight] = d_circular
        return self._indices[int(np.argmin(distances))]


def _wrap(x: np.ndarray) -> np.ndarray:
    return ((x + np.pi) % (2 * np.pi)) - np.pi


def intersection_network() -> IntersectionNetwork:
    """The road network of highway-env's ``IntersectionEnv``, built by its own ``_make_road`` (no env created)."""
    defaults = IntersectionEnv.default_config()
    holder = SimpleNamespace(np_random=np.random.default_rng(0), config={
        "show_trajectories": False,
        "neighbour_vehicles_connected_lanes": defaults["neighbour_vehicles_connected_lanes"]})
    IntersectionEnv._make_road(holder)
    return IntersectionNetwork(holder.road.network.graph)


def network_geometry(network: RoadNetwork) -> IntersectionGeometry:
    """Arm length, lane width and junction half size of the network (the same for all four arms)."""
    entry = network.get_lane(_entry_lane(EGO_ENTRY_ARM))
    return IntersectionGeometry(arm_length=float(np.abs(entry.start).max()), lane_width=float(entry.width),
                                junction_half_size=float(np.abs(entry.end).max()))


def network_map(network: RoadNetwork) -> IntersectionMap:
    """The map of highway-env's intersection ``network``, in our frame.

    - Paths: each movement's lanes (approach, junction connector, exit arm) sampled every
      :data:`~intersection_gym.intersection_map.SAMPLE_STEP` m, with their speed limits.
    - Foes: movements from different arms whose paths merge (same exit arm) or whose centrelines come closer than
      :data:`~intersection_gym.intersection_map.CONFLICT_WIDTH` in the junction box.
    - Right of way: highway-env's lane priorities (``RegulatedRoad.respect_priorities``: the vehicle on the lane of
      lower priority yields), compared on the junction connectors (east-west road 3, its left turns 2;
      north-south road 1, its left turns 0). Foes of equal priority get no rule: highway-env lets the one behind
      yield, which is decided at run time.
    """
    paths = {}
    for link, (arm, manoeuvre) in enumerate((arm, m) for arm in ARMS for m in ROUTES):
        lanes = [network.get_lane(index) for index in _route_lanes(arm, manoeuvre)]
        paths[(arm, manoeuvre)] = lane_path(arm, manoeuvre, link,
                                            [(_lane_polyline(lane), float(lane.speed_limit)) for lane in lanes])
    priority = {movement: network.get_lane(_route_lanes(*movement)[1]).priority for movement in paths}
    foes = [(a, b) for a, b in itertools.permutations(paths, 2) if a[0] != b[0] and (
        paths[a].exit_arm == paths[b].exit_arm or closest_approach(paths[a], paths[b]) < CONFLICT_WIDTH)]
    yields = [(a, b) for a, b in foes if priority[a] < priority[b]]
    return build_map("priority", network_geometry(network), paths, foes, yields)


@cache
def highway_map() -> IntersectionMap:
    """:func:`network_map` of :func:`intersection_network` (cached)."""
    return network_map(intersection_network())


def _lane_polyline(lane: AbstractLane) -> np.ndarray:
    """A lane's centreline in our frame, a point every ``SAMPLE_STEP`` m of its length (both ends kept)."""
    s = np.append(np.arange(0.0, lane.length, SAMPLE_STEP), lane.length)
    return np.array([_to_ours(lane.position(float(x), 0.0)) for x in s])


def _entry_lane(arm: str) -> tuple[str, str, int]:
    k = HIGHWAY_ARM[arm]
    return f"o{k}", f"ir{k}", 0


def _route_lanes(entry: str, manoeuvre: str) -> list[tuple[str, str, int]]:
    """The lane indices of a route: approach, junction connector, exit arm."""
    k, out = HIGHWAY_ARM[entry], HIGHWAY_ARM[exit_arm(entry, manoeuvre)]
    return [(f"o{k}", f"ir{k}", 0), (f"ir{k}", f"il{out}", 0), (f"il{out}", f"o{out}", 0)]


def _to_ours(position: np.ndarray) -> np.ndarray:
    return np.array([position[0], -position[1]], dtype=np.float64)


def _heading_to_ours(heading: float) -> float:
    return -utils.wrap_to_pi(heading)


class HighwayBackend(Backend):
    """highway-env's intersection in this process. See the module docstring for the episode protocol."""

    def __init__(self, config: IntersectionConfig) -> None:
        self.config = config
        self._network = intersection_network()
        self.geometry = network_geometry(self._network)
        self.road: IntersectionRoad | None = None
        self.ego: ControlledVehicle | None = None
        self._route = "straight"
        self._steps = 0

    # -- episode protocol -------------------------------------------------------------------------------------
    def reset(self, config: IntersectionConfig, seed: int, route: str) -> WorldSnapshot:
        self.config, self._route = config, route
        spawn_seed, road_seed = np.random.SeedSequence(seed).spawn(2)
        self._rng = np.random.default_rng(spawn_seed)
        self.road = IntersectionRoad(network=self._network, np_random=np.random.default_rng(road_seed),
                                     neighbour_vehicles_connected_lanes=CONNECTED_LANES)
        self.ego = None
        self._dt = config.simulation.step_length
        shares = np.array([config.traffic.turning[m] for m in ROUTES], dtype=float)
        self._shares = shares / shares.sum()
        self._spawn_probability = np.array([config.traffic.vehicles_per_hour[arm] for arm in ARMS]) * self._dt / 3600
        self._pending: dict[str, deque[tuple[str, tuple | None]]] = {arm: deque() for arm in ARMS}
        types = background_types(config.traffic)  # empty without traffic.drivers: no profile draws at all
        self._profiles = [(name, profile_idm_parameters(config.traffic, attributes)) for name, _, attributes in types]
        profile_shares = np.array([share for _, share, _ in types], dtype=float)
        self._profile_shares = profile_shares / profile_shares.sum() if types else None
        self._counters = {(arm, m): 0 for arm in ARMS for m in ROUTES}
        for _ in range(int(round(config.traffic.warmup / self._dt))):
            self._simulation_step()
        waited = 0.0
        while not self._spot_is_free(EGO_ENTRY_ARM):
            if waited > MAX_INSERTION_WAIT:
                raise BackendError(f"the ego could not be inserted within {MAX_INSERTION_WAIT} s: its arm is jammed")
            self._simulation_step()
            waited += self._dt
        self._insert_ego()
        self._steps = 0
        return self._snapshot(crashed=False, arrived=False, collision_with=None)

    def step(self, acceleration: float | None) -> WorldSnapshot:
        if self.ego is None:
            raise BackendError("step() called before reset()")
        if isinstance(self.ego, CommandedEgo):
            if acceleration is None:
                raise BackendError("this episode's ego is commanded (ego.control='agent'); got acceleration=None")
            self.ego.command = float(acceleration)
        crashed = arrived = False
        other = None
        for _ in range(self.config.substeps):
            self._simulation_step()
            self._steps += 1
            if self.ego.crashed:
                crashed, other = True, self._collision_partner()
            arrived = self._progress() >= self._route_length
            if crashed or arrived:
                break
        return self._snapshot(crashed=crashed, arrived=arrived, collision_with=other)

    def close(self) -> None:
        self.road = None
        self.ego = None

    # -- internals --------------------------------------------------------------------------------------------
    def _simulation_step(self) -> None:
        self._spawn_background()
        road = self.road
        road.act()
        road.step(self._dt)
        # Remove background vehicles whose front reached the end of their exit arm, and wrecks after a while.
        ego_crashed = self.ego is not None and self.ego.crashed
        keep = []
        for v in road.vehicles:
            if v is self.ego:
                keep.append(v)
                continue
            lane = v.lane
            done = (v.lane_index[0].startswith("il")
                    and lane.local_coordinates(v.position)[0] + v.LENGTH / 2 >= lane.length)
            if v.crashed:
                v.wreck_time += self._dt
                done = done or (v.wreck_time >= WRECK_CLEARANCE_TIME and not ego_crashed)
            if not done:
                keep.append(v)
        road.vehicles = keep

    def _spawn_background(self) -> None:
        draws = self._rng.random(len(ARMS))
        for arm, draw, p in zip(ARMS, draws, self._spawn_probability):
            if draw < p:
                manoeuvre = ROUTES[int(self._rng.choice(len(ROUTES), p=self._shares))]
                profile = None
                if self._profiles:
                    profile = self._profiles[int(self._rng.choice(len(self._profiles), p=self._profile_shares))]
                self._pending[arm].append((manoeuvre, profile))
            if self._pending[arm] and self._spot_is_free(arm):
                self._spawn(arm, *self._pending[arm].popleft())

    def _spawn_position(self, arm: str, length: float) -> tuple[np.ndarray, float]:
        lane = self._network.get_lane(_entry_lane(arm))
        return lane.position(length / 2, 0.0), lane.heading_at(length / 2)

    def _spot_is_free(self, arm: str) -> bool:
        spot, _ = self._spawn_position(arm, Vehicle.LENGTH)
        return all(np.linalg.norm(v.position - spot) >= SPAWN_CLEARANCE for v in self.road.vehicles)

    def _spawn(self, arm: str, manoeuvre: str, profile: tuple[str, dict[str, float]] | None = None) -> None:
        position, heading = self._spawn_position(arm, IntersectionIDMVehicle.LENGTH)
        speed = SPAWN_SPEED + SPAWN_SPEED_STD * float(self._rng.standard_normal())
        if profile is None:
            vehicle = IntersectionIDMVehicle(self.road, position, heading=heading, speed=speed)
        else:
            name, parameters = profile
            vehicle = DriverProfileIDMVehicle(self.road, position, heading=heading,
                                              speed=speed * parameters["speed_factor"])
            for key, value in parameters.items():
                setattr(vehicle, key, value)
            vehicle.driver = name
        vehicle.plan_route_to(f"o{HIGHWAY_ARM[exit_arm(arm, manoeuvre)]}")
        vehicle.randomize_behavior()
        n = self._counters[arm, manoeuvre]
        self._counters[arm, manoeuvre] = n + 1
        vehicle.name, vehicle.manoeuvre = f"{arm}_{manoeuvre}.{n}", manoeuvre
        self.road.vehicles.append(vehicle)

    def _insert_ego(self) -> None:
        config = self.config
        limits = _EgoLimits(config)
        ego_class = DriverEgo if config.ego.control == "simulator" else CommandedEgo
        position, heading = self._spawn_position(EGO_ENTRY_ARM, config.ego.length)
        self.ego = ego_class(self.road, position, heading, config.ego.initial_speed, config.ego.length,
                             config.ego.width, limits)
        self.ego.plan_route_to(f"o{HIGHWAY_ARM[EGO_EXIT_ARM[self._route]]}")
        self.road.vehicles.append(self.ego)
        lanes = [self._network.get_lane(index) for index in _route_lanes(EGO_ENTRY_ARM, self._route)]
        self._route_indices = [index[:2] for index in _route_lanes(EGO_ENTRY_ARM, self._route)]
        self._route_lanes = lanes
        self._route_offsets = np.concatenate([[0.0], np.cumsum([lane.length for lane in lanes[:-1]])])
        self._start = config.ego.length / 2  # route coordinate of the ego's centre at insertion
        # Arrival: the front exit_length metres along the exit arm.
        self._route_length = float(self._route_offsets[-1] + config.scenario.exit_length - config.ego.length / 2
                                   - self._start)

    def _route_coordinate(self) -> float:
        """Metres along the route's lanes of the ego's centre (from the start of the approach lane)."""
        ego = self.ego
        k = self._route_indices.index(ego.target_lane_index[:2]) if ego.target_lane_index[:2] in \
            self._route_indices else 0
        s, _ = self._route_lanes[k].local_coordinates(ego.position)
        if s < 0 and k > 0:  # just switched to the next lane: still on the end of the previous one
            k -= 1
            s, _ = self._route_lanes[k].local_coordinates(ego.position)
        return float(self._route_offsets[k] + s)

    def _progress(self) -> float:
        return self._route_coordinate() - self._start

    def _collision_partner(self) -> str | None:
        crashed = [v for v in self.road.vehicles if v is not self.ego and v.crashed]
        if not crashed:
            return None
        nearest = min(crashed, key=lambda v: float(np.linalg.norm(v.position - self.ego.position)))
        return nearest.name

    def _snapshot(self, crashed: bool, arrived: bool, collision_with: str | None) -> WorldSnapshot:
        ego = self.ego
        progress = self._route_length if arrived else min(self._progress(), self._route_length)
        ego_state = EgoState(position=_to_ours(ego.position), heading=_heading_to_ours(ego.heading),
                             speed=float(ego.speed), acceleration=float(ego.action["acceleration"]),
                             length=float(ego.LENGTH), width=float(ego.WIDTH), route=self._route,
                             route_progress=float(progress), route_length=self._route_length)
        return WorldSnapshot(time=self._steps * self._dt, ego=ego_state,
                             vehicles=self._vehicles(), crashed=crashed, arrived=arrived,
                             collision_with=collision_with)

    def _vehicles(self) -> Vehicles:
        others = [v for v in self.road.vehicles if v is not self.ego]
        if not others:
            return Vehicles.empty()
        positions = np.array([v.position for v in others], dtype=np.float64)
        positions[:, 1] *= -1.0
        return Vehicles(
            ids=[v.name for v in others], positions=positions,
            headings=np.array([_heading_to_ours(v.heading) for v in others]),
            speeds=np.array([v.speed for v in others], dtype=np.float64),
            accelerations=np.array([v.action["acceleration"] for v in others], dtype=np.float64),
            lengths=np.array([v.LENGTH for v in others], dtype=np.float64),
            widths=np.array([v.WIDTH for v in others], dtype=np.float64),
            turn_signals=np.array([0 if v.lane_index[0].startswith("il") else ROUTE_CODE[v.manoeuvre]
                                   for v in others], dtype=np.int8))

