"""The asset's page and the library's page, built from real `validate` runs on generated
assets and checked in Chromium (Playwright), as tests/test_page.py does; and the UV
pictures they show (`nmcompare.assets.uv_maps`), checked against the generated layout.

The assets are tests/check_assets.py's two-island panel (island 1 is the mirrored half):
intact; with TANGENT w negated on the mirrored half (handedness fails on island 1 only);
with TANGENT turned 90 degrees (tangent fails on both islands). One module fixture runs the
single-asset validate (2 views, 48 px) and the library of all three (--views 0), and builds
both pages once; one browser serves every test.
"""

from __future__ import annotations

import io
import json
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from check_assets import panel, rotated_tangents, write_gltf
from conftest import CHROMIUM, NO_CHROMIUM

from nmcompare.assets import uv_maps
from nmcompare.assets.library import asset_id
from nmcompare.checks.asset import FAIL, PASS, CheckPart, CheckResult, Row
from nmcompare.cli import main

browser_only = pytest.mark.skipif(not CHROMIUM.exists(), reason=NO_CHROMIUM)
FAIL_RGB = np.array([int(uv_maps.STATUS_COLOURS[FAIL][i : i + 2], 16) for i in (1, 3, 5)])
BACKGROUND_RGB = np.array([int(uv_maps.BACKGROUND[i : i + 2], 16) for i in (1, 3, 5)])
LONG = (
    "assets_exported_from_the_studio_pipeline_for_review/"
    "rotated_tangents_exported_with_a_long_descriptive_file_name_v2_final.gltf"
)
"""The third asset: a path as long as real libraries have (the table must wrap it)."""
ISLAND_1 = (0.55, 0.95, 0.05, 0.45)
"""The mirrored half's UV rectangle (u0, u1, v0, v1): check_assets.island_uv."""


def negated_w_on_mirrored_half() -> CheckPart:
    part = panel()
    tangents = np.array(part.tangents)
    mirrored = np.unique(part.faces[part.geometry.island == 1])
    tangents[mirrored, 3] *= -1
    return replace(part, tangents=tangents)


@pytest.fixture(scope="module")
def outputs(tmp_path_factory):
    root = tmp_path_factory.mktemp("asset_page")
    lib = root / "lib"
    lib.mkdir()
    intact = panel()
    write_gltf(lib / "a_good.gltf", intact)
    write_gltf(lib / "bad.gltf", negated_w_on_mirrored_half())
    (lib / LONG).parent.mkdir()
    write_gltf(lib / LONG, replace(intact, tangents=rotated_tangents(intact, 90.0)))
    one = root / "one"
    assert main(["validate", str(lib / "bad.gltf"), "--out", str(one), "--views", "2",
                 "--size", "48"]) == 1  # fmt: skip
    assert main(["report", str(one)]) == 0
    library = root / "library"
    assert main(["validate", str(lib), "--out", str(library), "--views", "0", "--size", "48",
                 "--jobs", "2"]) == 1  # fmt: skip
    assert main(["report", str(library)]) == 0
    return {"one": one, "library": library}


def open_page(browser, path: Path, width: int = 1400):
    """A tab on `path`, decoded and drawn; console errors and failed requests collected."""
    context = browser.new_context(viewport={"width": width, "height": 900})
    tab = context.new_page()
    problems: list[str] = []
    tab.on("console", lambda m: m.type == "error" and problems.append(f"console: {m.text}"))
    tab.on("pageerror", lambda e: problems.append(f"pageerror: {e}"))
    tab.on("requestfailed", lambda r: problems.append(f"failed: {r.url}"))
    tab.goto(path.as_uri())
    tab.wait_for_function("document.body.dataset.ready", timeout=20_000)
    tab.wait_for_load_state("load")
    return context, tab, problems


def shot(locator) -> np.ndarray:
    """What Chromium shows of an element, as (H, W, 3) uint8 (a file:// image cannot be
    read back from a canvas: it taints it)."""
    from PIL import Image

    return np.asarray(Image.open(io.BytesIO(locator.screenshot())).convert("RGB")).astype(int)


def coloured(pixels: np.ndarray, rgb: np.ndarray, tol: int = 6) -> np.ndarray:
    return (np.abs(pixels - rgb) <= tol).all(axis=-1)


