"""The campaign report's plots: matplotlib PNGs, inlined as base64 data URIs.

Success rate with its 95 % Wilson interval per selector, failure-mode counts, touchdown
points, miss-distance and propellant histograms, success against sun elevation and rock
abundance (when dispersed) and site-selection latency against its budget.

Selectors often coincide (they fly the same runs; ILS touchdowns sit on the ILS), so
touchdowns and histograms are small multiples, one panel per selector, and a selector
without data gets no panel. Figures are drawn at 100 dpi and shown at their own size,
with fonts of at least 11 pt.

Touchdown points are drawn over the truth safety map when the run summaries carry one
(optional): ``summary["site"]["safety_map"] = {"path": PNG or .npy file, "extent_m":
[x_min, x_max, y_min, y_max]}`` (W frame), and all runs share it (a fixed terrain).
"""

from __future__ import annotations

import base64
import io
from pathlib import Path

import numpy as np

from sim.campaign.stats import wilson_interval

_COLOURS = {
    "ils": "tab:blue",
    "oracle": "tab:green",
    "perfect_perception": "tab:purple",
    "hda": "tab:orange",
}
_MARKERS = {"ils": "o", "oracle": "s", "perfect_perception": "D", "hda": "^"}
_FAILURE_COLOUR = "tab:red"
# Shown at their own size (100 dpi, one image pixel per CSS pixel): 11 pt fonts and up.
_DPI = 100
_HALF_WIDTH_IN = 5.4
_FULL_WIDTH_IN = 11.0
_STYLE = {
    "font.size": 12,
    "axes.titlesize": 13,
    "axes.labelsize": 12,
    "xtick.labelsize": 11,
    "ytick.labelsize": 11,
    "legend.fontsize": 11,
    "figure.titlesize": 13,
}


def _colour(selector) -> str:
    return _COLOURS.get(selector, "tab:gray")


def _marker(selector) -> str:
    return _MARKERS.get(selector, "D")


