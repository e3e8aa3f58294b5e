"""The campaign report: one HTML file with its plots embedded.

`write_report` reads a campaign folder (``campaign.json`` and ``runs/*.json``, see
`sim.campaign.store`) and writes ``report.html``: success rate with its 95 % Wilson
interval per selector, failure-mode counts and, for each failure mode, its runs (links
to ``runs/<name>.json`` and to the run's recording where one was kept), and the plots of
`sim.campaign.plots`. Plots are matplotlib PNGs inlined as base64 data URIs, so the page
shows its plots even when mailed alone (the run links then need the campaign folder next
to it).
"""

from __future__ import annotations

import html
from pathlib import Path

from sim.atomic import atomic_write_bytes
from sim.campaign.plots import report_plots
from sim.campaign.records import run_name
from sim.campaign.stats import success_table
from sim.campaign.store import load_campaign


# --------------------------------------------------------------------------- html
def _table_html(table) -> str:
    head = (
        "<tr><th>selector</th><th>runs</th><th>successes</th><th>rate</th>"
        "<th>95 % Wilson interval</th><th>site truly safe</th><th>95 % Wilson interval</th></tr>"
    )
    rows = []
    for row in table:
        rate = f"{100 * row['rate']:.1f} %" if row["rate"] is not None else "-"
        rows.append(
            f"<tr><td>{html.escape(str(row['selector']))}</td><td>{row['n']}</td>"
            f"<td>{row['successes']}</td><td>{rate}</td>"
            f"<td>[{100 * row['low']:.1f} %, {100 * row['high']:.1f} %]</td>"
            f"<td>{row['truly_safe']}</td>"
            f"<td>[{100 * row['safe_low']:.1f} %, {100 * row['safe_high']:.1f} %]</td></tr>"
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
        f'<tr><td><a href="#fm-{html.escape(m)}">{html.escape(m)}</a></td>'
        + "".join(f"<td>{r['failure_counts'].get(m, 0)}</td>" for r in table)
        + "</tr>"
        for m in modes
    ]
    return f"<table>{head}{''.join(rows)}</table>"


def recording_of(record: dict, name: str, out_dir: Path) -> str | None:
    """Run ``name``'s kept recording, relative to the campaign folder (None: none kept).

    Records written before campaigns named their recording had one in every run's
    folder; it is found there.
    """
    if "recording" in record:
        return record["recording"]
    legacy = f"runs/{name}/run.rrd"
    return legacy if (out_dir / legacy).is_file() else None


def _run_links(record: dict, names: dict[int, str], out_dir: Path) -> str:
    name = names[record["index"]]
    link = f'<a href="runs/{html.escape(name)}.json">{html.escape(name)}</a>'
    rrd = recording_of(record, name, out_dir)
    if rrd:
        link += f' <a class="rrd" href="{html.escape(rrd)}" title="recording of {name}">rrd</a>'
    return f"<span class=run>{link}</span>"


def _failure_runs_html(records, selectors, names: dict[int, str], out_dir: Path) -> str:
    """For each failure mode, its runs per selector, linked to their records and recordings."""
    modes = sorted({m for r in records for m in r.get("failure_modes") or []})
    if not modes:
        return ""
    parts = [
        "<h3>Runs by failure mode</h3>",
        "<p>Each run links to its record <code>runs/&lt;name&gt;.json</code>; "
        "<b>rrd</b> is its recording (open with <code>lander replay</code>).</p>",
    ]
    for mode in modes:
        mine = [r for r in records if mode in (r.get("failure_modes") or [])]
        lines = []
        for s in selectors:
            runs = [r for r in mine if r.get("selector") == s]
            if runs:
                links = " ".join(_run_links(r, names, out_dir) for r in runs)
                lines.append(f"<dd><b>{html.escape(str(s))}</b> ({len(runs)}): {links}</dd>")
        parts.append(
            f'<dl id="fm-{html.escape(mode)}"><dt>{html.escape(mode)} '
            f"({len(mine)} run{'s' if len(mine) != 1 else ''})</dt>{''.join(lines)}</dl>"
        )
    return "".join(parts)


def _errors_html(records, names: dict[int, str], out_dir: Path) -> str:
    errs = [r for r in records if r.get("error")]
    if not errs:
        return ""
    items = []
    for r in errs:
        last = r["error"].strip().splitlines()[-1] if r["error"].strip() else ""
        items.append(f"<li>{_run_links(r, names, out_dir)}: <code>{html.escape(last)}</code></li>")
    return f"<h2>Runs that raised ({len(errs)})</h2><ul>{''.join(items)}</ul>"


_CSS = """
body { font-family: sans-serif; font-size: 16px; margin: 2em; max-width: 1150px; }
table { border-collapse: collapse; margin: 1em 0; }
th, td { border: 1px solid #bbb; padding: 0.3em 0.8em; text-align: right; }
th:first-child, td:first-child { text-align: left; }
figure { display: inline-block; vertical-align: top; margin: 0.5em 0.4em; }
img { max-width: 100%; height: auto; }
dl { margin: 0.6em 0; }
dt { font-weight: bold; }
dd { margin: 0.2em 0 0.2em 1.5em; line-height: 1.6; }
.run { white-space: nowrap; margin-right: 0.6em; }
a.rrd { font-size: 0.85em; }
"""


def write_report(out_dir: str | Path) -> Path:
    """Write ``out_dir/report.html`` from the campaign folder's records.

    Returns:
        The report's path.

    Raises:
        InputError: when ``out_dir`` holds no campaign.
    """
    out_dir = Path(out_dir)
    meta, records = load_campaign(out_dir)
    scenario = meta.get("scenario") or {}
    selectors = meta.get("selectors") or [(scenario.get("hda") or {}).get("selector", "ils")]
    budget_s = float((scenario.get("hda") or {}).get("budget_s", 10.0))
    table = success_table(records, selectors)
    by_selector = meta.get("selectors") is not None
    names = {
        r["index"]: run_name(r.get("selector") if by_selector else None, r["run_index"])
        for r in records
    }
    figures = "\n".join(
        f'<figure><img alt="{html.escape(title)}" src="{uri}"></figure>'
        for title, uri in report_plots(records, selectors, table, budget_s)
    )
    page = _page(meta, records, selectors, table, names, figures, out_dir)
    path = out_dir / "report.html"
    atomic_write_bytes(path, page.encode("utf-8"))
    return path


def _page(meta, records, selectors, table, names: dict[int, str], figures: str, out_dir) -> str:
    """The report's HTML: the campaign, its tables, its failed runs, ``figures``, its errors."""
    planned = meta["n_runs"] * len(selectors)
    kept = sum(1 for r in records if recording_of(r, names[r["index"]], out_dir))
    name = html.escape(str(meta.get("scenario_name")))
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8">
<title>Campaign {name}</title>
<style>{_CSS}</style></head><body>
<h1>Campaign: {name}</h1>
<p>Scenario sha256 <code>{html.escape(str(meta.get("scenario_sha256")))}</code>,
seed {meta.get("seed")}, {meta["n_runs"]} runs per selector,
{len(records)} of {planned} records present, {kept} recordings kept.</p>
<h2>Landing success</h2>
{_table_html(table)}
<p>A landing succeeds when the lander stands within the limits on the true terrain under
its own footprint; a site is truly safe when the whole VFDE disc around it is within the
slope and hazard-height tolerances in the truth, which is stricter.</p>
<h2>Failure modes</h2>
{_failure_table_html(table)}
{_failure_runs_html(records, selectors, names, out_dir)}
<h2>Plots</h2>
{figures}
{_errors_html(records, names, out_dir)}
</body></html>
"""
