"""Shared test setup: plots run headless, hypothesis replays the same examples in CI, and the
thesis's limb and initial posture are fixtures, defined once.

Tests import helpers from helper modules (``tests/arms.py``, ``tests/synthetic_runs.py``,
``tests/browser.py``, ``limb_mpc.systems.body.multibody_reference``), never from another test
module. ``python -m pytest -q -m "not slow"`` runs all but the slow tests (the markers are registered in
pyproject.toml; tests/README.md says what each means).
"""

import os

os.environ.setdefault("MPLBACKEND", "Agg")

import numpy as np
import pytest
from hypothesis import settings

from limb_mpc.scenarios.schema import THESIS_INITIAL_Q
from limb_mpc.systems.body.arm_parameters import ArmParameters

# CI runs the same examples every time, so a red run can be replayed exactly.
settings.register_profile("ci", derandomize=True, print_blob=True)
if os.environ.get("CI"):
    settings.load_profile("ci")


def pytest_configure(config):
    # Most closed-loop tests aim at the thesis's qd = 0, whose joint 2 is beyond its limit; the
    # warning simulate() gives for it is tested once, in tests/diagrams/test_closed_loop.py.
    config.addinivalue_line(
        "filterwarnings", "ignore::limb_mpc.diagrams.simulation.UnreachableTargetWarning")


@pytest.fixture(scope="session")
def limb() -> ArmParameters:
    """The thesis's planar 50th-percentile limb (Tables 3-4). Its arrays are read-only, so one
    object serves every test (session scope, which hypothesis tests may use too)."""
    return ArmParameters.upper_limb_50th()


@pytest.fixture(scope="session")
def q0() -> np.ndarray:
    """The thesis's initial joint angles (Table 5), rad, read-only: copy before changing it."""
    posture = np.array(THESIS_INITIAL_Q, dtype=float)
    posture.flags.writeable = False
    return posture
