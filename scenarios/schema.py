"""The scenario schema: the dataclasses a scenario file is loaded into, and the units and
allowed ranges of their keys (the reference of docs/scenarios.md is generated from both).

A scenario file is YAML read into :class:`Scenario` with ``pydrake.common.yaml.yaml_load_typed``,
the pattern of Drake's ``examples/hardware_sim/hardware_sim.py``: every field has a default, a file
gives only what differs, unknown keys and wrong types are errors. Reading, key paths, checks,
loading and writing live beside this module, one job each:
:mod:`~limb_mpc.scenarios.yaml_io`, :mod:`~limb_mpc.scenarios.key_paths`,
:mod:`~limb_mpc.scenarios.type_check`, :mod:`~limb_mpc.scenarios.checks`,
:mod:`~limb_mpc.scenarios.loading`, :mod:`~limb_mpc.scenarios.writing`.

The arms
--------
``arm`` is the simulated plant, ``controller_arm`` (optional, ``null`` by default) the arm the
controller believes in, for studies of model mismatch. An :class:`ArmConfig` starts from a base
arm and replaces the fields it gives: the base is its ``preset`` (one of :data:`ARM_PRESETS`),
else the thesis's 50th-percentile limb (``upper_limb_50th``, Tables 3-4) for ``arm`` and the
resolved ``arm`` for ``controller_arm``, so ``controller_arm: {mass: [2.8, 0.6, 0.3]}`` is the plant
with a heavier hand. An arm with another number of joints than its base must give every
per-joint field. An arm has no ``name``: what it is follows from its preset and its fields.
``arm.anthropometry`` scales the preset's segments to a body size first (de Leva 1996).

Hand targets
------------
``desired`` (a :class:`DesiredConfig`) replaces ``desired_q`` by a hand target or a reaching task
(:class:`ReachStep` s); :mod:`~limb_mpc.scenarios.targets` predicts the postures when the scenario
is loaded (docs/posture.md).
"""

from collections import OrderedDict
from dataclasses import dataclass, field
from typing import NamedTuple

from limb_mpc.systems.body.arm_parameters import ArmParameters
from limb_mpc.systems.body.fatigue import FatigueConfig, FatigueParameters
from limb_mpc.systems.body.joint_stops import JointStops, JointStopsConfig
from limb_mpc.systems.body.strength import Strength, StrengthConfig
from limb_mpc.systems.control.mpc import MpcSettings
from limb_mpc.systems.field_doc import doc
from limb_mpc.systems.plant.disturbances import Disturbance
from pydrake.systems.analysis import SimulatorConfig

# No ``from __future__ import annotations`` here: yaml_load_typed reads the field types of these
# dataclasses at run time and would see strings.

__all__ = [
    "ARM_PRESETS",
    "ARM_SEGMENTS",
    "AnthropometryConfig",
    "ArmConfig",
    "BASE_VARIANT",
    "default_simulator_config",
    "DesiredConfig",
    "SIMULATOR_DOCS",
    "doc",
    "ReachStep",
    "REQUIRED_KEYS",
    "Required",
    "Scenario",
    "SEXES",
    "THESIS_INITIAL_Q",
    "Variant",
]

def default_simulator_config() -> SimulatorConfig:
    """Runge-Kutta 3 with error control at accuracy 1e-6, steps of at most 0.01 s (a new object)."""
    return SimulatorConfig(integration_scheme="runge_kutta3", accuracy=1e-6, max_step_size=0.01)


def picklable_state(holder) -> dict:
    """``holder.__dict__`` with its ``simulator`` as its fields: Drake's SimulatorConfig does not
    pickle, so a worker process gets the fields and builds it again."""
    state = dict(holder.__dict__)
    state["simulator"] = {f.name: getattr(holder.simulator, f.name)
                          for f in SimulatorConfig.__fields__}
    return state


