"""Command line: drumflow run | make | status | figures | report | log | show | diff | clean | bench (also python -m pipeline).

Bad input (a spec error, a missing dataset) is one line on stderr and exit code 2. The figure
path imports no numba: a study's kernels are imported only when `run` or `make` computes its cells.
"""
from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from . import __version__
from . import orchestration as orch
from .errors import EXIT_BAD_INPUT, EXIT_INTERRUPTED, DrumflowError, exit_code
from .spec import named
from .studies import load


EXIT_CELLS_FAILED = 3   # the dataset was written, but some of its cells failed (its status variable says which)


def _say(line):
    """Print a line; when stdout is a closed pipe (drumflow run ... | head), go on without it: the run
    must finish and write its dataset, not end with nothing written."""
    try:
        print(line, flush=True)
    except BrokenPipeError:
        sys.stdout = open(os.devnull, "w")


def cmd_run(args) -> int:
    if args.multirun:
        return _multirun(args)
    spec = named(load(args.spec, tuple(args.set)), args.name)
    out = Path(args.out) if args.out else orch.dataset_path(args.results, spec)
    outcome = orch.run_spec(spec, out, force=args.force, workers=args.workers, scheduler=args.scheduler, say=_say,
                            use_cache=not args.no_cache, results=args.results, explicit_out=bool(args.out),
                            store_dir=args.store)
    return EXIT_CELLS_FAILED if outcome is not None and outcome.failed else 0


def _multirun(args) -> int:
    """-m KEY=A,B,C [-m KEY2=...]: the product of the values, one run each, as the group GROUP (default
    NAME-m-HASH) named GROUP-1, GROUP-2, ...; every member's spec is read and checked before any runs."""
    import hashlib
    import itertools
    import json

    from .spec import split_values

    if args.out:
        raise DrumflowError("--out: a multirun writes one dataset per member, RESULTS/GROUP-N.nc; give --group")
    axes = []
    for item in args.multirun:
        key, sep, values = item.partition("=")
        if not sep or not split_values(values):
            raise DrumflowError(f"-m {item}: must be KEY=A,B,C (values in TOML syntax, split at top-level commas)")
        axes.append([f"{key.strip()}={v}" for v in split_values(values)])
    combos = list(itertools.product(*axes))
    base = load(args.spec, (*args.set, *combos[0]))   # a key deleted by --set may be given by -m alone
    group = args.group or args.name or \
        f"{base.name}-m-{hashlib.sha256(json.dumps([args.set, args.multirun]).encode()).hexdigest()[:8]}"
    members = [named(load(args.spec, (*args.set, *combo)), f"{group}-{i}") for i, combo in enumerate(combos, start=1)]
    _say(f"group {group}: {len(members)} runs ({' x '.join(str(len(a)) for a in axes)})")
    failed = False
    for spec in members:
        outcome = orch.run_spec(spec, orch.dataset_path(args.results, spec), force=args.force, workers=args.workers,
                                scheduler=args.scheduler, say=_say, use_cache=not args.no_cache, results=args.results,
                                store_dir=args.store, group=group)
        failed |= outcome is not None and bool(outcome.failed)
    _say(f"group {group}: done; drumflow log --group {group}, drumflow compare --group {group}")
    return EXIT_CELLS_FAILED if failed else 0


def cmd_log(args) -> int:
    from . import tracking

    runs = tracking.history(args.results, args.name)
    if args.group:
        runs = [r for r in runs if r["group"] == args.group]
    if args.json:
        import json

        print(json.dumps(runs, indent=1))
        return 0
    if not runs:
        print(f"no runs recorded in {Path(args.results) / tracking.HISTORY}" + (f" for {args.name}" if args.name else ""))
        return 0
    print(tracking.log_table(runs))
    return 0


def _dataset(results, name_or_path):
    from . import api

    return api.open(name_or_path, results)


def cmd_show(args) -> int:
    from . import tracking

    ds = _dataset(args.results, args.dataset)
    print(tracking.show(ds, args.dataset))
    return 0


def cmd_diff(args) -> int:
    from . import tracking

    a, b = _dataset(args.results, args.a), _dataset(args.results, args.b)
    if a.attrs.get("study") != b.attrs.get("study") and not args.force:
        raise DrumflowError(f"diff: {args.a} is a {a.attrs.get('study')} dataset and {args.b} a "
                            f"{b.attrs.get('study')} one: their same-named variables need not mean the same; "
                            f"--force compares them anyway")
    print(f"A = {args.a}, B = {args.b}")
    print("\n".join(tracking.diff(a, b)))
    return 0


def _compared(args):
    from . import compare

    if bool(args.group) == bool(args.runs):
        raise DrumflowError(f"{args.command}: give the runs (dataset names or paths), or --group G, not both")
    names = compare.members(args.results, args.group) if args.group else args.runs
    return compare.compare(compare.load(args.results, names), args.metric or None, force=args.force)


def cmd_compare(args) -> int:
    from . import compare

    print(compare.table(_compared(args)))
    return 0


