"""Experiment specs (experiments/*.toml): parsing, validation, canonical form and hash.

Every refusal is a SpecError naming the file, the key and the constraint; the CLI prints it
on one line and exits with code 2 before anything runs or is written.
"""
from __future__ import annotations

import hashlib
import itertools
import json
import math
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import ParameterError, SpecError
from .model import Params
from .schemes import SIEM

MODEL_KEYS = ("phi_s", "phi_d", "delta", "Omega0sq")
STUDIES = ("deterministic", "noisy", "ramp", "accuracy")
AXES = ("omega", "Delta")


@dataclass(frozen=True)
class Spec:
    """A validated experiment: what to compute, with every default filled in."""

    path: str
    text: str
    name: str
    study: str
    model: dict                      # scalar model parameters (Omega0sq may be None: default)
    sweep: dict                      # name -> 1-D float array (omega, model parameters, Delta)
    integrator: dict
    extra: dict = field(default_factory=dict)   # study-specific sections (seeds, ramp, output)

    @property
    def param_dims(self) -> list[str]:
        """Model parameters swept as dataset dimensions, in spec order."""
        return [k for k in self.sweep if k in MODEL_KEYS]

    def param_grid(self):
        """Every combination of swept model parameters: [(index tuple, Params)]."""
        dims = self.param_dims
        axes = [range(len(self.sweep[d])) for d in dims]
        out = []
        for idx in itertools.product(*axes):
            values = dict(self.model)
            values.update({d: float(self.sweep[d][i]) for d, i in zip(dims, idx)})
            out.append((idx, Params(**values)))
        return out

    def canonical(self) -> dict:
        """Everything that determines the numbers, as plain JSON types."""
        return _plain({
            "study": self.study,
            "model": self.model,
            "sweep": self.sweep,
            "integrator": self.integrator,
            "extra": self.extra,
        })

    def hash(self, numerics_version: str) -> str:
        blob = json.dumps([self.canonical(), numerics_version], sort_keys=True)
        return hashlib.sha256(blob.encode()).hexdigest()[:16]


def round_down(x: float, digits: int = 3) -> float:
    """x rounded down to `digits` significant digits: a printed step bound that is safe to copy."""
    if not math.isfinite(x) or x <= 0:
        return x
    scale = 10.0 ** (digits - 1 - math.floor(math.log10(x)))
    return math.floor(x * scale * (1 - 1e-12)) / scale


def _plain(x):
    if isinstance(x, dict):
        return {k: _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple, np.ndarray)):
        return [_plain(v) for v in x]
    if isinstance(x, np.generic):
        return x.item()
    return x


# ---------------------------------------------------------------- small typed readers

def _number(path, key, value, *, positive=False, nonneg=False, integer=False):
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise SpecError(path, key, f"must be a number, got {type(value).__name__} {value!r}")
    if integer and not isinstance(value, int):
        raise SpecError(path, key, f"must be an integer, got {value!r}")
    if not math.isfinite(value):
        raise SpecError(path, key, f"must be finite, got {value!r}")
    if positive and value <= 0:
        raise SpecError(path, key, f"must be > 0, got {value!r}")
    if nonneg and value < 0:
        raise SpecError(path, key, f"must be >= 0, got {value!r}")
    return value


def _table(path, key, value):
    if not isinstance(value, dict):
        raise SpecError(path, key, f"must be a table, got {type(value).__name__}")
    return value


def _no_unknown(path, prefix, table, allowed):
    for k in table:
        if k not in allowed:
            raise SpecError(path, f"{prefix}{k}", f"unknown key (allowed: {', '.join(allowed)})")


def _axis(path, key, value, *, positive=False, nonneg=False, integer=False):
    """A swept axis: a non-empty list, or a range table {start, stop, num}."""
    if isinstance(value, dict):
        _no_unknown(path, f"{key}.", value, ("start", "stop", "num"))
        for k in ("start", "stop", "num"):
            if k not in value:
                raise SpecError(path, f"{key}.{k}", "missing (a range needs start, stop, num)")
        start = _number(path, f"{key}.start", value["start"], positive=positive, nonneg=nonneg)
        stop = _number(path, f"{key}.stop", value["stop"], positive=positive, nonneg=nonneg)
        num = _number(path, f"{key}.num", value["num"], integer=True, positive=True)
        if num > 1 and stop <= start:
            raise SpecError(path, f"{key}.stop", f"must be > start ({start}), got {stop}")
        values = np.linspace(start, stop, num)
    elif isinstance(value, list):
        if not value:
            raise SpecError(path, key, "must not be an empty list")
        values = np.array([_number(path, f"{key}[{i}]", x, positive=positive, nonneg=nonneg,
                                   integer=integer) for i, x in enumerate(value)], dtype=float)
    else:
        raise SpecError(path, key, "must be a list or a table {start, stop, num}")
    if len(np.unique(values)) != len(values):
        raise SpecError(path, key, "values must be distinct")
    return values


