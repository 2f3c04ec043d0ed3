"""The docs quote the datasets: every report block of docs/results.md equals what `drumflow report`
makes of the datasets in results/ (those committed; all of them after `make`)."""
from pathlib import Path

import pytest

from pipeline import report

ROOT = Path(__file__).parents[1]
RESULTS = ROOT / "results"
DOC = ROOT / "docs" / "results.md"
BLOCKS = {m["name"]: m[0] for m in report.BLOCK.finditer(DOC.read_text())}


def test_docs_quote_every_report():
    assert set(BLOCKS) == set(report.REPORTS)


@pytest.mark.parametrize("name", sorted(report.REPORTS))
def test_report_block_is_the_datasets(name):
    inputs, _ = report.REPORTS[name]
    missing = [d for d in inputs if not (RESULTS / f"{d}.nc").exists()]
    if missing:
        pytest.skip(f"results/{missing[0]}.nc is not in this clone (run make): the block cannot be checked here")
    assert BLOCKS[name] == report.blocks(RESULTS, [name])[name], \
        f"docs/results.md report:{name} differs from the datasets: paste `drumflow report {name}`"


def test_readme_is_short_and_cites_the_paper():
    readme = (ROOT / "README.md").read_text()
    assert len(readme.splitlines()) <= 150
    assert "Surface flow of rotated granular systems and the impact of macromechanical stochastics" in readme
