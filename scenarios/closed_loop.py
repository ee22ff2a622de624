"""A scenario resolved once into everything its closed loop is built from: :class:`ClosedLoop`.

The scenario format (:class:`~limb_mpc.scenarios.schema.Scenario`) says what a user wrote: a
preset with fields replaced, stops and strength as settings, hand targets. A closed loop needs
the objects those resolve to: the plant's and the controller's :class:`ArmParameters`, their
:class:`JointStops`, the :class:`Strength` surfaces, the :class:`FatigueParameters`, the
desired postures. :func:`closed_loop` resolves them once, and the loop travels whole, the way
Drake's ``hardware_sim.py`` hands ``run(scenario=...)`` its scenario: to
``limb_mpc.diagrams.simulation.build_diagram`` and ``simulate``, to a pool worker or a Dask
worker (it pickles), to the reuse of built diagrams (keyed on the loop less its start), and to
the arrays a run writes, which come from the same object after the run. A new simulation input
is one field here and the code that reads it.

Scripts that never write a scenario build one with :meth:`ClosedLoop.of`, the keyword form of
``simulate``.
"""

import dataclasses
import warnings
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np
from pydrake.systems.analysis import SimulatorConfig

from limb_mpc.scenarios.schema import Scenario, default_simulator_config, picklable_state
from limb_mpc.systems.body.arm_parameters import ArmParameters
from limb_mpc.systems.body.fatigue import FatigueParameters
from limb_mpc.systems.body.joint_stops import JointStops
from limb_mpc.systems.body.posture import hand_position
from limb_mpc.systems.body.strength import Strength
from limb_mpc.systems.control.mpc_settings import MpcSettings
from limb_mpc.systems.plant.disturbances import Disturbance

__all__ = ["ClosedLoop", "closed_loop", "UnreachableTargetWarning", "unreachable_targets"]


class UnreachableTargetWarning(UserWarning):
    """A desired joint angle outside the arm's joint limits: the controller's angle constraints
    keep the joint from reaching it (the thesis's own qd_2 = 0 is one, see docs/formulation.md)."""


def unreachable_targets(arm: ArmParameters, qd, name: str = "qd") -> list[str]:
    """One message per desired angle of ``qd`` (n,) outside its joint's limits, naming it
    ``name[i]``: the controller's angle constraints keep the joint from reaching it. The loader
    reports these as a scenario's warnings (by key path) before it runs, and ``simulate`` as
    :class:`UnreachableTargetWarning`."""
    return [f"{name}[{i}]: outside joint {i + 1}'s limits [{lower}, {upper}] rad, so the "
            f"controller's angle constraints keep the joint from reaching it (kept as given), "
            f"got {float(value)}"
            for i, (value, lower, upper) in enumerate(zip(np.asarray(qd, float), arm.q_lower,
                                                          arm.q_upper))
            if not lower <= value <= upper]


def _vector(values) -> np.ndarray:
    array = np.array(values, dtype=float)
    array.flags.writeable = False
    return array


