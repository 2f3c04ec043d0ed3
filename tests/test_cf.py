"""An independent CF checker (the IOOS compliance-checker) on a small dataset of every study: no errors,
and no warning but those docs/methods.md accepts, with the reason."""
import json

import pytest

from pipeline.cli import main

from .helpers import SMALL_DETERMINISTIC, write_spec
from .helpers import ACCURACY_SMALL as ACCURACY
from .helpers import CASES

# Accepted, with the reason in docs/methods.md ("CF conventions").
ACCEPTED = {"Variables are not case sensitive. Duplicate variables named: delta"}   # delta and Delta: the paper's


def cf_findings(path):
    from compliance_checker.runner import CheckSuite, ComplianceChecker

    CheckSuite().load_all_available_checkers()
    out = path.with_suffix(".json")
    ComplianceChecker.run_checker(str(path), ["cf:1.10"], 0, "normal", output_filename=str(out), output_format="json")
    report = json.loads(out.read_text())["cf:1.10"]
    return {level: [m for item in report.get(level, []) for m in item.get("msgs", [])]
            for level in ("high_priorities", "medium_priorities", "low_priorities")}


SPECS = {
    "deterministic": SMALL_DETERMINISTIC,
    "noisy": 'name = "noisy"\nstudy = "noisy"\n' + CASES["noisy"][1].replace("\n        ", "\n"),
    "ramp": 'name = "ramp"\nstudy = "ramp"\n' + CASES["ramp"][1].replace("\n        ", "\n"),
    "accuracy": ACCURACY,
}


@pytest.mark.parametrize("study", SPECS)
def test_cf_checker_finds_no_error(project, study):
    spec = write_spec(project / "experiments", SPECS[study], f"{study}.toml")
    out = project / "results" / f"{study}.nc"
    assert main(["run", str(spec), "--out", str(out), "--workers", "2"]) == 0
    findings = cf_findings(out)
    assert findings["high_priorities"] == [], findings
    assert set(findings["medium_priorities"] + findings["low_priorities"]) <= ACCEPTED, findings
