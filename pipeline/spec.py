"""Experiment specs (experiments/*.toml): the schema, one generic reader, the physics checks, the hash.

Each section of each study is a frozen dataclass whose fields declare their default, kind (the
bound a value must satisfy), units and meaning, once (`key(...)`); docs/spec-keys.md is generated
from them. `parse` walks the fields; every refusal is a SpecError naming the file, the dotted key
and the constraint, which the CLI prints on one line (exit code 2) before anything runs.
"""
from __future__ import annotations

import functools
import hashlib
import itertools
import json
import math
import re
import tomllib
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, Callable, NamedTuple

import numpy as np

from . import budget, model
from .errors import ParameterError, SpecError
from .model import Params
from .schemes import DETERMINISTIC, RK4, SIEM

FORMAT_VERSION = "4"   # of the dataset layout: part of every dataset's hash, so an old layout is stale
# 4: range axes are their decimal values (spec._axis), so a range's cells and their numbers changed


# ---------------------------------------------------------------- kinds of value and their readers

class Kind(NamedTuple):
    constraint: str                       # as the docs and the refusals state it
    read: Callable[[Any, str, Any], Any]  # (path, dotted key, TOML value) -> value, or SpecError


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


def _axis(path, key, value, **bounds):
    """A swept axis: a non-empty list of distinct numbers, or a range table {start, stop, num}."""
    if isinstance(value, dict):
        _no_unknown(path, f"{key}.", value, ("start", "stop", "num"))
        for k in ("start", "stop", "num"):
            if k not in value:
                raise SpecError(path, f"{key}.{k}", "missing (a range needs start, stop, num)")
        start = _number(path, f"{key}.start", value["start"], **bounds)
        stop = _number(path, f"{key}.stop", value["stop"], **bounds)
        num = _number(path, f"{key}.num", value["num"], integer=True, positive=True)
        if num > budget.MAX_AXIS:
            raise SpecError(path, f"{key}.num", f"at most {budget.MAX_AXIS:,} values in one axis, got {num:,}")
        if num > 1 and stop <= start:
            raise SpecError(path, f"{key}.stop", f"must be > start ({start}), got {stop}")
        # The decimal values a person types: 0.06, not linspace's 0.060000000000000005, so that
        # ds.sel(omega=0.06) selects. Twelve significant digits keep every step of a range that is not
        # written in decimals (1/3, ...) distinct; a value's stream is keyed by the value itself.
        values = np.array([float(f"{v:.12g}") for v in np.linspace(start, stop, num)])
    elif isinstance(value, list):
        if not value:
            raise SpecError(path, key, "must not be an empty list")
        values = np.array([_number(path, f"{key}[{i}]", x, **bounds) for i, x in enumerate(value)], dtype=float)
    else:
        raise SpecError(path, key, "must be a list or a table {start, stop, num}")
    if len(np.unique(values)) != len(values):
        raise SpecError(path, key, "values must be distinct")
    return values


def _levels(path, key, value):
    """Step multiples of a ladder: distinct integers > 1, returned coarsest first."""
    if not isinstance(value, list):
        raise SpecError(path, key, "must be a list of integers > 1")
    levels = _axis(path, key, value, positive=True, integer=True).astype(int)
    if np.any(levels < 2):
        raise SpecError(path, key, f"every level must be > 1 (level 1 is the reference), got {levels.min()}")
    return tuple(sorted(levels.tolist(), reverse=True))


class TrajectoryCell(NamedTuple):
    omega: float
    Delta: float
    seed: int


def _trajectories(path, key, value):
    """Cells whose trajectory is recorded: a list of tables {omega, Delta, seed}."""
    if not isinstance(value, list):
        raise SpecError(path, key, "must be a list of tables {omega, Delta, seed}")
    cells = []
    for i, cell in enumerate(value):
        k = f"{key}[{i}]"
        _table(path, k, cell)
        _no_unknown(path, f"{k}.", cell, TrajectoryCell._fields)
        for need in TrajectoryCell._fields:
            if need not in cell:
                raise SpecError(path, f"{k}.{need}", "missing")
        cells.append(TrajectoryCell(float(_number(path, f"{k}.omega", cell["omega"], positive=True)),
                                    float(_number(path, f"{k}.Delta", cell["Delta"], nonneg=True)),
                                    int(_number(path, f"{k}.seed", cell["seed"], integer=True, nonneg=True))))
    return tuple(cells)


