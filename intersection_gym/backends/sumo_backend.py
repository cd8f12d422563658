"""The SUMO backend, driven in-process through ``libsumo``.

``libsumo`` holds ONE simulation per process: a second ``start`` silently replaces the first. This module
therefore keeps a process-wide claim; constructing a second live :class:`SumoBackend` in the same process raises
:class:`LibsumoInUseError` (the env then falls back to a worker process, see ``simulation.isolation``). A backend
that is garbage-collected without ``close()`` (an env dropped in a notebook) releases the claim and its files as
``close()`` would.

Per episode: ``load()`` the network and route file with the episode's seed (milliseconds, unlike a fresh
``start``); with ``traffic.initial_road = "populated"`` add the vehicles of
:mod:`~intersection_gym.backends.sumo_populated_road`, which SUMO inserts at the first simulator step; run
``traffic.warmup`` seconds of background traffic (that first step included, so a populated road gets at least one
step), insert the ego at the start of the south arm, then advance ``decision_period / step_length`` simulator steps
per decision. Collisions are SUMO's own (``--collision.check-junctions``, contact at zero gap, ``warn`` so the
ego's final pose remains).

A ``load()`` also shuts SUMO's XML parser (Xerces-C) down and starts it again, which rebuilds the parser's static
tables: about half of a ``load()``. Xerces counts its initialisations and shuts down at the last matching
termination only, so :func:`_hold_xml_parser` initialises it once more for the life of the process and every
``load()`` after that skips the rebuild (the same simulation, measured in docs/benchmarks.md).
"""

from __future__ import annotations

import ctypes
import math
import os
import shutil
import tempfile
import weakref
from pathlib import Path
from typing import NoReturn

import libsumo
import numpy as np

from intersection_gym.backends.base import COPY_REFUSED, Backend, BackendError
from intersection_gym.backends.sumo_demand import BACKGROUND_TYPE, EGO_TYPE, ego_route_id, write_routes
from intersection_gym.backends.sumo_network import network_geometry, network_path
from intersection_gym.backends.sumo_populated_road import PopulatedRoad, populated_road
from intersection_gym.config import IntersectionConfig, TrafficConfig
from intersection_gym.geometry import EGO_ENTRY_ARM, EGO_EXIT_ARM
from intersection_gym.snapshot import EgoState, Vehicles, WorldSnapshot

EGO_ID = "ego"
# setSpeedMode bits: 1 safe speed, 2 max accel, 4 max decel, 8 right of way, 16 red light, 32 disregard right of
# way inside the junction. 2+4+32: keep the physical limits, drop every safety and right-of-way check.
AGENT_SPEED_MODE = 38
MAX_INSERTION_WAIT = 60.0  # s of simulated time to wait for a free spot to insert the ego
_VARIABLES = [libsumo.VAR_POSITION, libsumo.VAR_ANGLE, libsumo.VAR_SPEED, libsumo.VAR_ACCELERATION,
              libsumo.VAR_SIGNALS, libsumo.VAR_LENGTH, libsumo.VAR_WIDTH]
# What each substep reads: who departed (to subscribe), who arrived, who collided.
_EVENTS = [libsumo.VAR_DEPARTED_VEHICLES_IDS, libsumo.VAR_ARRIVED_VEHICLES_IDS, libsumo.VAR_COLLIDING_VEHICLES_IDS]
# SSM device values readable over TraCI: the extreme of each measure over the episode so far; before any
# conflict is logged SUMO returns "" (reported as inf for TTC/PET, 0 for DRAC).
_SSM_MEASURES = {"minTTC": math.inf, "maxDRAC": 0.0, "minPET": math.inf}

_claim: tuple[int, int] | None = None  # (pid, id(session)) of the backend that owns this process's libsumo
_xml_parser_held: bool | None = None  # None: not tried yet in this process; then whether the hold took
# Xerces-C's XMLPlatformUtils::Initialize(const char* locale, const char* nlsHome, PanicHandler*, MemoryManager*),
# by the namespace of each release that SUMO's wheels have bundled or may bundle.
_XERCES_INITIALIZE = [f"_ZN11xercesc_{version}16XMLPlatformUtils10Initialize"
                      "EPKcS2_PNS_12PanicHandlerEPNS_13MemoryManagerE" for version in ("3_2", "3_3", "3_1")]


class LibsumoInUseError(BackendError):
    """This process's single libsumo simulation already belongs to another live env."""


class _Session:
    """What a :class:`SumoBackend` holds outside Python: the libsumo simulation, the claim, the working folder.
    Kept apart from the backend so that a finaliser can release it without keeping the backend alive."""

    def __init__(self, workdir: Path) -> None:
        self.workdir, self.started, self.claim = workdir, False, (os.getpid(), id(self))

    def release(self) -> None:
        global _claim
        if self.claim[0] != os.getpid():  # a forked child's copy: the simulation and files are its parent's
            return
        try:
            if self.started:
                self.started = False
                libsumo.close()
        finally:  # the claim and the files go even if libsumo fails to close
            if _claim == self.claim:
                _claim = None
            shutil.rmtree(self.workdir, ignore_errors=True)


