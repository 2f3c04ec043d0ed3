"""Command line: drumflow run | figures | report | status | make | bench  (also python -m pipeline).

Bad input (a spec error, a missing dataset) is one line on stderr and exit code 2. The figure
path imports no numba: study drivers are imported only by `run` and `make` when a spec is stale.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from . import orchestration as orch
from .errors import EXIT_BAD_INPUT, EXIT_INTERRUPTED, DrumflowError
from .spec import load


EXIT_CELLS_FAILED = 3   # the dataset was written, but some of its cells failed (its status variable says which)


def _say(line):
    print(line, flush=True)


def cmd_run(args) -> int:
    spec = load(args.spec)
    out = Path(args.out) if args.out else orch.dataset_path(args.results, spec)
    outcome = orch.run_spec(spec, out, force=args.force, workers=args.workers, scheduler=args.scheduler, say=_say,
                            use_cache=not args.no_cache, results=args.results, explicit_out=bool(args.out))
    return EXIT_CELLS_FAILED if outcome is not None and outcome.failed else 0


def cmd_clean(args) -> int:
    removed, freed = orch.clean(args.experiments, args.results)
    print(f"removed {removed} stored cells that no spec in {args.experiments} references; freed {freed / 1e6:.2f} MB")
    return 0


def cmd_status(args) -> int:
    for spec in orch.specs_in(args.experiments):
        out = orch.dataset_path(args.results, spec)
        print(f"{spec.path}: {orch.state(spec, out)} ({out})")
    return 0


def cmd_figures(args) -> int:
    from . import figures

    for path in figures.make(Path(args.results), names=args.names or None, only_stale=False):
        print(f"{path}: written")
    return 0


def cmd_make(args) -> int:
    _, _, failed = orch.make(args.experiments, args.results, workers=args.workers, scheduler=args.scheduler,
                             say=_say, use_cache=not args.no_cache)
    return EXIT_CELLS_FAILED if failed else 0


def cmd_report(args) -> int:
    from . import report

    if args.check:
        stale = report.check(args.check, Path(args.results))
        for name in stale:
            print(f"{args.check}: report:{name} differs from the datasets (drumflow report {name})")
        return 1 if stale else 0
    print("\n\n".join(report.blocks(Path(args.results), args.names or None).values()))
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
        sp.add_argument("--no-cache", action="store_true", help="neither read nor write the cell store")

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
    c = sub.add_parser("clean", help="remove stored cells that no spec in experiments/ references")
    c.set_defaults(func=cmd_clean)
    m = sub.add_parser("make", help="run every stale spec, then regenerate stale figures")
    parallel(m)
    m.set_defaults(func=cmd_make)
    rp = sub.add_parser("report", help="result tables from the stored datasets, as markdown (no simulation)")
    rp.add_argument("names", nargs="*", help="report names (default: every report whose datasets exist)")
    rp.add_argument("--check", metavar="FILE", help="exit 1 when a report block in FILE differs from the datasets")
    rp.set_defaults(func=cmd_report)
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
    except orch.Interrupted as e:   # before DrumflowError: an interrupt is not a refusal
        print(f"drumflow: {e}", file=sys.stderr)
        return EXIT_INTERRUPTED
    except DrumflowError as e:
        print(f"drumflow: {e}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except BrokenPipeError:  # output piped into head & co.
        sys.stderr.close()
        return 0
    except KeyboardInterrupt:
        print("drumflow: interrupted; no partial dataset was left", file=sys.stderr)
        return EXIT_INTERRUPTED


if __name__ == "__main__":
    sys.exit(main())
