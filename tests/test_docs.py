"""The docs quote the datasets: every report block of docs/results.md equals what `drumflow report`
makes of the datasets in results/ (those committed; all of them after `make`)."""
import re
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
    full = report.in_full(BLOCKS[name])
    results, how = (RESULTS / report.FULL, "make full") if full else (RESULTS, "make")
    missing = [d for d in inputs if not (results / f"{d}.nc").exists()]
    if missing:
        pytest.skip(f"{results.relative_to(ROOT)}/{missing[0]}.nc is not in this clone (run {how}): the block "
                    "cannot be checked here")
    assert BLOCKS[name] == report.blocks(results, [name])[name], \
        f"docs/results.md report:{name} differs from the datasets: paste `drumflow {'--results results/full ' * full}" \
        f"report {name}`"


def test_readme_is_short_and_cites_the_paper():
    readme = (ROOT / "README.md").read_text()
    assert len(readme.splitlines()) <= 150
    assert "Surface flow of rotated granular systems and the impact of macromechanical stochastics" in readme


@pytest.mark.parametrize("name", sorted(report.REPORTS))
def test_report_block_was_made_from_the_current_spec(name):
    """Checkable without the dataset: the block names the hash of the spec and numerics it came from."""
    from pipeline.orchestration import numerics_version
    from pipeline.studies import load

    header = re.search(r"\(spec `(?P<spec>[\w./-]+)`, hash (?P<hash>[0-9a-f]{16})\)", BLOCKS[name])
    spec = load(ROOT / "experiments" / header["spec"])
    assert header["hash"] == spec.hash(numerics_version(spec.study)), \
        f"docs/results.md report:{name} predates the current {header['spec']} or its NUMERICS_VERSION: rerun " \
        f"make and paste `drumflow report {name}`"
