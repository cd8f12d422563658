"""The contract every simulator backend fulfils: scenario in, world snapshots out."""

from __future__ import annotations

from abc import ABC, abstractmethod

from intersection_gym.config import IntersectionConfig
from intersection_gym.geometry import IntersectionGeometry
from intersection_gym.snapshot import WorldSnapshot

# What a SUMO-backed backend says to copy / pickle (the simulation is not in the Python object).
COPY_REFUSED = ("a SUMO-backed env cannot be copied or pickled: its simulation lives in libsumo (or a worker "
                "process), not in the Python object; make another with gym.make(ENV_ID, "
                "config=env.unwrapped.config), and pickle the config if needed")


class BackendError(RuntimeError):
    """The simulator failed or cannot do what was asked."""


class SimulatorError(BackendError):
    """The simulator failed during an episode's ``reset`` or ``step``; raised by the env with the context.

    The message names the env id, the backend, the call and decision step, the ``reset`` seed and the simulator
    seed of the episode, then the original error (also chained as ``__cause__``). The same facts are attributes
    (``env_id``, ``backend``, ``during``, ``decision``, ``seed``, ``simulator_seed``, ``route``) for code that
    handles the failure, e.g. a training loop that logs it and resets. The episode is over: ``step`` raises until
    ``reset()``, which starts a fresh simulation (SUMO reloads; a dead worker process is restarted).
    """

    def __init__(self, message: str, **context: object) -> None:
        super().__init__(message)
        for name, value in context.items():  # plain attributes: the exception pickles (vector-env workers)
            setattr(self, name, value)


class Backend(ABC):
    """A simulator behind the env. The env calls ``reset`` once per episode, then ``step`` once per decision.

    :ivar geometry: the intersection's dimensions, fixed for the backend's lifetime.
    """

    geometry: IntersectionGeometry

    @property
    def description(self) -> str:
        """Which simulator runs where, for error messages."""
        return f"{type(self).__name__} in this process"

    @abstractmethod
    def reset(self, config: IntersectionConfig, seed: int, route: str) -> WorldSnapshot:
        """Start an episode of ``config`` whose randomness is fixed by ``seed``, the ego on ``route``; return the
        first snapshot (time 0, the ego just inserted)."""

    @abstractmethod
    def step(self, acceleration: float | None) -> WorldSnapshot:
        """Advance one decision period with the ego commanded to ``acceleration`` (m/s^2, applied within its
        physical limits), or driven by the simulator's own driver model when ``None``. Stops early at a
        collision or arrival of the ego."""

    @abstractmethod
    def close(self) -> None:
        """Release the simulator. Safe to call twice."""
