"""The estimator's choice between a waiting frame and the next one (prefer_fresh)."""

from __future__ import annotations

import math

import pytest

pytest.importorskip("rclpy", reason="rclpy (the ros extra) is not installed")

from applefit_ros.apple_estimator import fresh_wait_s


def test_a_frame_that_waited_under_half_an_interval_is_taken():
    assert fresh_wait_s(0.0, 1 / 15) == 0.0
    assert fresh_wait_s(0.030, 1 / 15) == 0.0


def test_after_half_an_interval_the_next_frame_is_awaited_until_half_an_interval_past_its_due_time():
    interval = 1 / 15
    for waited in (0.034, 0.05, 0.066, 0.09):
        wait = fresh_wait_s(waited, interval)
        assert wait == pytest.approx(1.5 * interval - waited)
        # The next frame is due in interval - waited: the wait covers it, and never exceeds one interval.
        assert interval - waited < wait <= interval


def test_a_frame_older_than_one_and_a_half_intervals_is_the_newest_there_is():
    assert fresh_wait_s(0.2, 1 / 15) == 0.0


@pytest.mark.parametrize("interval", [math.nan, 0.0, -0.1, 1.0, 5.0])
def test_without_a_steady_rate_the_waiting_frame_is_taken(interval):
    assert fresh_wait_s(0.5, interval) == 0.0
