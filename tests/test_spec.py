"""Bad specs are refused before anything runs: one line naming file, key and constraint; exit 2."""
import subprocess
import sys
from dataclasses import fields
from pathlib import Path

import pytest

from pipeline.cli import main
from pipeline.errors import SpecError
from pipeline.spec import schema_markdown
from pipeline.studies import load, schemas

from .helpers import SMALL_DETERMINISTIC, write_spec

BAD = {
    "unknown top-level key": ("colour = 'red'\n", "colour"),
    "typo in model key": (SMALL_DETERMINISTIC.replace("delta = 0.1", "detla = 0.1"), "model.detla"),
    "missing model key": (SMALL_DETERMINISTIC.replace("delta = 0.1\n", ""), "model.delta"),
    "wrong type": (SMALL_DETERMINISTIC.replace("delta = 0.1", "delta = 'big'"), "model.delta"),
    "toml syntax": (SMALL_DETERMINISTIC.replace("phi_s = 0.87", "phi_s = = 0.87"), "toml"),
    "phi_d above phi_s": (SMALL_DETERMINISTIC.replace("phi_d = 0.77", "phi_d = 0.9"), "model.phi_s"),
    "phi_s beyond pi/2": (SMALL_DETERMINISTIC.replace("phi_s = 0.87", "phi_s = 1.6"), "model.phi_s"),
    "negative delta": (SMALL_DETERMINISTIC.replace("delta = 0.1", "delta = -0.1"), "model.delta"),
    "omega not positive": (SMALL_DETERMINISTIC.replace("start = 0.02", "start = 0.0"), "sweep.omega.start"),
    "omega list with zero": (SMALL_DETERMINISTIC.replace("omega = { start = 0.02, stop = 0.6, num = 12 }",
                                                         "omega = [0.1, 0]"), "sweep.omega[1]"),
    "range reversed": (SMALL_DETERMINISTIC.replace("stop = 0.6", "stop = 0.01"), "sweep.omega.stop"),
    "num not integer": (SMALL_DETERMINISTIC.replace("num = 12", "num = 12.5"), "sweep.omega.num"),
    "missing sweep": (SMALL_DETERMINISTIC.split("[sweep]")[0], "sweep.omega"),
    "unknown study": (SMALL_DETERMINISTIC.replace('study = "deterministic"', 'study = "quantum"'), "study"),
    "negative dt": (SMALL_DETERMINISTIC.replace("dt = 0.01", "dt = -0.01"), "integrator.dt"),
    "swept and fixed": (SMALL_DETERMINISTIC.replace("[integrator]", "delta = [0.1, 0.2]\n[integrator]"),
                        "sweep.delta"),
    "swept delta negative": (SMALL_DETERMINISTIC.replace("delta = 0.1\n", "").replace(
        "[integrator]", "delta = [0.1, -0.2]\n[integrator]"), "sweep.delta"),
}


@pytest.mark.parametrize("case", BAD)
def test_bad_spec_is_refused_naming_the_key(tmp_path, case):
    text, key = BAD[case]
    if case == "unknown top-level key":
        text = text + SMALL_DETERMINISTIC
    path = write_spec(tmp_path, text)
    with pytest.raises(SpecError) as e:
        load(path)
    assert e.value.key == key
    assert str(path) in str(e.value)


def test_cli_refusal_is_one_line_exit_2_nothing_written(project, capsys):
    path = write_spec(project / "experiments", SMALL_DETERMINISTIC.replace("delta = 0.1", "delta = -1"))
    assert main(["run", str(path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "model.delta" in err[0] and str(path) in err[0] and ">= 0" in err[0]
    assert list((project / "results").iterdir()) == []


def test_unstable_step_is_refused_with_the_largest_stable_step(project, capsys):
    path = write_spec(project / "experiments", SMALL_DETERMINISTIC.replace("dt = 0.01", "dt = 2.5"))
    assert main(["run", str(path)]) == 2
    err = capsys.readouterr().err.strip()
    assert "integrator.dt" in err and "largest stable step" in err
    assert list((project / "results").iterdir()) == []


def test_no_traceback_from_the_console(project):
    path = write_spec(project / "experiments", "name = 'x'\nstudy = 'deterministic'\n[model\n")
    p = subprocess.run([sys.executable, "-m", "pipeline", "run", str(path)], capture_output=True, text=True)
    assert p.returncode == 2
    assert "Traceback" not in p.stderr and len(p.stderr.strip().splitlines()) == 1
    assert "toml" in p.stderr


def test_every_key_declares_kind_units_and_doc():
    for study, schema in schemas().items():
        for section, (cls, _) in schema.items():
            for f in fields(cls):
                m = f.metadata
                assert {"kind", "units", "doc"} <= set(m) and m["doc"], (study, section, f.name)


def test_docs_key_tables_are_the_schema():
    text = (Path(__file__).parents[1] / "docs" / "spec-keys.md").read_text()
    generated = text[text.index("<!-- generated"):]
    assert generated == schema_markdown(schemas()), ("docs/spec-keys.md is out of date with pipeline/spec.py: "
                                            "regenerate the part below the marker with schema_markdown()")


def test_defaults_are_filled_in_and_read_by_attribute(tmp_path):
    spec = load(write_spec(tmp_path, SMALL_DETERMINISTIC.replace("dt = 0.01\n", "")))
    assert spec.integrator.dt == 5e-3 and spec.integrator.t_max == 1e4   # declared defaults
    assert spec.sweep.omega.shape == (12,) and spec.sweep.delta is None and spec.param_dims == []
    assert spec.canonical()["integrator"] == {"dt": 5e-3, "t_max": 1e4, "scheme": "rk4"}


def test_hash_sees_every_value_but_no_formatting(tmp_path):
    base = load(write_spec(tmp_path, SMALL_DETERMINISTIC)).hash("v")
    assert load(write_spec(tmp_path, "# a comment\n" + SMALL_DETERMINISTIC.replace(" = ", "="))).hash("v") == base
    assert load(write_spec(tmp_path, SMALL_DETERMINISTIC.replace("dt = 0.01", "dt = 0.01000001"))).hash("v") != base
    assert load(write_spec(tmp_path, SMALL_DETERMINISTIC)).hash("w") != base   # the numerics version
