"""Kinematic and inertial parameters of a serial arm of revolute DH joints.

Conventions (docs/formulation.md, "Conventions"):

* Standard (distal) Denavit-Hartenberg: ``T_i = Rz(theta_i) Tz(d_i) Tx(a_i) Rx(alpha_i)`` with
  ``theta_i = q_i + theta_offset_i``. Frame ``i`` sits at the distal end of link ``i``; frame 0 is
  the world frame (x right, y up, z out of the plane of the planar limb).
* Links and joints are numbered 1..n as in the thesis; arrays here are indexed 0..n-1.
* ``com[i]`` is the centre of mass of link ``i+1`` in DH frame ``i+1`` (so the thesis's limb has
  ``com = (-L_i / 2, 0, 0)``), and ``inertia[i]`` its 3x3 inertia tensor about that centre of mass,
  expressed in the same frame (the usual tensor: off-diagonal entries are ``-integral(x y dm)``).
* SI units throughout: m, kg, kg m^2, rad, N m, m/s^2.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["ArmParameters", "DE_LEVA_SEGMENTS", "DE_LEVA_REFERENCE"]

# de Leva (1996), "Adjustments to Zatsiorsky-Seluyanov's segment inertia parameters", J.
# Biomechanics 29(9), 1223-1230, Table 4, for the segments of the arm, by sex:
# (length fraction of stature, mass fraction of body mass, centre of mass from the proximal
# joint as a fraction of the segment's length, radii of gyration about the CoM as fractions of
# the length: sagittal, transverse, longitudinal). Lengths are the table's mean segment lengths
# (mm) over its mean stature (DE_LEVA_REFERENCE): the upper arm from the shoulder joint centre to
# the elbow joint centre, the forearm from the elbow to the wrist joint centre, the hand from the
# wrist to the third metacarpale (MET3, the knuckle of the middle finger).
DE_LEVA_SEGMENTS = {
    "male": {
        "upper arm": (281.7 / 1741, 0.0271, 0.5772, (0.285, 0.269, 0.158)),
        "forearm": (268.9 / 1741, 0.0162, 0.4574, (0.276, 0.265, 0.121)),
        "hand": (86.2 / 1741, 0.0061, 0.7900, (0.628, 0.513, 0.401)),
    },
    "female": {
        "upper arm": (275.1 / 1735, 0.0255, 0.5754, (0.278, 0.260, 0.148)),
        "forearm": (264.3 / 1735, 0.0138, 0.4559, (0.261, 0.257, 0.094)),
        "hand": (78.0 / 1735, 0.0056, 0.7474, (0.531, 0.454, 0.335)),
    },
}
# The mean stature (m) and body mass (kg) of Zatsiorsky-Seluyanov's subjects, the reference of
# de Leva's lengths.
DE_LEVA_REFERENCE = {"male": (1.741, 73.0), "female": (1.735, 61.9)}
_ARM_SEGMENTS = ("upper arm", "forearm", "hand")


def _as_float_array(name: str, value, shape: tuple[int, ...]) -> np.ndarray:
    try:
        array = np.array(value, dtype=float)
    except (TypeError, ValueError) as error:
        raise ValueError(f"{name}: must be numbers of shape {shape}, got {value!r}") from error
    if array.shape != shape:
        joints = "" if name == "gravity" else f" ({shape[0]} joints, the length of a)"
        raise ValueError(f"{name}: must have shape {shape}{joints}, got shape {array.shape}: "
                         f"{array.tolist()}")
    bad = ~np.isfinite(array)
    if bad.any():
        index = tuple(int(i) for i in np.argwhere(bad)[0])
        raise ValueError(f"{name}{list(index)}: must be finite, got {array[index]}")
    return array


@dataclass(eq=False)
class ArmParameters:
    """A serial chain of ``n`` revolute DH joints with its inertias and limits.

    Every field is validated on construction; a bad value raises ``ValueError`` naming the field,
    the joint (0-based index in brackets) and the offending value.
    """

    a: np.ndarray
    d: np.ndarray
    alpha: np.ndarray
    theta_offset: np.ndarray
    mass: np.ndarray
    com: np.ndarray
    inertia: np.ndarray
    q_lower: np.ndarray
    q_upper: np.ndarray
    tau_lower: np.ndarray
    tau_upper: np.ndarray
    gravity: np.ndarray = field(default_factory=lambda: np.array([0.0, -9.81, 0.0]))
    name: str = "arm"
    # What other modules derive from these parameters and keep with them, by module: e.g.
    # systems.body.dynamics's batched constants under "dynamics". Never part of the arm's identity.
    derived: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    def __post_init__(self):
        try:
            n = len(self.a)
        except TypeError as error:
            raise ValueError(f"a: must be a list of link lengths, got {self.a!r}") from error
        if n < 1:
            raise ValueError("a: the arm needs at least one joint, got an empty list")
        for name in ("a", "d", "alpha", "theta_offset", "mass",
                     "q_lower", "q_upper", "tau_lower", "tau_upper"):
            setattr(self, name, _as_float_array(name, getattr(self, name), (n,)))
        self.com = _as_float_array("com", self.com, (n, 3))
        self.inertia = _as_float_array("inertia", self.inertia, (n, 3, 3))
        self.gravity = _as_float_array("gravity", self.gravity, (3,))
        for i in range(n):
            if self.mass[i] <= 0:
                raise ValueError(f"mass[{i}]: must be > 0 kg, got {self.mass[i]}")
            _check_inertia(f"inertia[{i}]", self.inertia[i])
        for kind, unit in (("q", "rad"), ("tau", "N m")):
            lower, upper = getattr(self, f"{kind}_lower"), getattr(self, f"{kind}_upper")
            for i in range(n):
                if not lower[i] < upper[i]:
                    raise ValueError(
                        f"{kind}_lower[{i}]: must be < {kind}_upper[{i}] = {upper[i]} {unit}, "
                        f"got {lower[i]}")
        self.pseudo_inertia = self._pseudo_inertia()
        self.first_moment = np.hstack([self.com, np.ones((n, 1))]) * self.mass[:, None]
        self.fixed_transforms = self._fixed_transforms()
        for array in (self.pseudo_inertia, self.first_moment, self.fixed_transforms, self.a, self.d, self.alpha,
                      self.theta_offset, self.mass, self.com, self.inertia, self.q_lower,
                      self.q_upper, self.tau_lower, self.tau_upper, self.gravity):
            array.flags.writeable = False

    @property
    def num_joints(self) -> int:
        return len(self.a)

    def replace(self, **changes) -> "ArmParameters":
        """A validated copy with some fields changed (e.g. a heavier hand for model mismatch)."""
        fields = {name: getattr(self, name) for name, spec in self.__dataclass_fields__.items()
                  if spec.init}
        fields.update(changes)
        return ArmParameters(**fields)

    def _fixed_transforms(self) -> np.ndarray:
        """K_i = Tz(d_i) Tx(a_i) Rx(alpha_i), (n, 4, 4): the joint-independent part of eq 2.2,
        so that T_i = Rz(q_i + theta_offset_i) K_i."""
        n = self.num_joints
        ca, sa = np.cos(self.alpha), np.sin(self.alpha)
        K = np.zeros((n, 4, 4))
        K[:, 0, 0], K[:, 0, 3] = 1.0, self.a
        K[:, 1, 1], K[:, 1, 2] = ca, -sa
        K[:, 2, 1], K[:, 2, 2], K[:, 2, 3] = sa, ca, self.d
        K[:, 3, 3] = 1.0
        return K

    def _pseudo_inertia(self) -> np.ndarray:
        """The (n, 4, 4) pseudo-inertia matrices ``J_i = integral(r r^T dm)`` about frame i's origin.

        Derived on construction (with ``first_moment``, the (n, 4) rows ``m_i (c_i, 1)`` of
        eq 2.16), so the dynamics never rebuild them.
        Thesis eq 2.13 (Xiang et al. 2007): with the second moment ``S = tr(I)/2 E - I`` of the
        link about its centre of mass ``c``, ``J = [[S + m c c^T, m c], [m c^T, m]]``.
        """
        n = self.num_joints
        result = np.zeros((n, 4, 4))
        for i in range(n):
            c, m = self.com[i], self.mass[i]
            second_moment = 0.5 * np.trace(self.inertia[i]) * np.eye(3) - self.inertia[i]
            result[i, :3, :3] = second_moment + m * np.outer(c, c)
            result[i, :3, 3] = m * c
            result[i, 3, :3] = m * c
            result[i, 3, 3] = m
        return result

    @classmethod
    def upper_limb_50th(cls) -> "ArmParameters":
        """The thesis's planar 50th-percentile upper limb (Tables 3-4): arm, forearm, hand.

        The thesis gives one moment of inertia per link, about the axis normal to the plane (z).
        The segments are modelled as rods along their x axis, so the transverse moment (y) equals
        the planar one and the axial moment (x) is taken as 1% of it; neither x nor y enters the
        planar dynamics, they only make the tensor physical (positive definite, triangle
        inequality). Note the thesis's I_1 = 0.233 kg m^2 is about 11 times a uniform rod's
        m L^2 / 12; it is used as printed.
        """
        length = np.array([0.29827, 0.247374, 0.1717])
        planar_inertia = np.array([0.233, 0.00305, 0.0002])
        inertia = np.array([np.diag([0.01 * izz, izz, izz]) for izz in planar_inertia])
        return cls(
            a=length,
            d=np.zeros(3),
            alpha=np.zeros(3),
            theta_offset=np.zeros(3),
            mass=np.array([2.8, 0.6, 0.1]),
            com=np.array([[-li / 2, 0.0, 0.0] for li in length]),
            inertia=inertia,
            q_lower=np.array([-0.401, -2.58, -0.9861]),
            q_upper=np.array([2.155, -0.218, 1.2042]),
            tau_lower=np.array([-47.0, -58.7, -6.0]),
            tau_upper=np.array([66.0, 60.3, 12.2]),
            name="upper_limb_50th",
        )

    @classmethod
    def from_anthropometry(cls, stature_m: float, body_mass_kg: float, sex: str,
                           model: str = "planar") -> "ArmParameters":
        """An arm of the body size ``stature_m`` (m), ``body_mass_kg`` (kg), ``sex``
        (``"female"`` or ``"male"``): the upper arm, forearm and hand of de Leva (1996),
        "Adjustments to Zatsiorsky-Seluyanov's segment inertia parameters", J. Biomechanics
        29(9), 1223-1230, Table 4 (:data:`DE_LEVA_SEGMENTS`).

        Each segment's length is its fraction of stature (de Leva's mean segment length over
        the sample's mean stature, 1741 mm male, 1735 mm female), its mass its fraction of body
        mass, its centre of mass at de Leva's fraction of the length from the proximal joint,
        and its inertia about the centre of mass ``m (r L)^2`` for the radius of gyration
        fractions r: the transverse one about the flexion axis, the sagittal one about the
        other transverse axis, the longitudinal one about the segment's long axis. The hand's
        length runs from the wrist to the third metacarpale (the knuckle), de Leva's hand
        endpoint, so the hand point of a posture is the knuckle, not the fingertip.

        ``model="planar"`` is the thesis limb (:meth:`upper_limb_50th`) with these segments:
        three joints in the x-y plane, the flexion axis along z; its joint and torque limits
        are the thesis's. ``model="spatial_7dof"`` is :meth:`spatial_arm_7dof` with these
        segments in links 3, 5 and 7 (its small joint links and limits kept). The upper arm's
        and forearm's fractions (mass, centre of mass, radii of gyration, both sexes) match an
        independent copy, pyomeca's biobuddy (``characteristics/de_leva.py``); the
        knuckle-ended hand row and the lengths over stature have no second copy yet
        (docs/posture.md): check them against the table before relying on the fourth digit.
        """
        if sex not in DE_LEVA_SEGMENTS:
            raise ValueError(f"sex: must be one of {', '.join(DE_LEVA_SEGMENTS)}, got {sex!r}")
        for name, value, low, high, unit in (("stature", stature_m, 0.5, 2.5, "m"),
                                             ("mass", body_mass_kg, 10.0, 300.0, "kg")):
            if not (isinstance(value, (int, float)) and np.isfinite(value)
                    and low <= value <= high):
                raise ValueError(f"{name}: must be within {low:g}..{high:g} {unit}, got {value!r}")
        table = DE_LEVA_SEGMENTS[sex]
        length = np.array([table[s][0] for s in _ARM_SEGMENTS]) * stature_m
        mass = np.array([table[s][1] for s in _ARM_SEGMENTS]) * body_mass_kg
        from_proximal = np.array([table[s][2] for s in _ARM_SEGMENTS]) * length
        gyration = np.array([table[s][3] for s in _ARM_SEGMENTS]) * length[:, None]
        # (about the long axis, the other transverse axis, the flexion axis) per segment.
        moments = mass[:, None] * gyration[:, [2, 0, 1]] ** 2
        to_distal = length - from_proximal  # the DH frame sits at the distal joint
        label = f"{sex}_{stature_m:g}m_{body_mass_kg:g}kg"
        if model == "planar":
            base = cls.upper_limb_50th()
            return base.replace(
                a=length, mass=mass,
                com=np.array([[-x, 0.0, 0.0] for x in to_distal]),
                # The long axis is x, the flexion axis z.
                inertia=np.array([np.diag(m) for m in moments]),
                name=f"planar_{label}")
        if model == "spatial_7dof":
            base = cls.spatial_arm_7dof()
            a, d = base.a.copy(), base.d.copy()
            d[2], d[4], a[6] = length
            link_mass = base.mass.copy()
            link_mass[[2, 4, 6]] = mass
            com, inertia = base.com.copy(), base.inertia.copy()
            # Upper arm and forearm lie along -y of DH frames 3 and 5 (see spatial_arm_7dof),
            # the hand along -x of frame 7; the flexion axis is taken as z in each.
            for link, segment in ((2, 0), (4, 1)):
                com[link] = [0.0, -to_distal[segment], 0.0]
                long_axis, other, flexion = moments[segment]
                inertia[link] = np.diag([other, long_axis, flexion])
            com[6] = [-to_distal[2], 0.0, 0.0]
            inertia[6] = np.diag(moments[2])
            return base.replace(a=a, d=d, mass=link_mass, com=com, inertia=inertia,
                                name=f"spatial_7dof_{label}")
        raise ValueError(f"model: must be one of planar, spatial_7dof, got {model!r}")

    @classmethod
    def spatial_arm_7dof(cls) -> "ArmParameters":
        """A 7-joint spatial human arm in standard DH form, for 3-D studies and as a test case.

        Joints 1-3 are the shoulder (flexion, abduction, humeral rotation) as three intersecting
        axes (``alpha = +-90 deg``, ``a = 0``); the humerus length sits in ``d_3``. Joint 4 is the
        elbow, joint 5 forearm pronation (the forearm length in ``d_5``), joints 6-7 wrist flexion
        and deviation with the hand in ``a_7``. Segment masses and lengths follow the
        50th-percentile limb above (upper arm 2.8 kg, 0.298 m; forearm 0.6 kg, 0.247 m; hand
        0.1 kg, 0.172 m); the massless-in-reality intermediate links of the spherical joints carry
        small masses so that every link has a positive-definite inertia. The base frame is the
        world frame: joint 1 turns about world z, so gravity ``(0, -9.81, 0)`` acts in its plane.
        """
        half_pi = np.pi / 2
        humerus, forearm, hand = 0.29827, 0.247374, 0.1717
        a = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, hand])
        d = np.array([0.0, 0.0, humerus, 0.0, forearm, 0.0, 0.0])
        alpha = np.array([half_pi, -half_pi, half_pi, -half_pi, half_pi, -half_pi, 0.0])
        theta_offset = np.array([0.0, half_pi, 0.0, 0.0, 0.0, 0.0, 0.0])
        mass = np.array([0.05, 0.05, 2.8, 0.05, 0.6, 0.05, 0.1])

        def cylinder(m, length, radius, axis):
            axial, transverse = 0.5 * m * radius**2, m * (3 * radius**2 + length**2) / 12
            diagonal = np.full(3, transverse)
            diagonal[axis] = axial
            return np.diag(diagonal)

        # Frame 3 sits at the elbow, d_3 along z_2 from the shoulder; after the alpha_3 = +90 deg
        # twist y_3 points along z_2, so the humerus's centre of mass is half a length back
        # along -y_3 (likewise the forearm in frame 5).
        com = np.array([
            [0.0, 0.0, 0.0],
            [0.0, 0.0, 0.0],
            [0.0, -humerus / 2, 0.0],
            [0.0, 0.0, 0.0],
            [0.0, -forearm / 2, 0.0],
            [0.0, 0.0, 0.0],
            [-hand / 2, 0.0, 0.0],
        ])
        inertia = np.array([
            np.diag([2e-4, 2e-4, 2e-4]),
            np.diag([2e-4, 2e-4, 2e-4]),
            cylinder(2.8, humerus, 0.045, axis=1),
            np.diag([2e-4, 2e-4, 2e-4]),
            cylinder(0.6, forearm, 0.035, axis=1),
            np.diag([2e-4, 2e-4, 2e-4]),
            cylinder(0.1, hand, 0.02, axis=0) + np.array([[0, 1e-6, 0], [1e-6, 0, 0], [0, 0, 0]]),
        ])
        return cls(
            a=a, d=d, alpha=alpha, theta_offset=theta_offset, mass=mass, com=com, inertia=inertia,
            q_lower=np.array([-1.0, -1.6, -1.5, -2.5, -1.5, -1.2, -0.5]),
            q_upper=np.array([3.0, 1.6, 1.5, 0.0, 1.5, 1.2, 0.5]),
            tau_lower=np.array([-60.0, -60.0, -30.0, -50.0, -10.0, -8.0, -8.0]),
            tau_upper=np.array([60.0, 60.0, 30.0, 50.0, 10.0, 8.0, 8.0]),
            name="spatial_arm_7dof",
        )


def _check_inertia(name: str, inertia: np.ndarray) -> None:
    if not np.allclose(inertia, inertia.T, rtol=1e-12, atol=1e-15):
        raise ValueError(f"{name}: must be symmetric, got {inertia.tolist()}")
    principal = np.linalg.eigvalsh(inertia)
    if principal[0] <= 0:
        raise ValueError(
            f"{name}: must be positive definite (principal moments > 0 kg m^2), "
            f"got principal moments {principal.tolist()}")
    # A physical body's principal moments obey I_a + I_b >= I_c for every ordering.
    tolerance = 1e-12 * principal.sum()
    if principal[0] + principal[1] < principal[2] - tolerance:
        raise ValueError(
            f"{name}: principal moments must obey the triangle inequality I1 + I2 >= I3, "
            f"got {principal.tolist()}")
