"""heli-compare's index.html: real HTML tables, checked in headless Chromium."""

import functools
import http.server
import os
import threading
from html.parser import HTMLParser
from pathlib import Path

import pytest

from mpc.cli import main
from tests import webdriver

SCENARIOS = ("pitch_step", "pitch_large")
#: Where the browser test leaves its screenshot (the test prints the path).
SHOT_DIR = os.environ.get("HELILAB_SCREENSHOT_DIR")


@pytest.fixture(scope="module")
def page(tmp_path_factory):
    out = tmp_path_factory.mktemp("compare") / "out"
    assert main(["--scenarios", ",".join(SCENARIOS), "--out", str(out), "--quiet"]) == 0
    return out


class _Tags(HTMLParser):
    def __init__(self):
        super().__init__()
        self.tags: list[tuple[str, dict]] = []

    def handle_starttag(self, tag, attrs):
        self.tags.append((tag, dict(attrs)))


@pytest.mark.slow
def test_the_page_is_tables_not_preformatted_markdown(page):
    text = (page / "index.html").read_text()
    p = _Tags()
    p.feed(text)
    tags = [t for t, _ in p.tags]
    assert "pre" not in tags and "|---|" not in text
    ids = {a.get("id") for t, a in p.tags if t == "table"}
    assert {"meta", "checks", "timing"} <= ids
    assert {f"metrics-{s}" for s in SCENARIOS} <= ids
    assert sorted(a["src"] for t, a in p.tags if t == "img") == sorted(f"{s}.png"
                                                                      for s in SCENARIOS)


def _browser_or_skip():
    browser, driver = webdriver.find()
    if browser and driver:
        return browser, driver
    missing = " and ".join(n for n, p in (("chromium", browser), ("chromedriver", driver))
                           if not p)
    if os.environ.get("CI") == "true":
        pytest.fail(f"{missing} not installed in CI (.ci/run installs Debian's chromium and "
                    f"chromium-driver)")
    pytest.skip(f"{missing} not installed (apt-get install chromium chromium-driver)")


@pytest.mark.slow
def test_the_page_in_headless_chromium(page, tmp_path):
    browser, driver = _browser_or_skip()

    class Quiet(http.server.SimpleHTTPRequestHandler):
        def log_message(self, *args):
            pass

    srv = http.server.ThreadingHTTPServer(("127.0.0.1", 0),
                                          functools.partial(Quiet, directory=str(page)))
    th = threading.Thread(target=srv.serve_forever, daemon=True)
    th.start()
    try:
        with webdriver.Browser(browser, driver) as b:
            b.get(f"http://127.0.0.1:{srv.server_address[1]}/index.html")
            dom = b.run("""
                const imgs = Array.from(document.images).map(i => ({
                    src: i.getAttribute('src'), complete: i.complete,
                    w: i.naturalWidth, h: i.naturalHeight}));
                const tables = Array.from(document.querySelectorAll('table')).map(t => ({
                    id: t.id, rows: t.rows.length,
                    head: Array.from(t.rows[0].cells).map(c => c.textContent.trim())}));
                const sections = Array.from(document.querySelectorAll('section.scenario'))
                    .map(s => s.id);
                return {title: document.title, imgs, tables, sections,
                        pre: document.querySelectorAll('pre').length};
            """)
            shot = b.screenshot(Path(SHOT_DIR or tmp_path) / "compare_page.png")
    finally:
        srv.shutdown()
        srv.server_close()
    print(f"screenshot: {shot}")
    assert dom["title"].startswith("MPC vs LQR")
    assert dom["pre"] == 0
    assert sorted(i["src"] for i in dom["imgs"]) == sorted(f"{s}.png" for s in SCENARIOS)
    for i in dom["imgs"]:
        assert i["complete"] and i["w"] > 0 and i["h"] > 0, i  # decoded, not a broken image
    tables = {t["id"]: t for t in dom["tables"]}
    assert dom["sections"] == list(SCENARIOS)
    for s in SCENARIOS:
        t = tables[f"metrics-{s}"]
        assert t["rows"] == 3 and t["head"][0] == "controller"  # header, MPC, LQR baseline
    assert tables["checks"]["rows"] == 1 + len(SCENARIOS)
    assert shot.stat().st_size > 10_000


@pytest.mark.slow
def test_the_comparison_figure_has_units_and_legends():
    import re

    import matplotlib
    from matplotlib.figure import Figure

    from hw.params import preset
    from mpc import report
    from mpc import scenarios as S
    from mpc.compare import run_scenario

    backend = matplotlib.get_backend()
    design = preset("report_2019")
    res = run_scenario(S.SCENARIOS["pitch_step"], design, S.perturbed(design))
    fig = report.figure(res, 0.5)
    assert isinstance(fig, Figure) and matplotlib.get_backend() == backend
    assert [ax.get_ylabel() for ax in fig.axes] == ["p [rad]", "e_dot [rad/s]",
                                                    "pitch p [rad]", "motor command [V]"]
    for ax in fig.axes:
        assert re.search(r"\[.+\]", ax.get_ylabel()) and ax.get_legend() is not None
    assert fig.axes[-1].get_xlabel() == "t [s]"
    labels = [t.get_text() for t in fig.axes[0].get_legend().get_texts()]
    assert labels == ["MPC", "reference p_ref", res.lqr_name]