def _hold_xml_parser() -> bool:
    """Initialise the Xerces-C library that this process's libsumo has loaded once more, and never terminate it,
    so that SUMO's terminate-and-initialise at each ``load()`` leaves its static tables in place (Xerces shuts down
    when terminations match initialisations). Best effort, once per process: where the library or its symbol is
    not found (another platform, a libsumo linked otherwise) nothing changes but the speed.

    :returns: whether the parser is now held
    """
    global _xml_parser_held
    if _xml_parser_held is None:
        _xml_parser_held = False
        try:
            with open("/proc/self/maps") as maps:  # the copy libsumo loaded, wherever its wheel put it
                paths = {line.split()[-1] for line in maps
                         if os.path.basename(line.split()[-1]).startswith("libxerces-c")}
        except OSError:
            return False
        for path in sorted(paths):
            try:
                library = ctypes.CDLL(path, mode=os.RTLD_NOLOAD | os.RTLD_LAZY)  # only a library already loaded
            except OSError:
                continue
            for name in _XERCES_INITIALIZE:
                initialize = getattr(library, name, None)
                if initialize is None:
                    continue
                initialize.argtypes = [ctypes.c_char_p, ctypes.c_char_p, ctypes.c_void_p, ctypes.c_void_p]
                initialize.restype = None
                initialize(b"en_US", None, None, None)  # Xerces's default locale (XMLUni::fgXercescDefaultLocale)
                _xml_parser_held = True
                return True
    return _xml_parser_held


def _heading(sumo_angle_deg: float) -> float:
    """SUMO angle (degrees clockwise from north) -> radians counter-clockwise from east."""
    return math.radians(90.0 - sumo_angle_deg)