def _figure(width_in: float, height_in: float, nrows: int = 1, ncols: int = 1, **share):
    """A figure and its axes (a flat array), without pyplot: no global state, no GUI."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width_in, height_in), dpi=_DPI, layout="constrained")
    axes = fig.subplots(nrows, ncols, squeeze=False, **share)
    return fig, axes.ravel()


def _png_data_uri(fig) -> str:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=_DPI)
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode("ascii")


def _get(record: dict, *path):
    node = record.get("summary") or {}
    for key in path:
        if not isinstance(node, dict):
            return None
        node = node.get(key)
    return node


def _values(records, *path) -> np.ndarray:
    vals = [_get(r, *path) for r in records]
    return np.array(
        [v for v in vals if isinstance(v, int | float) and not isinstance(v, bool)], dtype=float
    )


def _series(records, selectors, *path) -> list[tuple[str, np.ndarray]]:
    """(selector, values) for each selector that has values at ``path``."""
    out = []
    for s in selectors:
        vals = _values([r for r in records if r.get("selector") == s], *path)
        if len(vals):
            out.append((s, vals))
    return out


def _integer_counts(ax) -> None:
    from matplotlib.ticker import MaxNLocator

    ax.yaxis.set_major_locator(MaxNLocator(nbins=4, integer=True))


# --------------------------------------------------------------------------- plots
def _plot_success(table) -> str:
    fig, (ax,) = _figure(_HALF_WIDTH_IN, 3.6)
    names = [str(row["selector"]) for row in table]
    rates = [row["rate"] or 0.0 for row in table]
    err = [
        # max(0, .): at k = n the interval's top is 1 - 1e-16, below the rate.
        [max(0.0, r - row["low"]) for r, row in zip(rates, table, strict=True)],
        [max(0.0, row["high"] - r) for r, row in zip(rates, table, strict=True)],
    ]
    ax.bar(names, rates, color=[_colour(row["selector"]) for row in table], alpha=0.8)
    ax.errorbar(names, rates, yerr=err, fmt="none", ecolor="k", capsize=6)
    for x, row in enumerate(table):
        ax.annotate(
            f"{row['successes']}/{row['n']}",
            (x, row["high"]),
            xytext=(0, 4),
            textcoords="offset points",
            ha="center",
            va="bottom",
        )
    ax.set_ylim(0, 1.15)
    ax.set_yticks(np.linspace(0, 1, 6))
    ax.set_ylabel("landing success rate")
    ax.set_title("Success with 95 % Wilson interval")
    return _png_data_uri(fig)


def _plot_failures(table) -> str | None:
    modes = sorted({m for row in table for m in row["failure_counts"]})
    if not modes:
        return None
    fig, (ax,) = _figure(_HALF_WIDTH_IN, 1.6 + 0.22 * len(modes) * len(table))
    height = 0.8 / len(table)
    y = np.arange(len(modes))
    for k, row in enumerate(table):
        counts = [row["failure_counts"].get(m, 0) for m in modes]
        ax.barh(
            y - 0.4 + (k + 0.5) * height,
            counts,
            height,
            label=str(row["selector"]),
            color=_colour(row["selector"]),
        )
    ax.set_yticks(y, modes)
    ax.invert_yaxis()
    from matplotlib.ticker import MaxNLocator

    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_xlabel("runs")
    ax.set_title("Failure modes (a run can have several)")
    ax.legend(loc="lower right")
    return _png_data_uri(fig)


def _safety_map(records) -> tuple[np.ndarray, list[float]] | None:
    maps = [_get(r, "site", "safety_map") for r in records]
    maps = [m for m in maps if isinstance(m, dict) and m.get("path") and m.get("extent_m")]
    if not maps or len({m["path"] for m in maps}) != 1:
        return None  # none, or one per run (per-run terrain): no single background
    path = Path(maps[0]["path"])
    try:
        if path.suffix == ".npy":
            image = np.load(path)
        else:
            from matplotlib.image import imread

            image = imread(path)
    except (OSError, ValueError):
        return None
    return image, [float(v) for v in maps[0]["extent_m"]]


def _touchdown_xy(records) -> np.ndarray:
    pts = [_get(r, "touchdown", "position_m") for r in records]
    return np.array([p[:2] for p in pts if p], dtype=float).reshape(-1, 2)


def _annotate_stacks(ax, xy: np.ndarray, cell_m: float, colour: str, dy_pt: float) -> None:
    """Write ``N runs`` beside points that fall within ``cell_m`` of each other (a stack)."""
    if not len(xy):
        return
    cells, first, counts = np.unique(
        np.round(xy / cell_m), axis=0, return_index=True, return_counts=True
    )
    for i, n in zip(first, counts, strict=True):
        if n > 1:
            ax.annotate(
                f"{n} runs",
                tuple(xy[i]),
                xytext=(9, dy_pt),
                textcoords="offset points",
                color=colour,
                fontsize=_STYLE["legend.fontsize"],
                fontweight="bold",
                va="center",
                zorder=6,
            )


def _plot_touchdowns(records, selectors) -> str | None:
    """One panel per selector: successes, failures (red crosses) and the ILS."""
    panels = [
        (s, [r for r in records if r.get("selector") == s])
        for s in selectors
        if len(_touchdown_xy([r for r in records if r.get("selector") == s]))
    ]
    if not panels:
        return None
    every = np.vstack([_touchdown_xy(mine) for _, mine in panels] + [np.zeros((1, 2))])
    low, high = every.min(axis=0), every.max(axis=0)
    pad_m = 0.08 * max(float(np.max(high - low)), 1.0)
    low, high = low - pad_m, high + pad_m
    # Equal axes: the panels' height follows the data's aspect (titles, labels, legend
    # take about 1.4 in).
    width_in = _FULL_WIDTH_IN if len(panels) > 1 else _HALF_WIDTH_IN
    panel_in = (width_in - 0.9) / len(panels)
    aspect = (high[1] - low[1]) / (high[0] - low[0])
    height_in = float(np.clip(panel_in * aspect, 1.5, 5.0)) + 1.4
    fig, axes = _figure(width_in, height_in, 1, len(panels), sharex=True, sharey=True)
    background = _safety_map(records)
    for ax, (selector, mine) in zip(axes, panels, strict=True):
        _touchdown_panel(ax, selector, mine, background, low, high)
    axes[0].set_ylabel("y (m)")
    _touchdown_legend(fig, [s for s, mine in panels if any(r.get("success") for r in mine)])
    fig.suptitle(
        "Touchdown points (W frame)" + (" over the truth safety map" if background else "")
    )
    return _png_data_uri(fig)


def _touchdown_panel(ax, selector, mine, background, low, high) -> None:
    """One selector's touchdowns within ``low`` .. ``high`` (x, y), over ``background``."""
    if background is not None:
        image, extent = background
        ax.imshow(image, extent=extent, origin="lower", cmap="RdYlGn", alpha=0.6)
    ok = _touchdown_xy([r for r in mine if r.get("success")])
    bad = _touchdown_xy([r for r in mine if not r.get("success")])
    if len(ok):
        ax.scatter(
            ok[:, 0],
            ok[:, 1],
            s=50,
            marker=_marker(selector),
            facecolors=_colour(selector),
            edgecolors="k",
            linewidths=0.6,
            alpha=0.6,
            zorder=3,
        )
    if len(bad):
        ax.scatter(
            bad[:, 0],
            bad[:, 1],
            s=70,
            marker="X",
            facecolors=_FAILURE_COLOUR,
            edgecolors="white",
            linewidths=0.6,
            zorder=4,
        )
    # Beneath the points: blind (ILS) landings sit on it.
    ax.plot([0], [0], "+", color="k", markersize=24, markeredgewidth=1.2, zorder=2)
    # Points closer than a marker's width are one dot: say how many.
    cell_m = 0.02 * float(np.max(high - low))
    _annotate_stacks(ax, ok, cell_m, "k", 7)
    _annotate_stacks(ax, bad, cell_m, _FAILURE_COLOUR, -7)
    ax.set_xlim(low[0], high[0])
    ax.set_ylim(low[1], high[1])
    ax.set_aspect("equal", adjustable="box")
    n_ok = sum(bool(r.get("success")) for r in mine)
    ax.set_title(f"{selector}: {n_ok} of {len(mine)} landed")
    ax.set_xlabel("x (m)")