def _section(path, doc, name, keys, required=True):
    """Read table `name` whose keys map to (reader, default); default REQUIRED means must be given."""
    if name not in doc:
        if required:
            raise SpecError(path, name, "missing section")
        doc = {name: {}}
    table = _table(path, name, doc[name])
    _no_unknown(path, f"{name}.", table, tuple(keys))
    return _read_keys(path, name, table, keys)


def _read_keys(path, prefix, table, keys):
    """{key: reader(value)} for `keys` (name -> (reader, default)); a REQUIRED default must be given."""
    out = {}
    for k, (reader, default) in keys.items():
        if k in table:
            out[k] = reader(path, f"{prefix}.{k}", table[k])
        elif default is REQUIRED:
            raise SpecError(path, f"{prefix}.{k}", "missing")
        else:
            out[k] = default
    return out


REQUIRED = object()


def _pos(path, key, value):
    return float(_number(path, key, value, positive=True))


def _nonneg(path, key, value):
    return float(_number(path, key, value, nonneg=True))


def _real(path, key, value):
    return float(_number(path, key, value))


def _count(path, key, value):
    return int(_number(path, key, value, integer=True, positive=True))


def _seed(path, key, value):
    return int(_number(path, key, value, integer=True, nonneg=True))


def _pos_axis(path, key, value):
    return _axis(path, key, value, positive=True)


def _pos_or_axis(path, key, value):
    """A positive number, or a list of them (then a dimension)."""
    if isinstance(value, (list, dict)):
        return _axis(path, key, value, positive=True)
    return _pos(path, key, value)


def _levels(path, key, value):
    """Step multiples of a ladder: distinct integers > 1, returned coarsest first."""
    if not isinstance(value, list):
        raise SpecError(path, key, "must be a list of integers > 1")
    levels = _axis(path, key, value, positive=True, integer=True).astype(int)
    if np.any(levels < 2):
        raise SpecError(path, key, f"every level must be > 1 (level 1 is the reference), got {levels.min()}")
    return sorted(levels.tolist(), reverse=True)


def _trajectories(path, key, value):
    """[[output]] cells to record: a list of tables {omega, Delta, seed}."""
    if not isinstance(value, list):
        raise SpecError(path, key, "must be a list of tables {omega, Delta, seed}")
    cells = []
    for i, cell in enumerate(value):
        k = f"{key}[{i}]"
        _table(path, k, cell)
        _no_unknown(path, f"{k}.", cell, ("omega", "Delta", "seed"))
        for need in ("omega", "Delta", "seed"):
            if need not in cell:
                raise SpecError(path, f"{k}.{need}", "missing")
        cells.append({"omega": _pos(path, f"{k}.omega", cell["omega"]),
                      "Delta": _nonneg(path, f"{k}.Delta", cell["Delta"]),
                      "seed": _seed(path, f"{k}.seed", cell["seed"])})
    return cells


# ---------------------------------------------------------------- the schema, per study

