"""Every ``limb_mpc.`` import of the package resolves for a static type checker.

The checkout's folders become ``limb_mpc``'s subpackages through ``[tool.setuptools.package-dir]``;
an editable install reaches them through an import hook that static checkers cannot follow, so the
check runs pyright (basic mode) on the layout the wheel installs: the folders copied under
``limb_mpc/`` as that table maps them. Unresolved imports, names a module does not define and
undefined variables fail; pydrake's and numpy's incomplete stubs give other basic-mode reports,
which are counted, not gated.
"""

import json
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

pytestmark = [pytest.mark.slow, pytest.mark.typing]

ROOT = Path(__file__).resolve().parents[2]
GATED_RULES = {"reportMissingImports", "reportUndefinedVariable", "reportMissingModuleSource"}


def _installed_layout(target: Path) -> Path:
    """The package as the wheel lays it out, from the package-dir table of pyproject.toml."""
    config = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    for package in config["packages"]:
        source = ROOT / config["package-dir"][package]
        shutil.copytree(source, target / Path(*package.split(".")),
                        ignore=shutil.ignore_patterns("__pycache__", "*.yaml"),
                        dirs_exist_ok=True)
    return target


def _gated(diagnostic: dict) -> bool:
    message = diagnostic.get("message", "")
    if diagnostic.get("rule") == "reportMissingModuleSource":
        return "limb_mpc" in message
    return (diagnostic.get("rule") in GATED_RULES
            or "is unknown import symbol" in message
            or ("is not a known attribute of module" in message and "limb_mpc" in message))


def test_every_limb_mpc_import_resolves_for_pyright(tmp_path):
    pyright = shutil.which("pyright", path=str(Path(sys.executable).parent)) \
        or shutil.which("pyright")
    if pyright is None:
        pytest.skip("pyright is not installed (it is in the test extra)")
    _installed_layout(tmp_path)
    (tmp_path / "pyrightconfig.json").write_text(json.dumps({
        "include": ["limb_mpc"], "typeCheckingMode": "basic",
        "pythonVersion": "3.11", "pythonPlatform": "Linux",
        "venvPath": str(Path(sys.prefix).parent), "venv": Path(sys.prefix).name,
    }))
    completed = subprocess.run([pyright, "--outputjson"], cwd=tmp_path, capture_output=True,
                               text=True, timeout=600)
    report = json.loads(completed.stdout)
    assert report["summary"]["filesAnalyzed"] >= 30, report["summary"]
    problems = [f"{Path(d['file']).relative_to(tmp_path)}:{d['range']['start']['line'] + 1}: "
                f"{d['message'].splitlines()[0]} ({d.get('rule')})"
                for d in report["generalDiagnostics"] if _gated(d)]
    assert not problems, "\n".join(problems)


def test_a_missing_module_is_caught(tmp_path):
    """The gate above can fail: an import of a module that does not exist is reported."""
    pyright = shutil.which("pyright", path=str(Path(sys.executable).parent)) \
        or shutil.which("pyright")
    if pyright is None:
        pytest.skip("pyright is not installed (it is in the test extra)")
    package = _installed_layout(tmp_path) / "limb_mpc"
    (package / "broken.py").write_text("from limb_mpc.systems.no_such_module import thing\n"
                                       "from limb_mpc.systems.body.dynamics import no_such_name\n")
    (tmp_path / "pyrightconfig.json").write_text(json.dumps({
        "include": ["limb_mpc/broken.py"], "typeCheckingMode": "basic",
        "venvPath": str(Path(sys.prefix).parent), "venv": Path(sys.prefix).name,
    }))
    completed = subprocess.run([pyright, "--outputjson"], cwd=tmp_path, capture_output=True,
                               text=True, timeout=600)
    gated = [d for d in json.loads(completed.stdout)["generalDiagnostics"] if _gated(d)]
    assert len(gated) == 2, gated
