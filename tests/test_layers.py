"""The package's one-way flow: no module imports a module of a higher layer (so there is no cycle),
and the figure path (analysis, figures, store, spec) never needs numba."""
import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).parents[1] / "pipeline"
# Lowest first; a module may import its own layer and those below it.
LAYERS = [
    {"__init__", "errors", "status", "schemes", "budget", "jitcache", "gcpause", "simd"},
    {"model", "rng", "trig", "theory", "shooting", "seeding"},
    {"spec", "kernels", "reference", "ensemble", "splitting", "observables", "phases", "runner", "store", "labels",
     "records", "cells"},
    {"studies", "studies._paths", "studies._lanes", "studies.deterministic", "studies.noisy", "studies.ramp", "studies.accuracy",
     "studies.schemes", "studies.continuous_ramp", "studies.phase", "studies.readings",
     "studies.linear_width", "studies.escape", "studies.capture", "studies.actions", "studies.hysteresis"},
    {"analysis", "calibrate"},
    {"figures", "drawings", "report", "tracking", "browser", "compare"},
    {"orchestration"},
    {"bench", "api", "overhead"},
    {"cli"},
    {"__main__"},
]
LAYER = {name: i for i, layer in enumerate(LAYERS) for name in layer}


def module_name(path: Path) -> str:
    rel = path.relative_to(PACKAGE).with_suffix("")
    parts = [p for p in rel.parts if p != "__init__"] or ["__init__"]
    return ".".join(parts)


def internal_imports(path: Path, name: str):
    """Names of pipeline modules imported by the module at `path` (relative imports only)."""
    package = name.split(".")[:-1] if path.name != "__init__.py" else name.split(".")
    tree = ast.parse(path.read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.level > 0:
            base = package[: len(package) - (node.level - 1)] if node.level > 1 else package
            target = ".".join([*base, *(node.module.split(".") if node.module else [])])
            if node.module is None:   # from . import x, y: each may be a module
                for alias in node.names:
                    candidate = ".".join([*base, alias.name])
                    yield candidate if candidate in LAYER else (target or "__init__")
            else:
                yield target or "__init__"


MODULES = sorted(PACKAGE.rglob("*.py"))


def test_every_module_has_a_layer():
    assert {module_name(p) for p in MODULES} == set(LAYER)


@pytest.mark.parametrize("path", MODULES, ids=module_name)
def test_no_module_imports_one_above_it(path):
    name = module_name(path)
    for target in internal_imports(path, name):
        assert LAYER[target] <= LAYER[name], f"{name} (layer {LAYER[name]}) imports {target} (layer {LAYER[target]})"


def test_figure_path_does_not_import_numba():
    for name in ("analysis", "figures", "drawings", "report", "store", "labels", "spec", "model", "orchestration",
                 "cli"):
        source = (PACKAGE / f"{name}.py").read_text()
        assert "numba" not in {n.names[0].name.split(".")[0] for n in ast.walk(ast.parse(source))
                               if isinstance(n, ast.Import)} | {
            (n.module or "").split(".")[0] for n in ast.walk(ast.parse(source)) if isinstance(n, ast.ImportFrom)
            and n.level == 0}, name


def test_reading_specs_and_the_study_declarations_import_no_numba():
    """Every study module is imported to read a spec (its declaration); none may pull in the kernels then."""
    import subprocess
    import sys

    code = ("import sys, pipeline.studies as s, pipeline.figures, pipeline.orchestration; s.registry(); "
            "s.load(sys.argv[1]); print('numba' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code, str(PACKAGE.parent / "experiments" / "fig3.toml")],
                         capture_output=True, text=True, check=True).stdout.strip()
    assert out == "False"