@browser_only
def test_single_asset_page_loads_shows_its_island_map_and_names_the_failing_islands(
    browser, outputs
):
    one = outputs["one"]
    doc = json.loads((one / "bad.gltf.asset.json").read_text())
    context, tab, problems = open_page(browser, one / "index.html")
    try:
        card = tab.locator("article.card[data-check=handedness]")
        assert card.get_attribute("data-status") == "fail"
        (result,) = [r for r in doc["checks"] if r["name"] == "handedness"]
        failing = [row["island"] for row in result["rows"] if row["status"] == "fail"]
        assert failing == [1]  # the mirrored half, as generated
        named = card.locator(".failing .island").all_inner_texts()
        assert named == ["island 1 (mirrored)"]  # one part: its name is not repeated
        assert card.locator(".failing").get_attribute("data-failing") == "1"
        assert tab.locator("article.card[data-check=tangent] .failing").count() == 0
        assert "island 1" in tab.inner_text(".fixes")
        # The island map, handedness layer: island 1's rectangle in the fail colour.
        uvmap = tab.locator("[data-uvmap]").first
        uvmap.locator("button.layer[data-layer=handedness]").click()
        image = uvmap.locator("img.uvmap-img")
        tab.wait_for_function(
            "img => img.complete && img.naturalWidth > 0 && img.dataset.layer === 'handedness'",
            arg=image.element_handle(),
        )
        pixels = shot(image)
        red = coloured(pixels, FAIL_RGB)
        covered = ~coloured(pixels, BACKGROUND_RGB, tol=12)
        u0, u1, v0, v1 = ISLAND_1
        area = (u1 - u0) * (v1 - v0)  # of the unit square the picture shows
        assert 0.85 * area < red.mean() <= area  # less the island's darkened border
        assert 1.7 * area < covered.mean() < 2.05 * area  # both islands, borders included
        ys, xs = np.nonzero(red)
        h, w = red.shape
        assert xs.mean() / w == pytest.approx((u0 + u1) / 2, abs=0.02)
        assert ys.mean() / h == pytest.approx(1 - (v0 + v1) / 2, abs=0.02)  # v up, rows down
        normal = uvmap.locator("img.normal-img")
        assert normal.evaluate("img => img.naturalWidth") > 0
        # The views: one A/B viewer per picture view, radiance and angle layers, legends.
        viewers = tab.locator(".ab[data-viewer^=view-]")
        assert viewers.count() == len(doc["pictures"]["views"]["views"]) == 2
        options = viewers.first.locator("select.sel-a option").all_inner_texts()
        assert options == ["mitsuba radiance", "tbn radiance", "mitsuba angle", "tbn angle"]
        legends = tab.inner_text("section.asset")
        assert "0° to 10.0°" in legends and "failing island" in legends
        assert problems == []
    finally:
        context.close()


@browser_only
def test_library_page_thumbnails_width_links_and_sorting(browser, outputs):
    library = outputs["library"]
    context, tab, problems = open_page(browser, library / "index.html", width=1400)
    try:
        thumbs = tab.locator("#assets-table td.thumb img")
        assert thumbs.count() == 3
        for k in range(3):
            thumbs.nth(k).scroll_into_view_if_needed()
        tab.wait_for_function(
            "() => [...document.querySelectorAll('#assets-table td.thumb img')]"
            ".every(i => i.complete && i.naturalWidth > 0)",
            timeout=10_000,
        )
        assert tab.evaluate("document.documentElement.scrollWidth") <= 1400
        links = tab.eval_on_selector_all(
            "#assets-table td.name a", "els => els.map(e => e.getAttribute('href'))"
        )
        ids = [asset_id(name) for name in ("a_good.gltf", LONG, "bad.gltf")]
        assert links == [f"{i}/index.html" for i in ids]  # by name
        for link in links:
            sub, page, seen = open_page(browser, library / link)
            try:
                assert page.locator("section.asset").count() == 1
                assert page.locator(".back a").get_attribute("href") == "../index.html"
                assert seen == []
            finally:
                sub.close()
        rows = tab.locator("#assets-table tbody tr")

        def verdicts():
            return [rows.nth(k).get_attribute("data-verdict-name") for k in range(3)]

        assert verdicts() == ["right", "wrong", "wrong"]  # by name: a_good, the long one, bad
        tab.locator("#assets-table th[data-sort=verdict]").click()
        assert verdicts() == ["wrong", "wrong", "right"]  # failing assets first
        tab.locator("#assets-table th[data-sort=verdict]").click()
        assert verdicts()[0] == "right"
        tab.select_option(".filters select[data-column=checks]", "handedness")
        shown = tab.eval_on_selector_all(
            "#assets-table tbody tr:not([hidden])", "els => els.map(e => e.dataset.asset)"
        )
        assert shown == ["bad.gltf"]
        assert problems == []
    finally:
        context.close()


