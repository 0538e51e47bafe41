"""Ordered process-pool map shared by the stages' frame loops (stereo, render).

:func:`ordered_map` runs ``setup(*args)`` once in each of N spawned worker processes (a
matcher, a renderer: the worker's state) and yields ``state(item)`` for every item, in order.
It is :class:`concurrent.futures.ProcessPoolExecutor` with three things the frame loops need:

- **Bounded**: at most ``ahead`` items per worker are in flight, so memory stays flat however
  long the sequence and however slow the consumer (``Pool.imap`` queues every item at once and
  keeps every finished frame until it is consumed).
- **Stops cleanly**: leaving the loop early (an error, Ctrl-C, ``close()``) cancels the items
  not yet started and waits for the few that are running. ``multiprocessing.Pool.terminate``
  can deadlock when a worker is killed while sending a result larger than a pipe buffer (a
  feature frame is megabytes: CPython issue #96995); this hung the test suite once.
- **Fails loudly**: a worker that dies (segfault, OOM killer) raises :class:`WorkerDied`
  instead of waiting for ever; a failure in ``setup`` (a bad mesh, no GL) is kept and raised by
  the first item, so the caller sees its own message naming the file.

A worker dies with its parent (Linux ``PR_SET_PDEATHSIG``), so a stage killed mid-run leaves
no orphan still writing into the stage's temporary output.
"""

from __future__ import annotations

import collections
import ctypes
import itertools
import multiprocessing
import os
import signal
import sys
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from typing import Any, Callable, Iterable, Iterator

_PR_SET_PDEATHSIG = 1  # <linux/prctl.h>
_STATE: dict[str, Any] = {}


class WorkerDied(RuntimeError):
    """A worker process ended abruptly (signal, ``os._exit``, out of memory)."""


def die_with_parent() -> None:
    """Make this process get SIGKILL when its parent dies (Linux); exit at once if the parent is
    already gone. No-op on other systems."""
    if not sys.platform.startswith("linux"):
        return
    if ctypes.CDLL(None).prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0) != 0:
        return
    parent = multiprocessing.parent_process()
    if parent is not None and os.getppid() != parent.pid:
        os._exit(1)


def _initialize(setup: Callable[..., Callable[[Any], Any]], *args: Any) -> None:
    """Worker initializer: die with the parent, then build this worker's state ``setup(*args)``."""
    die_with_parent()
    try:
        _STATE["call"] = setup(*args)
    except Exception as exc:  # noqa: BLE001 - raised by _call()
        _STATE["error"] = exc


def _call(item: Any) -> Any:
    """Worker task: this worker's state applied to ``item`` (or its set-up error raised)."""
    if "error" in _STATE:
        raise _STATE["error"]
    return _STATE["call"](item)


def ordered_map(setup: Callable[..., Callable[[Any], Any]], args: tuple, items: Iterable[Any],
                n_workers: int, ahead: int = 2) -> Iterator[Any]:
    """``setup(*args)(item)`` for every item, in order, computed by ``n_workers`` processes.

    Args:
        setup: picklable callable building a worker's state (itself a callable on one item).
        args: its arguments (picklable).
        items: what to map (picklable, small: frame indices).
        n_workers: worker processes (spawned: each gets fresh GL and OpenMP state).
        ahead: items in flight per worker.

    Raises:
        WorkerDied: a worker ended abruptly.
        Whatever ``setup`` or the state raised, re-raised here.
    """
    ctx = multiprocessing.get_context("spawn")
    executor = ProcessPoolExecutor(n_workers, mp_context=ctx, initializer=_initialize,
                                   initargs=(setup, *args))
    todo = iter(items)
    pending: collections.deque[Future] = collections.deque()
    try:
        try:
            pending.extend(executor.submit(_call, item) for item in itertools.islice(todo, n_workers * ahead))
            while pending:
                result = pending.popleft().result()
                # submit() raises BrokenProcessPool too when a worker died meanwhile
                pending.extend(executor.submit(_call, item) for item in itertools.islice(todo, 1))
                yield result
        except BrokenProcessPool as exc:
            raise WorkerDied(f"a worker process of {getattr(setup, '__qualname__', setup)} "
                             "died (killed by a signal or out of memory?)") from exc
    finally:
        for future in pending:
            future.cancel()
        executor.shutdown(wait=True, cancel_futures=True)