class SumoBackend(Backend):
    """One SUMO simulation in this process. See the module docstring for the episode protocol."""

    def __init__(self, config: IntersectionConfig) -> None:
        global _claim
        if _claim is not None and _claim[0] == os.getpid():
            raise LibsumoInUseError(
                "libsumo runs one simulation per process and another SUMO-backed env in this process holds it; "
                "close that env first, or create this one with simulation.isolation='subprocess' (or 'auto')"
            )
        self._session = _Session(Path(tempfile.mkdtemp(prefix="intersection_gym_sumo_")))
        _claim = self._session.claim
        self._release = weakref.finalize(self, self._session.release)  # close() or garbage collection, once
        self._workdir = self._session.workdir
        self._routes_file = self._workdir / "scenario.rou.xml"
        self._routes_for: tuple | None = None
        self.config = config
        self.geometry = network_geometry(config.scenario.junction_type)
        self._route = "straight"
        self._route_length = 0.0
        self._t_insert = 0.0
        self._ego_values: dict = {}
        self._last_ssm: dict[str, float] = {}
        self._populated: tuple[TrafficConfig, PopulatedRoad] | None = None  # (the traffic it is for, its model)

    # -- episode protocol -------------------------------------------------------------------------------------
    def reset(self, config: IntersectionConfig, seed: int, route: str) -> WorldSnapshot:
        self.config, self._route = config, route
        self._load(seed)
        warmup_steps = int(round(config.traffic.warmup / config.simulation.step_length))
        if config.traffic.initial_road == "populated":
            self._populate(seed)
            warmup_steps -= 1  # the step that inserted them
        if warmup_steps > 0:  # one call runs them all (SUMO steps to the given time; 0 would mean one step)
            libsumo.simulationStep(round(libsumo.simulation.getTime() / config.simulation.step_length + warmup_steps)
                                   * config.simulation.step_length)
        self._insert_ego()
        return self._snapshot(crashed=False, arrived=False, collision_with=None)

    def step(self, acceleration: float | None) -> WorldSnapshot:
        dt = self.config.simulation.step_length
        max_speed = self.config.ego.max_speed
        crashed, arrived, other = False, False, None
        for _ in range(self.config.substeps):
            if acceleration is not None:  # from the ego's speed after the last substep (its subscription)
                speed = self._ego_values[libsumo.VAR_SPEED]
                libsumo.vehicle.setSpeed(EGO_ID, min(max(speed + acceleration * dt, 0.0), max_speed))
            libsumo.simulationStep()
            events = libsumo.simulation.getSubscriptionResults()  # one call for the three ID lists
            for vehicle in events[libsumo.VAR_DEPARTED_VEHICLES_IDS]:
                libsumo.vehicle.subscribe(vehicle, _VARIABLES)
            if EGO_ID in events[libsumo.VAR_COLLIDING_VEHICLES_IDS]:
                for collision in libsumo.simulation.getCollisions():
                    if EGO_ID in (collision.collider, collision.victim):
                        crashed = True
                        other = collision.victim if collision.collider == EGO_ID else collision.collider
            arrived = EGO_ID in events[libsumo.VAR_ARRIVED_VEHICLES_IDS]
            if crashed or arrived:
                break
            self._ego_values = libsumo.vehicle.getSubscriptionResults(EGO_ID)  # the ego's last state if it arrives
        return self._snapshot(crashed=crashed, arrived=arrived, collision_with=other)

    def close(self) -> None:
        self._release()

    def __getstate__(self) -> NoReturn:
        # a copy would share this process's one libsumo simulation with the original (and its claim and files)
        raise TypeError(COPY_REFUSED)

    # -- internals --------------------------------------------------------------------------------------------
    def _load(self, seed: int) -> None:
        config = self.config
        demand = (config.traffic, config.ego)  # frozen sections: equal sections, the same route file
        if demand != self._routes_for:
            write_routes(config, self._routes_file)
            self._routes_for = demand
        args = [
            "-n", str(network_path(config.scenario.junction_type)), "-r", str(self._routes_file),
            "--step-length", str(config.simulation.step_length), "--seed", str(seed),
            "--collision.check-junctions", "true", "--collision.action", "warn", "--collision.mingap-factor", "0",
            "--time-to-teleport", "-1", "--no-step-log", "true", "--no-warnings", "true",
            "--duration-log.disable", "true", "--default.action-step-length", str(config.simulation.step_length),
        ]
        if config.simulation.ssm:
            args += ["--device.ssm.explicit", EGO_ID, "--device.ssm.measures", "TTC DRAC PET",
                     "--device.ssm.file", str(self._workdir / "ssm.xml")]
        try:
            if self._session.started:
                libsumo.load(args)
            else:
                libsumo.start(["sumo", *args])
                self._session.started = True
                _hold_xml_parser()  # after start: libsumo has initialised Xerces, which is now surely loaded
        except libsumo.TraCIException as error:
            raise BackendError(f"SUMO could not load the scenario (seed={seed}): {error}") from error

    def _populate(self, seed: int) -> None:
        """Add the populated road's vehicles and take the simulator step that inserts them: downstream first, so
        that each one's ``departSpeed="max"`` is safe behind a leader already placed (SUMO refuses to insert a
        vehicle whose follower could not brake for it). One SUMO could not insert all the same is dropped, not left
        to appear later."""
        traffic = self.config.traffic
        if self._populated is None or self._populated[0] != traffic:  # the network is the backend's for life
            edges = [edge for edge in libsumo.edge.getIDList() if not edge.startswith(":")]
            model = populated_road(self.config, {edge: libsumo.lane.getLength(f"{edge}_0") for edge in edges},
                                   libsumo.lane.getMaxSpeed(f"{EGO_ENTRY_ARM}_in_0"), _junction_paths(edges))
            self._populated = (traffic, model)
        routes: set[tuple[str, ...]] = set()
        placed = self._populated[1].draw(seed)
        for vehicle in sorted(placed, key=lambda vehicle: -vehicle.position):
            route_id = f"{vehicle.edges[0]}>{vehicle.edges[-1]}"
            if vehicle.edges not in routes:  # a load() drops the routes added at run time: added per episode
                libsumo.route.add(route_id, list(vehicle.edges))
                routes.add(vehicle.edges)
            libsumo.vehicle.add(vehicle.id, route_id, typeID=BACKGROUND_TYPE, depart="now", departLane="first",
                                departPos=repr(vehicle.position), departSpeed="max")
        libsumo.simulationStep()
        pending = set(libsumo.simulation.getPendingVehicles())
        for vehicle in placed:
            if vehicle.id in pending:
                libsumo.vehicle.remove(vehicle.id)

    def _insert_ego(self) -> None:
        config = self.config
        libsumo.vehicle.add(EGO_ID, ego_route_id(self._route), typeID=EGO_TYPE, departLane="first",
                            departPos="base", departSpeed=f"{config.ego.initial_speed}",
                            arrivalPos=f"{config.scenario.exit_length}")
        if config.ego.control == "agent":
            libsumo.vehicle.setSpeedMode(EGO_ID, AGENT_SPEED_MODE)
        waited = 0.0
        while EGO_ID not in libsumo.simulation.getDepartedIDList():
            if waited > MAX_INSERTION_WAIT:
                raise BackendError(
                    f"the ego could not be inserted within {MAX_INSERTION_WAIT} s: its arm is jammed (traffic."
                    f"vehicles_per_hour = {config.traffic.vehicles_per_hour}; the same seed jams again: lower the "
                    "demand; docs/backends.md, 'Demand SUMO can take', lists the demands that jam)")
            libsumo.simulationStep()
            waited += config.simulation.step_length
        depart_pos = libsumo.vehicle.getLanePosition(EGO_ID)
        self._route_length = libsumo.simulation.getDistanceRoad(
            f"{EGO_ENTRY_ARM}_in", depart_pos, f"{EGO_EXIT_ARM[self._route]}_out", config.scenario.exit_length, True)
        self._t_insert = libsumo.simulation.getTime()
        # One subscription per vehicle (new ones as they depart): a third of the cost of a context subscription.
        for vehicle in libsumo.vehicle.getIDList():
            libsumo.vehicle.subscribe(vehicle, _VARIABLES)
        libsumo.vehicle.subscribe(EGO_ID, [*_VARIABLES, libsumo.VAR_DISTANCE])
        self._ego_values = libsumo.vehicle.getSubscriptionResults(EGO_ID)
        libsumo.simulation.subscribe(_EVENTS)  # a load() drops subscriptions: renewed every episode

    def _snapshot(self, crashed: bool, arrived: bool, collision_with: str | None) -> WorldSnapshot:
        time = libsumo.simulation.getTime() - self._t_insert
        others = libsumo.vehicle.getAllSubscriptionResults()
        ego_values = others.pop(EGO_ID, None)
        if ego_values:
            ego = self._ego_state(ego_values)
        else:  # the ego arrived and left the simulation during the last substep: its state one substep before,
            # the others' now (as the highway backend shows them at arrival)
            ego = self._ego_state(self._ego_values)
            ego.route_progress = ego.route_length
        ssm = {}
        if self.config.simulation.ssm:
            ssm = self._ssm() if ego_values else self._last_ssm
            self._last_ssm = ssm
        return WorldSnapshot(time=time, ego=ego, vehicles=_vehicles(others), crashed=crashed, arrived=arrived,
                             collision_with=collision_with, ssm=ssm)

    def _ssm(self) -> dict[str, float]:
        values = {}
        for measure, missing in _SSM_MEASURES.items():
            text = libsumo.vehicle.getParameter(EGO_ID, f"device.ssm.{measure}")
            values[measure] = float(text) if text not in ("", "NA") else missing
        return values

    def _ego_state(self, values: dict) -> EgoState:
        heading = _heading(values[libsumo.VAR_ANGLE])
        length = values[libsumo.VAR_LENGTH]
        front = np.asarray(values[libsumo.VAR_POSITION], dtype=np.float64)
        centre = front - 0.5 * length * np.array([math.cos(heading), math.sin(heading)])
        return EgoState(position=centre, heading=heading, speed=values[libsumo.VAR_SPEED],
                        acceleration=values[libsumo.VAR_ACCELERATION], length=length, width=values[libsumo.VAR_WIDTH],
                        route=self._route, route_progress=values[libsumo.VAR_DISTANCE],
                        route_length=self._route_length)