def _seed(path, key, value):
    seed = int(_number(path, key, value, integer=True, nonneg=True))
    if seed >= 2**63:   # stored as a 64-bit integer attribute of the dataset
        raise SpecError(path, key, f"must be < 2**63, got {seed}")
    return seed


def _pos_or_axis(path, key, value):
    if isinstance(value, (list, dict)):
        return _axis(path, key, value, positive=True)
    return float(_number(path, key, value, positive=True))


REAL = Kind("number", lambda p, k, v: float(_number(p, k, v)))
POSITIVE = Kind("number > 0", lambda p, k, v: float(_number(p, k, v, positive=True)))
NONNEGATIVE = Kind("number >= 0", lambda p, k, v: float(_number(p, k, v, nonneg=True)))
COUNT = Kind("integer > 0", lambda p, k, v: int(_number(p, k, v, integer=True, positive=True)))
SEED = Kind("integer, 0 <= seed < 2**63", lambda p, k, v: _seed(p, k, v))
AXIS = Kind("list or {start, stop, num} of distinct numbers", _axis)
POSITIVE_AXIS = Kind("list or {start, stop, num} of distinct numbers > 0",
                     lambda p, k, v: _axis(p, k, v, positive=True))
NONNEGATIVE_AXIS = Kind("list or {start, stop, num} of distinct numbers >= 0",
                        lambda p, k, v: _axis(p, k, v, nonneg=True))
POSITIVE_OR_AXIS = Kind("number > 0, or a list or {start, stop, num} of them (then a dimension)", _pos_or_axis)
LEVELS = Kind("list of distinct integers > 1", _levels)


def one_of(names):
    """A reader of one value out of `names` (a study's choices declare their kinds with it)."""
    def read(path, key, value):
        if value not in names:
            raise SpecError(path, key, f"must be one of {', '.join(names)}, got {value!r}")
        return value
    return read


def distinct_list_of(names, what, items=None):
    """A reader of a non-empty list of distinct values out of `names`: what the list holds (\"scheme names\")
    and what must be distinct (default: `what`) name it in the refusals."""
    one = one_of(names)

    def read(path, key, value):
        if not isinstance(value, list) or not value:
            raise SpecError(path, key, f"must be a non-empty list of {what}")
        out = tuple(one(path, f"{key}[{i}]", v) for i, v in enumerate(value))
        if len(set(out)) != len(out):
            raise SpecError(path, key, f"{items or what} must be distinct")
        return out
    return read


def _bool(path, key, value):
    if not isinstance(value, bool):
        raise SpecError(path, key, f"must be true or false, got {value!r}")
    return value


_DETERMINISTIC = tuple(s.name for s in DETERMINISTIC)
SCHEME = Kind("rk4, euler (explicit) or semi_implicit_euler", one_of(_DETERMINISTIC))
SCHEME_NAMES = Kind("list of distinct scheme names (rk4, euler, semi_implicit_euler)",
                    distinct_list_of(_DETERMINISTIC, "scheme names", "schemes"))
BOOL = Kind("true or false", _bool)


def _fraction(path, key, value):
    x = float(_number(path, key, value, positive=True))
    if not x < 1.0:
        raise SpecError(path, key, f"must be in (0, 1), got {x:g}")
    return x


FRACTION = Kind("number in (0, 1)", _fraction)
TRAJECTORIES = Kind("list of tables {omega, Delta, seed}, each in the sweep", _trajectories)


class _Required:
    def __repr__(self):
        return "required"


REQUIRED: Any = _Required()


def key(default=REQUIRED, *, kind: Kind, units: str = "1", doc: str):
    """A spec key, declared once: its default (REQUIRED: must be given), kind, units and meaning."""
    return field(default=default, metadata={"kind": kind, "units": units, "doc": doc})


# ---------------------------------------------------------------- the sections

@dataclass(frozen=True)
class Model:
    """One parameter set; a parameter swept in [sweep] is left out here."""

    phi_s: float | None = key(None, kind=REAL, units="rad",
                              doc="maximum angle of repose; 0 < phi_d < phi_s < pi/2 (required unless swept)")
    phi_d: float | None = key(None, kind=REAL, units="rad", doc="dynamic angle arctan(b0) (required unless swept)")
    delta: float | None = key(None, kind=REAL, doc="friction nonlinearity, >= 0 (required unless swept)")
    Omega0sq: float | None = key(None, kind=REAL, doc="> 0; default 1/cos(phi_d)")


