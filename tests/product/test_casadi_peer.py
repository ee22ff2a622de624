"""Case 1 ``unknown`` agrees with an independent transcription of the same closed loop:
benchmarks/casadi_closed_loop.py, the CasADi script the whole-process benchmark runs against.

It shares no code with the package: the arm's equation of motion comes from Lagrange's equations
of the planar chain (CasADi's derivatives of the kinetic and potential energy), not the recursive
Lagrangian over DH matrices; the controller is CasADi's sqpmethod with qpOASES, not SNOPT or the
project's SQP; the plant is a fixed-step Runge-Kutta 4, not Drake's error-controlled Runge-Kutta
3. A wrong sign of the push, a wrong inertia or a misplaced limit would part the loops by
millimetres to centimetres of joint angle; the solvers' and integrators' tolerances by
micro-radians.
"""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from limb_mpc.diagrams.runner import run_scenario

SCRIPT = Path(__file__).resolve().parents[2] / "benchmarks" / "casadi_closed_loop.py"


@pytest.fixture(scope="module")
def peer(tmp_path_factory):
    pytest.importorskip("casadi")
    out = tmp_path_factory.mktemp("casadi") / "run"
    subprocess.run([sys.executable, str(SCRIPT), "--no-figures", "--out", str(out)], check=True,
                   capture_output=True)
    return np.load(out / "timeseries.npz")


@pytest.mark.parametrize("solver, angle_rad, torque_nm", [
    # Both solve the same window problem to 1e-6: the loops differ by the integrators.
    ("sqp", 1e-6, 1e-4),
    # SNOPT stops within its own 1e-6 elsewhere along the cost's flat directions (joint 2 on
    # its limit; docs/formulation.md), which moves the loop by a few micro-radians.
    ("snopt", 3e-5, 3e-3),
])
def test_case1_unknown_matches_an_independent_casadi_transcription(peer, solver, angle_rad,
                                                                   torque_nm, tmp_path):
    summary = run_scenario("case1", out=tmp_path / "run", variants=["unknown"],
                           sets=[("controller.solver", solver)], jobs=1, plots=False)
    ours = np.load(summary.out / "timeseries.npz")
    assert np.array_equal(ours["unknown/t"], peer["t"])
    assert np.array_equal(ours["unknown/solver_t"], peer["solver_t"])
    assert peer["success"].all() and not peer["relaxed"].any()
    assert np.max(np.abs(ours["unknown/q"] - peer["q"])) < angle_rad
    assert np.max(np.abs(ours["unknown/tau"] - peer["tau"])) < torque_nm
    np.testing.assert_allclose(ours["unknown/force"], peer["force"], atol=1e-12)
    # The push moved the arm: the comparison is not of two resting arms.
    assert np.ptp(peer["q"][peer["t"] >= 0.4, 1]) > 0.04
