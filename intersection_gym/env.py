"""``UnsignalisedIntersection-v0``: an autonomous ego crossing a four-arm junction without traffic lights."""

from __future__ import annotations

import os
from collections import deque
from collections.abc import Mapping
from typing import Any

import gymnasium as gym
import numpy as np

from intersection_gym.actions import action_accelerations, action_space, discretise_acceleration
from intersection_gym.backends.base import Backend, SimulatorError
from intersection_gym.config import ROUTES, ConfigError, IntersectionConfig
from intersection_gym.episode_summary import EpisodeRecorder
from intersection_gym.gaps import nearest_gap
from intersection_gym.observation import FEATURES, ObservationBuilder, env_observation_space
from intersection_gym.reward import reward_terms
from intersection_gym.snapshot import WorldSnapshot

# reset(options=...) may change these per episode; everything else fixes the spaces or the simulator set-up.
RESET_OPTION_SECTIONS = {"traffic"}
RESET_OPTION_FIELDS = {"ego_route", "time_limit"}


def make_backend(config: IntersectionConfig) -> Backend:
    """The backend ``config.simulation`` asks for (see ``simulation.isolation`` for SUMO)."""
    if config.simulation.backend == "highway":
        from intersection_gym.backends.highway_backend import HighwayBackend

        return HighwayBackend(config)
    from intersection_gym.backends.process_backend import ProcessBackend
    from intersection_gym.backends.sumo_backend import LibsumoInUseError, SumoBackend

    isolation = config.simulation.isolation
    if isolation == "subprocess":
        return ProcessBackend(SumoBackend, config)
    try:
        return SumoBackend(config)
    except LibsumoInUseError:
        if isolation == "in_process":
            raise
        return ProcessBackend(SumoBackend, config)