@dataclass(frozen=True)
class ModelAxes:
    """Any model parameter may be given under [sweep] instead, as a list or range: it becomes an outer dimension."""

    phi_s: np.ndarray | None = key(None, kind=AXIS, units="rad", doc="phi_s swept (instead of [model])")
    phi_d: np.ndarray | None = key(None, kind=AXIS, units="rad", doc="phi_d swept (instead of [model])")
    delta: np.ndarray | None = key(None, kind=AXIS, doc="delta swept (instead of [model])")
    Omega0sq: np.ndarray | None = key(None, kind=AXIS, doc="Omega0sq swept (instead of [model])")


@dataclass(frozen=True)
class DeterministicSweep(ModelAxes):
    """What is swept, besides any model parameter."""

    omega: np.ndarray = key(kind=POSITIVE_AXIS, doc="rotation rates of the drum")


@dataclass(frozen=True)
class NoisySweep(ModelAxes):
    """What is swept, besides any model parameter."""

    omega: np.ndarray = key(kind=POSITIVE_AXIS, doc="rotation rates of the drum")
    Delta: np.ndarray = key(kind=NONNEGATIVE_AXIS, doc="strengths of the Langevin force")
    seeds: int = key(kind=COUNT, doc="realisations per cell; seed coordinate 0 .. seeds-1")
    base_seed: int = key(kind=SEED, doc="root of every cell's streams")


@dataclass(frozen=True)
class RampSweep(ModelAxes):
    """What is swept, besides any model parameter."""

    Delta: np.ndarray = key(kind=NONNEGATIVE_AXIS, doc="strengths of the Langevin force")
    seeds: int = key(kind=COUNT, doc="ramp paths per Delta")
    base_seed: int = key(kind=SEED, doc="root of every path's streams")


@dataclass(frozen=True)
class DeterministicIntegrator:
    dt: float = key(5e-3, kind=POSITIVE, doc="step of the scheme")
    t_max: float = key(1e4, kind=POSITIVE, doc="give up when neither stop nor fixed point is reached by then")
    scheme: str = key("rk4", kind=SCHEME, doc="the integrator: rk4 (order 4), euler or semi_implicit_euler (order 1)")


@dataclass(frozen=True)
class SchemesIntegrator:
    """The integrators and steps to compare (the schemes study: omega_T against dt for each scheme)."""

    schemes: tuple = key(kind=SCHEME_NAMES, doc="the schemes to compare")
    dt: np.ndarray = key(kind=POSITIVE_AXIS, doc="the steps")
    t_max: float = key(1e4, kind=POSITIVE, doc="give up when neither stop nor fixed point is reached by then")


@dataclass(frozen=True)
class NoisyIntegrator:
    dt: float = key(1e-3, kind=POSITIVE, doc="semi-implicit Euler-Maruyama step")
    t_end: float = key(2200.0, kind=POSITIVE, doc="simulated time per cell")
    transient: float = key(200.0, kind=NONNEGATIVE, doc="discarded before any average; < t_end")


@dataclass(frozen=True)
class RampIntegrator:
    dt: float = key(1e-3, kind=POSITIVE, doc="semi-implicit Euler-Maruyama step")


@dataclass(frozen=True)
class Observables:
    extrema_band: float = key(0.01, kind=POSITIVE, units="rad",
                              doc="Schmitt band about phi_CF for phi_max and phi_min")
    cf_duration: float = key(50.0, kind=POSITIVE,
                             doc="a flowing phase longer than this is continuous flow, not an avalanche")
    avalanche_criterion: int = key(200, kind=COUNT, doc="successive avalanches that make a path avalanching")


def _criteria(path, key, value):
    if not isinstance(value, list):
        raise SpecError(path, key, "must be a list of integers > 0")
    return tuple(sorted(_axis(path, key, value, positive=True, integer=True).astype(int).tolist()))


CRITERIA = Kind("list of distinct integers > 0", _criteria)


