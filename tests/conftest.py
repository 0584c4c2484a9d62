"""Fixtures more than one test module uses: the body model, a viser server, short recordings and
the motion clips outside the repository (skipped, with the reason, where they are missing)."""

from __future__ import annotations

from pathlib import Path

import pytest
import viser
from helpers import MOTION_DIR

from app.bench import free_port
from tracker.model.body import BodyModel


@pytest.fixture(scope="module")
def model() -> BodyModel:
    """The default body, one per module (a test may change what a module's tests share)."""
    return BodyModel()


@pytest.fixture
def server():
    """A viser server on a free loopback port, stopped after the test."""
    s = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    yield s
    s.stop()


@pytest.fixture(scope="session")
def motion_dir() -> Path:
    """The BVH clips (TOFMOCAP_SHARED/motion, or MOTION_DIR): a clone without them skips the
    tests that read them; where the folder is there, a missing clip fails as it should."""
    if not MOTION_DIR.is_dir():
        pytest.skip(f"no motion clips at {MOTION_DIR} (set TOFMOCAP_SHARED to the shared folder)")
    return MOTION_DIR

