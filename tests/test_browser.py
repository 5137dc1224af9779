"""analyze's HTML report as a browser shows it (issue 30, item 6): Debian's chromium, headless,
loads analysis.html from the folder analyze wrote; every image it points to decodes (a natural
size above zero) and its tables are there, with rows. Skipped without chromium, failed in CI
(.ci/run installs it), like the QEMU tests."""

import subprocess
from html.parser import HTMLParser

import pytest

from conftest import EXAMPLES, require_tool

# Appended to a copy of the page: when the page has loaded, the images' decoded sizes go into
# an attribute of <body>, which --dump-dom prints (no WebDriver needed).
PROBE = """<script>window.addEventListener("load", () => {
  document.body.setAttribute("data-images", [...document.images].map(
    i => i.getAttribute("src") + "=" + i.naturalWidth + "x" + i.naturalHeight).join(" "));
});</script>"""


class Page(HTMLParser):
    """The tables (their row counts), the images and <body>'s attributes of a DOM dump."""

    def __init__(self):
        super().__init__()
        self.tables, self.images, self.body = [], [], {}

    def handle_starttag(self, tag, attrs):
        if tag == "table":
            self.tables.append(0)
        elif tag == "tr" and self.tables:
            self.tables[-1] += 1
        elif tag == "img":
            self.images.append(dict(attrs)["src"])
        elif tag == "body":
            self.body = dict(attrs)


@pytest.mark.slow
def test_analysis_html_shows_its_images_and_tables_in_chromium(run_cli, tmp_path):
    chromium = require_tool("chromium")
    out = tmp_path / "analysis"
    status, _, err = run_cli("analyze", EXAMPLES / "paper_sim.toml", "--controller",
                             EXAMPLES / "tuned_anpd.toml", "--duration", "2", "--out", out)
    assert status == 0, err
    page = (out / "analysis.html").read_text()
    (out / "probe.html").write_text(page.replace("</body>", PROBE + "</body>"))
    done = subprocess.run([chromium, "--headless", "--no-sandbox", "--disable-gpu",
                           f"--user-data-dir={tmp_path / 'profile'}", "--virtual-time-budget=10000",
                           "--dump-dom", (out / "probe.html").as_uri()],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    dom = Page()
    dom.feed(done.stdout)
    assert "data-images" in dom.body, done.stdout[-2000:]       # the page loaded and ran
    sizes = dict(item.rsplit("=", 1) for item in dom.body["data-images"].split())
    expected = {"poles.png", "simulations.png", "lyapunov.png"}
    assert expected <= set(dom.images) == set(sizes), (dom.images, sizes)
    for src, size in sizes.items():
        width, height = (int(v) for v in size.split("x"))
        assert width > 100 and height > 100, f"{src} did not load: {size}"
    assert len(dom.tables) >= 3 and all(rows >= 2 for rows in dom.tables), dom.tables