BASE_VARIANT = "base"
# Thesis Table 5: the initial joint angles of every case (rad).
THESIS_INITIAL_Q = [1.39623, -0.6108, 0.26179]
# The arms a scenario can start from, by the name ``arm.preset`` takes.
ARM_PRESETS = {
    "upper_limb_50th": ArmParameters.upper_limb_50th,
    "spatial_arm_7dof": ArmParameters.spatial_arm_7dof,
}
DEFAULT_PRESET = "upper_limb_50th"
# The body segment each link of a preset is (link i is the body that joint i turns).
ARM_SEGMENTS = {
    "upper_limb_50th": ["upper arm", "forearm", "hand"],
    "spatial_arm_7dof": ["shoulder link (flexion; small)", "shoulder link (abduction; small)",
                         "upper arm (humerus, turned by humeral rotation)",
                         "elbow link (small)", "forearm (turned by pronation)",
                         "wrist link (flexion; small)", "hand (wrist deviation)"],
}
# The anthropometric model of each preset (ArmParameters.from_anthropometry's ``model``).
ANTHROPOMETRIC_MODELS = {"upper_limb_50th": "planar", "spatial_arm_7dof": "spatial_7dof"}
SEXES = ("female", "male")
ARM_FIELDS = ("a", "d", "alpha", "theta_offset", "mass", "com", "inertia", "q_lower", "q_upper",
              "tau_lower", "tau_upper", "gravity")
PER_JOINT_FIELDS = tuple(name for name in ARM_FIELDS if name not in ("a", "gravity"))


@dataclass
class AnthropometryConfig:
    """A body size: the arm's segments scaled from stature and body mass by de Leva's (1996)
    segment table (:meth:`ArmParameters.from_anthropometry`). The defaults are the mean male of
    Zatsiorsky-Seluyanov's sample, the table's reference subject."""

    stature: float = field(default=1.741, metadata=doc("m", "0.5..2.5", "standing height"))
    mass: float = field(default=73.0, metadata=doc("kg", "10..300", "body mass"))
    sex: str = field(default="male", metadata=doc(
        "", ", ".join(f"`{sex}`" for sex in SEXES), "which of de Leva's (1996) tables"))


