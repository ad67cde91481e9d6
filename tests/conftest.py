"""Fixtures shared by the test files."""

from __future__ import annotations

import signal
import warnings
from collections.abc import Iterator

import pytest

from re0.scene.synth import SynthConfig, SynthScene, generate


@pytest.fixture(scope="session")
def synth() -> SynthScene:
    """The synthetic room (seed 3, 60 frames) that every layout's round trip writes, made
    once per test process (a test file may define its own ``synth`` instead)."""
    return generate(SynthConfig(seed=3, frames=60))


def _sigint_state() -> tuple[object, bool]:
    blocked = signal.SIGINT in signal.pthread_sigmask(signal.SIG_BLOCK, [])
    return signal.getsignal(signal.SIGINT), blocked


@pytest.fixture(autouse=True)
def _sigint_left_alone(request: pytest.FixtureRequest) -> Iterator[None]:
    """Warns, naming the test, when a test leaves this process's SIGINT ignored, handled
    otherwise or blocked: child processes inherit it (``scenes.sigint_delivered``)."""
    before = _sigint_state()
    yield
    after = _sigint_state()
    if after != before:
        warnings.warn(f"{request.node.nodeid} changed SIGINT: {before} -> {after}", stacklevel=1)
