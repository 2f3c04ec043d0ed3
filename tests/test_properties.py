"""Property tests of the two readers that take text from outside: the spec reader and the history reader
(hypothesis, a test-only dependency: it searches the inputs a hand-written case list would miss and shrinks a
failure to its smallest form). Whatever the input, each either reads it or refuses it in its own way: a
SpecError naming the file and a key, or a skipped and counted history line; never another exception."""
from __future__ import annotations

import json
import string

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pipeline import tracking
from pipeline.errors import SpecError
from pipeline.studies import parse

from .helpers import MODEL

BASE = 'name = "p"\nstudy = "noisy"\n' + MODEL + """[sweep]
omega = [0.2]
Delta = [0.05]
seeds = 1
base_seed = 1
[integrator]
dt = 2e-3
t_end = 10
transient = 2
"""
KEYS = ["model.phi_s", "model.phi_d", "model.delta", "model.Omega0sq", "sweep.omega", "sweep.Delta", "sweep.seeds",
        "sweep.base_seed", "integrator.dt", "integrator.t_end", "integrator.transient", "observables.extrema_band",
        "name", "study", "sweep.phi_s", "nosuch.key", "integrator.nosuch"]
toml_values = st.one_of(
    st.integers(-10**20, 10**20).map(str),
    st.floats(allow_nan=True, allow_infinity=True).map(lambda x: repr(x).replace("inf", "inf").replace("nan", "nan")),
    st.text(string.printable, max_size=12).map(json.dumps),
    st.booleans().map(lambda b: "true" if b else "false"),
    st.lists(st.floats(-5, 5, allow_nan=False), max_size=4).map(lambda xs: "[" + ", ".join(map(repr, xs)) + "]"),
    st.fixed_dictionaries({"start": st.floats(-1, 2), "stop": st.floats(-1, 2), "num": st.integers(-2, 50)}).map(
        lambda d: "{ " + ", ".join(f"{k} = {v!r}" for k, v in d.items()) + " }"),
    st.text(max_size=10),   # not TOML at all
)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.tuples(st.sampled_from(KEYS), toml_values), max_size=4))
def test_the_spec_reader_reads_or_refuses_with_a_spec_error(overrides):
    items = [f"{k}={v}" for k, v in overrides]
    try:
        spec = parse(BASE, "p.toml", items)
    except SpecError as e:
        assert str(e).startswith("p.toml: ") and e.key and e.constraint
        assert "\n" not in str(e).strip() or "\n" in "".join(items)
        return
    assert spec.name and spec.hash("v")   # a spec that reads is complete enough to hash


@settings(max_examples=200, deadline=None)
@given(st.text(max_size=300))
def test_any_spec_text_reads_or_refuses_with_a_spec_error(text):
    try:
        parse(text, "q.toml")
    except SpecError as e:
        assert str(e).startswith("q.toml: ")


good_record = st.fixed_dictionaries({
    "time": st.just("2026-12-17T00:00:00+00:00"), "name": st.text(max_size=8), "exit_status": st.sampled_from([0, 1, 3]),
    "cells_total": st.one_of(st.none(), st.integers(0, 10**6)), "wall_time_s": st.one_of(st.none(), st.floats(0, 1e4)),
    "overrides": st.lists(st.text(max_size=5), max_size=2)})
junk_line = st.one_of(st.binary(max_size=40), st.text(max_size=40).map(str.encode),
                      st.recursive(st.none() | st.booleans() | st.integers() | st.text(max_size=4),
                                   lambda c: st.lists(c, max_size=3) | st.dictionaries(st.text(max_size=6), c, max_size=4),
                                   max_leaves=8).map(lambda v: json.dumps(v).encode()))


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.lists(st.one_of(good_record.map(lambda r: ("good", json.dumps(r).encode())),
                          junk_line.map(lambda b: ("junk", b))), max_size=12))
def test_the_history_reader_keeps_every_record_and_skips_the_rest(tmp_path_factory, lines):
    folder = tmp_path_factory.mktemp("h")
    (folder / tracking.HISTORY).write_bytes(b"\n".join(b.replace(b"\n", b" ") for _, b in lines) + b"\n")
    runs = tracking.history(folder, warn=False)
    n_good = sum(kind == "good" for kind, _ in lines)
    assert len(runs) >= n_good   # a junk line may happen to be a valid record; no good one is lost
    for run in runs:
        assert set(run) == set(tracking.RECORD_KEYS) and isinstance(run["time"], str)
    tracking.log_table(runs)
    tracking.seconds_per_cell(folder, None)