@dataclass
class ArmConfig:
    """An arm: a preset (the base arm) and the :class:`ArmParameters` fields that replace the
    base's (``None``: the base's value; see the module docstring). With ``anthropometry`` the
    base is the preset's arm scaled to that body size."""

    preset: str | None = field(default=None, metadata=doc(
        "", ", ".join(f"`{name}`" for name in ARM_PRESETS),
        "the base arm (see the segments below); for `controller_arm` the default is the "
        "resolved `arm`"))
    anthropometry: AnthropometryConfig | None = field(default=None, metadata=doc(
        "", "a body size, below, or null",
        "scale the preset's segments (lengths, masses, centres of mass, inertias) to a body "
        "size; fields given replace the scaled ones"))
    a: list[float] | None = field(default=None, metadata=doc(
        "m", "one per joint", "DH link length along x_i; its length sets the number of joints"))
    d: list[float] | None = field(default=None, metadata=doc(
        "m", "one per joint", "DH offset along z_(i-1)"))
    alpha: list[float] | None = field(default=None, metadata=doc(
        "rad", "one per joint", "DH twist about x_i"))
    theta_offset: list[float] | None = field(default=None, metadata=doc(
        "rad", "one per joint", "DH angle at q_i = 0"))
    mass: list[float] | None = field(default=None, metadata=doc(
        "kg", "one per joint, > 0", "link mass"))
    com: list[list[float]] | None = field(default=None, metadata=doc(
        "m", "one per joint: [x, y, z], finite", "centre of mass in the link's DH frame"))
    inertia: list[list[list[float]]] | None = field(default=None, metadata=doc(
        "kg m^2", "one per joint: a symmetric 3x3, positive definite, triangle inequality",
        "inertia about the centre of mass, DH frame axes"))
    q_lower: list[float] | None = field(default=None, metadata=doc(
        "rad", "one per joint, < `q_upper`", "lower joint limit"))
    q_upper: list[float] | None = field(default=None, metadata=doc(
        "rad", "one per joint, > `q_lower`", "upper joint limit"))
    tau_lower: list[float] | None = field(default=None, metadata=doc(
        "N m", "one per joint, < `tau_upper`", "lower torque limit"))
    tau_upper: list[float] | None = field(default=None, metadata=doc(
        "N m", "one per joint, > `tau_lower`", "upper torque limit"))
    gravity: list[float] | None = field(default=None, metadata=doc(
        "m/s^2", "[x, y, z], finite", "gravity in the world (base) frame"))
    joint_stops: JointStopsConfig | None = field(default_factory=JointStopsConfig, metadata=doc(
        "", "joint stops, below, or null (none)",
        "passive moments past each joint limit, in the plant and in the controller's model "
        "(docs/human.md)"))
    strength: StrengthConfig | None = field(default=None, metadata=doc(
        "", "strength surfaces, below, or null (the torque box)",
        "the largest torque per joint and direction at each angle and speed (biorbd's "
        "Gauss3p); the plant applies at most that (docs/human.md)"))
    fatigue: FatigueConfig | None = field(default=None, metadata=doc(
        "", "fatigue settings, below, or null (none)",
        "three-compartment muscle fatigue per joint and direction; the plant applies at most "
        "the torque the muscles can still give (docs/human.md)"))

    @staticmethod
    def unknown_key_hint(key, value) -> str | None:
        """A ``name`` is what people write to choose an arm: say that the preset chooses it."""
        if key != "name":
            return None
        presets = ", ".join(ARM_PRESETS)
        if value in ARM_PRESETS:
            return f"did you mean preset: {value}? an arm is chosen by its preset, not named"
        return f"an arm is chosen by its preset ({presets}), not named"

    def to_parameters(self, base: ArmParameters | None = None) -> ArmParameters:
        """The validated arm: the preset's arm (else ``base``, else the 50th-percentile limb) with
        the fields given here replaced. Raises ``ValueError`` naming the field."""
        if self.preset is not None:
            if self.preset not in ARM_PRESETS:
                allowed = ", ".join(repr(name) for name in ARM_PRESETS)
                raise ValueError(f"preset: must be one of {allowed}, got {self.preset!r}")
            base = ARM_PRESETS[self.preset]()
        elif base is None or self.anthropometry is not None:
            base = ARM_PRESETS[DEFAULT_PRESET]()
        if self.anthropometry is not None:
            body = self.anthropometry
            model = ANTHROPOMETRIC_MODELS.get(self.preset or DEFAULT_PRESET)
            try:
                base = ArmParameters.from_anthropometry(body.stature, body.mass, body.sex, model)
            except ValueError as error:
                raise ValueError(f"anthropometry.{error}") from None
        changes = {name: getattr(self, name) for name in ARM_FIELDS
                   if getattr(self, name) is not None}
        if self.a is not None and len(self.a) != base.num_joints:
            # The base arm's per-joint values have the wrong length: name what is missing
            # rather than let ArmParameters report the base's values as if they were given.
            missing = [name for name in PER_JOINT_FIELDS if getattr(self, name) is None]
            if missing:
                others = f"; so must {', '.join(missing[1:])}" if missing[1:] else ""
                raise ValueError(
                    f"{missing[0]}: must be given for an arm of {len(self.a)} joints (the "
                    f"length of a; the base arm has {base.num_joints}){others}, got nothing")
        return base.replace(**changes) if changes else base


@dataclass
class ReachStep:
    """One step of a reaching task: from ``start`` (s) the controller steers to the posture that
    puts the hand at ``target`` (predicted), or to the posture ``q``."""

    start: float = field(default=0.0, metadata=doc(
        "s", ">= 0, increasing; the first 0", "the reach becomes active"))
    target: list[float] | None = field(default=None, metadata=doc(
        "m", "as `desired.target`; not with `q`", "the hand target"))
    q: list[float] | None = field(default=None, metadata=doc(
        "rad", "one per joint, finite; not with `target`", "a posture instead of a target"))
    predicted_q: list[float] | None = field(default=None, metadata=doc(
        "rad", "one per joint; written by `limb-mpc run`",
        "the predicted posture, as recorded; predicted again on every load"))