def _junction_paths(edges: list[str]) -> dict[tuple[str, str], tuple[float, float]]:
    """``(approach edge, exit edge) -> (length in m, lowest speed limit in m/s)`` of the internal lanes between them
    (a left turn's path has two, split at its internal junction), read from the loaded network."""
    paths = {}
    for edge in edges:
        for link in libsumo.lane.getLinks(f"{edge}_0"):
            exit_lane, via = link[0], link[4]
            length, limit = 0.0, math.inf
            while via:
                length, limit = length + libsumo.lane.getLength(via), min(limit, libsumo.lane.getMaxSpeed(via))
                via = next((next_link[4] for next_link in libsumo.lane.getLinks(via) if next_link[0] == exit_lane), "")
            paths[(edge, exit_lane.rsplit("_", 1)[0])] = (length, limit)
    return paths


def _vehicles(results: dict[str, dict]) -> Vehicles:
    if not results:
        return Vehicles.empty()
    ids = sorted(results)
    P, A, S, ACC, SIG, L, W = _VARIABLES
    records = [results[i] for i in ids]
    headings, centres, turns = [], [], []
    for r in records:  # plain floats: a handful of vehicles, faster than numpy
        heading = math.radians(90.0 - r[A])
        (x, y), half = r[P], 0.5 * r[L]
        headings.append(heading)
        centres.append((x - half * math.cos(heading), y - half * math.sin(heading)))  # SUMO gives the front
        turns.append(((r[SIG] & 2) > 0) - (r[SIG] & 1))  # bit 1 left blinker, bit 0 right
    return Vehicles(ids=ids, positions=np.array(centres), headings=np.array(headings),
                    speeds=np.array([r[S] for r in records]), accelerations=np.array([r[ACC] for r in records]),
                    lengths=np.array([r[L] for r in records], dtype=np.float64),
                    widths=np.array([r[W] for r in records], dtype=np.float64),
                    turn_signals=np.array(turns, dtype=np.int8))
