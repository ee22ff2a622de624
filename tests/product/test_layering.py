"""The layers point one way, and so do the rooms of systems/: checked on every module's imports,
found by parsing its source (at module level, inside functions and under TYPE_CHECKING alike).

    systems/ (the body, the plant, the controller)  <-  scenarios/ (the scenario format)
        <-  diagrams/ (running, what a run writes)  <-  limb_mpc/cli.py and the front door

A lower layer never imports a higher one. Inside systems/, each room (subpackage) names in its
``__init__`` docstring, in a paragraph that starts "May import:", the other rooms its modules may
import; an import into any other room fails, and so would permissions that form a cycle.
"""

import ast
import re
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
SETUPTOOLS = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
FOLDERS = {package: ROOT / SETUPTOOLS["package-dir"][package]
           for package in SETUPTOOLS["packages"]}

# The layers, lowest first: a module may import its own layer's and lower layers' modules.
LAYERS = ("limb_mpc.systems", "limb_mpc.scenarios", "limb_mpc.diagrams", "limb_mpc")

def modules() -> dict[str, Path]:
    """Every module of the installed package by its dotted name (a package by its own)."""
    found = {}
    for package, folder in FOLDERS.items():
        for path in sorted(folder.glob("*.py")):
            found[package if path.name == "__init__.py" else f"{package}.{path.stem}"] = path
    return found


MODULES = modules()


def imports(source: str, module: str, is_package: bool) -> list[tuple[int, str, str]]:
    """(line, statement, imported module) of every limb_mpc import in ``source``, in line order,
    relative ones resolved; ``from P import name`` imports P.name where that is a module, else P."""
    tree = ast.parse(source)
    found = []
    here = module if is_package else module.rpartition(".")[0]
    for node in ast.walk(tree):
        targets = []
        if isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parent = here.split(".")[:len(here.split(".")) - node.level + 1]
                base = ".".join(parent + ([base] if base else []))
            targets = [f"{base}.{alias.name}" if f"{base}.{alias.name}" in MODULES else base
                       for alias in node.names]
        elif (isinstance(node, ast.Call) and node.args
              and isinstance(node.args[0], ast.Constant) and isinstance(node.args[0].value, str)
              and getattr(node.func, "attr", getattr(node.func, "id", None))
              in ("import_module", "__import__")):
            targets = [node.args[0].value]
        targets = [t for t in targets if t == "limb_mpc" or t.startswith("limb_mpc.")]
        if targets:
            statement = (ast.get_source_segment(source, node) or "").splitlines()[0]
            found.extend((node.lineno, statement, target) for target in dict.fromkeys(targets))
    return sorted(found)


def layer(module: str) -> int:
    for rank, prefix in enumerate(LAYERS):
        if module == prefix or module.startswith(prefix + "."):
            return rank
    raise AssertionError(f"{module} is in no layer")


def upward_imports() -> list[tuple[str, str, str]]:
    """(file, imported module, the readable report) of every import into a higher layer."""
    found = []
    for module, path in MODULES.items():
        for line, statement, target in imports(path.read_text(), module,
                                               path.name == "__init__.py"):
            if layer(target) > layer(module):
                file = str(path.relative_to(ROOT))
                found.append((file, target, f"{file}:{line}: `{statement}`: "
                              f"{LAYERS[layer(module)]} imports {target}, a higher layer"))
    return found


def test_no_lower_layer_imports_a_higher_one():
    offending = [report for _, _, report in upward_imports()]
    assert not offending, ("a lower layer imports a higher one (move the shared name down):\n"
                           + "\n".join(offending))


ROOMS = {package.rpartition(".")[2]: folder for package, folder in FOLDERS.items()
         if package.startswith("limb_mpc.systems.")}


def may_import(room: str) -> set[str]:
    """The rooms named in the room's "May import:" paragraph."""
    docstring = ast.get_docstring(ast.parse((ROOMS[room] / "__init__.py").read_text())) or ""
    paragraph = next((p for p in docstring.split("\n\n") if p.startswith("May import:")), None)
    assert paragraph is not None, f"systems/{room}/__init__.py says nothing that starts " \
                                  "'May import:'"
    named = set(re.findall(r"limb_mpc\.systems\.(\w+)", paragraph))
    assert named <= set(ROOMS), \
        f"systems/{room}/__init__.py names rooms that do not exist: {named - set(ROOMS)}"
    return named


def room(module: str) -> str | None:
    parts = module.split(".")
    in_room = len(parts) > 2 and parts[:2] == ["limb_mpc", "systems"] and parts[2] in ROOMS
    return parts[2] if in_room else None


def test_every_systems_module_lives_in_a_room_or_below_them_all():
    """A module at systems/'s top level is shared by every room, so it imports no limb_mpc
    module; any other belongs in the room of what it models."""
    folder = FOLDERS["limb_mpc.systems"]
    loose = [f"{path.name} imports {target}" for path in sorted(folder.glob("*.py"))
             if path.name != "__init__.py"
             for _, _, target in imports(path.read_text(), f"limb_mpc.systems.{path.stem}", False)]
    assert not loose, f"put these in a room of systems/ ({', '.join(sorted(ROOMS))}): {loose}"
    unlisted = [p.parent.name for p in folder.glob("*/__init__.py") if p.parent.name not in ROOMS]
    assert not unlisted, f"list these rooms in pyproject.toml's [tool.setuptools]: {unlisted}"


def test_a_room_imports_only_the_rooms_its_init_allows():
    offending = []
    for module, path in MODULES.items():
        home = room(module)
        if home is None:
            continue
        allowed = may_import(home) | {home}
        listed = ", ".join(sorted(allowed - {home})) or "none"
        for line, statement, target in imports(path.read_text(), module,
                                               path.name == "__init__.py"):
            if room(target) is not None and room(target) not in allowed:
                offending.append(f"{path.relative_to(ROOT)}:{line}: `{statement}`: room {home} "
                                 f"imports room {room(target)}, which systems/{home}/__init__.py "
                                 f"does not allow (it allows {listed})")
    assert not offending, "\n".join(offending)


def test_the_rooms_permissions_form_no_cycle():
    permissions = {name: may_import(name) for name in ROOMS}
    done: set[str] = set()

    def visit(name: str, path: list[str]) -> None:
        assert name not in path, f"the rooms' May import paragraphs form a cycle: " \
                                 f"{' -> '.join(path + [name])}"
        if name not in done:
            for other in sorted(permissions[name]):
                visit(other, path + [name])
            done.add(name)

    for name in sorted(permissions):
        visit(name, [])


def test_an_import_inside_a_function_is_found():
    """The checks above can fail: a function's import, a relative one and one by name are seen."""
    source = ("import numpy\n"
              "def later():\n"
              "    from limb_mpc.diagrams.simulation import simulate\n"
              "from ..codegen import kernels\n"
              "importlib.import_module('limb_mpc.cli')\n")
    found = list(imports(source, "limb_mpc.systems.plant.arm_system", False))
    assert [(line, target) for line, _, target in found] == [
        (3, "limb_mpc.diagrams.simulation"), (4, "limb_mpc.systems.codegen.kernels"),
        (5, "limb_mpc.cli")]
    assert found[0][1] == "from limb_mpc.diagrams.simulation import simulate"
    assert [layer(target) > layer("limb_mpc.systems.plant") for _, _, target in found] == [
        True, False, True]