def cmd_plot(args) -> int:
    from . import compare

    args.metric = [args.metric_name]
    cmp = _compared(args)
    out = Path(args.out) if args.out else \
        Path(args.results) / "figures" / "plots" / f"{args.metric_name}-over-{args.over}.png"
    print(f"{compare.plot(cmp, args.metric_name, args.over, out)}: written")
    return 0


def cmd_clean(args) -> int:
    if args.aside:
        from . import cells

        aside = cells.set_aside(args.results, args.store)
        print(f"{cells.location(args.results, args.store)}: " + (
            f"moved aside to {aside}; the next run starts a fresh store" if aside else "no cell store there"))
        return 0
    removed, freed = orch.clean(args.experiments, args.results, dry_run=args.dry_run, store_dir=args.store)
    if args.dry_run:
        print(f"would remove {removed} stored cells that no spec in {args.experiments} references")
        return 0
    print(f"removed {removed} stored cells that no spec in {args.experiments} references; freed {freed / 1e6:.2f} MB")
    return 0


def cmd_status(args) -> int:
    from . import store, tracking
    from .spec import FORMAT_VERSION

    behind = 0
    for spec in orch.specs_in(args.experiments):
        out = orch.dataset_path(args.results, spec)
        st = orch.dataset_state(spec, out)
        behind += st != "up to date"
        print(f"{spec.path}: {st} ({out})")
        if args.verbose and st == "stale":
            for line in tracking.why_stale(store.read(out).attrs, spec, orch.numerics_version(spec.study),
                                           FORMAT_VERSION):
                print(f"    {line}")
    from . import figures

    for path in figures.make(Path(args.results), only_stale=True, dry_run=True):
        behind += 1
        print(f"{path}: {'stale' if path.exists() else 'missing'} (drumflow make draws it)")
    print(orch.store_status(args.results, args.store))
    return 1 if args.check and behind else 0


def cmd_figures(args) -> int:
    from . import figures

    formats = tuple(f.strip() for f in args.format.split(",") if f.strip())
    removed, refused = [], None
    names = [*args.names, *args.dataset]
    try:
        made = figures.make(Path(args.results), names=names or None, only_stale=False, formats=formats,
                            removed=removed)
    except figures.NotOurs as e:
        made, refused = e.written, e
    for path in made:
        print(f"{path}: written")
    for path in removed:
        print(f"{path}: removed (nothing to draw from its dataset now)")
    if refused is not None:
        raise refused
    return 0


def cmd_make(args) -> int:
    results, store_dir = args.results, args.store
    if args.full:   # beside the quick run, sharing its cell store: a full spec's cells include a quick one's
        from .cells import location

        store_dir = store_dir or str(location(results, None).parent)
        results = str(Path(results) / orch.FULL)
    if args.dry_run:
        orch.dry_run(args.experiments, results, say=_say, store_dir=store_dir, full=args.full)
        return 0
    _, _, failed = orch.make(args.experiments, results, workers=args.workers, scheduler=args.scheduler,
                             say=_say, use_cache=not args.no_cache, store_dir=store_dir, full=args.full)
    return EXIT_CELLS_FAILED if failed else 0


