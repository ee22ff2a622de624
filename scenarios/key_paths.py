"""Key paths, the names of a scenario's values: ``controller.window_steps``,
``disturbances[0].kind``, ``arm.com[1][0]``.

A variant's ``overrides`` and the command line's ``--set`` both write values at key paths into
the plain data of a scenario file (:func:`apply_override`) before it is loaded.
"""

import copy
import re
import typing
from typing import Any, Callable, Sequence

from limb_mpc.scenarios.errors import ScenarioError, fail, labelled, show
from limb_mpc.scenarios.type_check import optional_inner, schema_fields, unknown_key_hint

__all__ = ["parse_key_path", "format_key_path", "check_key_path", "apply_override"]

_KEY_PATH = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*(\[\d+\])*(\.[A-Za-z_][A-Za-z0-9_]*(\[\d+\])*)*$")
_KEY_TOKEN = re.compile(r"[A-Za-z_][A-Za-z0-9_]*|\[\d+\]")


def parse_key_path(path: str, where: str | None = None) -> list:
    """``"disturbances[0].kind"`` -> ``["disturbances", 0, "kind"]``; an error names ``where``
    first when given (:func:`~limb_mpc.scenarios.errors.labelled`), as do the functions below."""
    if not isinstance(path, str) or not _KEY_PATH.match(path):
        with labelled(where):
            raise ScenarioError(f"{path}: not a key path like controller.window_steps or "
                                f"disturbances[0].kind, got {path!r}")
    return [int(token[1:-1]) if token.startswith("[") else token
            for token in _KEY_TOKEN.findall(path)]


def format_key_path(tokens: Sequence) -> str:
    """The inverse of :func:`parse_key_path`; ``<root>`` for no tokens."""
    text = ""
    for token in tokens:
        text += f"[{token}]" if isinstance(token, int) else (f".{token}" if text else token)
    return text or "<root>"


def check_key_path(path: str, value: Any = None, schema=None) -> None:
    """Check that a key path names a field of the schema (:class:`Scenario` by default), so that a
    mistyped ``--set`` key is reported as the command line's, not the file's. ``variants`` is
    no field here: variants are chosen, not overridden."""
    from limb_mpc.scenarios.schema import Scenario

    node = Scenario if schema is None else schema
    tokens = parse_key_path(path)
    if tokens[0] == "variants" and node is Scenario:
        fail(path, "variants cannot be overridden (choose them with --variant)", value)
    for depth, token in enumerate(tokens):
        node = optional_inner(node) or node
        here = format_key_path(tokens[:depth + 1])
        if isinstance(token, int):
            if typing.get_origin(node) is not list:
                fail(here, f"{format_key_path(tokens[:depth])} is not a list", value)
            (node,) = typing.get_args(node)
            continue
        fields = schema_fields(node)
        if fields is None:
            fail(here, f"{format_key_path(tokens[:depth])} has no keys", value)
        if token not in fields:
            fail(here, f"unknown key ({unknown_key_hint(node, token, value, fields)})", value)
        node = fields[token]


def apply_override(data: dict, path: str, value: Any, where: str | None = None,
                   defaults: Callable[[list], Any] | None = None) -> dict:
    """Write ``value`` (a deep copy) at the key path in the plain-data mapping ``data``, in place,
    and return ``data``.

    Missing mappings along the way are created (``controller_arm.mass`` on a scenario without a
    ``controller_arm``), and an index one past a list's end appends, so ``disturbances[1]`` can
    add a disturbance; a larger index, or a key into a non-mapping, is an error. A list the data
    does not hold (``arm.mass`` of ``arm: {}``, for ``arm.mass[0]``) is first copied from
    ``defaults(tokens)``, the resolved value at that key path, when given. Whether the key exists
    in the schema is checked later, when the merged mapping is loaded.
    """
    with labelled(where):
        return _write(data, parse_key_path(path), value, defaults)


def _write(data: dict, tokens: list, value: Any, defaults) -> dict:
    node = data
    for depth, token in enumerate(tokens):
        last = depth == len(tokens) - 1
        parent_path = format_key_path(tokens[:depth])
        if isinstance(token, str):
            if not isinstance(node, dict):
                raise ScenarioError(f"{parent_path}: is not a mapping, so it has no key "
                                    f"{token!r}, got {show(node)}")
        else:
            if not isinstance(node, list):
                raise ScenarioError(f"{parent_path}: is not a list, so it has no index "
                                    f"[{token}], got {show(node)}")
            if token > len(node):
                raise ScenarioError(
                    f"{format_key_path(tokens[:depth + 1])}: index past the end of a list of "
                    f"{len(node)} (index {len(node)} appends), got {token}")
            if token == len(node):
                node.append(None)
        if last:
            node[token] = copy.deepcopy(value)
            return data
        if isinstance(token, str) and token not in node or node[token] is None:
            if isinstance(tokens[depth + 1], int):
                resolved = defaults(tokens[:depth + 1]) if defaults is not None else None
                node[token] = copy.deepcopy(resolved) if isinstance(resolved, list) else []
            else:
                node[token] = {}
        node = node[token]
    return data
