"""Dijkstra: a speed planner over a space-time graph along the ego's path, the paper's third baseline.

Every decision it builds a graph whose nodes are states ``(time step k, distance s along the ego's path, speed
v)`` (plus, at an all-way stop, whether the ego has stopped at the line yet), starting from the decoded current
state. Each node has one edge per action of the env's action set: the action's acceleration held for one decision
period, applied exactly as the env applies it (speed kept in ``[0, max_speed]``). States are merged on a grid of
:data:`S_STEP` m x :data:`V_STEP` m/s, the horizon is :data:`HORIZON` decision periods. An edge costs

- its duration (one decision period), so the cheapest path is the fastest; it ends at a *goal* (the ego's front
  :data:`GOAL_BEYOND` m past its last conflict zone, or at its arrival point) or at the horizon, where an estimate
  of the time still needed is added (accelerate at 2 m/s^2 up to the lane speed);
- **risk** from the predicted occupancy of each conflict zone: the observed vehicles move at constant velocity
  (a vehicle with right of way standing or crawling near its zone may instead pull away at 2.6 m/s^2); an edge on
  which the ego's body is in a zone while the vehicle's occupancy window (widened by :data:`YIELD_BEFORE` /
  :data:`YIELD_AFTER` s for a vehicle with right of way, :data:`COMMITTED_MARGIN` s for one that should yield but
  can no longer stop, plus :data:`MERGE_HEADWAY` s at merges, plus :data:`MARGIN_GROWTH` s per second of
  prediction) overlaps the edge's time costs :data:`COLLISION_COST`, and one within :data:`NEAR_TIME` s of it a
  linearly decreasing :data:`NEAR_COST`; vehicles that must yield to the ego and still can are not a risk
  (the junction's rules as in RBS: ``priority``, ``right_before_left``, ``allway_stop`` first come first served);
- **car following**: ending closer to the leader (constant velocity) than ``STANDSTILL_GAP + TIME_HEADWAY * v`` plus
  the difference of braking distances costs :data:`FOLLOW_COST` per metre short, a collision with it
  :data:`COLLISION_COST`;
- **junction box**: each second with the ego's body in the box counts :data:`BOX_TIME_WEIGHT` times, and each
  period crawling in it (slower than :data:`BOX_CRAWL_SPEED` more than 1 m past :data:`STOP_MARGIN` before the
  line) costs :data:`BOX_CRAWL_COST`, so it waits at the stop line rather than creeping in, and crosses briskly;
- **speed limit**: :data:`SPEED_COST` per m/s above the lane limit ahead (approached at 2 m/s^2), which slows the
  ego for the turning lanes; and a small :data:`BRAKE_COST` per use of a braking action (comfort);
- at the horizon, the estimated time still needed (accelerate at 2 m/s^2; the box part from a standing start at
  the line, as a rolling start beyond the horizon is not to be counted on) plus :data:`WAIT_BACK_COST` per metre
  still short of the line (when every plan is blocked, wait at the line rather than anywhere before it), or
  :data:`STUCK_IN_BOX_COST` if the plan ends inside the box (it has crept in instead of crossing);
- at an all-way stop, crossing the stop line without having stood still within 5 m of it is not an edge at all.

:func:`scipy.sparse.csgraph.dijkstra` finds the cheapest path from the current state to a sink joined to every
goal and horizon node; the first action of that path is executed and the plan is rebuilt at the next decision
(receding horizon). Thresholds were set on the tuning seeds, never on test seeds.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from intersection_gym.baselines.decision_maker import (
    STOP_LINE_REACH,
    STOPPED_SPEED,
    DecisionMaker,
    EpisodeMemory,
)
from intersection_gym.baselines.driver_assumptions import DriverAssumptions
from intersection_gym.baselines.scene import Conflict, Scene, safe_gap, stopping_distance
from intersection_gym.config import IntersectionConfig
from intersection_gym.intersection_map import IntersectionMap

HORIZON = 16  # decision periods (8 s at the default 0.5 s)
S_STEP = 1.0  # m: grid on which states are merged
V_STEP = 0.5  # m/s (the default actions change the speed by multiples of 0.5 m/s per period)
GOAL_BEYOND = 2.0  # m past the last conflict zone (front past zone end + own length + this)
YIELD_BEFORE = 2.0  # s: the ego must be out of a zone this long before a vehicle with right of way enters it
YIELD_AFTER = 1.0  # s: ... and may enter it this long after the vehicle has left
COMMITTED_MARGIN = 0.5  # s: the same margins for a vehicle that should yield but can no longer stop
MERGE_HEADWAY = 1.0  # s added to both margins where the paths merge
MARGIN_GROWTH = 0.1  # s of margin per second of prediction (constant velocity is less certain further ahead)
COLLISION_COST = 100.0  # s-equivalent: the ego in a zone inside a vehicle's widened window, or hitting the leader
NEAR_COST = 2.0  # s-equivalent at the edge of the widened window, falling to 0 at NEAR_TIME
NEAR_TIME = 1.0  # s
FOLLOW_COST = 2.0  # s-equivalent per metre short of the safe following gap
SPEED_COST = 1.0  # s-equivalent per m/s above the speed limit ahead
BOX_TIME_WEIGHT = 4.0  # a second with the ego's body in the junction box costs this many seconds (do not dwell)
STOP_MARGIN = 1.0  # m: the box counts from this far before the stop line (a front at the line is on the junction)
BOX_CRAWL_SPEED = 1.5  # m/s: slower than this more than 1 m into the box is crawling ...
BOX_CRAWL_COST = 5.0  # s-equivalent per period of it (creeping in to time a gap makes SUMO's drivers stop for us)
WAIT_BACK_COST = 0.1  # s-equivalent per metre between the horizon's end state and the stop line
STUCK_IN_BOX_COST = 20.0  # s-equivalent for ending the horizon inside the junction box
BRAKE_COST = 0.02  # s-equivalent per braking action (comfort; breaks ties towards keeping speed)
GO_ACCEL = 2.0  # m/s^2: the time-to-goal estimate at the horizon
ALLWAY_STOP_TIME = 1.0  # s added to that estimate for the stop still to be made at an all-way stop
TURN_DECEL = 2.0  # m/s^2: approach to a lower speed limit ahead
TIME_HEADWAY, STANDSTILL_GAP, BRAKE = 1.0, 2.5, 3.0  # s, m, m/s^2


def advance_many(speed: np.ndarray, accel: float, dt: float, v_max: float) -> tuple[np.ndarray, np.ndarray]:
    """Vectorised :func:`~.scene.advance`: (distance, speed) after holding ``accel`` for ``dt`` s."""
    v1 = np.clip(speed + accel * dt, 0.0, v_max)
    if accel == 0.0:
        return speed * dt, v1
    t_hit = np.clip((v1 - speed) / accel, 0.0, dt)  # time until the speed bound is reached (dt if never)
    return speed * t_hit + 0.5 * accel * t_hit ** 2 + v1 * (dt - t_hit), v1


def advance_grid(speed: np.ndarray, accels: np.ndarray, dt: float, v_max: float) -> tuple[np.ndarray, np.ndarray]:
    """(distance, speed), each ``(len(speed), len(accels))``, after holding each acceleration for ``dt`` s with the
    speed kept in ``[0, v_max]`` (as the env applies a command)."""
    v0, a = speed[:, None], accels[None, :]
    v1 = np.clip(v0 + a * dt, 0.0, v_max)
    safe_a = np.where(a == 0.0, 1.0, a)
    t_hit = np.where(a == 0.0, dt, np.clip((v1 - v0) / safe_a, 0.0, dt))  # time until a speed bound is reached
    return v0 * t_hit + 0.5 * a * t_hit ** 2 + v1 * (dt - t_hit), v1


def time_to_cover(distance: np.ndarray, speed: np.ndarray, accel: float, v_max: float) -> np.ndarray:
    """Vectorised :func:`~.scene.travel_time` (accelerating at ``accel`` > 0 up to ``v_max``)."""
    distance = np.maximum(distance, 0.0)
    speed = np.minimum(speed, v_max)
    t_cap = (v_max - speed) / accel
    d_cap = speed * t_cap + 0.5 * accel * t_cap ** 2
    t_short = (-speed + np.sqrt(speed ** 2 + 2.0 * accel * distance)) / accel
    return np.where(distance <= d_cap, t_short, t_cap + (distance - d_cap) / v_max)


def _graph(src: np.ndarray, dst: np.ndarray, weight: np.ndarray, n_nodes: int) -> csr_matrix:
    """The graph of the edges ``src -> dst`` as a CSR matrix: of parallel edges the cheapest (``csr_matrix`` would
    add them up), each row's columns in increasing order, every weight at least 1e-6 (Dijkstra's search needs
    positive ones). Built directly in CSR form: one sort of one key instead of COO -> CSR."""
    key = src * n_nodes + dst
    order = np.argsort(key, kind="stable")
    key = key[order]
    starts = np.flatnonzero(np.r_[True, key[1:] != key[:-1]])
    data = np.maximum(np.minimum.reduceat(weight[order], starts), 1e-6)
    rows, columns = np.divmod(key[starts], n_nodes)
    indptr = np.r_[0, np.cumsum(np.bincount(rows, minlength=n_nodes))]
    return csr_matrix((data, columns, indptr), shape=(n_nodes, n_nodes))


class DijkstraPolicy(DecisionMaker):
    """The Dijkstra speed planner. See the module docstring for the graph, the costs and the thresholds.

    :param config: the env's config (``env.unwrapped.config``).
    :param horizon: decision periods planned ahead.
    :param intersection_map: the road's map (default: the backend's); ``assumptions``: about the other vehicles
        (default: :class:`~.driver_assumptions.DriverAssumptions`'s). See :class:`~.decision_maker.DecisionMaker`.
    """

    def __init__(self, config: IntersectionConfig, horizon: int = HORIZON, *,
                 intersection_map: IntersectionMap | None = None, assumptions: DriverAssumptions | None = None) -> None:
        super().__init__(config, intersection_map, assumptions)
        self.horizon = horizon
        self.v_max = config.ego.max_speed
        self.allway = config.scenario.junction_type == "allway_stop"
        # Speed limit ahead per path point (the highest speed from which every lower limit ahead can be reached).
        self._limit_profile = {}
        for key, path in self.decoder.map.paths.items():
            profile = path.speed_limit.copy()
            for i in range(len(profile) - 2, -1, -1):
                gap = path.s[i + 1] - path.s[i]
                profile[i] = min(profile[i], math.sqrt(profile[i + 1] ** 2 + 2.0 * TURN_DECEL * gap))
            self._limit_profile[key] = profile
        # A node on the merging grid has speed (cell) * V_STEP: its successors' (distance, speed), once per policy.
        self._v_cells = int(self.v_max / V_STEP) + 2
        self._grid_ds, self._grid_v1 = advance_grid(np.arange(self._v_cells) * V_STEP, self.accelerations,
                                                    self.dt, self.v_max)
        self._brake_cost = np.where(self.accelerations < 0.0, BRAKE_COST, 0.0)[None, :]
        self.last_plan: dict | None = None

    # -- planning -------------------------------------------------------------------------------------------------
    def decide(self, scene: Scene, memory: EpisodeMemory) -> float:
        plan = self.plan(scene, memory)
        self.last_plan = plan
        return float(self.accelerations[plan["action"]])

    def plan(self, scene: Scene, memory: EpisodeMemory) -> dict:
        """Build the graph and search it.

        :returns: ``{"action": the first action of the cheapest path, "cost": that path's cost, "nodes": the
            graph's node count (root and sink included), "steps": the path's edge count}``.
        """
        dt, accels = self.dt, self.accelerations
        path_key = (scene.path.arm, scene.path.manoeuvre)
        path = scene.path
        limit_s, limit_v = path.s, self._limit_profile[path_key]
        risks = [r for r in (self._risk_terms(scene, c, memory) for c in scene.conflicts) if r is not None]
        zone_end = max((c.ego_to_clear for c in scene.conflicts), default=0.0)
        arrival = path.box_exit + self.config.scenario.exit_length - scene.ego_s
        goal = min(max(zone_end + GOAL_BEYOND, path.box_exit + scene.ego_length + GOAL_BEYOND - scene.ego_s), arrival)
        goal = max(goal, 1.0)
        line = scene.to_stop_line  # relative to the ego's front
        box_start = line - STOP_MARGIN  # where the box time starts to count: wait just short of the line
        box_clear = scene.to_box_exit + scene.ego_length
        need_stop = self.allway and not memory.stopped_at_line and line > 0.0
        if need_stop:  # too late to stop at the line (should not happen): plan without the all-way stop
            ds, v1 = advance_many(np.array([scene.ego_speed]), float(min(accels)), dt, self.v_max)
            need_stop = bool(ds[0] + stopping_distance(float(v1[0]), -float(min(accels))) <= line + 0.5)
        leader_gap, leader_speed = scene.leader_gap, scene.leader_speed

        # Layered graph: node 0 is the current state, then one layer per decision period; the sink comes last.
        layer_s, layer_v = np.zeros(1), np.array([scene.ego_speed])
        layer_flag = np.array([not need_stop])
        layer_vcell = None  # the nodes' speed cells: after the root's layer every node is on the merging grid
        v_cells = self._v_cells
        layer_first, next_id = 0, 1  # the layer's nodes are numbered layer_first, layer_first + 1, ...
        src, dst, weight, goal_src, goal_w = [], [], [], [], []
        first_cost = root_dst = root_w = None
        for k in range(self.horizon):
            t0, t1 = k * dt, (k + 1) * dt
            if layer_vcell is None:
                ds, v1 = advance_grid(layer_v, accels, dt, self.v_max)  # (n, A)
            else:  # the same numbers, looked up: a grid node's successors depend on its speed cell alone
                ds, v1 = self._grid_ds[layer_vcell], self._grid_v1[layer_vcell]
            s0 = layer_s[:, None]
            s1 = s0 + ds
            flag = layer_flag[:, None] | ((v1 < STOPPED_SPEED) & (line - s1 < STOP_LINE_REACH) & (line - s1 > 0.0))
            ok = layer_flag[:, None] | (s1 <= line)  # no crossing the all-way stop line before having stopped
            cost = dt + self._brake_cost + SPEED_COST * np.maximum(
                v1 - np.interp(scene.ego_s + s1, limit_s, limit_v) - 0.3, 0.0)
            box = (s1 > box_start) & (s1 < box_clear)
            crawl = box & (s1 > box_start + 1.0) & (v1 < BOX_CRAWL_SPEED)
            cost = cost + np.where(box, (BOX_TIME_WEIGHT - 1.0) * dt, 0.0) + np.where(crawl, BOX_CRAWL_COST, 0.0)
            growth = MARGIN_GROWTH * t1
            for zone_in, zone_out, w_start, w_end in risks:
                inside = (s1 >= zone_in) & (s0 <= zone_out)
                sep = max(w_start - growth - t1, t0 - w_end - growth)  # > 0: the edge's time is clear of the window
                if sep <= 0.0:
                    cost = cost + np.where(inside, COLLISION_COST, 0.0)
                elif sep < NEAR_TIME:
                    cost = cost + np.where(inside, NEAR_COST * (1.0 - sep / NEAR_TIME), 0.0)
            if math.isfinite(leader_gap):
                gap = leader_gap + leader_speed * t1 - s1
                short = np.maximum(safe_gap(v1, leader_speed, TIME_HEADWAY, STANDSTILL_GAP, BRAKE) - gap, 0.0)
                cost = cost + np.where(gap <= 0.0, COLLISION_COST, FOLLOW_COST * short * (v1 > 0.0))
            if k == 0:
                first_cost = cost[0] + np.where(ok[0], 0.0, COLLISION_COST) - 1e-3 * s1[0]  # ties: go further
            reached = ok & (s1 >= goal)
            if reached.any():  # an edge that reaches the goal costs only the part of the period it takes to get there
                fraction = np.clip((goal - s0) / np.maximum(s1 - s0, 1e-6), 0.0, 1.0)
                goal_src.append(layer_first + np.nonzero(reached)[0])
                goal_w.append((cost - dt * (1.0 - fraction))[reached])
            keep = ok & ~reached
            if not keep.any():  # every successor reached the goal: this layer ends the graph
                break
            # Merge successors on the grid: one integer per cell (s index, v index, stopped flag), numbered in order
            # (np.unique's numbering, by counting).
            cells = (np.round(s1[keep] / S_STEP).astype(np.int64) * v_cells
                     + np.round(v1[keep] / V_STEP).astype(np.int64)) * 2 + flag[keep]
            unique = np.flatnonzero(np.bincount(cells))
            ids = np.empty(unique[-1] + 1, dtype=np.int64)
            ids[unique] = np.arange(next_id, next_id + len(unique))
            src.append(layer_first + np.nonzero(keep)[0])
            dst.append(ids[cells])
            weight.append(cost[keep])
            if k == 0:  # the root's edges, in action order: the plan's first action is one of them
                root_dst, root_w = dst[0], weight[0]
            layer_first, next_id = next_id, next_id + len(unique)
            layer_flag = (unique % 2).astype(bool)
            layer_vcell = unique // 2 % v_cells
            layer_v = layer_vcell * V_STEP
            layer_s = (unique // 2 // v_cells) * S_STEP
        # The last layer's nodes join the sink at an estimate of the time still needed to the goal.
        sink = next_id
        to_go = time_to_cover(goal - layer_s, layer_v, GO_ACCEL, self.v_max)
        if need_stop:  # not yet stopped at the all-way stop: get to the line, stop, and start again from there
            restart = time_to_cover(np.array([goal - max(line, 0.0)]), np.zeros(1), GO_ACCEL, self.v_max)
            to_line = time_to_cover(line - layer_s, layer_v, GO_ACCEL, self.v_max) + ALLWAY_STOP_TIME
            to_go = np.where(layer_flag, to_go, to_line + restart)
        # The box time still ahead, weighted as on the edges: from a standing start at the line for nodes before it
        # (a rolling start beyond the horizon is not to be counted on), else from the node's state.
        box_end = min(box_clear, goal)
        standing_start = time_to_cover(np.array([box_end - max(box_start, 0.0)]), np.zeros(1), GO_ACCEL, self.v_max)
        in_box = time_to_cover(box_end - layer_s, layer_v, GO_ACCEL, self.v_max)
        to_go += (BOX_TIME_WEIGHT - 1.0) * np.where(layer_s < box_start, standing_start, in_box)
        # Waiting is best done at the line: with a blocked zone every plan's time to the goal is much the same, and
        # a small cost per metre still to the line breaks that tie towards moving up.
        to_go += WAIT_BACK_COST * np.maximum(box_start - layer_s, 0.0)
        # A plan that ends the horizon still inside the box has not crossed it but waits in somebody's path.
        to_go += np.where((layer_s >= box_start) & (layer_s < box_clear), STUCK_IN_BOX_COST, 0.0)
        n_goal = sum(len(g) for g in goal_src)
        src_all = np.concatenate([*src, *goal_src, layer_first + np.arange(len(layer_s))])
        dst_all = np.concatenate([*dst, np.full(n_goal + len(layer_s), sink)])
        w_all = np.concatenate([*weight, *goal_w, np.minimum(to_go, 1e3)])
        graph = _graph(src_all, dst_all, w_all, sink + 1)
        dist, pred = dijkstra(graph, directed=True, indices=0, return_predecessors=True)
        # Walk back from the sink to the node after the root: the root's edge to it is the first action.
        route = [sink]
        while pred[route[-1]] > 0:
            route.append(int(pred[route[-1]]))
        node = route[-1]
        if node == sink or root_dst is None:
            # the cheapest path goes from the root straight to the goal: its cheapest first step
            action = int(np.argmin(first_cost))
        else:  # the cheapest of the root's edges to that node (the first such action where several are)
            to_node = np.flatnonzero(root_dst == node)
            action = int(to_node[np.argmin(root_w[to_node])])
        return {"action": action, "cost": float(dist[sink]), "nodes": sink + 1, "steps": len(route)}

    def _risk_terms(self, scene: Scene, conflict: Conflict, memory: EpisodeMemory):
        """(zone entry, zone exit) of the ego's front relative to its current position and the vehicle's widened
        occupancy window (start, end) in seconds from now; ``None`` if the vehicle is no risk."""
        ego_yields, window = self.foe_window(scene, conflict, memory)
        if window is None:
            return None
        t_in, t_out = window
        if not math.isfinite(t_in):
            return None
        merge = MERGE_HEADWAY if conflict.zone.merge else 0.0
        before, after = (YIELD_BEFORE, YIELD_AFTER) if ego_yields else (COMMITTED_MARGIN, COMMITTED_MARGIN)
        return conflict.ego_to_zone, conflict.ego_to_clear, t_in - before - merge, t_out + after + merge
