"""Locate, read and resolve a scenario file, once per run.

:func:`read_scenario` finds the file (a bundled scenario's name, a path, or a run folder) and
reads it once into a :class:`ScenarioSource`; :func:`load_scenario` and
:func:`load_and_validate` resolve its variants from that.

Resolving
---------
A file holds one *base* scenario and a list of ``variants``, each a name and a mapping of key
paths (``controller.window_steps``, ``disturbances[0].kind``) to values. A variant is resolved by
deep-copying the base's plain data, writing each override at its key path
(:func:`~limb_mpc.scenarios.key_paths.apply_override`), then the command line's ``--set``
values, so a value given on the command line always wins, and only then loading the merged
mapping with ``yaml_load_typed(schema=Scenario, defaults=Scenario())``: Drake's loader layers the
file over the dataclasses' defaults, as manipulation's ``station.py`` ``LoadScenario`` does.
Key paths with list indices (``disturbances[0].kind``) are no YAML document, so they are merged
as plain data rather than loaded as a second layer. A file without variants is one variant
named ``base``.

Who is to blame
---------------
An error names its source: the file, ``<file>: variant V`` when that variant's overrides cause
it, or ``--set key.path=value`` when a command-line value does (an error that appears only once
that value is written, even at another key: ``--set disturbances[0].link=3`` can put the
file's ``distance`` past the hand).
"""

import copy
import re
import unicodedata
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence

from pydrake.common.yaml import yaml_dump, yaml_load_typed

from limb_mpc.scenarios.checks import check_file_name, validate_scenario
from limb_mpc.scenarios.errors import ScenarioError, fail, labelled
from limb_mpc.scenarios.key_paths import apply_override, check_key_path, parse_key_path
from limb_mpc.scenarios.schema import (BASE_VARIANT, STATE_DEFAULTS, THESIS_INITIAL_Q, Scenario,
                                       Variant)
from limb_mpc.scenarios.targets import resolve_desired
from limb_mpc.scenarios.type_check import check_data
from limb_mpc.scenarios.writing import scenario_data
from limb_mpc.scenarios.work import CAPS, WorkCaps, check_work
from limb_mpc.scenarios.yaml_io import flow_yaml, read_scenario_file

__all__ = [
    "ScenarioSource",
    "SetArgument",
    "locate_scenario",
    "scenario_label",
    "read_scenario",
    "parse_variants",
    "resolve",
    "load_scenario",
    "load_and_validate",
]


class SetArgument(tuple):
    """A ``--set`` value: the pair ``(key path, value)``, and ``text``, the argument as typed
    (``duration=0.3``), which errors it causes start with. A plain pair gets the text of its value
    written as YAML."""

    def __new__(cls, path: str, value: Any, text: str | None = None):
        argument = super().__new__(cls, (path, value))
        argument.text = text.strip() if text is not None else f"{path}={flow_yaml(value)}"
        return argument

    @property
    def where(self) -> str:
        return f"--set {self.text}"


def _set_arguments(sets) -> list[SetArgument]:
    return [item if isinstance(item, SetArgument) else SetArgument(*item) for item in sets]


@dataclass
class ScenarioSource:
    """A scenario file read once: its path, its base mapping as plain data (without
    ``variants``), its declared variants (one named ``base`` if it declares none) and how
    messages name it (:func:`scenario_label`)."""

    path: Path
    data: dict
    variants: list
    label: str = ""


def locate_scenario(path_or_name) -> Path:
    """A bundled scenario's name (``case1``), a path to a YAML file, or a run folder (its
    ``scenario.yaml``)."""
    from limb_mpc.scenarios import bundled_scenarios

    bundled = bundled_scenarios()
    text = str(path_or_name)
    if text in bundled and not Path(text).exists():
        return bundled[text]
    path = Path(text)
    if path.exists() and not path.is_dir():
        return path  # a file, or a device or pipe (/dev/null reads as an empty file)
    if path.is_dir() and (path / "scenario.yaml").is_file():
        return path / "scenario.yaml"
    if path.suffix in (".yaml", ".yml") or "/" in text or path.exists():
        raise ScenarioError(f"{path}: cannot read the scenario file: "
                            f"{'is a directory' if path.is_dir() else 'No such file'}")
    raise ScenarioError(f"{text}: not a bundled scenario ({', '.join(bundled)}) nor a YAML file, "
                        f"got {text!r}")


