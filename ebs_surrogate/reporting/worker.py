"""Run one function in a worker process while the caller goes on (the demo's steps 2 and 3).

:class:`Beside` starts ``fn(*args)`` in a fresh (``spawn``) Python process and hands back its
result when asked.  Where no worker can be started or it dies without an answer (a platform
without process support, a script that starts the demo without an ``if __name__ ==
"__main__":`` guard, a worker killed for memory), the function runs in the caller's process
instead: the result is the same, only later.  An exception raised by ``fn`` in the worker is
raised again by :meth:`Beside.result`.
"""

from __future__ import annotations

import multiprocessing
import pickle
from collections.abc import Callable
from multiprocessing.connection import Connection
from types import TracebackType
from typing import Any, Generic, TypeVar

__all__ = ["Beside"]

T = TypeVar("T")


def _serve(conn: Connection, fn: Callable[..., Any], args: tuple[Any, ...]) -> None:
    """The worker's body: send ``(True, fn(*args))``, or ``(False, the exception)``."""
    try:
        answer: tuple[bool, Any] = (True, fn(*args))
    except BaseException as exc:  # handed to the caller, which raises it
        answer = (False, exc)
    try:
        conn.send(answer)
    except (pickle.PicklingError, TypeError, AttributeError):  # an exception pickle refuses
        conn.send((False, RuntimeError(f"{type(answer[1]).__name__}: {answer[1]}")))
    finally:
        conn.close()


class Beside(Generic[T]):
    """``fn(*args)`` in a worker process, as a context manager.

    Parameters
    ----------
    fn : callable
        A module-level function (the worker imports it by name).
    *args
        Its arguments; they and the result travel between the processes by pickle, which here
        carries only the package's own objects, never a file a user hands in.
    enabled : bool
        False runs ``fn`` in the caller's process (when :meth:`result` is called).

    Notes
    -----
    A ``spawn`` worker imports the caller's main script again (as Python's
    :mod:`multiprocessing` does on every platform with ``spawn``), so a script that starts
    one must keep its work under ``if __name__ == "__main__":``; the ``ebs-surrogate``
    command does.

    Examples
    --------
    >>> with Beside(sum, [1, 2, 3]) as job:  # doctest: +SKIP
    ...     other_work()
    ...     total = job.result()
    """

    def __init__(self, fn: Callable[..., T], *args: Any, enabled: bool = True) -> None:
        self._fn, self._args, self._enabled = fn, args, enabled
        self._proc: Any = None
        self._conn: Connection | None = None

    def __enter__(self) -> Beside[T]:
        if not self._enabled:
            return self
        ctx = multiprocessing.get_context("spawn")
        try:
            recv, send = ctx.Pipe(duplex=False)
            proc = ctx.Process(target=_serve, args=(send, self._fn, self._args), daemon=True)
            proc.start()
        except (OSError, RuntimeError, NotImplementedError, pickle.PicklingError):
            return self  # no worker: result() runs the function here
        send.close()  # the worker holds the only writing end: its exit ends recv()
        self._proc, self._conn = proc, recv
        return self

    def result(self) -> T:
        """The function's result (waits for the worker); raises what the function raised."""
        if self._conn is not None:
            try:
                ok, value = self._conn.recv()
            except (EOFError, OSError, pickle.UnpicklingError):  # ended without an answer
                ok, value = None, None
            finally:
                self._stop()
            if ok is True:
                return value
            if ok is False:
                raise value
        return self._fn(*self._args)

    def _stop(self) -> None:
        if self._conn is not None:
            self._conn.close()
            self._conn = None
        if self._proc is not None:
            self._proc.join(timeout=5)
            if self._proc.is_alive():
                self._proc.terminate()
                self._proc.join()
            self._proc = None

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        if self._proc is not None and exc_type is not None:
            self._proc.terminate()  # the caller failed: the worker's answer is not wanted
        self._stop()
