"""Shared fixtures (held-out synthetic frames, the bundled-model pipeline) and the run's Ctrl-C setup."""

from __future__ import annotations

import signal

import pytest

from applefit.pipeline import Pipeline
from applefit.synth import Frame, render_frame
from tests.support import BUNDLED_MODELS


def pytest_configure(config: pytest.Config) -> None:
    """The processes the tests start take Ctrl-C (SIGINT), also when this run is a background job.

    A shell starts a background job (``make check &``, ``nohup``) with SIGINT ignored, an ignored
    signal stays ignored across exec, and the interrupt a test sends its child would be lost. A
    handler does not survive exec: with one set here, every child starts with SIGINT's default.
    """
    if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)


#: Held-out synthetic seeds (training used 0-99999, validation 100000+, test 200000+).
HELD_OUT_SEEDS = [200_000 + i for i in range(6)]


@pytest.fixture(scope="session")
def held_out_frames() -> list[Frame]:
    """Six held-out synthetic 640x480 frames with exact truth (never trained on)."""
    return [render_frame(s) for s in HELD_OUT_SEEDS]


@pytest.fixture(scope="session")
def pipeline() -> Pipeline:
    """The bundled models' pipeline with the default parameters (what the demo, run and node use)."""
    if not BUNDLED_MODELS:
        pytest.skip("bundled models absent")
    return Pipeline.from_config()
