"""Plain data checked against the schema's types before ``yaml_load_typed`` sees it.

The loader would refuse the same mistakes, but it names only the last key; this check names the
full key path (``disturbances[0].magnitude``) and suggests the key meant. It mirrors the loader's
rules, minus its text-to-number conversion: a quoted ``"4"`` is a mistake in a scenario.
"""

import dataclasses
import difflib
import types
import typing
from typing import Any

from limb_mpc.scenarios.errors import ScenarioError, fail

__all__ = ["check_data", "describe", "optional_inner", "schema_fields", "unknown_key_hint"]


def optional_inner(schema):
    """``T`` for ``T | None``, else None."""
    if typing.get_origin(schema) in (typing.Union, types.UnionType):
        args = typing.get_args(schema)
        if len(args) == 2 and args[1] is type(None):
            return args[0]
    return None


def schema_fields(schema) -> dict | None:
    """Field name -> type of a dataclass or of a C++ type bound with DefAttributesUsingSerialize
    (Drake's SimulatorConfig); None for anything else."""
    if dataclasses.is_dataclass(schema):
        return {f.name: f.type for f in dataclasses.fields(schema)}
    fields = getattr(schema, "__fields__", None)
    if fields is not None:
        return {f.name: f.type for f in fields}
    return None


def describe(schema) -> str:
    """``"a list of numbers"``: what a value of the type must be, as an error says it."""
    inner = optional_inner(schema)
    if inner is not None:
        return describe(inner)
    names = {float: "a number", int: "an integer", str: "text", bool: "true or false"}
    if schema in names:
        return names[schema]
    if typing.get_origin(schema) is list:
        (item,) = typing.get_args(schema)
        return "a list of " + describe(item).replace("a list", "lists").replace(
            "a number", "numbers").replace("an integer", "integers").replace(
            "a mapping", "mappings")
    return f"a mapping of {getattr(schema, '__name__', schema)} fields"


def unknown_key_hint(schema, key, value, known) -> str:
    """The parenthesised hint of an unknown key: the schema's own (a dataclass may define
    ``unknown_key_hint(key, value)`` for keys people are known to try), else the closest known
    key, else the list of known keys."""
    own = getattr(schema, "unknown_key_hint", None)
    hint = own(key, value) if callable(own) else None
    if hint:
        return hint
    close = difflib.get_close_matches(str(key), list(known), n=1)
    return f"did you mean {close[0]!r}?" if close else f"known keys: {', '.join(known)}"


def _check_primitive(value, schema, path: str) -> None:
    if schema is float:
        ok = type(value) in (int, float)
        if type(value) is int and ok:
            try:
                float(value)
            except OverflowError:
                fail(path, "must be a number of magnitude below 1.8e308", value)
    elif schema is int:
        ok = type(value) is int or (type(value) is float and value.is_integer())
    else:
        ok = type(value) is schema
    if not ok:
        fail(path, f"must be {describe(schema)}", value)


def _check_required(value: dict, schema, prefix: str) -> None:
    """The keys the schema's :data:`~limb_mpc.scenarios.schema.REQUIRED_KEYS` name, given (not
    null) in ``value``."""
    from limb_mpc.scenarios.schema import REQUIRED_KEYS

    for rule in REQUIRED_KEYS.get(getattr(schema, "__name__", ""), ()):
        if rule.when is not None:
            key, wanted = rule.when
            if value.get(key, getattr(schema(), key)) != wanted:
                continue
        if all(value.get(key) is None for key in rule.keys):
            alternatives = "".join(f", or {key}" for key in rule.keys[1:])
            condition = f" for a {rule.when[1]} {rule.when[0]}" if rule.when else ""
            raise ScenarioError(f"{prefix}{rule.keys[0]}: must be given{alternatives}"
                                f"{condition} (it has no default), got nothing")


def check_data(value: Any, schema, path: str = "<root>") -> None:
    """Raise :class:`ScenarioError` at the first value that ``schema`` does not admit (an
    unknown key, a wrong type, a null where a value is needed), naming its key path."""
    inner = optional_inner(schema)
    if inner is not None:
        if value is None:
            return
        schema = inner
    if value is None:
        fail(path, f"must be {describe(schema)}, not null", value)
    if schema in (float, int, str, bool):
        _check_primitive(value, schema, path)
        return
    if typing.get_origin(schema) is list:
        (item,) = typing.get_args(schema)
        if not isinstance(value, list):
            fail(path, f"must be {describe(schema)}", value)
        for i, element in enumerate(value):
            check_data(element, item, f"{path}[{i}]")
        return
    fields = schema_fields(schema)
    if fields is None:
        raise TypeError(f"no checker for schema type {schema!r}")  # a bug in the schema
    if not isinstance(value, dict):
        fail(path, f"must be {describe(schema)}", value)
    prefix = "" if path == "<root>" else f"{path}."
    for key, sub_value in value.items():
        if key not in fields:
            hint = unknown_key_hint(schema, key, sub_value, fields)
            fail(f"{prefix}{key}", f"unknown key ({hint})", sub_value)
        check_data(sub_value, fields[key], f"{prefix}{key}")
    _check_required(value, schema, prefix)
    if dataclasses.is_dataclass(schema):
        # Fields validated on assignment (Disturbance.profile, .kind) are tried on a probe, so
        # their error carries the key path too.
        probe = schema()
        for key, sub_value in value.items():
            if fields[key] in (float, int, str, bool):
                try:
                    setattr(probe, key, sub_value)
                except ValueError as error:
                    message = str(error).removeprefix(f"{key}: ")
                    raise ScenarioError(f"{prefix}{key}: {message}") from None