@dataclass(frozen=True, eq=False)
class ClosedLoop:
    """Everything one closed loop of thesis Figure 1 is built and run from, resolved.

    Two loops are compared by value where it matters (the reuse of built parts,
    ``limb_mpc.diagrams.reuse.part_key``), not by ``==``: the arrays have no single truth value.
    """

    arm: ArmParameters  # the simulated arm (the plant)
    initial_q: np.ndarray  # (n,) rad
    initial_v: np.ndarray  # (n,) rad/s
    # The desired posture (n,) rad; with ``desired_times`` (K,) s, the postures (K, n) of a
    # reaching task, each active from its time on.
    desired_q: np.ndarray
    desired_v: np.ndarray  # (n,) rad/s
    duration: float  # s
    desired_times: np.ndarray | None = None
    disturbances: tuple[Disturbance, ...] = ()
    controller: MpcSettings = field(default_factory=MpcSettings)
    # The arm the controller believes in; None: the plant itself.
    model: ArmParameters | None = None
    joint_stops: JointStops | None = None  # the plant's; None: none
    model_joint_stops: JointStops | None = None  # the controller model's; None: none
    fatigue: FatigueParameters | None = None
    strength: Strength | None = None  # None: the torque box
    simulator: SimulatorConfig = field(default_factory=default_simulator_config)
    log_period: float = 0.01  # s
    max_speed: float = 100.0  # rad/s: a faster joint ends the run as diverged
    # What the run reports beside its arrays: the hand point (last link's DH frame, m) and the
    # hand target of each desired posture (K, 3) m (a posture's own hand position where it was
    # given as angles).
    hand_point: np.ndarray = field(default_factory=lambda: _vector([0.0, 0.0, 0.0]))
    desired_targets: np.ndarray | None = None

    @classmethod
    def of(cls, arm: ArmParameters, q0, v0, qd, duration: float = 5.0, vd=None,
           disturbances: Sequence[Disturbance] = (), settings: MpcSettings | None = None,
           model: ArmParameters | None = None, simulator_config: SimulatorConfig | None = None,
           log_period: float = 0.01, max_speed: float = 100.0, desired_times=None,
           joint_stops: JointStops | None = None, model_joint_stops: JointStops | None = None,
           fatigue: FatigueParameters | None = None,
           strength: Strength | None = None) -> "ClosedLoop":
        """A loop from Python objects, the keyword form of ``simulate`` (its arguments' names).
        ``model_joint_stops`` default to the plant's ``joint_stops`` when ``model`` is not
        given (the controller's model is the plant), else to none."""
        n = arm.num_joints
        if model_joint_stops is None and model is None:
            model_joint_stops = joint_stops
        return cls(
            arm=arm, initial_q=_vector(q0), initial_v=_vector(v0), desired_q=_vector(qd),
            desired_v=_vector(np.zeros(n) if vd is None else vd), duration=duration,
            desired_times=None if desired_times is None else _vector(desired_times),
            disturbances=tuple(disturbances), controller=settings or MpcSettings(),
            model=model, joint_stops=joint_stops, model_joint_stops=model_joint_stops,
            fatigue=fatigue, strength=strength,
            simulator=simulator_config or default_simulator_config(), log_period=log_period,
            max_speed=max_speed)

    @property
    def controller_model(self) -> ArmParameters:
        """The arm the controller's model holds: ``model``, else the plant."""
        return self.arm if self.model is None else self.model

    @property
    def postures(self) -> np.ndarray:
        """The desired postures (K, n), K = 1 without a reaching task."""
        return np.atleast_2d(self.desired_q)

    def replace(self, **changes) -> "ClosedLoop":
        """A copy with some fields changed (``dataclasses.replace``)."""
        return dataclasses.replace(self, **changes)

    def __getstate__(self) -> dict:
        return picklable_state(self)

    def __setstate__(self, state: dict) -> None:
        for name, value in state.items():
            object.__setattr__(self, name, value)
        object.__setattr__(self, "simulator", SimulatorConfig(**state["simulator"]))


def closed_loop(s: Scenario) -> ClosedLoop:
    """The closed loop of a resolved, validated scenario (the loader's output: hand targets'
    postures predicted): every arm, stop, strength and fatigue setting resolved once."""
    plant = s.plant()
    times, postures = s.desired_schedule()
    reaching = len(times) > 1  # a reaching task: the postures in turn
    desired = s.desired
    point = desired.hand_point if desired is not None else [0.0, 0.0, 0.0]
    given = ([desired.target] if desired is not None and desired.target is not None
             else [r.target for r in desired.reaches] if desired is not None else [None])
    targets = []
    for posture, target in zip(postures, given):
        hand = hand_position(plant, np.asarray(posture, float), point)
        if target is not None:
            hand[:len(target)] = target
        targets.append(hand)
    return ClosedLoop(
        arm=plant, initial_q=_vector(s.initial_q), initial_v=_vector(s.initial_v),
        desired_q=_vector(postures if reaching else s.desired_q),
        desired_v=_vector(s.desired_v), duration=s.duration,
        desired_times=_vector(times) if reaching else None,
        disturbances=tuple(s.disturbances), controller=s.controller,
        model=s.model() if s.controller_arm is not None else None,
        joint_stops=s.plant_joint_stops(), model_joint_stops=s.model_joint_stops(),
        fatigue=s.fatigue(), strength=s.strength(), simulator=s.simulator,
        log_period=s.log_period, max_speed=s.max_speed, hand_point=_vector(point),
        desired_targets=_vector(np.reshape(targets, (len(times), 3))))


def warn_unreachable(loop: ClosedLoop, stacklevel: int = 3) -> None:
    """:class:`UnreachableTargetWarning` for each desired angle outside the joint limits."""
    for posture in loop.postures:
        for message in unreachable_targets(loop.arm, posture):
            warnings.warn(message, UnreachableTargetWarning, stacklevel=stacklevel)
