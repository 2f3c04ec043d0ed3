"""Command line: drumflow run | figures | status | make | bench  (also python -m pipeline).

Bad input (a spec error, a missing dataset) is one line on stderr and exit code 2. The figure
path imports no numba: study drivers are imported only by `run` and `make` when a spec is stale.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from .errors import SpecError
from .spec import Spec, load

EXIT_BAD_INPUT = 2


class UsageError(Exception):
    """A refusal that is not about one spec key (missing dataset, unknown figure)."""


def _numerics_version(study: str) -> str:
    from .studies import driver

    return driver(study).NUMERICS_VERSION


def dataset_path(results: Path, spec: Spec) -> Path:
    return results / f"{spec.name}.nc"


def run_spec(spec: Spec, out: Path, force=False, workers=None, scheduler=None, quiet=False) -> bool:
    """Compute spec's dataset into out unless it is up to date. Returns True when it computed."""
    from . import store
    from .runner import Executor
    from .studies import driver

    study = driver(spec.study)
    spec_hash = spec.hash(study.NUMERICS_VERSION)
    if not force and store.state(out, spec_hash) == "up to date":
        print(f"{out}: up to date (spec hash {spec_hash}), nothing recomputed")
        return False
    print(f"{out}: computing {spec.study} study '{spec.name}' from {spec.path}", flush=True)
    t0 = time.perf_counter()
    with Executor(workers=workers, scheduler=scheduler, progress=not quiet) as ex:
        ds = study.build(spec, ex)
    wall = time.perf_counter() - t0
    ds.attrs.update(store.provenance(spec, study.NUMERICS_VERSION, wall))
    store.write(ds, out)
    print(f"{out}: written in {wall:.2f} s")
    return True


def specs_in(experiments: Path) -> list[Spec]:
    paths = sorted(experiments.glob("*.toml"))
    if not paths:
        raise UsageError(f"{experiments}: no experiment specs (*.toml) found")
    specs = [load(p) for p in paths]
    names = {}
    for s in specs:
        if s.name in names:
            raise SpecError(s.path, "name", f"'{s.name}' is also the name in {names[s.name]}")
        names[s.name] = s.path
    return specs


def cmd_run(args) -> int:
    spec = load(args.spec)
    out = Path(args.out) if args.out else dataset_path(Path(args.results), spec)
    run_spec(spec, out, force=args.force, workers=args.workers, scheduler=args.scheduler)
    return 0


def cmd_status(args) -> int:
    from . import store

    for spec in specs_in(Path(args.experiments)):
        out = dataset_path(Path(args.results), spec)
        st = store.state(out, spec.hash(_numerics_version(spec.study)))
        print(f"{spec.path}: {st} ({out})")
    return 0


def cmd_figures(args) -> int:
    from . import figures

    made = figures.make(Path(args.results), names=args.names or None, only_stale=False)
    for path in made:
        print(f"{path}: written")
    return 0


def cmd_make(args) -> int:
    from . import figures, store

    results = Path(args.results)
    specs = specs_in(Path(args.experiments))
    stale = []
    for spec in specs:
        out = dataset_path(results, spec)
        if store.state(out, spec.hash(_numerics_version(spec.study))) != "up to date":
            stale.append((spec, out))
    for spec, out in stale:
        run_spec(spec, out, workers=args.workers, scheduler=args.scheduler)
    made = figures.make(results, only_stale=True)
    for path in made:
        print(f"{path}: written")
    if not stale and not made:
        print(f"nothing to do: {len(specs)} datasets and their figures are up to date")
    return 0


def cmd_bench(args) -> int:
    from . import bench

    bench.report(Path(args.experiments), full=args.full)
    return 0


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="drumflow", description=__doc__.splitlines()[0])
    p.add_argument("--experiments", default="experiments", help="folder of spec files (default: experiments)")
    p.add_argument("--results", default="results", help="folder of datasets and figures (default: results)")
    sub = p.add_subparsers(dest="command", required=True)

    def parallel(sp):
        sp.add_argument("--workers", type=int, default=None, help="local worker threads (default: all cores)")
        sp.add_argument("--scheduler", default=None, help="address of a running dask.distributed scheduler")

    r = sub.add_parser("run", help="compute one spec's dataset (skipped when up to date)")
    r.add_argument("spec")
    r.add_argument("--out", help="dataset path (default: RESULTS/<name>.nc)")
    r.add_argument("--force", action="store_true", help="recompute even when up to date")
    parallel(r)
    r.set_defaults(func=cmd_run)
    f = sub.add_parser("figures", help="regenerate figures from stored datasets (no simulation)")
    f.add_argument("names", nargs="*", help="figure names (default: every figure whose datasets exist)")
    f.set_defaults(func=cmd_figures)
    s = sub.add_parser("status", help="each spec: up to date, stale or missing")
    s.set_defaults(func=cmd_status)
    m = sub.add_parser("make", help="run every stale spec, then regenerate stale figures")
    parallel(m)
    m.set_defaults(func=cmd_make)
    b = sub.add_parser("bench", help="kernel throughput, parallel speed-up and the usual alternatives (figures, "
                                     "not pass/fail)")
    b.add_argument("--full", action="store_true",
                   help="time the canonical Fig. 3 dataset, two rounds on 1 and 2 workers (about 7 minutes)")
    b.set_defaults(func=cmd_bench)
    return p


def main(argv=None) -> int:
    args = parser().parse_args(argv)
    if getattr(args, "workers", None) is not None and args.workers < 1:
        print("drumflow: --workers: must be >= 1", file=sys.stderr)
        return EXIT_BAD_INPUT
    try:
        return args.func(args)
    except (SpecError, UsageError) as e:
        print(f"drumflow: {e}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except BrokenPipeError:  # output piped into head & co.
        sys.stderr.close()
        return 0
    except KeyboardInterrupt:
        print("drumflow: interrupted; no partial dataset was left", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
