"""Property tests of the two readers that take text from outside: the spec reader and the history reader
(hypothesis, a test-only dependency: it searches the inputs a hand-written case list would miss and shrinks a
failure to its smallest form). Whatever the input, each either reads it or refuses it in its own way: a
SpecError naming the file and a key, or a skipped and counted history line; never another exception. And
the store's fast paths (templated keys, chunked encoding, the checksum) against the plain code they replace."""
from __future__ import annotations

import hashlib
import io
import json
import string
import tempfile

import numpy as np

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pipeline import cells as cellstore
from pipeline import records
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


# ---------------------------------------------------------------- the store's fast paths equal the plain ones

JSON_SCALARS = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-2**62, 2**62), st.booleans(),
                         st.sampled_from([0.0, -0.0, 0, 1, 1.0, True, False]), st.text(max_size=5))
COLUMN_VALUE = st.one_of(JSON_SCALARS, st.tuples(JSON_SCALARS, JSON_SCALARS))


@settings(max_examples=200, deadline=None)
@given(st.integers(1, 3).flatmap(lambda k: st.lists(st.tuples(*[COLUMN_VALUE] * k), min_size=1, max_size=12)),
       st.dictionaries(st.sampled_from(["study", "numerics", "x%s", "%d", "z"]), JSON_SCALARS, max_size=3))
def test_the_templated_store_values_are_json_dumps_of_each_cell(rows, constant):
    """A lane plan writes its cells' store values from one template (cells.canonical_columns); each text, and so
    each key, must be exactly json.dumps(sort_keys=True) of the cell's own dict, whatever the values: 1, 1.0
    and True, 0.0 and -0.0, NaN, a '%' in a constant, the same object in many cells."""
    names = [f"c{j}" for j in range(len(rows[0]))]
    columns = {n: [row[j] for row in rows] for j, n in enumerate(names)}
    texts = cellstore.canonical_columns(constant, columns)
    assert texts == [json.dumps({**constant, **dict(zip(names, row))}, sort_keys=True) for row in rows]


def test_a_constant_that_looks_like_a_template_mark_still_gives_json_dumps():
    constant = {"a": "\x000\x00"}
    assert cellstore.canonical_columns(constant, {"b": [1.5, 2]}) == [
        json.dumps({"a": "\x000\x00", "b": 1.5}, sort_keys=True), json.dumps({"a": "\x000\x00", "b": 2}, sort_keys=True)]


RESULTS = st.lists(st.one_of(
    st.fixed_dictionaries({"status": st.integers(0, 5), "x": st.floats(), "n": st.integers(-2**40, 2**40)}),
    st.fixed_dictionaries({"status": st.integers(0, 5), "x": st.one_of(st.floats(), st.integers(-5, 5))}),
    st.fixed_dictionaries({"status": st.integers(0, 5), "flag": st.booleans()}),
    st.fixed_dictionaries({"status": st.integers(0, 5), "traj": st.integers(0, 3).map(lambda n: np.arange(2.0 * n))})),
    min_size=1, max_size=10)


def npy_of(result) -> bytes:
    """np.save of a cell's record alone: what the store wrote for a cell, written the plain way."""
    values = {k: np.asarray(v) for k, v in result.items()}
    record = np.zeros((), dtype=[(k, v.dtype, v.shape) for k, v in values.items()])
    for k, v in values.items():
        record[k] = v
    buf = io.BytesIO()
    np.save(buf, record, allow_pickle=False)
    return buf.getvalue()


def same(back, r):
    assert back.keys() == r.keys()
    for k in r:
        np.testing.assert_array_equal(back[k], r[k])
        assert type(back[k]) is (np.ndarray if isinstance(r[k], np.ndarray) else type(r[k]))


@settings(max_examples=100, deadline=None)
@given(RESULTS)
def test_encoding_a_chunk_of_results_gives_each_cells_own_npy_record(results):
    """The store encodes a chunk's results together (one record array per record type); each cell's header and
    record must be what np.save writes for that cell alone, and decode back to the same values."""
    for r, blob in zip(results, records.encode_many(results)):
        assert blob == npy_of(r)
        same(records.decode(blob), r)


@settings(max_examples=50, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(RESULTS)
def test_a_chunk_of_mixed_results_comes_back_from_the_store_as_it_went_in(results):
    """Through put and get: each cell's values and their Python types, whatever record types a chunk mixes."""
    keys = [cellstore.key_of(str(i)) for i in range(len(results))]
    with tempfile.TemporaryDirectory() as tmp:
        store = cellstore.CellStore(tmp)
        store.put([(k, "noisy", "v", str(i), r) for i, (k, r) in enumerate(zip(keys, results))])
        got = store.get(keys)
        assert [w for _, _, _, w, _ in store.items()] != [] and store.check() == (len(results), 0)
        store.close()
    assert got.keys() == set(keys)
    for k, r in zip(keys, results):
        same(got[k], r)


def test_the_chunk_checksum_is_blake2b_of_the_length_framed_parts():
    """Stored chunks carry this checksum (SCHEMA_VERSION 4): computing it faster must not change it."""
    parts = ("noisy", "noisy-7", b"\x93NUMPY\x01\x00", b"\x00" * 8, b"\x01\x00\x00\x00k", b"x\x9c")
    h = hashlib.blake2b(digest_size=16)
    for part in parts:
        b = part.encode() if isinstance(part, str) else part
        h.update(len(b).to_bytes(8, "little") + b)
    assert records.checksum(*parts) == h.hexdigest()
