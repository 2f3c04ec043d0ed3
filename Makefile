# make-style front end to the drumflow CLI: only stale datasets are recomputed.
PY ?= python

.PHONY: all full install test figures status bench

all:
	$(PY) -m pipeline make

# The documented full specs (experiments/full/) into results/full/: the numbers of docs/results.md.
full:
	$(PY) -m pipeline make --full

install:
	$(PY) -m pip install -e .

test:
	$(PY) -m pytest -q

figures:
	$(PY) -m pipeline figures

status:
	$(PY) -m pipeline status

bench:
	$(PY) -m pipeline bench