def _thresholds(path, key, value):
    values = _axis(path, key, value, positive=True)
    if len(values) != 2 or not values[0] < values[1] < 1:
        raise SpecError(path, key, f"must be two numbers 0 < low < high < 1, got {value!r}")
    return tuple(values.tolist())


THRESHOLDS = Kind("[low, high], 0 < low < high < 1", _thresholds)


@dataclass(frozen=True)
class Phases:
    """How the phase study classifies a path: flowing phases, runs of avalanches, regimes."""

    cf_duration: np.ndarray = key((30.0, 50.0, 100.0), kind=POSITIVE_AXIS,
                                  doc="definitions of continuous flow (a longer flowing phase): a dimension")
    criterion: tuple = key((25, 50, 100, 200), kind=CRITERIA,
                           doc="N of the N-successive-avalanche criterion: a dimension")
    run_length: np.ndarray | None = key(None, kind=POSITIVE_AXIS,
                                        doc="run lengths the criterion is applied to (windows of the measured "
                                            "time, each at most it); default: the measured time")
    f_CF_regimes: tuple = key((0.1, 0.9), kind=THRESHOLDS,
                              doc="f_CF below the first: avalanching; above the second: continuous flow")


@dataclass(frozen=True)
class Output:
    trajectories: tuple = key((), kind=TRAJECTORIES, doc="cells whose trajectory is stored")
    trajectory_dt: float = key(0.05, kind=POSITIVE, doc="sampling interval of a trajectory")
    trajectory_t: float = key(200.0, kind=POSITIVE, doc="recorded time, right after the transient")


@dataclass(frozen=True)
class Ramp:
    omega: np.ndarray = key(kind=POSITIVE_AXIS, doc="ramp steps, visited upwards and then back down")
    time_per_step: float | np.ndarray = key(kind=POSITIVE_OR_AXIS, doc="time spent at each ramp step")


@dataclass(frozen=True)
class RK4Ladder:
    omega: float = key(0.15, kind=POSITIVE, doc="rotation rate of the avalanche; below omega_T")
    dt: np.ndarray = key(kind=POSITIVE_AXIS, doc="the step ladder")
    reference_dt: float = key(kind=POSITIVE, doc="step of the reference run; below every dt")
    repeats: int = key(20, kind=COUNT, doc="avalanches per timing")


@dataclass(frozen=True)
class SiemLadder:
    Delta: float = key(0.05, kind=POSITIVE, doc="noise of the flow and stop ensembles")
    base_seed: int = key(kind=SEED, doc="root of the ensembles' streams")
    fine_dt: float = key(kind=POSITIVE, doc="the reference step (level 1)")
    levels: tuple = key(kind=LEVELS, doc="steps level * fine_dt, sharing one Brownian path per seed")
    flow_omega: float = key(0.8, kind=POSITIVE, doc="continuous flow of the strong-error and variance ensembles")
    flow_seeds: int = key(16, kind=COUNT, doc="paths of the strong-error ensemble")
    flow_t: float = key(327.68, kind=POSITIVE, doc="time of the strong error; a whole number of every step")
    stop_omega: float = key(1e-3, kind=POSITIVE, doc="slow drum of the first-stop ensemble")
    stop_v0: float = key(0.2, kind=POSITIVE, doc="start velocity of the first-stop ensemble, at phi_d")
    stop_t: float = key(1.28, kind=POSITIVE, doc="end of the first-stop ensemble; a whole number of every step")
    stop_trials: int = key(4000, kind=COUNT, doc="piles of the first-stop ensemble")
    variance_Delta: float = key(0.005, kind=POSITIVE, doc="small noise of the variance ensemble")
    variance_seeds: int = key(16, kind=COUNT, doc="paths of the variance ensemble")
    variance_t: float = key(1024.0, kind=POSITIVE, doc="measured time, after a transient of a tenth of it")


@dataclass(frozen=True)
class ContinuousRamp:
    """A deterministic up-ramp omega(t) = omega0 + epsilon t, integrated with RK4."""

    omega0: float = key(0.15, kind=POSITIVE, doc="rotation rate at t = 0, below omega_T")
    epsilon: np.ndarray = key(kind=POSITIVE_AXIS, doc="ramp rates d(omega)/dt")
    omega_max: float = key(0.5, kind=POSITIVE, doc="give up when the ramp passes this rotation rate")


