"""What an update does when a solve fails: the retry and relaxation policy, and the status row
it leaves.

An update tries, in turn (:class:`Attempt`): the warm start (the last solution shifted, or at the
first update the rollout under the initial torque); a restart from the rollout under the torque
that holds the model against gravity; a restart from the rollout under zero torque; and, with
``infeasible_limits="relax"``, the warm start once more without the joint-angle limits (a joint
moving too fast to stop inside the window makes them infeasible whatever the guess). A solver
that reports the limits infeasible skips the remaining restarts and goes to the relaxed solve;
one whose verdict rests on the linearisation at its guess (the SQP's,
``solver.infeasible_whatever_the_guess`` False) is heard only from the second guess on: an
infeasible warm start goes on to the gravity restart (on reach_sequence at 2.6 s the SQP's warm
start finds the limits infeasible where its restart and SNOPT keep them).
When nothing solves, the update holds the torque it is given (the last good one). Every update
is recorded as one row of :class:`~limb_mpc.systems.control.mpc_status.SolverStatus` columns.

The policy needs of the solver only ``solve(update, guess, relax_limits, multipliers)``
(:mod:`limb_mpc.systems.control.mpc_solvers` has them) and of the update only
``rollout_guess(torque)`` and ``gravity_torque()`` (:class:`limb_mpc.systems.control.mpc_problem.ProblemDescription` has them), so
it can be tested with fakes.
"""

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol

import numpy as np

from limb_mpc.systems.control.mpc_status import Attempt, SolverStatus

if TYPE_CHECKING:
    from limb_mpc.systems.control.mpc_solvers import SolveOutcome

__all__ = ["UpdateOutcome", "solve_with_retries"]

# The columns a status row fills, in SolverStatus order (listing the enum costs more than
# filling the row, once per update).
_STATUS_COLUMNS = np.array(list(SolverStatus))


class RetriedUpdate(Protocol):
    """One update's problem, as the policy makes its restarts' guesses."""

    def rollout_guess(self, torque) -> np.ndarray: ...
    def gravity_torque(self) -> np.ndarray: ...


class RetryingSolver(Protocol):
    """A solver of an update, as the policy calls it."""

    # Optional (True where absent): whether an infeasible verdict holds whatever the guess.
    # infeasible_whatever_the_guess: bool

    def solve(self, update, guess: np.ndarray, relax_limits: bool = False,
              multipliers: np.ndarray | None = None) -> "SolveOutcome": ...


@dataclass
class UpdateOutcome:
    """What one update decided: the torque to hold from now on and how it was found."""

    success: bool
    torque: np.ndarray
    solution: np.ndarray | None  # the accepted decision vector (None if held)
    attempt: Attempt
    objective: float
    iterations: float
    solver_code: float
    solve_time: float
    failures: int
    multipliers: np.ndarray | None = None  # the solve's (SolveOutcome.multipliers)

    @classmethod
    def held(cls, torque: np.ndarray) -> "UpdateOutcome":
        """An update that does not solve (a broken measurement): the torque is held, one failure."""
        return cls(False, torque, None, Attempt.HELD, math.nan, math.nan, math.nan, 0.0, 1)

    def status_row(self, time: float) -> np.ndarray:
        """The update's row of :class:`SolverStatus` columns at simulation time ``time``."""
        row = np.full(SolverStatus.SIZE, np.nan)
        row[_STATUS_COLUMNS] = (float(self.success), self.solve_time, self.objective,
                                self.iterations, int(self.attempt), self.solver_code,
                                self.failures, time)
        return row


def solve_with_retries(solver: RetryingSolver, update: RetriedUpdate, warm_guess: np.ndarray,
                       held_torque: np.ndarray, relax: bool,
                       warm_multipliers: np.ndarray | None = None) -> UpdateOutcome:
    """Solve ``update`` with ``solver`` from ``warm_guess``, then the restarts, then
    (``relax``) the relaxed limits, as the module docstring says; hold ``held_torque`` if
    nothing solves. ``warm_multipliers`` (those of the solution the warm guess was shifted
    from) go with the warm guess, to its first solve and to the relaxed one."""
    restarts = [(Attempt.GRAVITY_RESTART, lambda: update.rollout_guess(update.gravity_torque())),
                (Attempt.ZERO_RESTART, lambda: update.rollout_guess(np.zeros(len(held_torque))))]
    attempts = [(Attempt.WARM_START, lambda: warm_guess)] + restarts
    # An SQP's verdict is heard out from a second guess (the module docstring).
    first_verdict_holds = getattr(solver, "infeasible_whatever_the_guess", True)
    solve_time, failures, code = 0.0, 0, math.nan
    while attempts:
        attempt, make_guess = attempts.pop(0)
        warm = attempt in (Attempt.WARM_START, Attempt.RELAXED)
        outcome = solver.solve(update, make_guess(), relax_limits=attempt == Attempt.RELAXED,
                               multipliers=warm_multipliers if warm else None)
        solve_time += outcome.solve_time
        code = outcome.solver_code
        if outcome.success:
            assert outcome.torque is not None
            return UpdateOutcome(True, outcome.torque, outcome.solution, attempt,
                                 outcome.objective, outcome.iterations, code, solve_time,
                                 failures, outcome.multipliers)
        failures += 1
        verdict = outcome.infeasible and (first_verdict_holds or attempt != Attempt.WARM_START)
        if relax and attempt != Attempt.RELAXED and (verdict or not attempts):
            # Another first guess cannot make the limits feasible: relax them now.
            attempts = [(Attempt.RELAXED, lambda: warm_guess)]
    return UpdateOutcome(False, held_torque, None, Attempt.HELD, math.nan, math.nan, code,
                         solve_time, failures)
