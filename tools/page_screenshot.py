"""Screenshot of a report page for docs/report.md: `python tools/page_screenshot.py OUT IMAGE`.

OUT is a folder that `nmcompare report OUT` has written index.html into (the docs'
image comes from `render`, `validate`, `bench --quick` and `stress --quick` of the
packaged cube scene). Drives Debian's Chromium through Playwright, as tests/test_page.py does:
the first render section with A = no_tangent, B = tbn, the pointer on the cube so the
readout shows both modes' linear values.
"""

from __future__ import annotations

import sys
from pathlib import Path

from playwright.sync_api import sync_playwright


def main(out: str, image: str) -> None:
    page_file = Path(out) / "index.html"
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path="/usr/bin/chromium")
        tab = browser.new_page(viewport={"width": 1100, "height": 1400})
        tab.goto(page_file.resolve().as_uri())
        tab.wait_for_function("document.body.dataset.ready === '1'")
        section = tab.locator("section.render").first
        viewer = section.locator(".ab")
        viewer.locator("select.sel-a").select_option("no_tangent")
        viewer.locator("select.sel-b").select_option("tbn")
        canvas = viewer.locator("canvas.view")
        canvas.scroll_into_view_if_needed()
        box = canvas.bounding_box()
        tab.mouse.move(box["x"] + 0.47 * box["width"], box["y"] + 0.55 * box["height"])
        section.screenshot(path=image)
        browser.close()
    print(f"wrote {image}")


if __name__ == "__main__":
    main(*sys.argv[1:3])