def scenario_label(path_or_name) -> str:
    """How messages name a scenario: as its user gave it, a bundled one by its name (``case1``,
    not where the package is installed), a file by its path as given (a run folder's by its
    ``scenario.yaml``)."""
    from limb_mpc.scenarios import bundled_scenarios

    text = str(path_or_name)
    if text in bundled_scenarios() and not Path(text).exists():
        return text
    return str(locate_scenario(text))


def parse_variants(raw: Any) -> list[Variant]:
    """The ``variants`` list of a file: mappings of ``name`` (unique, usable as a folder and array
    name) and ``overrides`` (key path -> value). An error names the key path only."""
    if raw is None:
        return []
    if not isinstance(raw, list):
        fail("variants", "must be a list of {name, overrides} mappings", raw)
    variants, seen = [], set()
    for i, entry in enumerate(raw):
        path = f"variants[{i}]"
        if not isinstance(entry, dict):
            fail(path, "must be a mapping with keys name and overrides", entry)
        for key in entry:
            if key not in ("name", "overrides"):
                fail(f"{path}.{key}", "unknown key (known keys: name, overrides)", entry[key])
        name = entry.get("name")
        check_file_name(f"{path}.name", name)
        if name in seen:
            fail(f"{path}.name", "must be unique among the variants", name)
        seen.add(name)
        overrides = entry.get("overrides") or {}
        if not isinstance(overrides, dict):
            fail(f"{path}.overrides", "must be a mapping of key paths to values", overrides)
        for key in overrides:
            parse_key_path(key, f"{path}.overrides")
        variants.append(Variant(name=name, overrides=overrides))
    return variants


def read_scenario(path_or_name) -> ScenarioSource:
    """Locate and read a scenario file and parse its variants; a :class:`ScenarioSource` is
    returned as it is."""
    if isinstance(path_or_name, ScenarioSource):
        return path_or_name
    path = locate_scenario(path_or_name)
    data = read_scenario_file(path)
    with labelled(str(path)):
        variants = parse_variants(data.pop("variants", None))
    return ScenarioSource(path, data, variants or [Variant(name=BASE_VARIANT)],
                          scenario_label(path_or_name))


# ------------------------------------------------------------------------------ resolving
def _fit_state_defaults(scenario: Scenario, data: Mapping) -> None:
    """The per-joint state lists a file leaves out default to the thesis limb's 3 values; for an
    arm of another number of joints the velocities become zeros and the angles must be given."""
    try:
        n = scenario.plant().num_joints
    except ValueError:
        return  # a bad arm: validate_scenario names it
    for key, rule in STATE_DEFAULTS.items():
        if key in data or len(getattr(scenario, key)) == n:
            continue
        if key == "desired_q" and data.get("desired") is not None:
            continue  # predicted from the hand target (scenarios.targets)
        if rule == "zeros":
            setattr(scenario, key, [0.0] * n)
        else:
            default = THESIS_INITIAL_Q if key == "initial_q" else getattr(Scenario(), key)
            raise ScenarioError(
                f"{key}: must be given for an arm of {n} joints (one angle per joint, rad; the "
                f"default {default} is the 3-joint thesis limb's), got nothing")


def _typed(data: dict) -> Scenario:
    check_data(data, Scenario)
    try:
        scenario = yaml_load_typed(schema=Scenario, data=yaml_dump(data), defaults=Scenario())
    except (RuntimeError, ValueError, TypeError) as error:
        # check_data mirrors the loader's rules, so this is a fallback for what it missed.
        raise ScenarioError(f"<root>: {error}") from None
    given = data.get("controller_arm")
    if scenario.controller_arm is not None and isinstance(given, dict) \
            and "joint_stops" not in given:
        # The controller's arm restates what it does not give from the plant's, its stops
        # too (the schema's default would be the default stops, whatever the plant has).
        scenario.controller_arm.joint_stops = copy.deepcopy(scenario.arm.joint_stops)
    _fit_state_defaults(scenario, data)
    return scenario


