"""Run independent jobs over worker processes, yielding results as they finish.

Shared by ``prepare`` and ``sample``: biggest jobs first, one Polars thread per worker (the
workers already use every core), bad input comes back as the InputError instead of stopping
the other jobs, so the caller decides between failing and ``--skip-bad``; workers die with
the parent, however it ends.
"""

from __future__ import annotations

import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from contextlib import contextmanager
from multiprocessing import get_context
from typing import Any, TypeVar

from pipeline.errors import InputError

J = TypeVar("J")
#: Seconds between a worker's checks that its parent still lives.
PARENT_POLL_S = 0.5


def _die_with_parent(parent: int) -> None:
    """Worker initializer: a worker never outlives the command that started it (a kill -9 of the
    parent runs no cleanup, and an orphan would go on writing files). Linux kills it with the
    parent (PR_SET_PDEATHSIG); everywhere, a daemon thread exits it once it is reparented."""
    # Ctrl-C reaches the whole process group: the parent decides, a worker prints no traceback.
    # The worker was born with it blocked (_born_deaf); one pending since is dropped here.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if hasattr(signal, "pthread_sigmask"):
        signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})
    try:
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL)  # 1: PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass
    if os.getppid() != parent:  # the parent died before the prctl took effect
        os._exit(1)

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(PARENT_POLL_S)
        os._exit(1)

    threading.Thread(target=watch, daemon=True, name="die-with-parent").start()


@contextmanager
def _main_not_rerun() -> Iterator[None]:
    """Worker processes started inside the block do not run the caller's ``__main__`` again.

    A spawned worker re-runs the script that started it (as ``__mp_main__``) to find objects
    defined there; a script that calls ``starnet.prepare`` at its top level, without a main
    guard, would then prepare again in every worker. The jobs here are all this package's own
    functions and data, so the workers need nothing from the script: its file and spec are
    hidden while they start (spawn's start-up data then names no main module)."""
    main = sys.modules.get("__main__")
    if main is None:
        yield
        return
    saved = {key: main.__dict__[key] for key in ("__file__", "__spec__") if key in main.__dict__}
    main.__dict__.pop("__file__", None)
    main.__dict__["__spec__"] = None
    try:
        yield
    finally:
        main.__dict__.pop("__spec__", None)
        main.__dict__.update(saved)


@contextmanager
def _born_deaf() -> Iterator[None]:
    """Processes started inside the block are born with Ctrl-C blocked.

    A spawned worker spends its first moments importing, before its initializer can ignore
    Ctrl-C; a Ctrl-C to the process group then would print a KeyboardInterrupt traceback from
    inside that import. A blocked signal mask survives the spawn's exec, so the worker holds
    such a Ctrl-C pending until ``_die_with_parent`` drops it. Here it is held for the moment
    of the start and delivered when the block ends: the parent still sees every Ctrl-C."""
    if not hasattr(signal, "pthread_sigmask"):
        yield
        return
    old = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


def run_jobs(fn: Callable[[J], Any], jobs: list[J], workers: int | None, size: Callable[[J], int],
             ahead: int | None = None, inline: bool = True) -> Iterator[tuple[J, Any]]:
    """Yield (job, fn(job) or the InputError it raised) in completion order.

    ``ahead``: at most this many jobs submitted beyond the workers' (default: all at once), so
    results a slow consumer has not taken yet stay few. ``inline``: one worker (or one job) runs
    in this process; otherwise in a worker process beside it (the caller works on the results
    while the next job runs).
    """
    jobs = sorted(jobs, key=lambda j: -size(j))
    workers = workers or os.cpu_count() or 1
    if (inline and (workers <= 1 or len(jobs) <= 1)) or not jobs:
        for job in jobs:
            try:
                yield job, fn(job)
            except InputError as exc:
                yield job, exc
        return
    old = os.environ.get("POLARS_MAX_THREADS")
    os.environ["POLARS_MAX_THREADS"] = "1"
    pool = ProcessPoolExecutor(max_workers=min(workers, len(jobs)), mp_context=get_context("spawn"),
                               initializer=_die_with_parent, initargs=(os.getpid(),))
    waiting = list(jobs)
    limit = len(jobs) if ahead is None else min(workers, len(jobs)) + ahead
    pending: dict[Future, J] = {}
    try:
        while waiting or pending:
            while waiting and len(pending) < limit:
                job = waiting.pop(0)
                with _main_not_rerun(), _born_deaf():  # the pool starts its workers at the submits
                    pending[pool.submit(fn, job)] = job
            done, _ = wait(pending, return_when=FIRST_COMPLETED)
            for fut in done:
                job = pending.pop(fut)
                try:
                    yield job, fut.result()
                except InputError as exc:
                    yield job, exc
    except BaseException:
        # Interrupted or failed: the running jobs' results would be thrown away, so end them now
        # rather than wait for them (their outputs are temporaries, swept by the next run).
        for process in list(getattr(pool, "_processes", {}).values()):
            process.terminate()
        raise
    finally:
        pool.shutdown(wait=True, cancel_futures=True)
        if old is None:
            os.environ.pop("POLARS_MAX_THREADS", None)
        else:
            os.environ["POLARS_MAX_THREADS"] = old
