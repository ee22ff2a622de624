"""Specification of where a run writes: only into its ``--out`` folder (``runs/<name>`` by
default), which it creates or replaces whole, and nowhere else.

A scenario's ``name`` and its variants' names are plain file names, checked with the other
fields; ``--out`` that is a symbolic link is followed (the folder it points at is replaced, the
link kept); an ``--out`` that holds the current folder, or that cannot be written, is refused
before anything runs.
"""

import os

import pytest

import limb_mpc.diagrams.runner
from limb_mpc.cli import main
from limb_mpc.scenarios.errors import ScenarioError
from limb_mpc.scenarios.loading import load_and_validate

QUICK = ["--set", "duration=0.2", "--variant", "known", "--jobs", "1"]
NOT_A_FILE_NAME = ("must be a plain file name: 1 to 100 letters, digits and _ . + -, not "
                   "starting with a dot")


class Simulated(AssertionError):
    """Raised if a test that feeds bad input reaches the simulation."""


@pytest.fixture
def no_simulation(monkeypatch):
    def refuse(*args, **kwargs):
        raise Simulated("bad input reached the simulation")

    monkeypatch.setattr(limb_mpc.diagrams.runner, "simulate", refuse)


def run(capsys, *argv) -> tuple[int, str]:
    code = main([str(a) for a in argv])
    return code, capsys.readouterr().err


def _listing(folder) -> set:
    return {str(p.relative_to(folder)) for p in folder.rglob("*")}


@pytest.mark.parametrize("name", ["../victim_run", "/tmp/elsewhere", ".", "..", ".hidden",
                                  "a/b", "with space", "", "x" * 101])
def test_a_scenario_name_that_is_no_plain_file_name_is_refused(name, tmp_path, capsys,
                                                               no_simulation, monkeypatch):
    monkeypatch.chdir(tmp_path)
    scenario = tmp_path / "s.yaml"
    scenario.write_text(f"name: {name!r}\n" if name else "name: 'a\\tb'\n")
    code, err = run(capsys, "run", scenario)
    assert code == 2
    assert err.startswith(f"error: {scenario}: name: {NOT_A_FILE_NAME}, got "), err
    assert _listing(tmp_path) == {"s.yaml"}


@pytest.mark.parametrize("name", ["..", ".", "../t", "a/b", ".x"])
def test_a_variant_name_that_is_no_plain_file_name_is_refused(name, tmp_path, capsys,
                                                              no_simulation, monkeypatch):
    monkeypatch.chdir(tmp_path)
    scenario = tmp_path / "s.yaml"
    scenario.write_text(f"variants:\n  - name: {name!r}\n")
    code, err = run(capsys, "run", scenario)
    assert code == 2
    assert err == f"error: {scenario}: variants[0].name: {NOT_A_FILE_NAME}, got {name!r}\n"
    assert _listing(tmp_path) == {"s.yaml"}


def test_a_name_from_the_command_line_is_checked_too(tmp_path, capsys, no_simulation):
    code, err = run(capsys, "run", "case1", "--set", "name=../victim", "--out", tmp_path / "o")
    assert code == 2
    assert err == f"error: --set name=../victim: name: {NOT_A_FILE_NAME}, got '../victim'\n"


def test_a_file_whose_stem_is_no_plain_file_name_must_name_its_scenario(tmp_path, capsys):
    scenario = tmp_path / "...yaml"  # its stem is ".."
    scenario.write_text("duration: 0.2\n")
    with pytest.raises(ScenarioError, match=r"name: must be a plain file name.*got '\.\.'"):
        load_and_validate(scenario)


@pytest.mark.parametrize("out", [".", "..", "/"])
def test_an_out_that_holds_the_current_folder_is_refused_before_running(out, tmp_path, capsys,
                                                                       no_simulation,
                                                                       monkeypatch):
    inside = tmp_path / "runs" / "case1"
    inside.mkdir(parents=True)
    (inside / "metrics.json").write_text("{}")
    monkeypatch.chdir(inside)
    code, err = run(capsys, "run", "case1", "--out", out)
    assert code == 2
    assert err.startswith(f"error: {out}: --out: holds the current folder {inside}, so it "
                          f"cannot be replaced; run from outside it"), err
    assert _listing(tmp_path) == {"runs", "runs/case1", "runs/case1/metrics.json"}


def test_an_out_that_cannot_be_written_is_refused_before_running(tmp_path, capsys,
                                                                no_simulation):
    # /sys refuses new folders even to root, whom permissions do not stop.
    code, err = run(capsys, "run", "case1", "--out", "/sys/limb-mpc-test/out")
    assert code == 2
    assert err == ("error: /sys/limb-mpc-test/out: --out: cannot write in /sys: Operation not "
                   "permitted, got '/sys/limb-mpc-test/out'\n")


def test_an_out_under_a_missing_folder_that_fails_leaves_no_parents(tmp_path, capsys,
                                                                   monkeypatch):
    def crash(*args, **kwargs):
        raise RuntimeError("integrator exploded")

    monkeypatch.setattr(limb_mpc.diagrams.runner, "simulate", crash)
    code, _ = run(capsys, "run", "case1", *QUICK, "--out", tmp_path / "a" / "b" / "out")
    assert code == 1
    assert _listing(tmp_path) == set()


@pytest.mark.slow
def test_an_out_that_is_a_link_replaces_the_folder_it_points_at_and_keeps_the_link(tmp_path,
                                                                                  capsys):
    target = tmp_path / "target"
    link = tmp_path / "link"
    for attempt in range(2):  # the first run creates the target folder, the second replaces it
        if attempt == 0:
            link.symlink_to(target, target_is_directory=True)  # dangling until the first run
        code, err = run(capsys, "run", "case1", *QUICK, "--out", link)
        assert code == 0, err
        assert f"wrote {target}/ (" in err and f"through the link {link}, kept)" in err
        assert link.is_symlink() and os.readlink(link) == str(target)
        assert (target / "metrics.json").is_file()
        assert sorted(p.name for p in tmp_path.iterdir()) == ["link", "target"]


def test_an_out_that_links_to_a_folder_that_is_no_run_is_refused(tmp_path, capsys,
                                                                no_simulation):
    target = tmp_path / "notes"
    target.mkdir()
    (target / "keep.txt").write_text("keep me")
    (tmp_path / "link").symlink_to(target)
    code, err = run(capsys, "run", "case1", "--out", tmp_path / "link")
    assert code == 2
    assert f"link (a link to {target}): --out: exists and is not a limb-mpc run folder" in err
    assert (target / "keep.txt").read_text() == "keep me"