@dataclass(frozen=True)
class ContinuousRampIntegrator:
    dt: float = key(5e-3, kind=POSITIVE, doc="RK4 step")
    t_max: float = key(1e8, kind=POSITIVE, doc="give up at this time (a slow ramp takes (omega_T - omega0) / epsilon)")


@dataclass(frozen=True)
class Spec:
    """A validated experiment: what to compute, with every default filled in. Sections a study does not
    take are None."""

    path: str
    text: str
    name: str
    study: str
    model: Model
    sweep: ModelAxes
    integrator: DeterministicIntegrator | NoisyIntegrator | RampIntegrator | None = None
    observables: Observables | None = None
    output: Output | None = None
    ramp: Ramp | None = None
    rk4: RK4Ladder | None = None
    siem: SiemLadder | None = None
    phases: Phases | None = None
    overrides: tuple = ()              # the --set KEY=VALUE overrides applied on top of `text`
    section_names: tuple = ()          # the sections its study takes, in the order the study declares them
    more: dict = field(default_factory=dict)   # sections of a study's own, by name (spec.NAME reads them too)

    def __getattr__(self, name):
        more = self.__dict__.get("more")
        if more is not None and name in more:
            return more[name]
        raise AttributeError(f"{type(self).__name__} has no section or attribute {name!r}")

    @property
    def param_dims(self) -> list[str]:
        """Model parameters swept as dataset dimensions, in the order of model.KEYS."""
        return [k for k in model.KEYS if getattr(self.sweep, k) is not None]

    def params_at(self, cell: dict) -> Params:
        """The parameter set of a cell: [model] values, and the cell's values of the swept parameters."""
        return _params(self.model, tuple((d, float(cell[d])) for d in self.param_dims))

    def param_grid(self) -> list[tuple[tuple[int, ...], Params]]:
        """Every combination of swept model parameters: [(index tuple, Params)], outer dimension first."""
        dims = self.param_dims
        return [(idx, self.params_at({d: getattr(self.sweep, d)[i] for d, i in zip(dims, idx)}))
                for idx in itertools.product(*(range(len(getattr(self.sweep, d))) for d in dims))]

    def sections(self) -> dict:
        return {name: getattr(self, name) for name in self.section_names}

    def canonical(self) -> dict:
        """Everything that determines the dataset, as plain JSON types: every key with its default filled in."""
        out = {"study": self.study}
        for name, section in self.sections().items():
            values = {f.name: _plain(getattr(section, f.name)) for f in fields(section)}
            if name == "sweep":   # a model parameter not swept is no key of the sweep
                values = {k: v for k, v in values.items() if v is not None}
            out[name] = values
        return out

    def hash(self, numerics_version: str) -> str:
        blob = json.dumps([self.canonical(), numerics_version, FORMAT_VERSION], sort_keys=True)
        return hashlib.sha256(blob.encode()).hexdigest()[:16]


@functools.lru_cache(maxsize=4096)
def _params(fixed: Model, swept: tuple) -> Params:
    """Params of a [model] section with some values swept; built (and validated) once per parameter set."""
    values = {k: getattr(fixed, k) for k in model.KEYS}
    values.update(swept)
    return Params(**values)


def apply_overrides(doc: dict, overrides, path) -> dict:
    """The TOML document with dotted-key overrides KEY=VALUE applied, VALUE in TOML syntax ("5e-4",
    "[0.1, 0.2]", "{ start = 0.1, stop = 1, num = 10 }", '"name"'). The result is validated like a file."""
    import copy

    doc = copy.deepcopy(doc)
    for item in overrides:
        if item.startswith("~"):   # hydra's ~KEY: delete a key (a model key that is to move into the sweep)
            _delete(doc, item[1:].partition("=")[0].strip(), path)
            continue
        adding = item.startswith("+")   # hydra's +KEY=VALUE: add a key the file does not have
        key, sep, value = item[adding:].partition("=")
        key = key.strip()
        if "\n" in item or "\r" in item:
            raise SpecError(path, f"--set {key}", "a value on one line: a newline in --set would be dropped or read "
                                                 "as a second key")
        if not sep or not re.fullmatch(r"[A-Za-z_][\w]*(\.[A-Za-z_][\w]*)*", key):
            raise SpecError(path, f"--set {item}", "must be KEY=VALUE with a dotted key, e.g. integrator.dt=5e-4 "
                                                   "(+KEY=VALUE adds a key, ~KEY deletes one)")
        if adding and _lookup(doc, key) is not None:
            raise SpecError(path, f"--set +{key}", "is already set; KEY=VALUE changes it, +KEY=VALUE only adds")
        try:
            parsed = tomllib.loads(f"value = {value.strip()}")["value"]
        except tomllib.TOMLDecodeError as e:
            raise SpecError(path, f"--set {key}", f"the value is not TOML ({e}); quote strings: name='\"x\"'") from None
        *tables, last = key.split(".")
        target = doc
        for t in tables:
            target = target.setdefault(t, {})
            if not isinstance(target, dict):
                raise SpecError(path, f"--set {key}", f"{t} is not a table")
        target[last] = parsed
    return doc


