"""The YAML dialect of scenario files: strict reading and the matching writer.

PyYAML's safe loader, made stricter and friendlier: a key given twice in one mapping is an error
(PyYAML would silently keep the last), ``1e-6`` is a float as in YAML 1.2 (PyYAML follows
YAML 1.1 and reads it as text), and a document may hold at most :data:`MAX_YAML_VALUES` values
counted with every alias expanded: ten lines of aliases of aliases (a "billion laughs") would
otherwise be a billion values to check, copy and write back. The writer quotes text that the
reader would take for a number, so what is written reads back the same.
"""

import re
from pathlib import Path
from typing import Any

import yaml

from limb_mpc.scenarios.errors import ScenarioError, show

__all__ = ["MAX_YAML_VALUES", "MAX_YAML_DEPTH", "read_scenario_file", "parse_yaml_value",
           "dump_yaml", "flow_yaml"]

# The most values (scalars, lists, mappings) a document may expand to, and the deepest it may
# nest. The largest bundled scenario, a 7-joint arm given in full, holds a few hundred values,
# nested 6 deep (a variant's override of an arm's inertia).
MAX_YAML_VALUES = 100_000
MAX_YAML_DEPTH = 50

_FLOAT = re.compile(r"""^[-+]?(?:[0-9][0-9_]*(?:\.[0-9_]*)?|\.[0-9_]+)(?:[eE][-+]?[0-9]+)?$
                        |^[-+]?\.(?:inf|Inf|INF)$|^\.(?:nan|NaN|NAN)$""", re.X)


class _ScenarioLoader(yaml.SafeLoader):
    """The safe loader with duplicate keys refused and YAML 1.2 floats (see the module)."""

    def construct_mapping(self, node, deep=False):
        seen = {}
        for key_node, _ in node.value:
            if key_node.tag == "tag:yaml.org,2002:merge":
                continue  # ``<<: *anchor``: merged by super(), explicit keys win over merged ones
            key = self.construct_object(key_node, deep=True)
            try:
                hash(key)
            except TypeError:
                continue  # super() reports the unhashable key as a YAML error with its line
            if key in seen:
                raise yaml.constructor.ConstructorError(
                    None, None, f"duplicate key {key!r} (first given on line {seen[key] + 1})",
                    key_node.start_mark)
            seen[key] = key_node.start_mark.line
        return super().construct_mapping(node, deep=deep)

    def construct_yaml_int(self, node):
        try:
            return super().construct_yaml_int(node)
        except ValueError:  # Python reads no integer of more than 4300 digits
            raise yaml.constructor.ConstructorError(
                None, None, f"an integer of {len(node.value)} characters, too long to read",
                node.start_mark) from None


_ScenarioLoader.add_constructor("tag:yaml.org,2002:int", _ScenarioLoader.construct_yaml_int)


def _expanded_size(node, sizes: dict, cap: int, depth: int = 1) -> int:
    """How many values ``node`` stands for with every alias expanded (an alias is the very node
    it names, so each distinct node is counted once and reused), stopping past ``cap``; nested
    deeper than :data:`MAX_YAML_DEPTH` is an error."""
    if depth > MAX_YAML_DEPTH:
        raise yaml.composer.ComposerError(None, None, f"nested more than {MAX_YAML_DEPTH} "
                                          f"deep", node.start_mark)
    key = id(node)
    if key in sizes:
        if sizes[key] is None:
            raise yaml.composer.ComposerError(None, None, "an alias inside the value it names "
                                              "(a recursive value)", node.start_mark)
        return sizes[key]
    sizes[key] = None  # being counted
    size = 1
    if isinstance(node, yaml.SequenceNode):
        children = node.value
    elif isinstance(node, yaml.MappingNode):
        children = [child for pair in node.value for child in pair]
    else:
        children = []
    for child in children:
        size += _expanded_size(child, sizes, cap, depth + 1)
        if size > cap:
            break
    sizes[key] = size
    return size


