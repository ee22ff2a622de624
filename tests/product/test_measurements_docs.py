"""The docs' measured numbers are the recorded benchmark JSON's: every region of the README and
of docs/ marked ``<!-- measured: NAME -->`` holds exactly what docs/make_measurements.py writes
from docs/measurements/, so a number edited by hand, or a benchmark recorded again without the
docs regenerated, fails here. Rerun ``python docs/make_measurements.py`` to fix it.
"""

import importlib.util
import json
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def _generator():
    spec = importlib.util.spec_from_file_location("make_measurements",
                                                  ROOT / "docs" / "make_measurements.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


make_measurements = _generator()
PAGES = [page for page in make_measurements.PAGES
         if make_measurements.REGION.search(page.read_text())]


def _regions(page: Path) -> list[tuple[str, str]]:
    return make_measurements.REGION.findall(page.read_text())


def test_the_docs_have_measured_regions():
    """The check below checks something: the README and docs/formulation.md quote timings."""
    names = {page.name for page in PAGES}
    assert {"README.md", "formulation.md", "observer.md"} <= names


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_measured_region_is_what_its_json_gives(page):
    where = str(page.relative_to(ROOT))
    stale = make_measurements.stale_regions(page.read_text(), where)
    assert not stale, (f"{where}: {', '.join(stale)} differ from docs/measurements/; run "
                       "`python docs/make_measurements.py`")


def test_a_number_edited_by_hand_is_found():
    """A region whose number differs from its JSON by one digit is stale."""
    page = ROOT / "docs" / "observer.md"
    text = page.read_text()
    (name, body), = [r for r in _regions(page) if r[0] == "observer_noise.table"]
    row = body.strip().splitlines()[2]
    last = max(i for i, c in enumerate(row) if c.isdigit())
    edited = text.replace(row, row[:last] + str((int(row[last]) + 1) % 10) + row[last + 1:], 1)
    assert edited != text
    assert make_measurements.stale_regions(edited, "observer.md") == [name]


def test_a_region_naming_no_measure_is_refused():
    """A number in a marked region that no recorded JSON holds cannot be written in."""
    with pytest.raises(make_measurements.MeasurementError, match="no measure 'sqp.k2_speedup'"):
        make_measurements.fill("as fast as <!-- measured: sqp.k2_speedup -->3x<!-- /measured -->",
                               "README.md")


def test_a_region_whose_json_is_not_recorded_is_refused(monkeypatch, tmp_path):
    monkeypatch.setattr(make_measurements, "MEASUREMENTS", tmp_path)
    monkeypatch.setattr(make_measurements, "ROOT", tmp_path.parent)
    with pytest.raises(make_measurements.MeasurementError, match="sqp.json is not recorded"):
        make_measurements.render("sqp.per_update_table")


def test_inline_and_block_regions_keep_their_shape():
    block = "<!-- measured: progress.step_calls -->\nold\n<!-- /measured -->"
    inline = "(<!-- measured: progress.step_calls -->old<!-- /measured --> calls)"
    calls = make_measurements.render("progress.step_calls")
    assert make_measurements.fill(block) == (f"<!-- measured: progress.step_calls -->\n{calls}\n"
                                             "<!-- /measured -->")
    assert make_measurements.fill(inline) == (f"(<!-- measured: progress.step_calls -->{calls}"
                                              "<!-- /measured --> calls)")


def test_every_recorded_json_says_when_where_and_how_loaded():
    """A timing is only as good as the machine was quiet: each recorded JSON names its date,
    commit, CPUs and both load averages, and each is quoted somewhere."""
    recorded = sorted((ROOT / "docs" / "measurements").glob("*.json"))
    assert recorded
    quoted = {source for page in PAGES for name, _ in _regions(page)
              for source in make_measurements.MEASURES[name][0]}
    for path in recorded:
        machine = json.loads(path.read_text())["machine"]
        for key in ("date", "commit", "cpus", "load_average_start", "load_average_end"):
            assert machine.get(key) not in (None, ""), f"{path.name}: machine.{key} missing"
        assert path.stem in quoted, f"{path.name} is recorded but no doc quotes it"
        assert path.stem in make_measurements.COMMANDS
