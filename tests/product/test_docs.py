"""The documentation's Python runs: every ```python block of the README and of the docs/ pages, each
page's blocks in order in one namespace (a later block may use an earlier one's names), against
the installed package, in an empty working folder. An example that drifts from the code fails here.
"""

import re
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[2]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
BLOCK = re.compile(r"^```python\n(.*?)^```", re.DOTALL | re.MULTILINE)


def python_blocks(page: Path) -> list[str]:
    return BLOCK.findall(page.read_text())


def test_the_block_finder_finds_the_readme_examples():
    """The extraction the test below relies on: the README's scripting section has blocks."""
    blocks = python_blocks(ROOT / "README.md")
    assert len(blocks) >= 2
    assert any("simulate(" in block for block in blocks)


@pytest.mark.parametrize("page", [p for p in PAGES if python_blocks(p)],
                         ids=lambda p: str(p.relative_to(ROOT)))
def test_every_python_block_runs(page, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    namespace = {"__name__": "__docs__"}
    for number, block in enumerate(python_blocks(page), start=1):
        try:
            exec(compile(block, f"{page.name}, python block {number}", "exec"), namespace)
        except Exception as error:
            raise AssertionError(f"{page.name}, python block {number} fails: "
                                 f"{type(error).__name__}: {error}\n{block}") from error
