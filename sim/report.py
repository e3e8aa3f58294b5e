"""The campaign report: one self-contained HTML file with its plots embedded.

`write_report` reads a campaign folder (``campaign.json`` and ``runs/*.json``, see
`sim.montecarlo`) and writes ``report.html``: success rate with its 95 % Wilson interval
per selector, failure-mode counts, touchdown points, miss-distance and propellant
histograms, success against sun elevation and rock abundance (when dispersed) and HDA
latency against its budget. Plots are matplotlib PNGs inlined as base64 data URIs, so
the file can be mailed or archived alone.

Touchdown points are drawn over the truth safety map when the run summaries carry one
(optional): ``summary["site"]["safety_map"] = {"path": PNG or .npy file, "extent_m":
[x_min, x_max, y_min, y_max]}`` (W frame), and all runs share it (a fixed terrain).
"""

from __future__ import annotations

import base64
import html
import io
from pathlib import Path

import numpy as np

from sim.stats import success_table, wilson_interval

_COLOURS = {"ils": "tab:blue", "oracle": "tab:green", "hda": "tab:orange"}


def _colour(selector) -> str:
    return _COLOURS.get(selector, "tab:gray")


def _figure(width_in: float = 6.0, height_in: float = 4.0):
    # Figure() without pyplot: no global figure state, no GUI backend needed.
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width_in, height_in), dpi=100)
    return fig, fig.add_subplot(1, 1, 1)


def _png_data_uri(fig) -> str:
    buf = io.BytesIO()
    fig.tight_layout()
    fig.savefig(buf, format="png")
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
    return np.array([v for v in vals if isinstance(v, int | float)], dtype=float)


# --------------------------------------------------------------------------- plots
def _plot_success(table) -> str:
    fig, ax = _figure(5, 3.5)
    names = [str(row["selector"]) for row in table]
    rates = [row["rate"] or 0.0 for row in table]
    err = [
        # max(0, .): at k = n the interval's top is 1 - 1e-16, below the rate.
        [max(0.0, r - row["low"]) for r, row in zip(rates, table, strict=True)],
        [max(0.0, row["high"] - r) for r, row in zip(rates, table, strict=True)],
    ]
    ax.bar(names, rates, color=[_colour(row["selector"]) for row in table], alpha=0.8)
    ax.errorbar(names, rates, yerr=err, fmt="none", ecolor="k", capsize=6)
    ax.set_ylim(0, 1.05)
    ax.set_ylabel("landing success rate")
    ax.set_title("Success with 95 % Wilson interval")
    return _png_data_uri(fig)


def _plot_failures(table) -> str | None:
    modes = sorted({m for row in table for m in row["failure_counts"]})
    if not modes:
        return None
    fig, ax = _figure(7, 3.5)
    width = 0.8 / len(table)
    x = np.arange(len(modes))
    for k, row in enumerate(table):
        counts = [row["failure_counts"].get(m, 0) for m in modes]
        ax.bar(
            x + k * width, counts, width, label=str(row["selector"]), color=_colour(row["selector"])
        )
    ax.set_xticks(x + 0.4 - width / 2, modes, rotation=30, ha="right")
    ax.set_ylabel("runs")
    ax.set_title("Failure modes (a run can have several)")
    ax.legend()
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


def _plot_touchdowns(records, selectors) -> str | None:
    if not any(_get(r, "touchdown", "position_m") for r in records):
        return None
    fig, ax = _figure(6, 5)
    background = _safety_map(records)
    if background is not None:
        image, extent = background
        ax.imshow(image, extent=extent, origin="lower", cmap="RdYlGn", alpha=0.6)
    markers = "os^"
    for k, selector in enumerate(selectors):
        mine = [r for r in records if r.get("selector") == selector]
        for ok, face in ((True, _colour(selector)), (False, "none")):
            pts = [
                _get(r, "touchdown", "position_m")
                for r in mine
                if bool(r.get("success")) == ok and _get(r, "touchdown", "position_m")
            ]
            if pts:
                xy = np.array([p[:2] for p in pts], dtype=float)
                ax.scatter(
                    xy[:, 0],
                    xy[:, 1],
                    marker=markers[k % len(markers)],
                    facecolors=face,
                    edgecolors=_colour(selector),
                    label=f"{selector} {'success' if ok else 'failure'}",
                )
    ax.plot([0], [0], "k+", markersize=14, label="ILS")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_title("Touchdown points" + (" over the truth safety map" if background else ""))
    ax.legend(fontsize="small")
    return _png_data_uri(fig)


