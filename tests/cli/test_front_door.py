"""The package's front door: ``limb_mpc`` lends the names a script needs, loaded on first use,
and says its version."""

import subprocess
import sys
from importlib import metadata

import pytest

import limb_mpc
from limb_mpc.cli import main

# The names the README's scripting section and limb_mpc's docstring document, and where each
# really lives.
DOCUMENTED = {
    "load_scenario": "limb_mpc.scenarios.loading",
    "run_scenario": "limb_mpc.diagrams.runner",
    "run": "limb_mpc.diagrams.runner",
    "simulate": "limb_mpc.diagrams.simulation",
    "ArmParameters": "limb_mpc.systems.body.arm_parameters",
    "Disturbance": "limb_mpc.systems.plant.disturbances",
    "MpcSettings": "limb_mpc.systems.control.mpc_settings",
    "sweep": "limb_mpc.diagrams.sweep",
    "load_run": "limb_mpc.diagrams.tables",
    "load_sweep": "limb_mpc.diagrams.tables",
}


@pytest.mark.parametrize("name", sorted(DOCUMENTED))
def test_each_documented_name_imports_from_the_front_door(name):
    exec(f"from limb_mpc import {name}", {})
    value = getattr(limb_mpc, name)
    assert value.__module__ == DOCUMENTED[name]
    assert name in limb_mpc.__all__ and name in dir(limb_mpc)


def test_run_is_run_scenario_and_sweep_is_run_sweep():
    from limb_mpc.diagrams.runner import run_scenario
    from limb_mpc.diagrams.sweep import run_sweep

    assert limb_mpc.run is limb_mpc.run_scenario is run_scenario
    assert limb_mpc.sweep is run_sweep


def test_an_unknown_name_is_an_attribute_error():
    with pytest.raises(AttributeError, match="no attribute 'simulte'"):
        limb_mpc.simulte  # noqa: B018


def test_importing_the_package_loads_neither_drake_nor_pandas():
    code = ("import sys, limb_mpc; "
            "print(sorted(m for m in sys.modules if m.split('.')[0] in "
            "('pydrake', 'pandas', 'numpy', 'matplotlib', 'plotly')))")
    loaded = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                            check=True).stdout.strip()
    assert loaded == "[]"


def test_version_is_the_installed_metadata(capsys):
    assert limb_mpc.__version__ == metadata.version("limb-mpc")
    assert main(["--version"]) == 0
    assert capsys.readouterr().out.strip() == f"limb-mpc {metadata.version('limb-mpc')}"