def cmd_report(args) -> int:
    from . import report

    if args.html:
        from . import browser

        print(f"{browser.write(Path(args.results))}: written (open it in a browser; no server needed)")
        return 0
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
    # Global options are accepted before or after the verb: each subparser takes them too, with a
    # default that does not override a value given before the verb.
    # (argparse shares a parent's actions with its children, so the main parser gets its own copy.)
    def global_options(suppress):
        def default(value):
            return argparse.SUPPRESS if suppress else value

        g = argparse.ArgumentParser(add_help=False)
        g.add_argument("--experiments", default=default("experiments"), help="folder of spec files (default: experiments)")
        g.add_argument("--results", default=default("results"), help="folder of datasets and figures (default: results)")
        g.add_argument("--workers", type=int, default=default(None), help="local worker threads (default: all cores)")
        g.add_argument("--scheduler", default=default(None), help="address of a running dask.distributed scheduler")
        g.add_argument("--no-cache", action="store_true", default=default(False),
                       help="neither read nor write the cell store")
        g.add_argument("--store", metavar="DIR", default=default(os.environ.get("DRUMFLOW_STORE") or None),
                       help="keep the cell store in DIR, on a local disk, not in RESULTS/.cache "
                            "(default: $DRUMFLOW_STORE; docs/cluster.md)")
        return g

    common = global_options(suppress=True)
    p = argparse.ArgumentParser(prog="drumflow", description=__doc__.splitlines()[0], parents=[global_options(False)])
    p.add_argument("--version", action="version", version=f"drumflow {__version__}")
    sub = p.add_subparsers(dest="command", required=True)

    def verb(name, help, func):
        sp = sub.add_parser(name, help=help, parents=[common])
        sp.set_defaults(func=func)
        return sp

    r = verb("run", "compute one spec's dataset (skipped when up to date)", cmd_run)
    r.add_argument("spec")
    r.add_argument("--out", help="dataset path (default: RESULTS/<name>.nc)")
    r.add_argument("--force", action="store_true", help="recompute even when up to date")
    r.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a spec key (dotted, TOML value), e.g. --set integrator.dt=5e-4; repeatable")
    r.add_argument("--name", help="the dataset's name (default: the spec's; NAME-set-HASH with --set)")
    r.add_argument("-m", "--multirun", action="append", default=[], metavar="KEY=A,B,C",
                   help="run once per value (the product over several -m), as one group; ~KEY and +KEY=V in --set")
    r.add_argument("--group", help="the multirun's group name (default: NAME-m-HASH); members are GROUP-1, ...")
    f = verb("figures", "regenerate figures from stored datasets (no simulation)", cmd_figures)
    f.add_argument("names", nargs="*", help="figure names, or dataset names for all of a dataset's figures "
                                            "(default: every figure whose datasets exist)")
    f.add_argument("--format", default="png", help="comma-separated: png, pdf, svg (default: png)")
    f.add_argument("--dataset", action="append", default=[], metavar="NAME",
                   help="every figure of this dataset (as a NAME that no figure has); repeatable")
    s = verb("status", "each spec: up to date, stale, missing or corrupt", cmd_status)
    s.add_argument("-v", "--verbose", action="store_true", help="for a stale dataset, the keys that changed")
    s.add_argument("--check", action="store_true", help="exit 1 when any dataset is not up to date")
    c = verb("clean", "remove stored cells that no spec in experiments/ references", cmd_clean)
    c.add_argument("-n", "--dry-run", action="store_true", help="say how many cells would be removed; remove none")
    c.add_argument("--aside", action="store_true",
                   help="move the whole cell store aside (a damaged one) and start a fresh one")
    m = verb("make", "run every stale spec, then regenerate stale figures", cmd_make)
    m.add_argument("-n", "--dry-run", action="store_true", help="say what would run and why; compute nothing")
    m.add_argument("--full", action="store_true",
                   help="the documented full specs (EXPERIMENTS/full/ in place of the quick ones of the same name) "
                        "into RESULTS/full/, sharing RESULTS' cell store: docs/results.md's numbers")
    lg = verb("log", "the run history (results/runs.jsonl), oldest first", cmd_log)
    lg.add_argument("name", nargs="?", help="only the runs of this dataset")
    lg.add_argument("--json", action="store_true", help="the records as a JSON list (every field, oldest first)")
    lg.add_argument("--group", help="only the runs of this multirun group")
    cp = verb("compare", "runs side by side: the spec keys that differ, and metrics with their errors", cmd_compare)
    cp.add_argument("runs", nargs="*", help="dataset names (RESULTS/NAME.nc) or paths")
    cp.add_argument("--group", help="the members of this multirun group instead")
    cp.add_argument("--metric", action="append", help="a headline number or a variable (default: the headline "
                                                      "numbers); repeatable")
    cp.add_argument("--force", action="store_true", help="compare datasets of different studies too")
    pl = verb("plot", "one metric against a spec key that differs between runs, with error bars", cmd_plot)
    pl.add_argument("metric_name", metavar="METRIC", help="a headline number or a variable")
    pl.add_argument("--over", required=True, metavar="KEY", help="the varied spec key, e.g. integrator.dt")
    pl.add_argument("runs", nargs="*", help="dataset names or paths")
    pl.add_argument("--group", help="the members of this multirun group instead")
    pl.add_argument("--out", help="the PNG (default: RESULTS/figures/plots/METRIC-over-KEY.png)")
    pl.add_argument("--force", action="store_true", help="compare datasets of different studies too")
    sh = verb("show", "a dataset's provenance, effective spec, dimensions and variables", cmd_show)
    sh.add_argument("dataset", help="a dataset name (results/NAME.nc) or path")
    df = verb("diff", "spec keys and largest differences between two datasets", cmd_diff)
    df.add_argument("a")
    df.add_argument("b")
    df.add_argument("--force", action="store_true", help="compare datasets of different studies too")
    rp = verb("report", "result tables from the stored datasets, as markdown (no simulation)", cmd_report)
    rp.add_argument("names", nargs="*", help="report names (default: every report whose datasets exist)")
    rp.add_argument("--check", metavar="FILE", help="exit 1 when a report block in FILE differs from the datasets")
    rp.add_argument("--html", action="store_true",
                    help="write RESULTS/index.html: the run browser, one static page (runs, provenance, figures)")
    b = verb("bench", "kernel throughput, parallel speed-up and the usual alternatives (figures, not pass/fail)",
             cmd_bench)
    b.add_argument("--full", action="store_true",
                   help="time the canonical Fig. 3 dataset, two rounds on 1 and 2 workers (about 7 minutes)")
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
        return exit_code(e)
    except BrokenPipeError:  # output piped into head & co.
        sys.stderr.close()
        return 0
    except KeyboardInterrupt:
        print("drumflow: interrupted; no partial dataset was left", file=sys.stderr)
        return EXIT_INTERRUPTED


if __name__ == "__main__":
    sys.exit(main())
