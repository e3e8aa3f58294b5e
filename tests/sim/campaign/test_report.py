"""The campaign report (sim/campaign/report.py): its links, its figures, and how it looks in Chromium."""

from __future__ import annotations

import re
from pathlib import Path
from urllib.parse import unquote, urlparse

import pytest
from browser import Browser, require_browser

from sim.campaign.report import write_report
from sim.campaign.run import run_campaign
from sim.scenario import load_scenario

DISPERSED = [
    "name=report-test",
    "dispersions.position_sigma_m=[5.0, 5.0, 2.0]",
    "dispersions.sun_elevation_deg=[10.0, 40.0]",
    "dispersions.rock_abundance_k=[0.02, 0.1]",
]


@pytest.fixture(scope="module")
def campaign(tmp_path_factory) -> Path:
    """A 3-selector, 12-run fake campaign keeping the failed runs' recordings."""
    out = tmp_path_factory.mktemp("report") / "mc"
    spec = load_scenario(None, DISPERSED)
    run_campaign(
        spec,
        12,
        1,
        out,
        workers=0,
        selectors=["ils", "oracle", "hda"],
        run_fn="fake_runs:fast_run",
        progress=False,
    )
    return out


def _alts(page: str) -> list[str]:
    return re.findall(r'<img alt="([^"]+)"', page)


def test_every_failure_mode_lists_its_runs_with_their_records_and_recordings(campaign):
    from sim.campaign.store import load_campaign

    page = (campaign / "report.html").read_text()
    _, records = load_campaign(campaign)
    failed = [r for r in records if not r["success"]]
    assert failed
    for r in failed:
        name = f"{r['selector']}-{r['run_index']}"
        for mode in r["failure_modes"]:
            section = page[page.index(f'<dl id="fm-{mode}">') :]
            section = section[: section.index("</dl>")]
            assert f'href="runs/{name}.json"' in section
            assert f'href="runs/{name}/run.rrd"' in section
    # Every relative link resolves to a file of the campaign.
    hrefs = re.findall(r'href="([^"#]+)"', page)
    assert len(hrefs) >= 2 * len(failed)
    assert all((campaign / h).is_file() for h in hrefs)


def test_ils_gets_no_latency_panel_and_figures_skip_empty_series(tmp_path):
    spec = load_scenario(None, DISPERSED)
    run_campaign(
        spec, 4, 0, tmp_path, workers=0, run_fn="fake_runs:fast_run", progress=False, report=False
    )
    page = write_report(tmp_path).read_text()
    alts = _alts(page)
    assert "HDA latency" not in alts  # the ILS selector runs no HDA
    assert {"Landing success", "Touchdown points", "Miss distance", "Propellant"} <= set(alts)


def test_report_in_chromium_shows_loaded_full_size_figures_and_working_links(campaign, tmp_path):
    require_browser()
    browser = Browser(1400, 1000)
    try:
        rgb = browser.screenshot(
            (campaign / "report.html").as_uri(), tmp_path / "report.png", settle_s=1.0
        )
        driver = browser.driver
        images = driver.execute_script(
            "return Array.from(document.images).map(i => "
            "[i.alt, i.complete, i.naturalWidth, i.naturalHeight, i.clientWidth]);"
        )
        hrefs = driver.execute_script(
            "return Array.from(document.querySelectorAll('dl a')).map(a => a.href);"
        )
    finally:
        browser.close()
    assert (tmp_path / "report.png").is_file()
    # Not blank: text and figures make a varied picture.
    assert rgb.shape[:2] == (1000, 1400) and rgb.std() > 20
    assert (rgb.reshape(-1, 3) < 100).all(axis=1).mean() > 0.005  # some dark text and lines
    assert len(images) >= 7
    for alt, complete, width_px, height_px, shown_px in images:
        assert complete and width_px > 0 and height_px > 0, alt
        # Shown at its own size, so the figures' 11-13 pt fonts stay 11-13 pt.
        assert shown_px == width_px, alt
    assert hrefs
    for href in hrefs:
        url = urlparse(href)
        assert url.scheme == "file" and Path(unquote(url.path)).is_file(), href
