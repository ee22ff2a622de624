"""The one error type of bad scenario input and how its one-line message is spelled.

Every message reads ``"<source>: <key.path>: <problem>, got <value>"``: the source is the
scenario file, ``<file>: variant V`` for a variant's override, or ``--set key.path=value`` for a
command-line override. A check knows only the key path: it raises
``"<key.path>: <problem>, got <value>"`` (:func:`fail`), and the code that knows the source (the
loader, or a public entry point given ``where``) puts it in front once (:func:`labelled`).
"""

import typing
from contextlib import contextmanager
from typing import Any

__all__ = ["ScenarioError", "fail", "labelled", "show"]


class ScenarioError(ValueError):
    """A bad scenario: the message is one line, ``"<source>: <key.path>: <problem>, got <value>"``.

    Runs of white space (a newline in a YAML key or value) are folded into one space, so the
    message a script catches is the very line the command line prints."""

    def __init__(self, message: str = ""):
        super().__init__(" ".join(str(message).split()))


# The longest value an error shows, in characters. A value is written only as far as shown,
# never whole: a list of a billion elements, or an integer of a million digits (which repr()
# refuses past 4300), costs no more to show than a short one.
_SHOWN = 80


def _short(value: Any, budget: int) -> str:
    """The start of ``value`` as it would read in YAML: at most about ``budget`` characters."""
    if isinstance(value, str):
        return repr(value[:budget])
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        try:
            return repr(value)
        except ValueError:  # more digits than Python writes out (4300)
            return f"an integer of about {int(value.bit_length() * 0.30103) + 1} digits"
    if isinstance(value, dict):
        keys = []
        for key in value:
            keys.append(_short(key, budget) if not isinstance(key, str) else key)
            if sum(len(k) + 2 for k in keys) > budget:
                break
        return "a mapping {" + ", ".join(keys) + "}"
    if isinstance(value, (list, tuple)):
        items = []
        for item in value:
            items.append(_short(item, budget))
            if sum(len(i) + 2 for i in items) > budget:
                break
        opening, closing = ("(", ",)" if len(value) == 1 else ")") if isinstance(
            value, tuple) else ("[", "]")
        return opening + ", ".join(items) + (closing if len(items) == len(value) else ", ...")
    return repr(value)[:budget + 1]


def show(value: Any) -> str:
    """A value as it would read in YAML, cut to one short line (see _SHOWN)."""
    text = " ".join(_short(value, _SHOWN).split())
    return text if len(text) <= _SHOWN else text[:_SHOWN - 3] + "..."


def fail(path: str, problem: str, value: Any) -> typing.NoReturn:
    """Raise the error of the value at the key path ``path``, without its source."""
    raise ScenarioError(f"{path}: {problem}, got {show(value)}")


@contextmanager
def labelled(where: str | None):
    """Put ``where`` (a source, or the key path the inner checks' paths are relative to) in
    front of a :class:`ScenarioError` raised inside; None: leave it as raised."""
    try:
        yield
    except ScenarioError as error:
        if where is None:
            raise
        raise ScenarioError(f"{where}: {error}") from None