def test_a_second_report_replaces_the_library_and_asset_pages(outputs):
    library = outputs["library"]
    page = library / "bad_gltf" / "index.html"
    page.write_text("an earlier page")
    assert main(["report", str(library)]) == 0
    assert '<section id="asset-bad-gltf"' in page.read_text()
    assert not [p for p in library.rglob("*") if p.name.endswith((".bak", ".tmp"))]


def test_a_missing_picture_is_one_sentence_and_no_page(outputs, tmp_path, capsys):
    import shutil

    folder = tmp_path / "one"
    shutil.copytree(outputs["one"], folder)
    (folder / "index.html").unlink()
    (folder / "bad.gltf.uv0.handedness.png").unlink()
    assert main(["report", str(folder)]) == 2
    err = capsys.readouterr().err
    assert "bad.gltf.uv0.handedness.png, which is not there" in err and "Traceback" not in err
    assert not (folder / "index.html").exists()


def test_library_page_units_are_the_terminals(outputs):
    """'triangles checked' and seconds as the terminal's library table prints them."""
    from nmcompare.cli.validate import _coverage

    library = outputs["library"]
    html = (library / "index.html").read_text()
    for line in (library / "assets.jsonl").read_text().splitlines():
        row = json.loads(line)
        assert f">{_coverage(row['coverage'])}</td>" in html
        assert f">{row['seconds']:.1f}</td>" in html


def test_no_views_writes_no_view_pictures_and_a_map_thumbnail(outputs):
    folder = outputs["library"] / "bad_gltf"
    doc = json.loads((folder / "bad.gltf.asset.json").read_text())
    assert doc["pictures"]["views"] is None and not list(folder.glob("*.views.exr"))
    assert doc["pictures"]["thumbnail"] == "bad.gltf.thumb.png"
    assert "No views were rendered" in (folder / "index.html").read_text()


def test_the_help_states_how_many_views_become_pictures(capsys):
    from nmcompare.assets.pictures import PICTURE_VIEWS

    with pytest.raises(SystemExit):
        main(["validate", "--help"])
    assert f"the first {PICTURE_VIEWS} are rendered as pictures" in " ".join(
        capsys.readouterr().out.split()
    )


def test_views_exr_holds_each_modes_radiance_and_angles(outputs):
    from nmcompare.io import exr

    one = outputs["one"]
    channels, meta = exr.read_layers(one / "bad.gltf.views.exr")
    for k in range(2):
        for mode in ("mitsuba", "tbn"):
            rgb = exr.stack(channels, f"view{k}.{mode}", "RGB")
            angle = channels[f"view{k}.{mode}.angle.Y"]
            compared = channels[f"view{k}.compared.Y"] > 0
            assert rgb.shape == (48, 48, 3) and rgb.dtype == np.float32
            assert np.isfinite(rgb).all() and rgb.max() > 0 and np.isfinite(angle).all()
            assert 0 < compared.mean() < 1  # the panel, not the background
            assert (angle[~compared] == 0).all()
            if mode == "tbn":  # reads the file's tangents, as the raster does
                assert np.percentile(angle[compared], 99) < 0.5
    assert int(meta["spp"]) > 0 and json.loads(meta["views"])[0]["view"] == [1.0, 1.0, 1.0]


# ---------------------------------------------------------------- the UV pictures alone
def overlapping_halves() -> CheckPart:
    """The panel with its mirrored half mapped onto the first half's UV rectangle: the two
    islands cover the same texels (as mirrored halves of a model do)."""
    part = panel()
    uvs = np.array(part.uvs)
    right = np.unique(part.faces[part.geometry.island == 1])
    uvs[right, 0] -= 0.5  # u 0.55..0.95 -> 0.05..0.45, still mirrored
    return replace(part, uvs=uvs, normal_map=part.normal_map)