@dataclass
class DesiredConfig:
    """The desired state as hand targets (systems.body.posture.predict_posture), instead of
    ``desired_q``: one ``target``, or ``reaches``, a list of targets or postures with the times
    they become active. The other keys are the posture prediction's options, shared by every
    target (defaults: docs/posture.md)."""

    target: list[float] | None = field(default=None, metadata=doc(
        "m", "[x, y] (planar arm) or [x, y, z], finite; not with `reaches`",
        "the hand target, world frame"))
    reaches: list[ReachStep] = field(default_factory=list, metadata=doc(
        "", "a list of reaches, below; not with `target`",
        "a reaching task: targets or postures with the times they become active"))
    predicted_q: list[float] | None = field(default=None, metadata=doc(
        "rad", "one per joint; written by `limb-mpc run`",
        "the predicted posture as recorded in the resolved scenario; predicted again on every "
        "load"))
    hand_point: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0], metadata=doc(
        "m", "[x, y, z], finite", "the hand point in the last link's DH frame"))
    neutral_q: list[float] | None = field(default=None, metadata=doc(
        "rad", "one per joint, finite, or null (each joint's mid-range)",
        "the neutral posture the displacement is measured from"))
    joint_displacement: float = field(default=1.0, metadata=doc(
        "", ">= 0", "weight of the joint displacement term"))
    discomfort: float = field(default=1.0, metadata=doc(
        "", ">= 0", "weight of the discomfort term"))
    potential_energy: float = field(default=0.0, metadata=doc(
        "", ">= 0 (not all three 0)", "weight of the potential energy term"))
    joint_weights: list[float] | None = field(default=None, metadata=doc(
        "", "1 or one per joint, >= 0, or null (1 each)",
        "per-joint weights of the joint displacement"))
    discomfort_weights: list[float] | None = field(default=None, metadata=doc(
        "", "1 or one per joint, >= 0, or null (1 each)", "per-joint weights of the discomfort"))
    segment_weights: list[float] | None = field(default=None, metadata=doc(
        "", "1 or one per joint, >= 0, or null (1 each)",
        "per-segment weights of the potential energy"))
    tolerance: float = field(default=1e-7, metadata=doc(
        "m", "> 0, finite", "how far from the target the hand may end"))
    starts: int = field(default=8, metadata=doc(
        "", "integer 1..100", "starting postures of the prediction (seeded)"))
    seed: int = field(default=0, metadata=doc(
        "", "integer >= 0", "the seed of the random starting postures"))
    solver: str = field(default="snopt", metadata=doc(
        "", "`snopt`, `ipopt`", "the posture program's solver"))
    nearest: bool = field(default=False, metadata=doc(
        "", "true, false",
        "a target out of reach: the posture at the nearest reachable point with a warning "
        "(true) or an error (false)"))


@dataclass
class Variant:
    """One named variant: key paths (``controller.window_steps``) mapped to the values written
    there on top of the base scenario, in order."""

    name: str = field(default="", metadata=doc(
        "", "a file name: 1-100 letters, digits, `_ . + -`, no leading `.`; unique",
        "the variant's name (`--variant`)"))
    overrides: dict = field(default_factory=dict, metadata=doc(
        "", "key path: value",
        "values written at key paths over the base, e.g. `disturbances[0].kind: known`"))


# The unit, the allowed values and the meaning of the keys of Drake's SimulatorConfig
# (``Scenario.simulator``): the one type of the schema whose fields are not ours to annotate, a
# C++ struct bound to Python whose fields carry no dataclass metadata. Every other key documents
# itself on its field (:func:`doc`).
SIMULATOR_DOCS = {
    "integration_scheme": ("", "one of Drake's `GetIntegrationSchemes()`", "the integrator"),
    "max_step_size": ("s", "> 0, finite", "the integrator's largest step"),
    "accuracy": ("", "> 0, finite", "the error-controlled integrator's target accuracy"),
    "use_error_control": ("", "true, false", "adapt the step to `accuracy`"),
    "start_time": ("s", "0", "every run starts at t = 0"),
    "target_realtime_rate": ("", ">= 0, finite", "0: as fast as possible"),
    "publish_every_time_step": ("", "true, false", "Drake's publish option"),
}


