"""Runs a backend in a worker process, so that a second SUMO-backed env in one process gets its own libsumo.

The worker is started with the ``spawn`` method (no inherited simulator or torch state) and serves one call at a
time over a pipe; snapshots are small numpy arrays, so one round trip per decision costs tens of microseconds.
An exception in the worker is re-raised here as :class:`BackendError` with the worker's traceback; a worker that
died raises :class:`BackendError` too.
"""

from __future__ import annotations

import multiprocessing as mp
import traceback
from typing import Any

from intersection_gym.backends.base import Backend, BackendError
from intersection_gym.config import IntersectionConfig
from intersection_gym.snapshot import WorldSnapshot


def _serve(connection: Any, backend_class: type[Backend], config: IntersectionConfig) -> None:
    backend = None
    try:
        backend = backend_class(config)
        connection.send(("ok", backend.geometry))
        while True:
            method, args = connection.recv()
            try:
                connection.send(("ok", getattr(backend, method)(*args)))
            except Exception as error:  # noqa: BLE001 - forwarded to the caller with its traceback
                connection.send(("error", f"{type(error).__name__}: {error}\n{traceback.format_exc()}"))
            if method == "close":
                return
    except (EOFError, KeyboardInterrupt):
        return
    except Exception as error:  # noqa: BLE001
        connection.send(("error", f"{type(error).__name__}: {error}\n{traceback.format_exc()}"))
    finally:
        if backend is not None:
            backend.close()


class ProcessBackend(Backend):
    """``backend_class(config)`` living in a worker process; same methods, same results."""

    def __init__(self, backend_class: type[Backend], config: IntersectionConfig) -> None:
        context = mp.get_context("spawn")
        self._connection, child = context.Pipe()
        self._process = context.Process(target=_serve, args=(child, backend_class, config), daemon=True,
                                        name=f"intersection_gym-{backend_class.__name__}")
        self._process.start()
        child.close()
        self._closed = False
        self.geometry = self._receive("start")

    def _receive(self, method: str) -> Any:
        try:
            status, value = self._connection.recv()
        except (EOFError, OSError) as error:
            self._process.join(timeout=5)
            hint = ""
            if method == "start":
                hint = (" (a worker is started with multiprocessing's 'spawn', which re-imports the main script: "
                        "protect a script's top-level code with `if __name__ == \"__main__\":`)")
            raise BackendError(f"the backend worker process (pid {self._process.pid}) died during {method!r}; "
                               f"exit code {self._process.exitcode}{hint}") from error
        if status == "error":
            raise BackendError(f"the backend worker failed during {method!r}: {value}")
        return value

    def _call(self, method: str, *args: Any) -> Any:
        if self._closed:
            raise BackendError(f"{method!r} called on a closed backend")
        try:
            self._connection.send((method, args))
        except (BrokenPipeError, OSError) as error:
            raise BackendError(f"the backend worker process (pid {self._process.pid}) is gone") from error
        return self._receive(method)

    def reset(self, config: IntersectionConfig, seed: int, route: str) -> WorldSnapshot:
        return self._call("reset", config, seed, route)

    def step(self, acceleration: float | None) -> WorldSnapshot:
        return self._call("step", acceleration)

    def close(self) -> None:
        if self._closed:
            return
        try:
            if self._process.is_alive():
                self._call("close")
        except BackendError:
            pass
        finally:
            self._closed = True
            self._connection.close()
            self._process.join(timeout=5)
            if self._process.is_alive():
                self._process.kill()
                self._process.join()
