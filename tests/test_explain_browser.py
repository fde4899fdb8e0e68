"""The walkthrough page in a real browser: Debian's Chromium (/usr/bin/chromium), headless,
driven by Playwright's driver (pip's playwright ships no browser here and none is ever
downloaded: `playwright install` is not run). Without the browser or the driver the test
skips with a one-line reason; .ci/run installs both.

It loads the page with JavaScript on and checks: no console error and no request outside
the page itself (data: images aside); every panel is there; stepping forward and back
changes the displayed step and the displayed tree; a screenshot is not blank.
"""

import io
import os

import pytest

CHROMIUM = "/usr/bin/chromium"
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync"]
PANELS = ("panel-state", "panel-q", "panel-eq2", "panel-descents", "panel-tree",
          "panel-executed", "panel-update")


def _driver():
    if not os.access(CHROMIUM, os.X_OK):
        pytest.skip(f"no system Chromium at {CHROMIUM} (apt-get install chromium)")
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        pytest.skip("the Playwright driver is not installed (pip install -e '.[test]')")
    return sync_playwright


@pytest.fixture(scope="module")
def page_path(tmp_path_factory):
    from refdop.explain import explain, write_html

    w = explain("nav", 0, 1, 1, ["T=1", "descents=2"])
    return write_html(w, str(tmp_path_factory.mktemp("page")))


def _shown(page, panel: str) -> str:
    return page.locator(f"#{panel} .frame:not([hidden])").inner_html()


def test_the_page_in_chromium(page_path, tmp_path):
    sync_playwright = _driver()
    from PIL import Image, ImageStat

    url = "file://" + os.path.abspath(page_path)
    errors, requests = [], []
    with sync_playwright() as p:
        ctx = p.chromium.launch_persistent_context(
            str(tmp_path / "profile"), executable_path=CHROMIUM, headless=True,
            args=FLAGS, java_script_enabled=True, viewport={"width": 1280, "height": 900})
        try:
            page = ctx.new_page()
            page.on("console", lambda m: m.type == "error" and errors.append(m.text))
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.on("request", lambda r: requests.append(r.url))
            page.goto(url, wait_until="load")
            for pid in PANELS:
                assert page.locator(f"#{pid}").count() == 1, pid
                assert page.locator(f"#{pid}").is_visible(), pid
            assert page.locator(".stepper").is_visible()  # the script ran
            assert page.locator("#panel-tree .frame:not([hidden])").count() == 1

            seen = [(page.inner_text("#frame-label"), _shown(page, "panel-descents"),
                     _shown(page, "panel-tree"))]
            while page.locator("#next").is_enabled():
                page.click("#next")
                seen.append((page.inner_text("#frame-label"), _shown(page, "panel-descents"),
                             _shown(page, "panel-tree")))
            assert len(seen) == 1 + 2 * 4  # before the call, then 2 descents x H = 4 steps
            for before, after in zip(seen, seen[1:], strict=False):
                assert after[0] != before[0] and after[1] != before[1]
                assert after[2] != before[2]  # the tree changed
            assert "Descent 2 of 2, depth 4 of 4" in page.inner_text("#panel-descents")
            page.keyboard.press("ArrowLeft")
            assert page.inner_text("#frame-label") == seen[-2][0]
            page.click("#prev")
            assert page.inner_text("#frame-label") == seen[-3][0]

            page.locator("#panel-tree").scroll_into_view_if_needed()
            shot = Image.open(io.BytesIO(page.screenshot())).convert("RGB")
        finally:
            ctx.close()
    assert errors == []
    outside = [u for u in requests if u != url and not u.startswith("data:")]
    assert outside == []
    assert shot.size == (1280, 900)
    stat = ImageStat.Stat(shot)
    assert max(stat.stddev) > 20 and len(shot.getcolors(1 << 20) or ()) > 50