def _study_schema(study):
    """What a study accepts.

    Returns (axes, scalars, integrator, sections): swept axes name -> (reader kwargs, required);
    scalar [sweep] keys name -> (reader, default); [integrator] keys name -> (reader, default);
    extra sections name -> ({key: (reader, default)}, required).
    """
    if study == "deterministic":
        axes = {"omega": (dict(positive=True), True)}
        integrator = {"dt": (_pos, 5e-3), "t_max": (_pos, 1e4)}
        return axes, {}, integrator, {}
    seeds = {"seeds": (_count, REQUIRED), "base_seed": (_seed, REQUIRED)}
    observables = {"extrema_band": (_pos, 0.01), "cf_duration": (_pos, 50.0),
                   "avalanche_criterion": (_count, 200)}
    if study == "noisy":
        axes = {"omega": (dict(positive=True), True), "Delta": (dict(nonneg=True), True)}
        integrator = {"dt": (_pos, 1e-3), "t_end": (_pos, 2200.0), "transient": (_nonneg, 200.0)}
        output = {"trajectories": (_trajectories, []), "trajectory_dt": (_pos, 0.05),
                  "trajectory_t": (_pos, 200.0)}
        return axes, seeds, integrator, {"observables": (observables, False), "output": (output, False)}
    if study == "ramp":
        axes = {"Delta": (dict(nonneg=True), True)}
        integrator = {"dt": (_pos, 1e-3)}
        ramp = {"omega": (_pos_axis, REQUIRED), "time_per_step": (_pos_or_axis, REQUIRED)}
        return axes, seeds, integrator, {"ramp": (ramp, True), "observables": (observables, False)}
    if study == "accuracy":
        rk4 = {"omega": (_pos, 0.15), "dt": (_pos_axis, REQUIRED), "reference_dt": (_pos, REQUIRED),
               "repeats": (_count, 20)}
        siem = {"Delta": (_pos, 0.05), "base_seed": (_seed, REQUIRED), "fine_dt": (_pos, REQUIRED),
                "levels": (_levels, REQUIRED),
                "flow_omega": (_pos, 0.8), "flow_seeds": (_count, 16), "flow_t": (_pos, 327.68),
                "stop_omega": (_pos, 1e-3), "stop_v0": (_pos, 0.2), "stop_t": (_pos, 1.28),
                "stop_trials": (_count, 4000),
                "variance_Delta": (_pos, 0.005), "variance_seeds": (_count, 16), "variance_t": (_pos, 1024.0)}
        return {}, {}, {}, {"rk4": (rk4, True), "siem": (siem, True)}
    raise AssertionError(study)