def _step_histograms(ax, series, bins) -> None:
    """One outline histogram per selector: selectors flying the same runs overlap."""
    for selector, vals in series:
        if len(vals):
            ax.hist(
                vals,
                bins=bins,
                histtype="step",
                linewidth=1.5,
                label=str(selector),
                color=_colour(selector),
            )


def _plot_histogram(records, selectors, path, xlabel, title) -> str | None:
    series = [
        (s, _values([r for r in records if r.get("selector") == s], *path)) for s in selectors
    ]
    if not any(len(v) for _, v in series):
        return None
    fig, ax = _figure(5.5, 3.5)
    both = np.concatenate([v for _, v in series if len(v)])
    bins = np.histogram_bin_edges(both, bins=min(30, max(5, len(both) // 3)))
    _step_histograms(ax, series, bins)
    ax.set_xlabel(xlabel)
    ax.set_ylabel("runs")
    ax.set_title(title)
    ax.legend()
    return _png_data_uri(fig)


def _plot_success_against(records, selectors, key, xlabel) -> str | None:
    xs_all = [r.get("dispersion", {}).get(key) for r in records]
    if not any(x is not None for x in xs_all):
        return None  # not dispersed
    fig, ax = _figure(5.5, 3.5)
    xs = np.array([x for x in xs_all if x is not None], dtype=float)
    edges = (
        np.linspace(xs.min(), xs.max(), 7)
        if xs.max() > xs.min()
        else np.array([xs.min(), xs.min() + 1])
    )
    centres = 0.5 * (edges[:-1] + edges[1:])
    for selector in selectors:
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
            k = int(np.sum(ok[which == b]))
            lo, hi = wilson_interval(k, n)
            cs.append(centres[b])
            rate.append(k / n)
            low.append(max(0.0, k / n - lo))
            high.append(max(0.0, hi - k / n))
        if cs:
            ax.errorbar(
                cs,
                rate,
                yerr=[low, high],
                marker="o",
                capsize=3,
                label=str(selector),
                color=_colour(selector),
            )
    ax.set_ylim(-0.05, 1.05)
    ax.set_xlabel(xlabel)
    ax.set_ylabel("success rate (95 % Wilson)")
    ax.set_title(f"Success against {xlabel}")
    ax.legend()
    return _png_data_uri(fig)


def _plot_latency(records, selectors, budget_s: float) -> str | None:
    series = [
        (s, _values([r for r in records if r.get("selector") == s], "hda", "latency_s"))
        for s in selectors
    ]
    if not any(len(v) for _, v in series):
        return None
    fig, ax = _figure(5.5, 3.5)
    both = np.concatenate([v for _, v in series if len(v)])
    bins = np.histogram_bin_edges(np.append(both, budget_s), bins=20)
    _step_histograms(ax, series, bins)
    ax.axvline(budget_s, color="r", linestyle="--", label=f"budget {budget_s:g} s")
    over = int(np.sum(both > budget_s))
    ax.set_xlabel("HDA latency (s)")
    ax.set_ylabel("runs")
    ax.set_title(f"HDA latency ({over} of {len(both)} over budget)")
    ax.legend()
    return _png_data_uri(fig)


# --------------------------------------------------------------------------- html
def _table_html(table) -> str:
    head = "<tr><th>selector</th><th>runs</th><th>successes</th><th>rate</th><th>95 % Wilson interval</th></tr>"
    rows = []
    for row in table:
        rate = f"{100 * row['rate']:.1f} %" if row["rate"] is not None else "-"
        rows.append(
            f"<tr><td>{html.escape(str(row['selector']))}</td><td>{row['n']}</td>"
            f"<td>{row['successes']}</td><td>{rate}</td>"
            f"<td>[{100 * row['low']:.1f} %, {100 * row['high']:.1f} %]</td></tr>"
        )
    return f"<table>{head}{''.join(rows)}</table>"


def _failure_table_html(table) -> str:
    modes = sorted({m for row in table for m in row["failure_counts"]})
    if not modes:
        return "<p>No failures.</p>"
    head = (
        "<tr><th>failure mode</th>"
        + "".join(f"<th>{html.escape(str(r['selector']))}</th>" for r in table)
        + "</tr>"
    )
    rows = [
        f"<tr><td>{html.escape(m)}</td>"
        + "".join(f"<td>{r['failure_counts'].get(m, 0)}</td>" for r in table)
        + "</tr>"
        for m in modes
    ]
    return f"<table>{head}{''.join(rows)}</table>"


def _errors_html(records) -> str:
    errs = [r for r in records if r.get("error")]
    if not errs:
        return ""
    items = []
    for r in errs:
        last = r["error"].strip().splitlines()[-1] if r["error"].strip() else ""
        items.append(
            f"<li>run {r['run_index']} ({html.escape(str(r.get('selector')))}): "
            f"<code>{html.escape(last)}</code></li>"
        )
    return f"<h2>Runs that raised ({len(errs)})</h2><ul>{''.join(items)}</ul>"


def write_report(out_dir: str | Path) -> Path:
    """Write ``out_dir/report.html`` from the campaign folder's records.

    Returns:
        The report's path.

    Raises:
        InputError: when ``out_dir`` holds no campaign.
    """
    from sim.atomic import atomic_write_bytes
    from sim.montecarlo import load_campaign  # local: avoids an import cycle

    out_dir = Path(out_dir)
    meta, records = load_campaign(out_dir)
    scenario = meta.get("scenario") or {}
    selectors = meta.get("selectors") or [(scenario.get("hda") or {}).get("selector", "ils")]
    budget_s = float((scenario.get("hda") or {}).get("budget_s", 10.0))
    table = success_table(records, selectors)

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
                "Propellant used",
            ),
        ),
        (
            "Success against sun elevation",
            _plot_success_against(records, selectors, "sun_elevation_deg", "sun elevation (deg)"),
        ),
        (
            "Success against rock abundance",
            _plot_success_against(records, selectors, "rock_abundance_k", "rock abundance k"),
        ),
        ("HDA latency", _plot_latency(records, selectors, budget_s)),
    ]
    figures = "".join(
        f'<figure><img alt="{html.escape(title)}" src="{uri}"><figcaption>{html.escape(title)}</figcaption></figure>'
        for title, uri in plots
        if uri is not None
    )
    planned = meta["n_runs"] * len(selectors)
    page = f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8">
<title>Campaign {html.escape(str(meta.get("scenario_name")))}</title>
<style>
body {{ font-family: sans-serif; margin: 2em; max-width: 1100px; }}
table {{ border-collapse: collapse; margin: 1em 0; }}
th, td {{ border: 1px solid #bbb; padding: 0.3em 0.8em; text-align: right; }}
th:first-child, td:first-child {{ text-align: left; }}
figure {{ display: inline-block; margin: 0.5em; }}
img {{ max-width: 520px; }}
</style></head><body>
<h1>Campaign: {html.escape(str(meta.get("scenario_name")))}</h1>
<p>Scenario sha256 <code>{html.escape(str(meta.get("scenario_sha256")))}</code>,
seed {meta.get("seed")}, {meta["n_runs"]} runs per selector,
{len(records)} of {planned} records present.</p>
<h2>Landing success</h2>
{_table_html(table)}
<h2>Failure modes</h2>
{_failure_table_html(table)}
<h2>Plots</h2>
{figures}
{_errors_html(records)}
</body></html>
"""
    path = out_dir / "report.html"
    atomic_write_bytes(path, page.encode("utf-8"))
    return path