@dataclass
class Scenario:
    """One simulation of the closed loop of thesis Figure 1. Defaults are the thesis's (Table 5:
    from rest at q0 toward qd = 0 for 5 s; Table 4 limb; the controller of systems.control.mpc)."""

    description: str = field(default="", metadata=doc(
        "", "text", "what the scenario shows; `limb-mpc list` prints its first line"))
    name: str = field(default="", metadata=doc(
        "", "a file name: 1-100 letters, digits, `_ . + -`, no leading `.`; empty: the file's stem",
        "the run's name and default output folder `runs/<name>`"))
    arm: ArmConfig = field(default_factory=ArmConfig, metadata=doc(
        "", "an arm, below", "the simulated arm"))
    controller_arm: ArmConfig | None = field(default=None, metadata=doc(
        "", "an arm, below, or null",
        "the arm the controller believes in (model mismatch); null: the simulated arm itself; "
        "fields not given come from `arm`"))
    initial_q: list[float] = field(default_factory=lambda: list(THESIS_INITIAL_Q), metadata=doc(
        "rad", "one per joint, finite, within `q_lower`..`q_upper`",
        "joint angles at t = 0; must be given for an arm that is not 3-joint"))
    initial_v: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0], metadata=doc(
        "rad/s", "one per joint, finite, within +-`max_speed`",
        "joint velocities at t = 0; zeros for an arm that is not 3-joint"))
    desired_q: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0], metadata=doc(
        "rad", "one per joint, finite (outside the limits: a warning)",
        "the posture the controller steers to; must be given for an arm that is not 3-joint"))
    desired_v: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0], metadata=doc(
        "rad/s", "one per joint, finite",
        "the desired joint velocities; zeros for an arm that is not 3-joint"))
    desired: DesiredConfig | None = field(default=None, metadata=doc(
        "", "hand targets, below, or null; not with `desired_q`",
        "the desired posture predicted from a hand target, or a reaching task"))
    disturbances: list[Disturbance] = field(default_factory=list, metadata=doc(
        "", "a list of disturbances, below", "forces on the arm"))
    controller: MpcSettings = field(default_factory=MpcSettings, metadata=doc(
        "", "controller settings, below", "the model-predictive controller"))
    simulator: SimulatorConfig = field(default_factory=default_simulator_config, metadata=doc(
        "", "simulator settings, below",
        "Drake's `SimulatorConfig`, applied with `ApplySimulatorConfig`"))
    duration: float = field(default=5.0, metadata=doc(
        "s", "> 0, finite; within the work caps (README)", "the simulated time"))
    log_period: float = field(default=0.01, metadata=doc(
        "s", "> 0, <= `duration`, <= `controller.dt`", "the sampling period of the saved arrays"))
    max_speed: float = field(default=100.0, metadata=doc(
        "rad/s", "> 0, <= 1000 (a work cap, README)",
        "a joint faster than this stops the run as diverged"))

    def __getstate__(self) -> dict:
        return picklable_state(self)

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state, simulator=SimulatorConfig(**state["simulator"]))

    def plant(self) -> ArmParameters:
        """The simulated arm (resolved once per process for each distinct ``arm``)."""
        return _resolved_arm(self.arm)

    def desired_schedule(self) -> tuple[list[float], list[list[float]]]:
        """(times s, postures rad): the desired postures and the times they become active; one
        posture from t = 0 unless ``desired.reaches`` is given. Needs a resolved scenario (the
        targets' postures predicted, :func:`limb_mpc.scenarios.targets.resolve_desired`)."""
        if self.desired is None or not self.desired.reaches:
            return [0.0], [list(self.desired_q)]
        return ([reach.start for reach in self.desired.reaches],
                [list(reach.q if reach.q is not None else reach.predicted_q)
                 for reach in self.desired.reaches])

    def model(self) -> ArmParameters:
        """The controller's arm: ``controller_arm`` over the plant, or the plant itself."""
        plant = self.plant()
        return plant if self.controller_arm is None else _resolved_arm(self.controller_arm,
                                                                         self.arm)

    def plant_joint_stops(self) -> JointStops | None:
        """The simulated arm's joint stops (``arm.joint_stops``), None when off."""
        config = self.arm.joint_stops
        return None if config is None else config.resolve(self.plant())

    def strength(self) -> Strength | None:
        """The muscles' strength surfaces (``arm.strength``), None for the torque box."""
        config = self.arm.strength
        return None if config is None else config.resolve(self.plant())

    def fatigue(self) -> FatigueParameters | None:
        """The muscles' fatigue (``arm.fatigue``), None when they never tire."""
        config = self.arm.fatigue
        return None if config is None else config.resolve(self.plant().num_joints)

    def model_joint_stops(self) -> JointStops | None:
        """The joint stops the controller's model holds: ``controller_arm.joint_stops`` at the
        controller's arm, else the plant's own."""
        if self.controller_arm is None:
            return self.plant_joint_stops()
        config = self.controller_arm.joint_stops
        return None if config is None else config.resolve(self.model())


