"""The arms and states every dynamics test exercises: the thesis's planar limb, the 7-joint spatial
arm and a generic random DH arm (:data:`ARMS`), reproducible random states on them
(:func:`random_states`), and the error measure the comparisons use (:func:`relative_error`)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from limb_mpc.systems.body.arm_parameters import ArmParameters
from limb_mpc.systems.body.dynamics import PointForce
from limb_mpc.systems.plant.disturbances import link_segment

NUM_STATES = 100


def random_dh_arm(num_joints: int = 5, seed: int = 1955) -> ArmParameters:
    """A generic DH arm, to exercise what the two named arms leave out: every a, d, alpha and
    theta_offset non-zero, centres of mass off every axis, full inertia tensors (products of
    inertia included) in random principal axes."""
    rng = np.random.default_rng(seed)
    n = num_joints
    inertia = []
    for _ in range(n):
        first, second = rng.uniform(0.01, 0.1, size=2)
        third = rng.uniform(abs(first - second), first + second)  # triangle inequality
        rotation, _ = np.linalg.qr(rng.normal(size=(3, 3)))
        inertia.append(rotation @ np.diag([first, second, third]) @ rotation.T)
    return ArmParameters(
        a=rng.uniform(-0.3, 0.3, n), d=rng.uniform(-0.2, 0.2, n),
        alpha=rng.uniform(-np.pi, np.pi, n), theta_offset=rng.uniform(-np.pi, np.pi, n),
        mass=rng.uniform(0.2, 3.0, n), com=rng.uniform(-0.2, 0.2, (n, 3)),
        inertia=(np.array(inertia) + np.swapaxes(inertia, 1, 2)) / 2,
        q_lower=np.full(n, -2.0), q_upper=np.full(n, 2.0),
        tau_lower=np.full(n, -50.0), tau_upper=np.full(n, 50.0), name="random_dh_arm")


ARMS = {
    "upper_limb_50th": ArmParameters.upper_limb_50th,
    "spatial_arm_7dof": ArmParameters.spatial_arm_7dof,
    "random_dh_arm": random_dh_arm,
}


@dataclass(frozen=True)
class ArmState:
    """A state and the inputs exercised at it: joint angles, velocities, accelerations, torques,
    and a few point forces (link, point in its DH frame, world-frame force)."""

    q: np.ndarray
    v: np.ndarray
    vdot: np.ndarray
    tau: np.ndarray
    forces: tuple[PointForce, ...]


def random_states(params: ArmParameters, count: int = NUM_STATES, seed: int = 20100501,
                  limit_margin: float = 0.5, speed: float = 3.0, acceleration: float = 10.0,
                  torque: float = 20.0, num_forces: int = 3) -> list[ArmState]:
    """``count`` reproducible states: q uniform over the joint range widened by ``limit_margin``
    rad on each side (the plant has no stops, so the dynamics must hold past the limits too),
    v, vdot and tau normal with the given scales, and ``num_forces`` point forces on random
    links with 10 N-scale components, each at a random point of the link's DH frame: on the line
    from frame link-1's origin to frame link's, up to 30% beyond either end, moved off it by a
    normal 5 cm-scale offset in every direction."""
    rng = np.random.default_rng(seed)
    n = params.num_joints
    states = []
    for _ in range(count):
        q = rng.uniform(params.q_lower - limit_margin, params.q_upper + limit_margin)
        forces = []
        for _ in range(num_forces):
            link = int(rng.integers(1, n + 1))
            along = rng.uniform(-0.3, 1.3)
            point = ((1.0 - along) * link_segment(params, link)[0]
                     + rng.normal(scale=0.05, size=3))
            forces.append(PointForce(link, point, tuple(rng.normal(scale=10.0, size=3))))
        states.append(ArmState(
            q=q,
            v=rng.normal(scale=speed, size=n),
            vdot=rng.normal(scale=acceleration, size=n),
            tau=rng.normal(scale=torque, size=n),
            forces=tuple(forces)))
    return states


def relative_error(ours, reference) -> float:
    """|ours - reference| / max(|reference|, 1): relative for large values, absolute near 0."""
    ours, reference = np.asarray(ours, float), np.asarray(reference, float)
    return float(np.linalg.norm(ours - reference) / max(np.linalg.norm(reference), 1.0))