def _load_yaml(text: str):
    """One YAML document as plain data, refused past :data:`MAX_YAML_VALUES` values."""
    loader = _ScenarioLoader(text)
    try:
        try:
            node = loader.get_single_node()
        except RecursionError:  # PyYAML composes recursively: nested past Python's stack
            raise yaml.composer.ComposerError(None, None, f"nested more than {MAX_YAML_DEPTH} "
                                              f"deep", loader.get_mark()) from None
        if node is None:
            return None
        if _expanded_size(node, {}, MAX_YAML_VALUES) > MAX_YAML_VALUES:
            raise yaml.composer.ComposerError(
                None, None, f"more than {MAX_YAML_VALUES} values once its aliases are expanded",
                node.start_mark)
        return loader.construct_document(node)
    finally:
        loader.dispose()


_ScenarioLoader.yaml_implicit_resolvers = {
    key: [(tag, regexp) for tag, regexp in resolvers if tag != "tag:yaml.org,2002:float"]
    for key, resolvers in yaml.SafeLoader.yaml_implicit_resolvers.items()}
_ScenarioLoader.add_implicit_resolver("tag:yaml.org,2002:float", _FLOAT,
                                      list("-+0123456789."))


class _ScenarioDumper(yaml.SafeDumper):
    """Writes what :class:`_ScenarioLoader` reads back the same: text such as ``1e-6`` is quoted,
    since the loader would read it as a number."""


_ScenarioDumper.yaml_implicit_resolvers = _ScenarioLoader.yaml_implicit_resolvers
_ScenarioDumper.add_representer(str, lambda dumper, text: dumper.represent_scalar(
    "tag:yaml.org,2002:str", text, style="|" if "\n" in text.rstrip("\n") else None))


def dump_yaml(data) -> str:
    """Plain data as block YAML in the order given, short lists inline."""
    return yaml.dump(data, Dumper=_ScenarioDumper, sort_keys=False, default_flow_style=None,
                     width=100, allow_unicode=True)


def flow_yaml(value) -> str:
    """A value on one line as YAML, the way it would be typed after ``--set key=``."""
    text = yaml.dump(value, Dumper=_ScenarioDumper, default_flow_style=True, width=float("inf"),
                     allow_unicode=True)
    return text.removesuffix("\n...\n").strip()


def _yaml_problem(error: yaml.YAMLError) -> str:
    mark = getattr(error, "problem_mark", None) or getattr(error, "context_mark", None)
    problem = getattr(error, "problem", None) or str(error)
    context = getattr(error, "context", None)
    context_mark = getattr(error, "context_mark", None)
    if context and context_mark is not None and mark is not None \
            and context_mark.line != mark.line:
        # PyYAML notices an unclosed [ or { only on a later line; say where it was opened.
        context += f" opened on line {context_mark.line + 1}, column {context_mark.column + 1}"
    text = f"{context}: {problem}" if context and "duplicate" not in problem else problem
    where = f"line {mark.line + 1}, column {mark.column + 1}" if mark is not None else "?"
    return f"{where}: YAML syntax error: {' '.join(text.split())}"


def read_scenario_file(path) -> dict:
    """The file's YAML as plain data (dict, list, str, float...). Root keys that start with an
    underscore are dropped, as Drake's loader does, so they can hold YAML anchors to reuse."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")  # YAML is UTF-8, whatever the locale
    except OSError as error:
        raise ScenarioError(f"{path}: cannot read the scenario file: "
                            f"{error.strerror or error}") from None
    except UnicodeDecodeError as error:
        raise ScenarioError(f"{path}: not a text file: {error.reason}") from None
    try:
        data = _load_yaml(text)
    except yaml.YAMLError as error:
        raise ScenarioError(f"{path}: {_yaml_problem(error)}") from None
    if data is None:
        raise ScenarioError(f"{path}: empty scenario file, got no YAML mapping")
    if not isinstance(data, dict):
        raise ScenarioError(f"{path}: the file must be a YAML mapping of scenario keys, "
                            f"got {show(data)}")
    for key in [key for key in data if isinstance(key, str) and key.startswith("_")]:
        del data[key]
    return data


def parse_yaml_value(text: str, where: str = "--set") -> Any:
    """A command-line value read as YAML: ``3`` is a number, ``known`` text, ``[10, 20]`` a
    list, ``1e-6`` a float; an empty value is null."""
    try:
        return _load_yaml(text)
    except yaml.YAMLError as error:
        raise ScenarioError(f"{where}: not a YAML value ({_yaml_problem(error)}), "
                            f"got {show(text)}") from None