class UnsignalisedIntersectionEnv(gym.Env):
    """
    ## Description

    An autonomous ego vehicle enters a four-arm junction without traffic lights from the south arm and must turn
    left, go straight or turn right through background traffic driven by SUMO's own driver models (Krauss car
    following, SUMO's junction logic). The route fixes the path; the agent chooses the longitudinal command every
    ``simulation.decision_period`` seconds (default 0.5 s; the simulator steps at 0.1 s). SUMO's safety checks and
    right-of-way logic are off for the ego (speed mode 38: physical acceleration limits kept), so the agent can
    collide and is responsible for yielding. With the default ``priority`` junction the east-west road is the
    major road; ``right_before_left`` and ``allway_stop`` are the other junction types.
    ``simulation.backend="highway"`` runs the same scenario on highway-env's intersection road and IDM vehicles
    instead, behind the same spaces, reward and info (see ``docs/backends.md``).

    ## Action Space

    ``Discrete(3)`` by default (``Discrete(4)`` with ``action.action_set="with_hard_brake"``):

    | Num | Action      | Commanded acceleration (default) |
    |-----|-------------|----------------------------------|
    | 0   | decelerate  | ``action.decelerate`` = -3.0 m/s^2 |
    | 1   | keep        | 0 m/s^2                          |
    | 2   | accelerate  | ``action.accelerate`` = +2.0 m/s^2 |
    | 3   | hard brake  | ``action.hard_brake`` = -4.5 m/s^2 (only with ``with_hard_brake``) |

    The command is held for the decision period; speed stays within ``[0, ego.max_speed]`` and the acceleration
    within ``[-ego.max_decel, ego.max_accel]``. With ``ego.control="simulator"`` the simulator's own driver drives
    the ego (the expert: SUMO's driver model, or highway-env's IDM on the highway backend), the action is ignored and
    ``info["expert_action"]`` holds its discretised acceleration.

    ## Observation Space

    ``Box(-1, 1, (N, F), float32)`` with ``N = observation.vehicles`` (default 8) rows and ``F = 12`` features; with
    ``observation.history_length = K > 1``, ``(K, N, F)``, oldest first (the first observation of an episode is
    repeated to fill the history, as ``gymnasium.wrappers.FrameStackObservation(padding_type="reset")`` does).
    Row 0 is the ego; rows 1..N-1 the nearest vehicles within ``observation.range`` (default 100 m), nearest first;
    unused rows are all zero. Positions and velocities are in the ego's frame (x forward, y left). Values are
    scaled as below (``range`` = ``observation.range``, ``v_scale`` = ``observation.speed_scale``, by default
    ``ego.max_speed``), then clipped to [-1, 1]. Partial observability (the ``occluded`` scenarios, see
    ``docs/scenarios.md``): with ``observation.perception_range``, ``occlusion`` (corner buildings), ``noise`` and
    ``dropout`` the rows are what the ego's sensors detect, with measured positions, speeds and headings; the
    policy never sees a hidden vehicle.

    | Col | Name       | Ego row                                  | Vehicle rows                                |
    |-----|------------|------------------------------------------|---------------------------------------------|
    | 0   | presence   | 1                                        | 1 (0 for padding)                           |
    | 1   | x          | 0                                        | forward offset / range                      |
    | 2   | y          | 0                                        | leftward offset / range                     |
    | 3   | vx         | 0                                        | relative forward velocity / (2 v_scale)     |
    | 4   | vy         | 0                                        | relative leftward velocity / (2 v_scale)    |
    | 5   | cos_h      | 1                                        | cos(heading - ego heading)                  |
    | 6   | sin_h      | 0                                        | sin(heading - ego heading)                  |
    | 7   | d_junction | distance to junction box / range (+ before, 0 in, - after) | same, for the vehicle |
    | 8   | speed      | speed / v_scale                          | speed / v_scale                             |
    | 9   | accel      | acceleration / 5 m/s^2                   | acceleration / 5 m/s^2                      |
    | 10  | turn       | route: +1 left, 0 straight, -1 right     | turn signal: +1 left, 0 none, -1 right      |
    | 11  | d_exit     | route distance left to arrival / range   | 0                                           |

    ## Rewards

    The paper's Eq. 14, per decision: ``w1*R_collision + w2*R_efficiency + w3*R_distance`` plus an arrival bonus,
    with ``R_collision = -1`` at a collision, ``R_efficiency = speed / ego.max_speed`` and
    ``R_distance = -max(0, 1 - gap / reward.safe_distance)`` (``gap``: approximate bumper gap to the nearest
    vehicle, rectangle to rectangle). Defaults ``w1 = reward.collision = 10``, ``w2 = reward.efficiency = 0.1``,
    ``w3 = reward.distance = 0.5``, ``reward.safe_distance = 2 m``, ``reward.arrival = 5``.
    ``info["rewards"]`` holds the weighted terms.

    ## Starting State

    ``traffic.warmup`` (20 s) of background traffic at ``traffic.vehicles_per_hour`` per arm (200) with the
    ``traffic.turning`` mix, then the ego is inserted at the start of the south arm (100 m from the centre) at
    ``ego.initial_speed`` (8 m/s) as soon as its lane is free. ``reset(seed=s)`` reproduces the episode exactly.
    The warm-up starts from an empty road; with ``traffic.initial_road="populated"`` (SUMO backend) it starts
    from vehicles already on every arm, placed as free-flowing traffic of the demand, drawn from the episode's
    seed, so that a short ``traffic.warmup`` can replace the 20 s (opt-in: the two roads' traffic differs as
    ``docs/benchmarks.md`` measures).

    ## Episode End

    1. Termination (failure): the ego collides (SUMO's collision check, junction included, at zero gap).
    2. Termination (success): the ego arrives ``scenario.exit_length`` (30 m) along its exit arm.
    3. Truncation (failure): ``scenario.time_limit`` (60 s) of simulated time since insertion, i.e. 120 decisions.

    Calling ``step`` after the episode ended raises ``RuntimeError``; call ``reset``. After ``close()``,
    ``step``, ``reset`` and ``render`` raise ``RuntimeError``: create a new env. A simulator failure during
    ``reset`` or ``step`` raises :class:`~intersection_gym.backends.base.SimulatorError` (a ``BackendError``) naming
    the env, the backend, the decision step and the episode's ``reset`` and simulator seeds; the episode is then
    over and ``reset()`` starts a fresh simulation (a dead worker process is restarted).

    ## Info

    Every step: ``is_success``, ``crashed``, ``arrived``, ``time``, ``speed``, ``acceleration``, ``nearest_gap``
    (m, ``inf`` on an empty road), ``position`` (x, y in m), ``heading``, ``route``, ``route_progress``,
    ``route_length``, ``rewards``; ``collision_with`` after a collision; ``ssm`` with ``simulation.ssm=True``: SUMO's
    SSM device's ``minTTC``, ``maxDRAC`` and ``minPET`` over the episode so far (s, m/s^2, s; ``inf``/``0`` before
    any conflict is logged); ``expert_action`` with ``ego.control="simulator"``; ``hidden_vehicles``: vehicles within
    the sensing range that the observation does not show because they were occluded or missed (for analysis: a
    policy must not read it). After ``reset`` also
    ``simulator_seed`` (the seed SUMO or highway-env got, drawn from the reset seed). At the last step,
    ``episode_summary`` (:class:`~intersection_gym.episode_summary.EpisodeSummary` as a dict).

    ## Arguments

    ``gym.make("UnsignalisedIntersection-v0", config=None, render_mode=None, **overrides)``: ``config`` is an
    :class:`~intersection_gym.config.IntersectionConfig`, a nested mapping, or the name of a shipped scenario
    (``"default"``, ``"occluded"``, ``"occluded_dense"``) or path of a scenario file; ``overrides`` are section mappings
    (``traffic={"vehicles_per_hour": 600}``) or field names unique across sections (``ego_route="left"``,
    ``history_length=4``). Invalid values raise :class:`~intersection_gym.config.ConfigError`.
    ``reset(options=...)`` accepts the ``traffic`` section, ``ego_route`` and ``time_limit`` for one episode.
    ``render_mode="rgb_array"`` returns a 400x400 top-down picture of the whole road (the ego from its insertion).

    ## Version History

    * v0: initial version (SUMO 1.28 through libsumo; highway-env 1.12 backend). Later additions leave the default
      config's episodes bit-identical: partial observability (``observation.perception_range``, ``occlusion``,
      ``noise``, ``dropout``, ``speed_scale``), mixed drivers (``traffic.drivers``), named scenarios,
      ``info["hidden_vehicles"]``, and the populated start (``traffic.initial_road``). ``ego.control="sumo"`` is
      now ``"simulator"`` (the old name is still accepted, with a ``DeprecationWarning``).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 2}

    def __init__(self, config: IntersectionConfig | Mapping[str, Any] | str | os.PathLike | None = None,
                 render_mode: str | None = None,
                 **overrides: Any) -> None:
        self.config = IntersectionConfig.coerce(config).updated(overrides)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ConfigError(f"render_mode = {render_mode!r} is not supported; expected None or 'rgb_array'")
        self.render_mode = render_mode
        self.metadata = {**self.metadata, "render_fps": 1.0 / self.config.simulation.decision_period}
        self._accelerations = action_accelerations(self.config.action)
        # decisions in one second: the episode summary asks whether a collision partner was detected 1 s before
        self._decisions_per_second = max(1, int(round(1.0 / self.config.simulation.decision_period)))
        self.action_space = action_space(self.config.action)
        self._backend = make_backend(self.config)
        self._observer = ObservationBuilder(self.config, self._backend.geometry)
        history = self.config.observation.history_length
        self.observation_space = env_observation_space(self.config)
        self._history: deque[np.ndarray] = deque(maxlen=history)
        self._renderer = None
        self._snapshot: WorldSnapshot | None = None
        self._episode_config = self.config
        self._recorder: EpisodeRecorder | None = None
        self._done = True
        # What a failure message needs to name the episode: its reset seed (or the last one given and how many
        # unseeded resets followed it), the simulator seed, the route and the decision step.
        self._last_seed: int | None = None
        self._resets_since_seed = 0
        self._episode_context: dict[str, Any] = {}

    @property
    def feature_names(self) -> tuple[str, ...]:
        """Names of the observation's feature columns."""
        return FEATURES

    # -- for analysis and rendering: privileged, a policy must not read these -----------------------------------
    @property
    def snapshot(self) -> WorldSnapshot | None:
        """The true world after the last ``reset``/``step`` (every vehicle, hidden or not); ``None`` before reset."""
        return self._snapshot

    @property
    def geometry(self):
        """The backend's :class:`~intersection_gym.geometry.IntersectionGeometry`."""
        return self._backend.geometry

    @property
    def buildings(self) -> tuple:
        """The corner buildings of ``observation.occlusion`` (:class:`~intersection_gym.visibility.Box`), or ``()``."""
        return () if self._observer.sensor is None else self._observer.sensor.buildings

    def detected_ids(self) -> set[str]:
        """Ids of the vehicles the ego's sensors detected at the last ``reset``/``step``."""
        return self._observer.detected_ids()

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        if self._backend is None:
            raise RuntimeError("reset() called on a closed env; create a new one")
        self._done = True  # until the backend has delivered the first snapshot (also if the options are refused)
        self._episode_config = self._config_for_episode(options)  # before seeding: refused options change nothing
        super().reset(seed=seed)
        route = self._episode_config.scenario.ego_route
        if route == "random":
            route = ROUTES[int(self.np_random.integers(len(ROUTES)))]
        simulator_seed = int(self.np_random.integers(0, 2**31 - 1))
        if seed is not None:
            self._last_seed, self._resets_since_seed = seed, 0
        else:
            self._resets_since_seed += 1
        self._episode_context = {"seed": seed, "simulator_seed": simulator_seed, "route": route, "decision": 0}
        try:
            self._snapshot = self._backend.reset(self._episode_config, simulator_seed, route)
            self._observer.reset(simulator_seed)
            observation = self._observer.build(self._snapshot)
        except Exception as error:
            raise self._failure("reset", error) from error
        self._recorder = EpisodeRecorder(route=route, memory=self._decisions_per_second + 1)
        self._recorder.record_detections(self._observer.detected)
        self._done = False
        self._history.clear()
        self._history.extend([observation] * self._history.maxlen)
        info = self._info(self._snapshot, nearest_gap(self._snapshot), rewards=None)
        info["simulator_seed"] = simulator_seed
        return self._observation(), info

    def step(self, action):
        if self._backend is None:
            raise RuntimeError("step() called on a closed env; create a new one")
        if self._done:
            raise RuntimeError("step() called after the episode ended (or before reset()); call reset() first")
        # the common case (a Python or numpy integer in range) without Discrete.contains' conversions
        in_range = isinstance(action, (int, np.integer)) and 0 <= action < self.action_space.n
        is_bool = isinstance(action, (bool, np.bool_)) or getattr(action, "dtype", None) == np.bool_
        if is_bool or not (in_range or self.action_space.contains(action)):  # True is an int to Python, not an action
            raise ValueError(f"action = {action!r} is invalid; expected an integer in [0, {self.action_space.n - 1}] "
                             f"({', '.join(f'{i}={a:+.1f} m/s^2' for i, a in enumerate(self._accelerations))})")
        config = self._episode_config
        command = None if config.ego.control == "simulator" else float(self._accelerations[int(action)])
        speed_before = self._snapshot.ego.speed
        self._episode_context["decision"] += 1
        try:
            snapshot = self._backend.step(command)
            observation = self._observer.build(snapshot)
        except Exception as error:
            self._done = True
            raise self._failure("step", error) from error
        self._snapshot = snapshot
        gap = nearest_gap(snapshot)
        rewards = reward_terms(snapshot.crashed, snapshot.arrived, snapshot.ego.speed, gap, config)
        reward = float(sum(rewards.values()))
        terminated = snapshot.crashed or snapshot.arrived
        truncated = (not terminated) and snapshot.time >= config.scenario.time_limit - 1e-9
        self._recorder.record(reward, snapshot.ego.speed, snapshot.ego.acceleration, gap)
        self._recorder.record_detections(self._observer.detected)
        self._history.append(observation)
        info = self._info(snapshot, gap, rewards)
        if config.ego.control == "simulator":
            mean_accel = (snapshot.ego.speed - speed_before) / config.simulation.decision_period
            info["expert_action"] = int(discretise_acceleration(mean_accel, config.action))
        if terminated or truncated:
            self._done = True
            summary = self._recorder.summary(snapshot.crashed, snapshot.arrived, snapshot.time,
                                             collision_with=snapshot.collision_with)
            info["episode_summary"] = summary.to_dict()
        return self._observation(), reward, terminated, truncated, info

    def render(self) -> np.ndarray | None:
        if self._backend is None:
            raise RuntimeError("render() called on a closed env; create a new one")
        if self.render_mode is None:
            gym.logger.warn("render() called without render_mode; create the env with render_mode='rgb_array'")
            return None
        if self._snapshot is None:
            raise RuntimeError("render() called before reset()")
        if self._renderer is None:
            from intersection_gym.rendering import TopDownRenderer

            self._renderer = TopDownRenderer(self._backend.geometry, buildings=self.buildings,
                                             sensing_range=self.config.observation.perception_range)
        partial = self._observer.sensor is not None or self.config.observation.perception_range is not None
        return self._renderer.render(self._snapshot, self.detected_ids() if partial else None)

    def close(self) -> None:
        self._done = True
        if getattr(self, "_backend", None) is not None:
            self._backend.close()
            self._backend = None
        super().close()

    # -- internals --------------------------------------------------------------------------------------------
    def _failure(self, during: str, error: Exception) -> SimulatorError:
        """``error`` from the backend (or a non-finite snapshot it returned) with the episode's context."""
        from intersection_gym import ENV_ID

        env_id = self.spec.id if self.spec is not None else ENV_ID
        backend = f"backend {self.config.simulation.backend!r}, {self._backend.description}"
        c = self._episode_context
        if c["seed"] is not None:
            seeded = f"reset(seed={c['seed']})"
        elif self._last_seed is not None:
            seeded = (f"reset() without a seed, unseeded reset no. {self._resets_since_seed} after "
                      f"reset(seed={self._last_seed})")
        else:
            seeded = "reset() without a seed (the env was never seeded)"
        where = "in reset()" if during == "reset" else f"in step() at decision {c['decision']}"
        message = (f"{env_id} ({backend}): the simulator failed {where} of the episode of {seeded}, simulator seed "
                   f"{c['simulator_seed']}, route {c['route']!r}; the episode is over, reset() starts a fresh "
                   f"simulation. Cause: {type(error).__name__}: {error}")
        return SimulatorError(message, env_id=env_id, backend=self._backend.description, during=during,
                              decision=c["decision"], seed=c["seed"], simulator_seed=c["simulator_seed"],
                              route=c["route"])

    def _observation(self) -> np.ndarray:
        if self._history.maxlen == 1:
            return self._history[0]
        return np.stack(self._history)

    def _config_for_episode(self, options: dict[str, Any] | None) -> IntersectionConfig:
        if not options:
            return self.config
        if not isinstance(options, Mapping):
            raise ConfigError(f"reset options = {options!r}; expected a mapping")
        allowed = RESET_OPTION_SECTIONS | RESET_OPTION_FIELDS
        for key in options:
            if key not in allowed:
                raise ConfigError(f"reset option {key!r} cannot change per episode; allowed: {sorted(allowed)} "
                                  "(set other keys when creating the env)")
        return self.config.updated(options)

    def _info(self, snapshot: WorldSnapshot, gap: float, rewards: dict[str, float] | None) -> dict[str, Any]:
        ego = snapshot.ego
        info: dict[str, Any] = {
            "is_success": bool(snapshot.arrived and not snapshot.crashed),
            "crashed": bool(snapshot.crashed), "arrived": bool(snapshot.arrived), "time": float(snapshot.time),
            "speed": float(ego.speed), "acceleration": float(ego.acceleration), "nearest_gap": gap,
            "position": ego.position.copy(), "heading": float(ego.heading), "route": ego.route,
            "route_progress": float(ego.route_progress), "route_length": float(ego.route_length),
            "rewards": rewards or {"collision": 0.0, "efficiency": 0.0, "distance": 0.0, "arrival": 0.0},
            "hidden_vehicles": self._observer.hidden,
        }
        if snapshot.crashed:
            info["collision_with"] = snapshot.collision_with
        if snapshot.ssm:
            info["ssm"] = dict(snapshot.ssm)
        return info
