"""Process-pool workers shared by the stages' frame pools (stereo, render).

A pool is made with ``initializer=initialize, initargs=(setup, *args)`` and maps
:func:`call` over its items: each worker builds its state once with ``setup(*args)`` (a
callable taking one item) and applies it to every item it is given.

- A worker dies with its parent (Linux ``PR_SET_PDEATHSIG``), so a stage killed mid-run leaves
  no orphan still writing into the stage's temporary output.
- A failure in ``setup`` (a bad mesh, no GL) is kept and raised by the worker's first
  :func:`call`, so it reaches the parent with its message: an initializer that raises makes
  ``multiprocessing.Pool`` start replacement workers for ever (a hang, not an error).
"""

from __future__ import annotations

import ctypes
import multiprocessing
import os
import signal
import sys
from typing import Any, Callable

_PR_SET_PDEATHSIG = 1  # <linux/prctl.h>
_STATE: dict[str, Any] = {}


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


def initialize(setup: Callable[..., Callable[[Any], Any]], *args: Any) -> None:
    """Pool initializer: die with the parent, then build this worker's state ``setup(*args)``."""
    die_with_parent()
    try:
        _STATE["call"] = setup(*args)
    except Exception as exc:  # noqa: BLE001 - raised by call()
        _STATE["error"] = exc


def call(item: Any) -> Any:
    """Pool task: this worker's state applied to ``item`` (or its set-up error raised)."""
    if "error" in _STATE:
        raise _STATE["error"]
    return _STATE["call"](item)
