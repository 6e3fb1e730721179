"""Screenshots of report pages for the docs:
`python tools/page_screenshot.py OUT IMAGE [render|asset|library]`.

OUT is a folder that `nmcompare report OUT` has written index.html into. Drives Debian's
Chromium through Playwright, as tests/test_page.py does, in a window 1,100 px wide
(`render`) or 1,400 px wide (`asset`, `library`).

- `render` (default; docs/report.md's report.png comes from `render`, `validate`, `bench
  --quick` and `stress --quick` of the packaged cube scene): the first render section with
  A = no_tangent, B = tbn, the pointer on the cube so the readout shows both modes' values.
- `asset` (`validate model.glb --out OUT`): the asset's section from its verdict to the end
  of its first UV picture, that picture showing the first failing check.
- `library` (`validate DIR --out OUT`): the library's table, sorted by verdict (failing
  assets first), with its thumbnails loaded.
"""

from __future__ import annotations

import sys
from pathlib import Path

from playwright.sync_api import sync_playwright

WIDTHS = {"render": 1100, "asset": 1400, "library": 1400}


def render_shot(tab, image: str) -> None:
    section = tab.locator("section.render").first
    viewer = section.locator(".ab")
    viewer.locator("select.sel-a").select_option("no_tangent")
    viewer.locator("select.sel-b").select_option("tbn")
    canvas = viewer.locator("canvas.view")
    canvas.scroll_into_view_if_needed()
    box = canvas.bounding_box()
    tab.mouse.move(box["x"] + 0.47 * box["width"], box["y"] + 0.55 * box["height"])
    section.screenshot(path=image)


def asset_shot(tab, image: str) -> None:
    section = tab.locator("section.asset").first
    uvmap = section.locator("[data-uvmap]").first
    for img in section.locator("[data-uvmap] img").all():
        img.scroll_into_view_if_needed()
    tab.wait_for_function(
        "() => [...document.querySelectorAll('[data-uvmap] img')].every(i => i.complete)"
    )
    tab.evaluate("window.scrollTo(0, 0)")  # boxes are in the viewport's coordinates
    top = section.bounding_box()
    bottom = uvmap.bounding_box()
    clip = {
        "x": top["x"] - 8,
        "y": top["y"] - 8,
        "width": top["width"] + 16,
        "height": bottom["y"] + bottom["height"] - top["y"] + 16,
    }
    tab.screenshot(path=image, clip=clip, full_page=True)


def library_shot(tab, image: str) -> None:
    tab.locator("#assets-table th[data-sort=verdict]").click()
    for img in tab.locator("#assets-table td.thumb img").all():
        img.scroll_into_view_if_needed()
    tab.wait_for_function(
        "() => [...document.querySelectorAll('#assets-table img')].every(i => i.complete)"
    )
    tab.evaluate("window.scrollTo(0, 0)")
    tab.locator("section#assets").screenshot(path=image)


def main(out: str, image: str, kind: str = "render") -> None:
    page_file = Path(out) / "index.html"
    shots = {"render": render_shot, "asset": asset_shot, "library": library_shot}
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path="/usr/bin/chromium")
        tab = browser.new_page(viewport={"width": WIDTHS[kind], "height": 1400})
        tab.goto(page_file.resolve().as_uri())
        tab.wait_for_function("document.body.dataset.ready === '1'")
        shots[kind](tab, image)
        browser.close()
    print(f"wrote {image}")


if __name__ == "__main__":
    main(*sys.argv[1:4])
