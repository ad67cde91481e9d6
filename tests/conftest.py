"""Fixtures shared by the test files."""

from __future__ import annotations

import pytest

from re0.scene.synth import SynthConfig, SynthScene, generate


@pytest.fixture(scope="session")
def synth() -> SynthScene:
    """The synthetic room (seed 3, 60 frames) that every layout's round trip writes, made
    once per test process (a test file may define its own ``synth`` instead)."""
    return generate(SynthConfig(seed=3, frames=60))