def _touchdown_legend(fig, landed) -> None:
    """One legend under the panels: the selectors that ``landed``, failures and the ILS."""
    from matplotlib.lines import Line2D

    handles = [
        Line2D([], [], linestyle="none", marker=_marker(s), markersize=8, color=_colour(s))
        for s in landed
    ]
    labels = [f"{s} landed" for s in landed]
    handles += [
        Line2D([], [], linestyle="none", marker="X", markersize=9, color=_FAILURE_COLOUR),
        Line2D([], [], linestyle="none", marker="+", markersize=14, color="k"),
    ]
    labels += ["failed", "ILS"]
    fig.legend(handles, labels, loc="outside lower center", ncols=len(labels), frameon=False)


def _plot_histograms(series, bins, xlabel, unit, title, budget=None) -> str:
    """Small multiples: one histogram per selector, on a shared x axis."""
    fig, axes = _figure(_HALF_WIDTH_IN, 1.0 + 1.45 * len(series), len(series), 1, sharex=True)
    for ax, (selector, vals) in zip(axes, series, strict=True):
        colour = _colour(selector)
        ax.hist(vals, bins=bins, histtype="stepfilled", color=colour, alpha=0.35)
        ax.hist(vals, bins=bins, histtype="step", color=colour, linewidth=1.5)
        if budget is not None:
            ax.axvline(budget, color=_FAILURE_COLOUR, linestyle="--", linewidth=1.5)
        ax.set_title(
            f"{selector}: {len(vals)} runs, median {np.median(vals):.3g} {unit}",
            loc="left",
            fontsize=_STYLE["legend.fontsize"],
        )
        ax.set_ylabel("runs")
        _integer_counts(ax)
    if budget is not None:
        axes[0].set_xlim(None, max(float(bins[-1]), budget) * 1.05)
    axes[-1].set_xlabel(xlabel)
    fig.suptitle(title)
    return _png_data_uri(fig)


