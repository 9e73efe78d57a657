"""detect_ahead: several detections at once, results in order, errors at their turn; one_blas_thread."""

from __future__ import annotations

import itertools
import random
import threading
import time

import numpy as np
import pytest
from threadpoolctl import threadpool_info

from applefit.errors import InputError
from applefit.pipeline import detect_ahead, one_blas_thread


def _slow_square(x: int) -> int:
    time.sleep(random.Random(x).uniform(0.0, 0.02))  # later items often finish first
    return x * x


def test_results_come_in_item_order_whatever_finishes_first():
    assert list(detect_ahead(_slow_square, range(20), workers=3)) == [(x, x * x) for x in range(20)]


def test_workers_detect_at_the_same_time():
    # Each detection waits for a second one to start: only two at once get past the barrier.
    barrier = threading.Barrier(2, timeout=10)

    def detect(x: int) -> int:
        barrier.wait()
        return x

    assert [r for _, r in detect_ahead(detect, range(6), workers=2)] == list(range(6))


def test_the_next_detection_runs_while_the_caller_works_with_one_worker():
    started = threading.Event()

    def detect(x: int) -> int:
        if x == 1:
            started.set()
        return x

    it = detect_ahead(detect, range(3), workers=1)
    assert next(it) == (0, 0)
    assert started.wait(timeout=10)  # frame 1 is being detected before the caller asks for it
    assert [r for _, r in it] == [1, 2]


def test_an_error_is_raised_at_its_items_turn():
    def detect(x: int) -> int:
        if x == 3:
            raise ValueError("bad frame 3")
        return x

    it = detect_ahead(detect, range(10), workers=2)
    assert [next(it)[1] for _ in range(3)] == [0, 1, 2]
    with pytest.raises(ValueError, match="bad frame 3"):
        next(it)


def test_items_are_read_only_as_far_as_the_detections_need():
    read = []

    def items():
        for i in itertools.count():
            read.append(i)
            yield i

    it = detect_ahead(lambda x: x, items(), workers=2)
    assert [next(it)[1] for _ in range(3)] == [0, 1, 2]
    it.close()
    assert len(read) <= 3 + 2


def test_workers_below_one_are_refused_at_the_call():
    with pytest.raises(InputError, match="workers"):
        detect_ahead(lambda x: x, [1], workers=0)


def test_one_blas_thread_limits_numpy_blas_and_restores_it():
    def blas_threads() -> set[int]:
        return {lib["num_threads"] for lib in threadpool_info() if lib["user_api"] == "blas"}

    before = blas_threads()
    assert before  # numpy links a BLAS
    with one_blas_thread():
        assert blas_threads() == {1}
        a = np.random.default_rng(0).normal(size=(200, 200))
        assert np.allclose(a @ np.linalg.inv(a), np.eye(200), atol=1e-6)
    assert blas_threads() == before
