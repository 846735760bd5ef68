"""The HTML report in a real browser (headless Chromium through selenium): every image decodes,
nothing overflows the page sideways at 1280 px or at 400 px, the MathML is laid out and the
verdict is in the first screen.

The report is rendered from ``tests/data/example_certificate.json`` with the charts drawn from
the certificate alone (no simulation), so this stays fast.  Screenshots are kept under
``build/browser/`` (ignored by git).  Without Chromium, chromedriver or selenium the test is
skipped locally and fails when ``CI`` is set (``.ci/run`` installs them and sets it).
"""

import copy
import json
import os
import shutil
from pathlib import Path

import pytest

from dob_design.report import envelope_chart, eps_mu_chart, render_report, runs_chart

DATA = Path(__file__).parent / "data" / "example_certificate.json"
ARTEFACTS = Path(__file__).resolve().parents[1] / "build" / "browser"
WIDTHS = (1280, 400)
HEIGHT = 900


def _tools():
    """(chromium, chromedriver) paths, or the reason they are missing."""
    try:
        import selenium  # noqa: F401
    except ImportError:
        return None, "selenium is not installed (pip install -e '.[test]')"
    browser = next((p for p in map(shutil.which, ("chromium", "chromium-browser",
                                                  "google-chrome")) if p), None)
    driver = shutil.which("chromedriver")
    if browser is None or driver is None:
        return None, "no chromium/chromedriver on PATH (apt-get install chromium chromium-driver)"
    return (browser, driver), None


@pytest.fixture(scope="module")
def browser():
    tools, why = _tools()
    if tools is None:
        if os.environ.get("CI"):
            pytest.fail(f"CI needs the browser test: {why}")
        pytest.skip(why)
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    options.binary_location = tools[0]
    for arg in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
                f"--window-size={WIDTHS[0]},{HEIGHT}", "--hide-scrollbars"):
        options.add_argument(arg)
    driver = webdriver.Chrome(service=Service(tools[1]), options=options)
    yield driver
    driver.quit()


@pytest.fixture(scope="module")
def report_html(tmp_path_factory):
    cert = json.loads(DATA.read_text())
    figures = {"eps_mu": eps_mu_chart(cert, None), "envelope": envelope_chart(cert),
               "runs": runs_chart(cert)}
    out = tmp_path_factory.mktemp("browser") / "report"
    return render_report(copy.deepcopy(cert), out, figures=figures)["html"], cert


def _set_width(driver, width: int) -> None:
    """Resize so that the viewport (not the window) is ``width`` px wide."""
    driver.set_window_size(width, HEIGHT)
    inner = driver.execute_script("return window.innerWidth")
    driver.set_window_size(2 * width - inner, HEIGHT)


OVERFLOW_JS = """
const W = document.documentElement.clientWidth, out = [];
for (const e of document.body.querySelectorAll('*')) {
  const r = e.getBoundingClientRect();
  if (r.width > 0 && r.right > W + 0.5) {
    // an element inside a box that scrolls sideways is inside the page
    let p = e.parentElement, clipped = false;
    while (p && p !== document.body) {
      const ox = getComputedStyle(p).overflowX;
      if ((ox === 'auto' || ox === 'scroll' || ox === 'hidden')
          && p.getBoundingClientRect().right <= W + 0.5) { clipped = true; break; }
      p = p.parentElement;
    }
    if (!clipped) out.push(e.tagName + ' ' + (e.id || e.className || '') + ' right=' + r.right);
  }
}
return [W, document.documentElement.scrollWidth, out.slice(0, 5)];
"""


@pytest.mark.parametrize("width", WIDTHS)
def test_report_renders_in_chromium(browser, report_html, width):
    path, cert = report_html
    browser.get(Path(path).resolve().as_uri())
    _set_width(browser, width)
    browser.get(Path(path).resolve().as_uri())
    assert browser.execute_script("return document.readyState") == "complete"

    images = browser.execute_script(
        "return Array.from(document.images).map(i => [i.complete, i.naturalWidth, "
        "i.getBoundingClientRect().width])")
    assert len(images) >= 3  # the charts passed in and the report's own
    for complete, natural, shown in images:
        assert complete and natural > 0 and 0 < shown <= width

    client, scroll, outside = browser.execute_script(OVERFLOW_JS)
    assert client == width and scroll <= client and outside == [], outside

    boxes = browser.execute_script(
        "return Array.from(document.querySelectorAll('math')).map(m => {"
        "const r = m.getBoundingClientRect(); return [r.width, r.height]; })")
    assert len(boxes) >= 5
    # laid out as mathematics: every formula has a box, and a fraction is taller than a line
    assert all(w > 0 and h > 0 for w, h in boxes)
    frac = browser.execute_script(
        "const f = document.querySelector('mfrac'); const r = f.getBoundingClientRect();"
        "const line = parseFloat(getComputedStyle(f).fontSize); return [r.height, line];")
    assert frac[0] > 1.3 * frac[1]

    verdict = browser.execute_script(
        "const v = document.getElementById('verdict'); const r = v.getBoundingClientRect();"
        "return [r.top, r.bottom, r.height, v.innerText];")
    top, bottom, height, text = verdict
    assert 0 <= top and height > 0 and bottom <= HEIGHT, verdict
    assert text.lower().startswith(cert["status"]) and "\u03bc* = " in text

    ARTEFACTS.mkdir(parents=True, exist_ok=True)
    shot = ARTEFACTS / f"report-{width}px.png"
    assert browser.save_screenshot(str(shot))
    # the screenshot is a PNG of the window's width (decoded, not only present)
    import matplotlib.image

    pixels = matplotlib.image.imread(str(shot))
    assert pixels.ndim == 3 and pixels.shape[1] == width and pixels.shape[0] >= 200
    assert pixels[..., :3].std() > 0.01  # not a blank page