def _lookup(doc: dict, key: str):
    target = doc
    for part in key.split("."):
        if not isinstance(target, dict) or part not in target:
            return None
        target = target[part]
    return target


def _delete(doc: dict, key: str, path) -> None:
    *tables, last = key.split(".")
    parent = _lookup(doc, ".".join(tables)) if tables else doc
    if not re.fullmatch(r"[A-Za-z_][\w]*(\.[A-Za-z_][\w]*)*", key) or not isinstance(parent, dict) or last not in parent:
        raise SpecError(path, f"--set ~{key}", "is not in the spec: nothing to delete")
    del parent[last]


def split_values(text: str) -> list[str]:
    """A multirun's VALUES, "A,B,C", split at the commas outside brackets, braces and quotes (a value may be a
    TOML list: "[0.01, 0.02],[0.05]")."""
    out, depth, quote, start = [], 0, None, 0
    for i, ch in enumerate(text):
        if quote:
            quote = None if ch == quote else quote
        elif ch in "\"'":
            quote = ch
        elif ch in "[{":
            depth += 1
        elif ch in "]}":
            depth -= 1
        elif ch == "," and depth == 0:
            out.append(text[start:i].strip())
            start = i + 1
    out.append(text[start:].strip())
    return [v for v in out if v]


def named(spec: Spec, name: str | None = None) -> Spec:
    """The spec under `name`; without one, an overridden spec gets its own name, NAME-set-HASH, so that it
    never replaces the canonical dataset."""
    import dataclasses

    if name is None:
        if not spec.overrides:
            return spec
        name = f"{spec.name}-set-{hashlib.sha256(json.dumps(list(spec.overrides)).encode()).hexdigest()[:8]}"
    if not re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9_.-]*", name):
        raise SpecError(spec.path, "--name", "must be letters, digits, '_', '-', '.' (it names results/<name>.nc)")
    return dataclasses.replace(spec, name=name)


def to_toml(spec: Spec) -> str:
    """The effective spec (every key, defaults filled in, overrides applied) as TOML text that parses back to it."""
    def value(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str):
            return json.dumps(v)
        if isinstance(v, float):
            return repr(v) if math.isfinite(v) else ("inf" if v > 0 else "-inf" if v < 0 else "nan")
        if isinstance(v, dict):
            return "{ " + ", ".join(f"{k} = {value(x)}" for k, x in v.items()) + " }"
        if isinstance(v, (list, tuple)):
            return "[" + ", ".join(value(x) for x in v) + "]"
        return str(v)

    canon = spec.canonical()
    lines = [f"name = {json.dumps(spec.name)}", f"study = {json.dumps(spec.study)}"]
    for section, table in canon.items():
        if section == "study":
            continue
        lines.append(f"[{section}]")
        lines += [f"{k} = {value(v)}" for k, v in table.items() if v is not None]
    return "\n".join(lines) + "\n"


def _plain(x):
    if isinstance(x, TrajectoryCell):
        return x._asdict()
    if isinstance(x, dict):
        return {k: _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple, np.ndarray)):
        return [_plain(v) for v in x]
    if isinstance(x, np.generic):
        return x.item()
    return x


def round_down(x: float, digits: int = 3) -> float:
    """x rounded down to `digits` significant digits: a printed step bound that is safe to copy."""
    if not math.isfinite(x) or x <= 0:
        return x
    scale = 10.0 ** (digits - 1 - math.floor(math.log10(x)))
    return math.floor(x * scale * (1 - 1e-12)) / scale


