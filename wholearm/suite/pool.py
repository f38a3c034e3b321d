"""A local process pool with a progress bar, for suites of independent jobs.

``jobs == 1`` runs in this process. With more, a ``spawn`` pool of ``jobs`` processes runs
them (spawned, not forked: the parent may hold threads and Pinocchio state). Workers ignore
Ctrl-C while idle; while a job runs, the first Ctrl-C raises :class:`KeyboardInterrupt`
inside it (a simulation keeps its samples, as in ``wholearm simulate``). On Ctrl-C in the
parent, no further job starts, the running ones are interrupted, their results are still
handed to ``done``, and :class:`KeyboardInterrupt` is raised again; a result being handed
to ``done`` when the Ctrl-C comes is kept first (its run folder is written). SIGTERM in the parent
does the same, raising :class:`~wholearm.exceptions.Terminated` (a KeyboardInterrupt). A
worker whose parent is gone without stopping it (SIGKILL) exits within a second instead of
running on as an orphan.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import signal
import sys
from collections.abc import Callable, Iterable
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

_STOP = None  # the pool's stop event, in each worker


#: [s] how often a worker checks that its parent is still there
ORPHAN_POLL_S = 0.5


def _init_worker(stop) -> None:
    global _STOP
    _STOP = stop
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    import threading

    threading.Thread(target=_exit_when_orphaned, args=(os.getppid(),), daemon=True,
                     name="wholearm-orphan-watch").start()


def _exit_when_orphaned(parent: int) -> None:
    """Exit this worker once its parent process is gone (it is adopted: another ppid)."""
    import time

    while os.getppid() == parent:
        time.sleep(ORPHAN_POLL_S)
    os._exit(1)


def _call(fn, item):
    if _STOP is not None and _STOP.is_set():
        return _Skipped
    # a Ctrl-C after the job returned is dropped here: the parent sent it, and it is
    # stopping the pool; the result goes back to it
    return _interruptible(fn, item, sigterm=False)[0]


_NOTHING = object()


def _interruptible(fn, item, sigterm: bool):
    """``fn(item)`` with the first Ctrl-C raising :class:`KeyboardInterrupt` inside it.

    Returns:
        ``(result, late)``: ``late`` is the KeyboardInterrupt of a Ctrl-C that came after
        ``fn`` had returned, while the guard was being taken down; the result is kept (its
        run folder is written) and the caller raises ``late`` once it has handed it on.
    """
    from ..io import held_sigint

    out = _NOTHING
    try:
        with held_sigint(first_raises=True, sigterm=sigterm):
            out = fn(item)
    except KeyboardInterrupt as exc:
        if out is _NOTHING:
            raise
        return out, exc
    return out, None


class _Skipped:
    """Marks a job that a stopping pool did not start."""


class deferred_sigint:  # noqa: N801 - used as a context manager, like held_sigint
    """Record Ctrl-C inside the block instead of raising it (``.hit`` tells); main thread.

    A job uses it around the work that must finish once started (writing its folder,
    computing its row) and then reports that it was asked to stop.
    """

    def __enter__(self) -> deferred_sigint:
        import threading

        self.hit = False
        self._old = None
        if threading.current_thread() is threading.main_thread():
            self._old = signal.signal(signal.SIGINT, self._on)
        return self

    def _on(self, signum, frame) -> None:
        self.hit = True

    def __exit__(self, *exc) -> None:
        if self._old is not None:
            signal.signal(signal.SIGINT, self._old)


def progress_bar(total: int, label: str, enabled: bool | None):
    """A tqdm bar on stderr (by default only on a terminal)."""
    from tqdm import tqdm

    on = sys.stderr.isatty() if enabled is None else enabled
    return tqdm(total=total, desc=label, unit="scenario", disable=not on, file=sys.stderr,
                dynamic_ncols=True, smoothing=0.1)


def run_pool(fn: Callable, items: Iterable, jobs: int, done: Callable,
             progress: bool | None = None, label: str = "") -> int:
    """Run ``fn(item)`` for every item on ``jobs`` processes; ``done(result)`` in this one.

    ``fn`` must be a module-level function (it is pickled). ``done`` sees each result as it
    comes, in completion order, and may raise :class:`KeyboardInterrupt` to stop the pool.

    Returns:
        the number of results handed to ``done``.
    """
    from ..io import held_sigint

    items = list(items)
    bar = progress_bar(len(items), label, progress)
    n = 0
    try:
        if jobs == 1 or len(items) <= 1:
            # SIGTERM between two jobs (while ``done`` keeps a result) raises Terminated
            # too, instead of killing the process with no line and no table
            with held_sigint(first_raises=True, sigterm=True):
                for it in items:
                    # a second Ctrl-C waits for the first; SIGTERM stops as Ctrl-C does
                    res, late = _interruptible(fn, it, sigterm=True)
                    with held_sigint(sigterm=True):  # a result is handed over whole
                        n += 1
                        bar.update(1)
                        done(res)
                    if late is not None:
                        raise late
            return n
        ctx = mp.get_context("spawn")
        stop = ctx.Event()
        ex = ProcessPoolExecutor(max_workers=min(jobs, len(items)), mp_context=ctx,
                                 initializer=_init_worker, initargs=(stop,))
        futures = [ex.submit(_call, fn, it) for it in items]
        handed: set = set()
        try:
            # SIGTERM stops the pool as Ctrl-C does (Terminated is a KeyboardInterrupt)
            with held_sigint(first_raises=True, sigterm=True):
                pending = set(futures)
                while pending:
                    finished, pending = wait(pending, return_when=FIRST_COMPLETED)
                    for f in finished:
                        # a result is handed over whole: a Ctrl-C (or SIGTERM) that comes
                        # meanwhile is raised once ``done`` has kept it
                        with held_sigint(sigterm=True):
                            handed.add(f)
                            res = f.result()
                            bar.update(1)
                            if res is not _Skipped:
                                n += 1
                                done(res)
        except KeyboardInterrupt:
            n += _stop(ex, stop, futures, handed, done)
            raise
        finally:
            ex.shutdown(wait=True, cancel_futures=True)
        return n
    finally:
        bar.close()


def _stop(ex, stop, futures, handed, done) -> int:
    """Stop a pool on Ctrl-C: start nothing more, interrupt the running jobs, keep results.

    Returns:
        the number of results handed to ``done``.
    """
    from ..io import held_sigint

    n = 0
    with held_sigint():  # a second Ctrl-C waits until the finished results are kept
        stop.set()
        for f in futures:
            f.cancel()
        # The pool's workers are this process's only children while it runs.
        for p in mp.active_children():
            if p.pid:
                try:
                    os.kill(p.pid, signal.SIGINT)
                except OSError:
                    pass
        for f in futures:
            if f in handed or f.cancelled():
                continue
            try:
                res = f.result()
            except BaseException:  # noqa: BLE001 - a job broken by the interrupt is dropped
                continue
            if res is _Skipped:
                continue
            try:
                done(res)
                n += 1
            except KeyboardInterrupt:
                n += 1
    return n