def result_with(status_0: str, status_1: str) -> CheckResult:
    rows = [Row(status_0, 0.0, island=0), Row(status_1, 1.0, island=1)]
    return CheckResult("handedness", "panel", FAIL, 1.0, "", "", 0.1, "", None, rows)


@pytest.mark.parametrize("statuses", [(PASS, FAIL), (FAIL, PASS)])
def test_where_islands_overlap_the_worst_status_shows(statuses):
    part = overlapping_halves()
    assert part.geometry.n_islands == 2
    (layout,) = uv_maps.group_layouts([part], [[result_with(*statuses)]])
    uv_maps.draw_layout(layout)
    rank = layout.layers["handedness"]
    fail = (np.abs(rank - uv_maps.srgb_float(uv_maps.STATUS_COLOURS[FAIL])) < 1e-6).all(-1)
    passed = (np.abs(rank - uv_maps.srgb_float(uv_maps.STATUS_COLOURS[PASS])) < 1e-6).all(-1)
    assert passed.sum() == 0  # the passing island lies under the failing one everywhere
    u0, u1, v0, v1 = 0.05, 0.45, 0.05, 0.45
    assert fail.mean() == pytest.approx((u1 - u0) * (v1 - v0), rel=0.06)  # less its border
    assert [f["island"] for f in layout.failing] == [statuses.index(FAIL)]


def test_label_texels_keeps_the_highest_label_and_matches_island_texels():
    from nmcompare.checks.asset.texel_raster import island_texels, label_texels

    part = panel()
    island = part.geometry.island
    (drawn,) = label_texels(part.uvs, part.faces, [island], 64, 32)
    assert np.array_equal(drawn, island_texels(part.uvs, part.faces, island, 64, 32))
    square = np.array([[0.1, 0.1], [0.9, 0.1], [0.9, 0.9], [0.1, 0.9]])
    faces = np.array([[0, 1, 2], [0, 2, 3], [0, 1, 2]])  # the third covers the first
    for labels in ([5, 1, 2], [2, 1, 5]):
        (got,) = label_texels(square, faces, [np.array(labels)], 16, 16)
        assert set(np.unique(got)) == {-1, 1, 5}  # label 2 lies under 5, whatever the order
        assert 0.3 < (got == 5).mean() < 0.35  # half of the 0.8 x 0.8 square


def test_an_information_row_takes_its_parts_verdict():
    rows = [Row("info", 1.2, island=0), Row("info", 1.3, island=1)]
    failed = CheckResult("encoding", "p", FAIL, 1.2, "", "", 0.1, "", None, rows)
    passed = replace(failed, status=PASS)
    assert uv_maps.island_status(failed, 2).tolist() == [uv_maps.RANK[FAIL]] * 2
    assert uv_maps.island_status(passed, 2).tolist() == [uv_maps.RANK[PASS]] * 2
    seam = CheckResult("seams", "p", FAIL, 20.0, "", "", 12.0, "", None,
                       [Row(FAIL, 20.0, pair=(1, 2))])  # fmt: skip
    assert uv_maps.island_status(seam, 4).tolist() == [0, 4, 4, 0]  # n/a, fail, fail, n/a


@pytest.mark.parametrize(
    ("size", "picture"),
    [((4096, 4096), (1024, 1024)), ((3000, 1500), (1000, 500)), ((128, 64), (512, 256))],
)
def test_picture_sizes_are_bounded(size, picture):
    w, h = size
    part = replace(panel(), normal_map=np.zeros((h, w, 3), np.float32))
    (layout,) = uv_maps.group_layouts([part], [[]])
    uv_maps.picture_grid(layout)
    assert (layout.width, layout.height) == picture


def test_box_filter_is_the_block_mean():
    rng = np.random.default_rng(3)
    image = rng.random((10, 7, 3), dtype=np.float32)
    small = uv_maps.box_filter(image, 3)
    padded = np.pad(image, ((0, 2), (0, 2), (0, 0)), mode="edge")
    expected = padded.reshape(4, 3, 3, 3, 3).mean(axis=(1, 3))
    assert small.dtype == np.float32 and np.allclose(small, expected, atol=1e-6)


if __name__ == "__main__":
    sys.exit(pytest.main([__file__, "-q"]))
