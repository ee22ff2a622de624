"""The controller's update record: the columns of its ``solver_status`` output and the attempt
codes of the ``attempt`` column (:mod:`limb_mpc.systems.control.mpc_policy` says what each attempt
is).

Plain enums without Drake, so that metrics and plots read a saved ``solver_status`` array by
name. The saved layout: one row per update, :attr:`SolverStatus.SIZE` columns in the order of
:attr:`SolverStatus.NAMES` (``timeseries.npz`` stores the names beside the array).
"""

import enum

__all__ = ["Attempt", "SolverStatus"]


class Attempt(enum.IntEnum):
    """Which attempt an update's torque came from (the ``attempt`` column)."""

    WARM_START = 0       # the last solution shifted one step (first update: the initial torque)
    GRAVITY_RESTART = 1  # the rollout under the gravity-holding torque
    ZERO_RESTART = 2     # the rollout under zero torque
    HELD = 3             # nothing solved: the last torque is held
    RELAXED = 4          # solved with the joint-angle limits relaxed (they could not all be kept)


class SolverStatus(enum.IntEnum):
    """Columns of the controller's ``solver_status`` output, one row per update."""

    SUCCESS = 0        # 1 if an attempt solved, else 0
    SOLVE_TIME = 1     # wall-clock seconds spent in the solver(s) this update
    OBJECTIVE = 2      # optimal cost of the accepted attempt (NaN if none)
    ITERATIONS = 3     # solver iterations if the solver reports them (NaN otherwise)
    ATTEMPT = 4        # an Attempt code
    SOLVER_CODE = 5    # the solver's own status of the last attempt (SNOPT info, IPOPT status)
    FAILURES = 6       # failed attempts this update
    TIME = 7           # simulation time of the update

    SIZE = enum.nonmember(8)
    NAMES = enum.nonmember(("success", "solve_time_s", "objective", "iterations", "attempt",
                            "solver_code", "failed_attempts", "time"))