def load(path) -> Spec:
    """Parse and validate a spec file; raises SpecError."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as e:
        raise SpecError(path, "file", f"cannot be read ({e.strerror})") from None
    return parse(text, path)


def parse(text: str, path="<spec>") -> Spec:
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise SpecError(path, "toml", f"syntax error: {e}") from None
    for k in ("name", "study"):
        if k not in doc:
            raise SpecError(path, k, "missing")
        if not isinstance(doc[k], str):
            raise SpecError(path, k, f"must be a string, got {doc[k]!r}")
    name, study = doc["name"], doc["study"]
    if not re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9_.-]*", name):
        raise SpecError(path, "name", "must be letters, digits, '_', '-', '.' (it names results/<name>.nc)")
    if study not in STUDIES:
        raise SpecError(path, "study", f"must be one of {', '.join(STUDIES)}, got {study!r}")
    axes, scalars, integrator_keys, extra_sections = _study_schema(study)
    _no_unknown(path, "", doc, ("name", "study", "model", "sweep", "integrator", *extra_sections))

    model = _section(path, doc, "model", {"phi_s": (_real, None), "phi_d": (_real, None),
                                          "delta": (_real, None), "Omega0sq": (_real, None)})
    sweep_doc = _table(path, "sweep", doc.get("sweep", {})) if "sweep" in doc else {}
    _no_unknown(path, "sweep.", sweep_doc, (*axes, *MODEL_KEYS, *scalars))
    sweep = {}
    for k, v in sweep_doc.items():
        if k in MODEL_KEYS:
            if model[k] is not None:
                raise SpecError(path, f"sweep.{k}", f"also given in [model]; give it in one place")
            sweep[k] = _axis(path, f"sweep.{k}", v)
    for k, (kwargs, required) in axes.items():
        if k in sweep_doc:
            sweep[k] = _axis(path, f"sweep.{k}", sweep_doc[k], **kwargs)
        elif required:
            raise SpecError(path, f"sweep.{k}", "missing")
    sweep_scalars = _read_keys(path, "sweep", sweep_doc, scalars)
    for k in ("phi_s", "phi_d", "delta"):
        if model[k] is None and k not in sweep:
            raise SpecError(path, f"model.{k}", "missing")
    # Order the sweep: model parameters first (outer dimensions), then the study's axes.
    sweep = {k: sweep[k] for k in (*MODEL_KEYS, *axes) if k in sweep}

    integrator = _section(path, doc, "integrator", integrator_keys, required=False)
    extra = {"sweep": sweep_scalars} if sweep_scalars else {}
    for sec, (keys, required) in extra_sections.items():
        extra[sec] = _section(path, doc, sec, keys, required=required)
    spec = Spec(str(path), text, name, study, model, sweep, integrator, extra)
    _check_physics(spec)
    return spec


def _check_physics(spec: Spec) -> None:
    """Impossible parameter combinations, refused before anything runs."""
    path = spec.path
    try:
        spec.param_grid()
    except ParameterError as e:
        key = e.key if e.key not in spec.sweep else f"sweep.{e.key}"
        key = key if "." in key else f"model.{key}"
        raise SpecError(path, key, e.constraint) from None
    if spec.study == "accuracy":
        _check_accuracy(spec)
        return
    integ = spec.integrator
    if "t_end" in integ:
        if integ["transient"] >= integ["t_end"]:
            raise SpecError(path, "integrator.transient",
                            f"must be < t_end ({integ['t_end']:g}), got {integ['transient']:g}")
        if integ["dt"] >= integ["t_end"] - integ["transient"]:
            raise SpecError(path, "integrator.dt", "must be smaller than the measured time t_end - transient")
    if spec.study in ("noisy", "ramp"):
        stable = max_stable_dt(spec)
        if integ["dt"] > stable:
            raise SpecError(path, "integrator.dt",
                            f"dt={integ['dt']:g} cannot be stable: the explicit velocity update needs "
                            f"dt <= {round_down(stable):g} here (2 / (2 delta Omega0sq v cos phi) at the largest "
                            f"expected velocity)")
    for i, cell in enumerate(spec.extra.get("output", {}).get("trajectories", [])):
        for k in ("omega", "Delta"):
            if not np.any(np.isclose(spec.sweep[k], cell[k], rtol=0, atol=1e-12)):
                raise SpecError(path, f"output.trajectories[{i}].{k}", f"{cell[k]:g} is not in sweep.{k}")
        if cell["seed"] >= spec.extra["sweep"]["seeds"]:
            raise SpecError(path, f"output.trajectories[{i}].seed",
                            f"must be < seeds ({spec.extra['sweep']['seeds']})")


def _check_accuracy(spec: Spec) -> None:
    path, rk4, siem = spec.path, spec.extra["rk4"], spec.extra["siem"]
    if spec.sweep:
        raise SpecError(path, f"sweep.{next(iter(spec.sweep))}",
                        "the accuracy study takes one parameter set: give it in [model]")
    if rk4["reference_dt"] >= np.min(rk4["dt"]):
        raise SpecError(path, "rk4.reference_dt", f"must be below every rk4.dt ({np.min(rk4['dt']):g})")
    p = spec.param_grid()[0][1]
    if siem["stop_omega"] * siem["stop_t"] >= p.phi_s - p.phi_d:
        raise SpecError(path, "siem.stop_omega",
                        "stop_omega * stop_t must be < phi_s - phi_d: a stopped pile must stay at rest "
                        "until stop_t, so that its rest time measures the first stop")
    coarse = max(siem["levels"]) * siem["fine_dt"]
    stable = _stable_dt(p, max(siem["flow_omega"], siem["stop_omega"]))
    if coarse > stable:
        raise SpecError(path, "siem.levels", f"the coarsest step {coarse:g} (levels * fine_dt) cannot be "
                                             f"stable: the explicit velocity update needs dt <= {round_down(stable):g}")
    # Averaging windows that end between steps would add an O(dt) error of erratic size.
    for key, span in (("flow_t", siem["flow_t"]), ("stop_t", siem["stop_t"]),
                      ("variance_t", 0.1 * siem["variance_t"])):   # its transient is a tenth of it
        for m in siem["levels"]:
            n = span / (m * siem["fine_dt"])
            if abs(n - round(n)) > 1e-9 * n:
                raise SpecError(path, f"siem.{key}", f"{span:g} must be a whole number of every ladder step: "
                                                     f"{span:g} / ({m} * fine_dt) = {n:g}")


def _stable_dt(p: Params, omega_max: float) -> float:
    """Largest stable explicit velocity step for one parameter set up to omega_max (see max_stable_dt)."""
    worst = p.max_relaxation_rate(omega_max)
    return math.inf if worst == 0 else SIEM.stability / worst


def max_stable_dt(spec: Spec) -> float:
    """A priori bound on a stable step of the explicit velocity update, over the whole spec.

    The relaxation rate of v is 2 delta Omega0sq |v| cos(phi). While flowing, v stays near its
    drift-balanced value: omega in continuous flow, and in an avalanche at most the terminal
    velocity sqrt((tan phi - tan phi_d)/(delta Omega0sq)), so that
    rate <= 2 sqrt(delta Omega0sq cos(phi) sin(phi - phi_d) / cos(phi_d)) <= 2 sqrt(delta Omega0sq).
    The largest of omega's and that bound, with a factor 1.5 for overshoot and noise, sets the step.
    """
    omega = spec.sweep.get("omega", spec.extra.get("ramp", {}).get("omega"))
    return min(_stable_dt(p, float(np.max(omega))) for _, p in spec.param_grid())