# ---------------------------------------------------------------- the generic reader

def read_section(path, name: str, table, cls):
    """An instance of section dataclass `cls` from TOML table `name`, every key read by its declared kind."""
    table = _table(path, name, table)
    declared = [f.name for f in fields(cls)]
    _no_unknown(path, f"{name}.", table, declared)
    values = {}
    for f in fields(cls):
        if f.name in table:
            values[f.name] = f.metadata["kind"].read(path, f"{name}.{f.name}", table[f.name])
        elif f.default is REQUIRED:
            raise SpecError(path, f"{name}.{f.name}", "missing")
    return cls(**values)


def read_text(path) -> str:
    """A spec file's text; a file that cannot be read, or is not UTF-8, is a SpecError."""
    path = Path(path)
    try:
        return path.read_text(encoding="utf-8")
    except OSError as e:
        raise SpecError(path, "file", f"cannot be read ({e.strerror})") from None
    except UnicodeDecodeError as e:
        raise SpecError(path, "file", f"is not UTF-8 text (byte {e.start}: {e.reason}); a spec is TOML in UTF-8") from None


def read(text: str, path, overrides, schemas: dict) -> Spec:
    """The Spec of TOML text with overrides applied, every section read by its declared keys. `schemas`:
    study name -> {section: (dataclass, required)} (studies.schemas()). The checks across keys are the
    studies layer's (studies.parse), which knows each study's own."""
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise SpecError(path, "toml", f"syntax error: {e}") from None
    except RecursionError:
        raise SpecError(path, "toml", "nested too deeply to be a spec") from None
    doc = apply_overrides(doc, overrides, path)
    for k in ("name", "study"):
        if k not in doc:
            raise SpecError(path, k, "missing")
        if not isinstance(doc[k], str):
            raise SpecError(path, k, f"must be a string, got {doc[k]!r}")
    name, study = doc["name"], doc["study"]
    if not re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9_.-]*", name):
        raise SpecError(path, "name", "must be letters, digits, '_', '-', '.' (it names results/<name>.nc)")
    if study not in schemas:
        raise SpecError(path, "study", f"must be one of {', '.join(schemas)}, got {study!r}")
    schema = schemas[study]
    _no_unknown(path, "", doc, ("name", "study", *schema))
    known = {f.name for f in fields(Spec)}
    sections, more = {}, {}
    for section, (cls, required) in schema.items():
        if section not in doc and required:
            raise SpecError(path, section, "missing section")
        (sections if section in known else more)[section] = read_section(path, section, doc.get(section, {}), cls)
    return Spec(str(path), text, name, study, **sections, overrides=tuple(overrides), section_names=tuple(schema),
                more=more)


# ---------------------------------------------------------------- physics checks across keys

def rk4_stable_dt(p: Params, omega_max: float, scheme=RK4) -> float:
    """A priori bound on a stable step of a deterministic scheme for one parameter set up to omega_max
    (Params.max_spectral_rate)."""
    return scheme.stability / p.max_spectral_rate(omega_max)


def check_deterministic_step(spec: Spec, scheme_name: str, dt: float, key: str) -> None:
    from .schemes import BY_NAME

    scheme = BY_NAME[scheme_name]
    stable = min(rk4_stable_dt(p, float(np.max(spec.sweep.omega)), scheme) for _, p in spec.param_grid())
    if dt > stable:
        raise SpecError(spec.path, key, f"dt={dt:g} cannot be stable: {scheme.name} needs dt * (Jacobian spectral "
                                        f"radius) < {scheme.stability:g}; the largest stable step is "
                                        f"{round_down(stable):g} here")


