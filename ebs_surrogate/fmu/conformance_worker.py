"""Worker processes of the conformance suite: one episode or one memory measurement per call.

A crashed or hung FMU takes only its worker down; :class:`Worker` starts a new one.
"""

from __future__ import annotations

import contextlib
import gc
import multiprocessing as mp
import traceback
from collections.abc import Callable
from typing import Any

import numpy as np

from .conformance_episodes import (
    Episode,
    Run,
    episode_clock,
    episode_pair,
    episode_random,
    episode_reset,
    episode_state,
)
from .conformance_host import FatalStop, FmuInfo, Instance
from .conformance_illegal import episode_illegal

__all__ = ["run_episode", "memory_per_cycle", "Worker"]


_EPISODES: dict[str, Callable[[Run, int], None]] = {
    "random": episode_random, "state": episode_state, "clock": episode_clock,
    "reset": episode_reset, "pair": episode_pair, "illegal": episode_illegal,
}


def run_episode(info: FmuInfo, other: FmuInfo | None, kind: str, seed: int,
                n_steps: int = 400) -> Episode:
    """Run one episode in this process (the worker calls this)."""
    ep = Episode(kind)
    run = Run(info, np.random.default_rng(seed), ep, other)
    try:
        _EPISODES[kind](run, n_steps)
    except FatalStop as exc:
        ep.fail("fatal", str(exc))
        ep.fatal = True
        return ep  # the FMU's instances must not be called again, not even freed
    except Exception:
        ep.fail("host_exception", traceback.format_exc(limit=3).strip().splitlines()[-1])
    run.close()
    return ep


def memory_per_cycle(info: FmuInfo, cycles: int) -> tuple[float, float]:
    """Memory growth per instantiate/initialize/step/terminate/free cycle, in kB.

    Returns (Python heap growth measured with ``tracemalloc``, RSS growth).  One instance stays
    alive meanwhile, so the FMU's shared library is not unloaded and reloaded every cycle.
    """
    import tracemalloc

    def cycle() -> None:
        inst = Instance(info, "cycle")
        inst.start()
        inst.call("doStep", 0.0, info.ts)
        inst.close()

    keeper = Instance(info, "keeper")
    try:
        for _ in range(min(30, cycles)):
            cycle()
        gc.collect()
        rss0 = _rss_kb()
        for _ in range(cycles):
            cycle()
        gc.collect()
        rss = (_rss_kb() - rss0) / cycles
        tracemalloc.start()  # a second pass: tracing costs memory itself
        heap0 = tracemalloc.get_traced_memory()[0]
        for _ in range(cycles):
            cycle()
        gc.collect()
        heap = (tracemalloc.get_traced_memory()[0] - heap0) / 1024 / cycles
        tracemalloc.stop()
    except FatalStop:
        # fmi2Fatal of a cycle's instance corrupts every instance (FMI 2.0.5, 2.1.3): the
        # keeper is not terminated or freed either
        keeper.alive = False
        raise
    finally:
        keeper.close()
    return heap, rss


def _rss_kb() -> int:
    with open("/proc/self/status", encoding="ascii") as fh:
        for line in fh:
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    return 0


# -- the worker processes -------------------------------------------------------------------------


def _worker(conn: Any, info: FmuInfo, other: FmuInfo | None) -> None:
    import os
    import sys
    import warnings

    # What an FMU prints (C printf or Python print) goes to stderr: the standard output is the
    # report's, and a chatty FMU would bury it (or a `> report.txt`) under its lines.
    sys.stdout.flush()
    os.dup2(2, 1)
    conn.send(("ready", None))  # started: from here on --timeout measures the FMU's episodes
    # numpy inside a pythonfmu FMU warns on overflow into this (the host's) stderr.
    warnings.simplefilter("ignore", RuntimeWarning)
    while True:
        task = conn.recv()
        if task is None:
            break
        if task[0] == "memory":
            try:
                conn.send(("memory", memory_per_cycle(info, int(task[1]))))
            except FatalStop as exc:  # the FMU's instances must not be called again
                conn.send(("memory", f"fatal: {exc}"))
                break
            except Exception:  # e.g. an instantiation the FMU refuses: a finding, no traceback
                conn.send(("memory", "host_exception: "
                           + traceback.format_exc(limit=3).strip().splitlines()[-1]))
            continue
        kind, seed, n_steps = task
        ep = run_episode(info, other, kind, seed, n_steps)
        conn.send(("episode", ep))
    conn.close()


#: Seconds a worker process may take to start (spawn, imports) before its first task.
STARTUP_TIMEOUT = 120.0


class Worker:
    """A worker process that runs the tasks of one FMU (and its partner)."""

    def __init__(self, info: FmuInfo, other: FmuInfo | None) -> None:
        ctx = mp.get_context("spawn")
        self.conn, child = ctx.Pipe()
        self.proc = ctx.Process(target=_worker, args=(child, info, other), daemon=True)
        self.proc.start()
        child.close()
        self.started = False

    def ask(self, task: Any, timeout: float) -> tuple[str, Any]:
        """Send a task; return ('ok', answer), ('hang', None) or ('crash', exitcode).

        ``timeout`` counts from the task's start: the process's own start-up (up to
        :data:`STARTUP_TIMEOUT`) is waited for first, so that a short ``--timeout`` does not
        count a slow start of Python as a hang of the FMU.
        """
        try:
            if not self.started:
                if not self.conn.poll(STARTUP_TIMEOUT):
                    self.kill()
                    return "hang", None
                self.conn.recv()
                self.started = True
            self.conn.send(task)
            if not self.conn.poll(timeout):
                self.kill()
                return "hang", None
            return "ok", self.conn.recv()[1]
        except (EOFError, OSError, BrokenPipeError):
            self.proc.join(5)
            return "crash", self.proc.exitcode

    def kill(self) -> None:
        """Kill the process (if it still runs) and wait up to 5 s for it."""
        if self.proc.is_alive():
            self.proc.kill()
        self.proc.join(5)

    def stop(self) -> int | None:
        """Ask the process to finish, kill it if it has not within 30 s; its exit code."""
        with contextlib.suppress(Exception):
            self.conn.send(None)
        self.proc.join(30)
        if self.proc.is_alive():
            self.kill()
        return self.proc.exitcode
