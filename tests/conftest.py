"""Fixtures shared by the test files."""

from __future__ import annotations

import signal
import warnings
from collections.abc import Iterator

import pytest

from re0.scene.config import ReadConfig, SourceConfig
from re0.scene.readers import open_scene
from re0.scene.synth import SynthConfig, SynthScene, generate, write_scene
from re0.scene.types import Frame


@pytest.fixture(scope="session")
def synth() -> SynthScene:
    """The synthetic room (seed 3, 60 frames) that every layout's round trip writes, made
    once per test process (a test file may define its own ``synth`` instead)."""
    return generate(SynthConfig(seed=3, frames=60))


#: The small room of the capture-format round trips (``small``, ``small_frames``): its
#: frame count and how it is read.
SMALL = 6
SMALL_READ = ReadConfig(frame_step=1, size=(60, 80))


@pytest.fixture(scope="module")
def small() -> SynthScene:
    """A 6-frame synthetic room whose depth is at half the colour size (the colour-to-
    depth map is exercised), for the layouts written from it."""
    return generate(SynthConfig(frames=SMALL, color_size=(120, 160), depth_size=(60, 80)))


@pytest.fixture(scope="module")
def reference(small: SynthScene, tmp_path_factory: pytest.TempPathFactory) -> list[Frame]:
    """``small``'s frames as the ScanNet reader gives them: what every layout written
    from it must read back as."""
    root = write_scene(tmp_path_factory.mktemp("sn") / "scene0001_00", scene=small)
    return list(open_scene(root, SMALL_READ, SourceConfig(), cloud=False).frames())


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