def _resolved_value(data: dict, tokens: list):
    """The value at a key path of the scenario that ``data`` resolves to, or None."""
    try:
        resolved = scenario_data(_typed(copy.deepcopy(data)))
    except ValueError:  # ScenarioError too: the merged data's error is reported later
        return None
    if tokens[0] == "controller_arm" and "controller_arm" not in resolved:
        resolved["controller_arm"] = resolved["arm"]  # the controller's arm defaults to it
    node = resolved
    for token in tokens:
        try:
            node = node[token]
        except (KeyError, IndexError, TypeError):
            return None
    return node


def _attempt(base_data: Mapping, layers: Sequence, validate: bool,
             caps: WorkCaps | None = CAPS):
    """(scenario, warnings or None) for the base data with the layers' key paths written; an
    error or a warning names the key path only."""
    data = copy.deepcopy(dict(base_data))
    data.pop("variants", None)
    for _, pairs in layers:
        for path, value in pairs:
            apply_override(data, path, value, defaults=lambda tokens: _resolved_value(data, tokens))
    scenario = _typed(data)
    notes = resolve_desired(scenario, data)
    if not validate:
        return scenario, None
    warnings = notes + validate_scenario(scenario)
    check_work(scenario, caps)
    return scenario, warnings


def _resolve_layers(base_data: Mapping, layers: Sequence, where: str, validate: bool,
                    caps: WorkCaps | None = CAPS):
    """:func:`_attempt`, its warnings named by ``where``; an error is named by the layer it first
    appears with (see the module docstring), else by ``where``: each layer is
    ``(label, [(key path, value), ...])``."""
    try:
        scenario, warnings = _attempt(base_data, layers, validate, caps)
        return scenario, warnings and [f"{where}: {warning}" for warning in warnings]
    except ScenarioError as error:
        problem = str(error)
    for k in range(len(layers), 0, -1):
        if _fails_with(base_data, layers[:k - 1], validate, caps) != problem:
            label = layers[k - 1][0]
            if k > 1 and _fails_with(base_data, [layers[k - 1]], validate, caps) != problem:
                # Only the layers before it make this one wrong (a --set that clashes with one
                # variant's override, or with another --set): name those without which this
                # error is not the one given.
                earlier = layers[:k - 1]
                needed = [name.removeprefix(f"{where}: ")
                          for j, (name, _) in enumerate(earlier)
                          if _fails_with(base_data, [*earlier[:j], *earlier[j + 1:],
                                                     layers[k - 1]], validate, caps) != problem]
                if needed:
                    label = f"{label} (with {', '.join(needed)})"
            raise ScenarioError(f"{label}: {problem}") from None
    raise ScenarioError(f"{where}: {problem}") from None


def _fails_with(base_data: Mapping, layers: Sequence, validate: bool,
                caps: WorkCaps | None) -> str | None:
    """The error ``layers`` give on the base (without its source), or None."""
    try:
        _attempt(base_data, layers, validate, caps)
    except ScenarioError as error:
        return str(error)
    return None


def _set_layers(sets: Sequence[SetArgument]) -> list:
    return [(argument.where, [argument]) for argument in sets]


def resolve(base_data: Mapping, overrides: Mapping[str, Any] | Sequence = (),
            sets: Sequence = (), where: str = "<data>") -> Scenario:
    """A typed :class:`Scenario` from plain data: a deep copy of ``base_data`` (without its
    ``variants``), then ``overrides`` and then ``sets`` (``(key path, value)`` pairs or
    :class:`SetArgument`) written at their key paths, checked, then loaded with
    ``yaml_load_typed``. An error names ``where``, or the ``--set`` that causes it."""
    pairs = list(overrides.items()) if isinstance(overrides, Mapping) else list(overrides)
    layers = [(where, pairs), *_set_layers(_set_arguments(sets))]
    return _resolve_layers(base_data, layers, where, validate=False)[0]


def _choose(source: ScenarioSource, variants: Sequence[str] | None, where: str) -> list[Variant]:
    known = [v.name for v in source.variants]
    chosen = list(variants) if variants else known
    for wanted in chosen:
        if wanted not in known:
            raise ScenarioError(f"{where}: variants: no variant named {wanted!r} "
                                f"(the file has {', '.join(known)}), got {wanted!r}")
    return [v for v in source.variants if v.name in chosen]