def check_model(spec: Spec) -> None:
    for k in model.KEYS:
        if getattr(spec.model, k) is not None and getattr(spec.sweep, k) is not None:
            raise SpecError(spec.path, f"sweep.{k}", "also given in [model]; give it in one place")
    for k in ("phi_s", "phi_d", "delta"):
        if getattr(spec.model, k) is None and getattr(spec.sweep, k) is None:
            raise SpecError(spec.path, f"model.{k}", "missing")
    try:
        grid = spec.param_grid()
    except ParameterError as e:
        section = "sweep" if getattr(spec.sweep, e.key) is not None else "model"
        raise SpecError(spec.path, f"{section}.{e.key}", e.constraint) from None
    for _, p in grid:   # a friction so large that the step bounds overflow: blame it, not the step
        with np.errstate(over="ignore"):
            finite = math.isfinite(p.dOm) and math.isfinite(p.max_relaxation_rate(1.0))
        if not finite:
            key = "Omega0sq" if spec.model.Omega0sq is not None and spec.model.Omega0sq > 1e100 else "delta"
            section = "sweep" if getattr(spec.sweep, key) is not None else "model"
            raise SpecError(spec.path, f"{section}.{key}", f"delta * Omega0sq = {p.delta * p.Omega0sq:g} overflows "
                                                             f"the friction term delta Omega0sq v^2 (the paper's delta "
                                                             f"is 0.1); must be finite and far below 1e300")


def check_stable(spec: Spec, dt: float | None = None, key: str = "integrator.dt",
                 omega_max: float | None = None) -> None:
    """Refuse a noisy step `dt` (default: spec.integrator.dt, named by `key`) beyond the a priori bound, up to
    the spec's largest omega (or `omega_max`, for a study whose omegas are not a [ramp] or [sweep] axis)."""
    dt = spec.integrator.dt if dt is None else dt
    stable = max_stable_dt(spec, omega_max)
    if dt > stable:
        raise SpecError(spec.path, key,
                        f"dt={dt:g} cannot be stable: the explicit velocity update needs "
                        f"dt <= {round_down(stable):g} here ({SIEM.stability:g} / (2 delta Omega0sq v cos phi) at the "
                        f"largest expected velocity)")


def stable_dt(p: Params, omega_max: float) -> float:
    """Largest stable step of the explicit velocity update for one parameter set, up to omega_max."""
    worst = p.max_relaxation_rate(omega_max)
    return math.inf if worst == 0 else SIEM.stability / worst


def max_stable_dt(spec: Spec, omega_max: float | None = None) -> float:
    """A priori bound on a stable step of the noisy kernel over the whole spec (Params.max_relaxation_rate), up to
    its largest omega, or to omega_max."""
    if omega_max is None:
        omega_max = float(np.max(spec.ramp.omega if spec.ramp is not None else spec.sweep.omega))
    return min(stable_dt(p, omega_max) for _, p in spec.param_grid())


# ---------------------------------------------------------------- the schema, as docs

def schema_markdown(schemas: dict) -> str:
    """The key tables of docs/spec-keys.md, generated from the section dataclasses of every study
    (`schemas`: studies.schemas())."""
    lines = ["<!-- generated by pipeline.spec.schema_markdown(studies.schemas()); tests/test_spec.py checks it -->", "",
             "| study | sections (required ones in bold) |", "|---|---|"]
    for study, schema in schemas.items():
        names = [f"**[{s}]**" if required else f"[{s}]" for s, (_, required) in schema.items()]
        lines.append(f"| {study} | {', '.join(names)} |")
    tables = [("model", Model, list(schemas)), ("sweep", ModelAxes, list(schemas))]
    for study, schema in schemas.items():
        for section, (cls, _) in schema.items():
            if all(cls is not c for _, c, _ in tables):
                tables.append((section, cls, [s for s, sch in schemas.items() if sch.get(section, (None,))[0] is cls]))
    for section, cls, users in tables:
        own = [f for f in fields(cls) if cls is ModelAxes or not issubclass(cls, ModelAxes) or f.name not in model.KEYS]
        doc = (cls.__doc__ or "").strip()
        lines += ["", f"### [{section}] ({', '.join(users)})", ""]
        if doc and not doc.startswith(cls.__name__):   # dataclasses without a docstring get a signature
            lines += [doc, ""]
        lines += ["| key | default | kind | units | meaning |", "|---|---|---|---|---|"]
        for f in own:
            m = f.metadata
            lines.append(f"| `{f.name}` | {_default_text(f.default)} | {m['kind'].constraint} | "
                         f"{m['units']} | {m['doc']} |")
    return "\n".join(lines) + "\n"


def _default_text(default) -> str:
    if default is REQUIRED:
        return "required"
    if default is None or default == ():
        return "—"
    return f"{default:g}" if isinstance(default, float) else str(default)
