"""meshedup.core.workers.ordered_map: order, bounded look-ahead, errors, and stopping early.

The worker states below live in this module so the spawned workers can import them (pytest puts
``tests/`` on ``sys.path`` and spawn passes ``sys.path`` on).
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np
import pytest

from meshedup.core.workers import WorkerDied, ordered_map


class Affine:
    """item -> a * item + b; records each item it starts as a file in ``log`` (if given)."""

    def __init__(self, a: int, b: int, log: str | None = None) -> None:
        self.a, self.b, self.log = a, b, log

    def __call__(self, item: int) -> int:
        if self.log is not None:
            (Path(self.log) / str(item)).touch()
        return self.a * item + self.b


class ExitOn:
    """Ends its process abruptly (as a segfault or the OOM killer would) on item ``bad``."""

    def __init__(self, bad: int) -> None:
        self.bad = bad

    def __call__(self, item: int) -> int:
        if item == self.bad:
            os._exit(3)
        return item


class BadSetup:
    def __init__(self, path: str) -> None:
        raise ValueError(f"{path}: empty mesh")


class Large:
    """Results of ``mb`` MiB, far above a pipe buffer (64 KiB), like a feature frame."""

    def __init__(self, mb: int) -> None:
        self.n = mb * 2**20 // 8

    def __call__(self, item: int) -> np.ndarray:
        time.sleep(0.02 * (item % 3))
        return np.full(self.n, item, dtype=np.float64)


def test_results_in_order_and_equal_to_serial() -> None:
    items = [5, 3, 8, 0, 13, 1, 2, 21, 34, 7]
    assert list(ordered_map(Affine, (3, 1), items, 2)) == [Affine(3, 1)(i) for i in items]


def test_look_ahead_is_bounded(tmp_path: Path) -> None:
    """A slow consumer: no more than ``n_workers * ahead`` items beyond those consumed start."""
    results = ordered_map(Affine, (1, 0, str(tmp_path)), range(50), 2, ahead=2)
    assert next(results) == 0
    time.sleep(1.0)                           # workers idle if the window is full
    started = len(list(tmp_path.iterdir()))
    assert 1 <= started <= 1 + 2 * 2, started
    assert list(results) == list(range(1, 50))
    assert len(list(tmp_path.iterdir())) == 50


def test_a_worker_that_dies_is_an_error_not_a_hang() -> None:
    with pytest.raises(WorkerDied, match="ExitOn"):
        list(ordered_map(ExitOn, (4,), range(10), 2))


def test_setup_error_reaches_the_caller_with_its_message() -> None:
    with pytest.raises(ValueError, match="laser.ply: empty mesh"):
        list(ordered_map(BadSetup, ("fused/00/laser.ply",), range(4), 2))


def test_leaving_early_with_large_results_returns_and_ends_the_workers() -> None:
    """Ctrl-C or an error in the consumer while workers are sending megabyte results: the
    generator's close must return and leave no worker behind. (``multiprocessing.Pool`` can
    deadlock here, CPython #96995: it hung this test suite's render interrupt test once.)"""
    import multiprocessing

    for trial in range(6):
        results = ordered_map(Large, (4,), range(12), 2)
        for _ in range(trial % 3 + 1):
            next(results)
        results.close()
        assert not [p for p in multiprocessing.active_children() if "SpawnProcess" in p.name], trial