# Resolved arms by the text of the configuration they come from (and of the plant's, for a
# controller's arm, which starts from it): a run's variants and a sweep's points mostly share
# their arms, and each distinct one is resolved (presets, body size, validation) once. The
# text of a dataclass holds every field, floats by their exact repr.
_RESOLVED_ARMS: OrderedDict = OrderedDict()
_RESOLVED_KEPT = 32


def _arm_key(config: ArmConfig) -> str:
    """The text of what an arm is resolved from (not its stops, strength or fatigue)."""
    return repr([config.preset, config.anthropometry,
                 *(getattr(config, name) for name in ARM_FIELDS)])


def _resolved_arm(config: ArmConfig, plant: ArmConfig | None = None) -> ArmParameters:
    """``config.to_parameters()``, over the plant ``plant`` resolves to when given."""
    key = (_arm_key(config), None if plant is None else _arm_key(plant))
    arm = _RESOLVED_ARMS.get(key)
    if arm is None:
        arm = config.to_parameters(None if plant is None else _resolved_arm(plant))
        _RESOLVED_ARMS[key] = arm
        while len(_RESOLVED_ARMS) > _RESOLVED_KEPT:
            _RESOLVED_ARMS.popitem(last=False)
    else:
        _RESOLVED_ARMS.move_to_end(key)
    return arm


# Per-joint state lists: their default is the thesis limb's; for an arm of another number of
# joints the velocities default to zeros and the angles must be given.
STATE_DEFAULTS = {"initial_q": "given", "initial_v": "zeros", "desired_q": "given",
                  "desired_v": "zeros"}

class Required(NamedTuple):
    """A key a mapping must give: one of ``keys`` (alternatives), and only ``when`` its
    ``(key, value)`` holds (the key's default counts when the mapping leaves it out)."""

    keys: tuple
    when: tuple | None = None


# The keys without a default, by the dataclass that holds them (the dataclass keeps a default,
# which yaml_load_typed needs, but a file must give the key). A disturbance's defaults would
# push with no force, for no time (start = end = 0), at 0 Hz, or at the link's proximal joint,
# where a push on link 1 turns no joint: a push that means nothing. Its direction keeps a
# default, straight up (90 deg), the direction of every push of the thesis's Table 6.
REQUIRED_KEYS = {
    "Disturbance": (Required(("magnitude",)), Required(("link",)), Required(("start",)),
                    Required(("end",)), Required(("distance", "point")),
                    Required(("frequency_hz",), when=("profile", "sinusoidal"))),
}
