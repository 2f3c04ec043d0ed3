"""Figures a journal accepts (issue 19 item 7): every figure of every dataset, canonical names and swept ones,
is drawn, and no two of its text boxes overlap and every one lies inside the figure.

The datasets are the test cases' small variants of each study (tests/helpers.py CASES) under the canonical
names, so that every figure is drawn, and swept variants (a model parameter, several Deltas); the
canonical datasets of results/ are checked too where this checkout has them (a clone has two)."""
from __future__ import annotations

import itertools
import textwrap
from pathlib import Path

import matplotlib
import matplotlib.pyplot as plt
import pytest
from matplotlib.text import Text

from pipeline import figures
from pipeline.cli import main

from .helpers import CASES

ROOT = Path(__file__).parents[1]
# The test cases under the canonical dataset names their figures are drawn for, and swept variants.
NAMED = {"deterministic": "deterministic", "noisy": "fig3", "ramp": "ramp", "schemes": "omega_T_scheme",
         "continuous_ramp": "ramp_continuous", "phase": "phase", "accuracy": "accuracy"}
SWEPT = {
    "phi_shift": ("noisy", "Delta = [0.0, 0.05]", "Delta = [0.05, 0.1]"),
    "swept_delta": ("deterministic", "delta = 0.1\n", ""),                      # delta into the sweep below
    "two_deltas": ("noisy", "Delta = [0.0, 0.05]", "Delta = [0.02, 0.05]"),
}


def drawn_texts(fig):
    """(text, window box) of each text drawn: tick labels only at ticks inside their axis' view (matplotlib
    keeps label objects for ticks beyond it, which it does not draw)."""
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    ticklabels, out = set(), []
    for ax in fig.axes:
        for axis in (ax.xaxis, ax.yaxis):
            lo, hi = sorted(axis.get_view_interval())
            slack = 1e-9 * (hi - lo)
            for tick in axis.get_major_ticks() + axis.get_minor_ticks():
                for label in (tick.label1, tick.label2):
                    ticklabels.add(id(label))
                    if ax.get_visible() and tick.get_visible() and label.get_visible() and label.get_text().strip() \
                            and lo - slack <= tick.get_loc() <= hi + slack:
                        out.append((label.get_text(), label.get_window_extent(renderer)))
    for t in fig.findobj(Text):
        if id(t) in ticklabels or not t.get_visible() or not t.get_text().strip():
            continue
        if t.axes is not None and not t.axes.get_visible():
            continue
        box = t.get_window_extent(renderer)
        if box.width > 0 and box.height > 0:
            out.append((t.get_text(), box))
    return out


def layout_problems(fig) -> list[str]:
    width, height = fig.canvas.get_width_height()
    boxes = drawn_texts(fig)
    out = [f"outside the figure: {s!r}" for s, b in boxes
           if b.x0 < -0.5 or b.y0 < -0.5 or b.x1 > width + 0.5 or b.y1 > height + 0.5]
    for (a, A), (b, B) in itertools.combinations(boxes, 2):
        if min(A.x1, B.x1) - max(A.x0, B.x0) > 1 and min(A.y1, B.y1) - max(A.y0, B.y0) > 1:   # by a pixel
            out.append(f"overlap: {a!r} and {b!r}")
    return out


def every_figure(results):
    """(label, Figure) of every figure every dataset in results/ gets, as make draws them."""
    for name, dname, _ in figures.targets(results):
        inputs, along, fn = figures.FIGURES[name]
        data = figures.inputs_of(results, name, dname)
        for params in figures.parameter_sets(data[inputs[0]], along, figures.PER.get(name, ())):
            view = {d: (figures.select(ds, params) if ds is not None else None) for d, ds in data.items()}
            fig = fn(view)
            if fig is not None:
                yield f"{name} of {dname} {params or ''}", fig


@pytest.fixture(scope="module")
def small_results(tmp_path_factory):
    folder = tmp_path_factory.mktemp("layout")
    (folder / "experiments").mkdir()
    specs = {NAMED[case]: CASES[case] for case in NAMED}
    for name, (case, old, new) in SWEPT.items():
        study, body = CASES[case]
        body = textwrap.dedent(body).replace(old, new)
        if name == "swept_delta":
            body = body.replace("[sweep]\n", "[sweep]\ndelta = [0.05, 0.1]\n")
        specs[name] = (study, body)
    for name, (study, body) in specs.items():
        (folder / "experiments" / f"{name}.toml").write_text(f'name = "{name}"\nstudy = "{study}"\n'
                                                            + textwrap.dedent(body))
    import os

    cwd = os.getcwd()
    os.chdir(folder)
    try:
        assert main(["make", "--workers", "2", "--no-cache"]) in (0, 3)
    finally:
        os.chdir(cwd)
    return folder / "results"


def _check(results):
    matplotlib.use("Agg")
    bad, drawn = [], 0
    for label, fig in every_figure(results):
        drawn += 1
        bad += [f"{label}: {p}" for p in layout_problems(fig)]
        plt.close(fig)
    return drawn, bad


def test_no_text_of_any_figure_overlaps_or_leaves_the_figure(small_results):
    drawn, bad = _check(small_results)
    assert drawn >= len(figures.registered()), f"only {drawn} figures drawn"
    assert not bad, "\n".join(bad)


def test_the_canonical_figures_of_this_checkout_too():
    drawn, bad = _check(ROOT / "results")
    assert drawn > 0 and not bad, "\n".join(bad)


def unbarred_ratios(fig) -> list[str]:
    """Points on an axis of ratios ('measured / predicted') that carry no error bar: each line of markers must
    be an errorbar's, and each scattered point must sit on one of the errorbars' vertical bars."""
    from matplotlib.collections import PathCollection
    from matplotlib.container import ErrorbarContainer

    out = []
    for ax in fig.axes:
        if "measured / predicted" not in ax.get_ylabel():
            continue
        bars = [c for c in ax.containers if isinstance(c, ErrorbarContainer) and c.has_yerr]
        parts = {id(line) for c in bars for line in (c.lines[0], *c.lines[1]) if line is not None}
        segments = [seg for c in bars for coll in c.lines[2] for seg in coll.get_segments() if len(seg) == 2]
        for line in ax.get_lines():
            if line.get_marker() not in (None, "None", "", " ") and id(line) not in parts:
                out.append(f"a line of markers without error bars ({line.get_label()})")
        for coll in ax.collections:
            if not isinstance(coll, PathCollection):
                continue
            for x, y in coll.get_offsets():
                on_a_bar = any(abs(seg[0][0] - x) < 1e-9 and min(seg[0][1], seg[1][1]) - 1e-12 <= y
                               <= max(seg[0][1], seg[1][1]) + 1e-12 for seg in segments)
                if y == y and not on_a_bar:
                    out.append(f"a point at ({x:.3g}, {y:.3g}) without an error bar")
    return out


def test_every_plotted_ratio_carries_its_error(small_results):
    bad = []
    for label, fig in itertools.chain(every_figure(small_results), every_figure(ROOT / "results")):
        bad += [f"{label}: {p}" for p in unbarred_ratios(fig)]
        plt.close(fig)
    assert not bad, "\n".join(bad[:20])
