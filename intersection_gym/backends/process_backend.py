"""Runs a backend in a worker process, so that a second SUMO-backed env in one process gets its own libsumo.

The worker is started with the ``spawn`` method (no inherited simulator or torch state) and serves one call at a
time over a pipe; snapshots are small numpy arrays, so one round trip per decision costs tens of microseconds.
An exception in the worker is re-raised here as :class:`BackendError` with the worker's traceback; a worker that
died raises :class:`BackendError` too.

Recovery: ``reset`` starts a new worker when the old one is dead (killed, crashed) or when an earlier call never
got its reply (interrupted, e.g. by ``KeyboardInterrupt``: the late reply would otherwise answer the next call).
Each worker's temporary files live in a directory this side creates and removes, so a killed worker leaves none;
a backend garbage-collected without ``close()`` ends its worker and removes the directory too.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import shutil
import tempfile
import traceback
import weakref
from typing import Any, NoReturn

from intersection_gym.backends.base import COPY_REFUSED, Backend, BackendError
from intersection_gym.config import IntersectionConfig
from intersection_gym.snapshot import WorldSnapshot


def _serve(connection: Any, backend_class: type[Backend], config: IntersectionConfig, tmpdir: str) -> None:
    tempfile.tempdir = tmpdir  # the backend's temporary files go where the parent can remove them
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
        shutil.rmtree(tmpdir, ignore_errors=True)


def _stop_worker(owner: int, process: mp.process.BaseProcess, connection: Any, tmpdir: str) -> None:
    """End a worker (it exits by itself after ``close`` or at the end of the pipe) and remove its files; in a
    process forked from ``owner`` (the worker's parent) nothing: the worker is not its child."""
    if os.getpid() != owner:
        return
    connection.close()
    process.join(timeout=5)
    if process.is_alive():
        process.kill()
        process.join()
    process.close()  # its sentinel file descriptor
    shutil.rmtree(tmpdir, ignore_errors=True)


class ProcessBackend(Backend):
    """``backend_class(config)`` living in a worker process; same methods, same results."""

    def __init__(self, backend_class: type[Backend], config: IntersectionConfig) -> None:
        self._backend_class, self._config = backend_class, config
        self._closed = False
        self._process: mp.process.BaseProcess | None = None
        self._start()

    @property
    def description(self) -> str:
        return f"{self._backend_class.__name__} in worker process {self._pid}"

    def reset(self, config: IntersectionConfig, seed: int, route: str) -> WorldSnapshot:
        if self._closed:
            raise BackendError("'reset' called on a closed backend")
        if self._process is None or self._in_flight is not None or not self._process.is_alive():
            self._stop()
            self._start()
        return self._call("reset", config, seed, route)

    def step(self, acceleration: float | None) -> WorldSnapshot:
        if self._in_flight is not None:
            raise BackendError(f"an earlier {self._in_flight!r} call to the backend worker (pid {self._pid}) "
                               "got no reply (interrupted?); call reset(), which starts a new worker")
        return self._call("step", acceleration)

    def close(self) -> None:
        if self._closed:
            return
        try:
            if self._process is not None and self._process.is_alive() and self._in_flight is None:
                self._call("close")
        except BackendError:
            pass
        finally:
            self._closed = True
            self._stop()

    def __getstate__(self) -> NoReturn:
        raise TypeError(COPY_REFUSED)  # the worker process and its pipe cannot be copied

    # -- internals --------------------------------------------------------------------------------------------
    def _start(self) -> None:
        context = mp.get_context("spawn")
        self._tmpdir = tempfile.mkdtemp(prefix="intersection_gym_worker_")
        self._connection, child = context.Pipe()
        self._process = context.Process(target=_serve, args=(child, self._backend_class, self._config, self._tmpdir),
                                        daemon=True, name=f"intersection_gym-{self._backend_class.__name__}")
        try:
            self._process.start()
        except BaseException:
            self._connection.close()
            child.close()
            shutil.rmtree(self._tmpdir, ignore_errors=True)
            self._process = None
            raise
        self._pid = self._process.pid
        child.close()
        # on _stop(), or when this backend is garbage-collected without close(): not keeping it alive
        self._stop_this_worker = weakref.finalize(self, _stop_worker, os.getpid(), self._process, self._connection,
                                                  self._tmpdir)
        self._in_flight: str | None = "start"
        try:
            self.geometry = self._receive("start")
        except BaseException:
            self._stop()
            raise

    def _stop(self) -> None:
        """End the worker and remove its files (see :func:`_stop_worker`)."""
        if self._process is None:
            return
        self._stop_this_worker()
        self._process = None

    def _receive(self, method: str) -> Any:
        try:
            status, value = self._connection.recv()
        except (EOFError, OSError) as error:
            self._process.join(timeout=5)
            hint = ""
            if method == "start":
                hint = (" (a worker is started with multiprocessing's 'spawn', which re-imports the main script: "
                        "protect a script's top-level code with `if __name__ == \"__main__\":`)")
            raise BackendError(f"the backend worker process (pid {self._pid}) died during {method!r}; "
                               f"exit code {self._process.exitcode}{hint}") from error
        self._in_flight = None
        if status == "error":
            raise BackendError(f"the backend worker failed during {method!r}: {value}")
        return value

    def _call(self, method: str, *args: Any) -> Any:
        if self._closed:
            raise BackendError(f"{method!r} called on a closed backend")
        self._in_flight = method
        try:
            self._connection.send((method, args))
        except (BrokenPipeError, OSError) as error:
            raise BackendError(f"the backend worker process (pid {self._pid}) is gone") from error
        return self._receive(method)