def _load(path_or_name, variants, sets, validate: bool, caps: WorkCaps | None = CAPS,
          with_base: bool = True):
    sets = _set_arguments(sets)
    for argument in sets:
        with labelled(argument.where):
            check_key_path(*argument)
    source = read_scenario(path_or_name)
    where = source.label or str(source.path)
    base = name = None
    if with_base:
        base, name = _base(source, sets, where)
    chosen = _choose(source, variants, where)
    # The name is the base's; a variant's own scenario carries it too unless its overrides
    # write the name, so without the base only then is the base resolved for it.
    if base is None and any("name" in variant.overrides for variant in chosen):
        base, name = _base(source, sets, where)
    resolved = []
    for variant in chosen:
        layers = [(f"{where}: variant {variant.name}", list(variant.overrides.items())),
                  *_set_layers(sets)]
        scenario, warnings = _resolve_layers(source.data, layers, where, validate, caps)
        name = name or _scenario_name(scenario, source, where)
        scenario.name = name
        resolved.append((variant.name, scenario, warnings))
    return source, name, base, resolved


def _base(source: ScenarioSource, sets: Sequence[SetArgument], where: str):
    base, _ = _resolve_layers(source.data, _set_layers(sets), where, validate=False)
    base.name = _scenario_name(base, source, where)
    return base, base.name


def _scenario_name(scenario: Scenario, source: ScenarioSource, where: str) -> str:
    """The scenario's ``name``, else the file's stem made a plain file name
    (:func:`name_from_stem`). A given name is checked with the other fields."""
    if scenario.name:
        return scenario.name
    name = name_from_stem(source.path.stem)
    with labelled(where):
        try:
            check_file_name("name", name)
        except ScenarioError:  # a file "...yaml" has the stem "..", which gives no name
            fail("name", f"must be a plain file name: 1 to 100 letters, digits and _ . + -, "
                         f"not starting with a dot; the file has no name key and its file name "
                         f"{source.path.name!r} gives none: give it a name: key or rename the "
                         f"file", source.path.stem)
    return name


def name_from_stem(stem: str) -> str:
    """A scenario file's stem as a run's name, a plain file name: accents dropped (``café``:
    ``cafe``), each run of other characters than letters, digits and ``_ . + -`` one ``_``
    (``my case``: ``my_case``), at most 100 characters. A stem with no ASCII letter or digit
    (``..``, ``日本``) is returned as it is, for the check to refuse."""
    plain = unicodedata.normalize("NFKD", stem).encode("ascii", "ignore").decode("ascii")
    plain = re.sub(r"[^A-Za-z0-9_.+-]+", "_", plain)[:100]
    return plain if re.match(r"[A-Za-z0-9]", plain.lstrip("._")) and plain[0] != "." else stem


def load_scenario(path_or_name, variants: Sequence[str] | None = None, sets: Sequence = ()):
    """Read a scenario file (or a bundled scenario by name, or a :class:`ScenarioSource`) and
    resolve its variants.

    Returns ``(name, base_data, [(variant_name, Scenario), ...])``: the scenario's name (its
    ``name`` key, else the file's stem), the file's base mapping as plain data (without
    ``variants``), and every variant resolved, or only those named in ``variants``, in the
    file's order. ``sets`` are (key path, value) pairs applied to every variant last.
    Raises :class:`ScenarioError` naming the file and key path; nothing is validated beyond the
    schema (see :func:`validate_scenario`).
    """
    source, name, _, resolved = _load(path_or_name, variants, sets, validate=False)
    return name, source.data, [(variant, scenario) for variant, scenario, _ in resolved]


def load_and_validate(path_or_name, variants: Sequence[str] | None = None, sets: Sequence = (),
                      caps: WorkCaps | None = CAPS, with_base: bool = True):
    """:func:`load_scenario`, then :func:`validate_scenario` on every chosen variant.

    Returns ``(name, base, [(variant_name, Scenario, warnings), ...])`` with ``base`` the base
    scenario (``sets`` applied). An error that the variant's overrides cause, rather than the
    base, names the variant: ``"<file>: variant known: <key.path>: ..."``; one that a ``--set``
    causes names it: ``"--set duration=-1: duration: ..."``. A variant that asks for more work
    than ``caps`` allow is refused too (:mod:`~limb_mpc.scenarios.work`; None: no caps).
    With ``with_base=False`` the base is None, not resolved (a sweep's points need only their
    variants: it is half the work of one variant).
    """
    _, name, base, resolved = _load(path_or_name, variants, sets, validate=True, caps=caps,
                                    with_base=with_base)
    return name, base, resolved