def _plot_histogram(records, selectors, path, xlabel, unit, title) -> str | None:
    series = _series(records, selectors, *path)
    if not series:
        return None
    both = np.concatenate([v for _, v in series])
    bins = np.histogram_bin_edges(both, bins=min(30, max(5, len(both) // 3)))
    return _plot_histograms(series, bins, xlabel, unit, title)


def _plot_success_against(records, selectors, key, what, unit) -> str | None:
    xs_all = [(r.get("dispersion") or {}).get(key) for r in records]
    if not any(x is not None for x in xs_all):
        return None  # not dispersed
    fig, (ax,) = _figure(_HALF_WIDTH_IN, 3.6)
    xs = np.array([x for x in xs_all if x is not None], dtype=float)
    edges = (
        np.linspace(xs.min(), xs.max(), 7)
        if xs.max() > xs.min()
        else np.array([xs.min(), xs.min() + 1])
    )
    centres = 0.5 * (edges[:-1] + edges[1:])
    # Selectors share the bins: shift each a little sideways so none hides another.
    dodge = 0.15 * (edges[1] - edges[0])
    for k, selector in enumerate(selectors):
        mine = [
            r
            for r in records
            if r.get("selector") == selector and key in (r.get("dispersion") or {})
        ]
        x = np.array([r["dispersion"][key] for r in mine], dtype=float)
        ok = np.array([bool(r.get("success")) for r in mine])
        which = np.clip(np.digitize(x, edges[1:-1]), 0, len(centres) - 1)
        rate, low, high, cs = [], [], [], []
        for b in range(len(centres)):
            n = int(np.sum(which == b))
            if n == 0:
                continue
            successes = int(np.sum(ok[which == b]))
            lo, hi = wilson_interval(successes, n)
            cs.append(centres[b] + (k - (len(selectors) - 1) / 2) * dodge)
            rate.append(successes / n)
            low.append(max(0.0, successes / n - lo))
            high.append(max(0.0, hi - successes / n))
        if cs:
            ax.errorbar(
                cs,
                rate,
                yerr=[low, high],
                marker=_marker(selector),
                markersize=7,
                capsize=3,
                label=str(selector),
                color=_colour(selector),
            )
    ax.set_ylim(-0.05, 1.05)
    ax.set_xlabel(f"{what} ({unit})" if unit else what)
    ax.set_ylabel("success rate (95 % Wilson)")
    ax.set_title(f"Success against {what}")
    ax.legend(loc="best", framealpha=0.8)
    return _png_data_uri(fig)


def _plot_latency(records, selectors, budget_s: float) -> str | None:
    # The ILS selector runs no HDA: its latency is no information (zeros or a fixed value).
    series = _series(records, [s for s in selectors if s != "ils"], "hda", "latency_s")
    if not series:
        return None
    both = np.concatenate([v for _, v in series])
    bins = np.histogram_bin_edges(np.append(both, budget_s), bins=20)
    over = int(np.sum(both > budget_s))
    return _plot_histograms(
        series,
        bins,
        f"site-selection latency (s); budget {budget_s:g} s dashed",
        "s",
        f"HDA latency ({over} of {len(both)} runs over budget)",
        budget=budget_s,
    )


def report_plots(records, selectors, table, budget_s: float) -> list[tuple[str, str]]:
    """The report's plots that have data, as (title, PNG data URI), in the page's order.

    Args:
        records: the campaign's records.
        selectors: the selectors flown, in order.
        table: their success table (`sim.campaign.stats.success_table`).
        budget_s: the site-selection latency budget (the latency plot marks it).
    """
    from matplotlib import rc_context

    with rc_context(_STYLE):
        plots = [
            ("Landing success", _plot_success(table)),
            ("Failure modes", _plot_failures(table)),
            ("Touchdown points", _plot_touchdowns(records, selectors)),
            (
                "Miss distance",
                _plot_histogram(
                    records,
                    selectors,
                    ("site", "miss_distance_m"),
                    "miss distance to the selected site (m)",
                    "m",
                    "Miss distance",
                ),
            ),
            (
                "Propellant",
                _plot_histogram(
                    records,
                    selectors,
                    ("guidance", "fuel_used_kg"),
                    "propellant used (kg)",
                    "kg",
                    "Propellant used",
                ),
            ),
            (
                "Success against sun elevation",
                _plot_success_against(
                    records, selectors, "sun_elevation_deg", "sun elevation", "deg"
                ),
            ),
            (
                "Success against rock abundance",
                _plot_success_against(
                    records, selectors, "rock_abundance_k", "rock abundance k", ""
                ),
            ),
            ("HDA latency", _plot_latency(records, selectors, budget_s)),
        ]
    return [(title, uri) for title, uri in plots if uri is not None]
