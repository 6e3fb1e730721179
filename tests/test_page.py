"""`nmcompare report`: the page built from real outputs, checked in Chromium (Playwright).

One module-scoped fixture renders, validates, benches (--quick, shrunk further) and
stress-tests a 32 x 32 textured cube, adds an `assets.jsonl` in issue 13's row format, and
builds the page once; one browser serves every test (Chromium's first start is slow).

Quantisation the pixel tests allow: the page holds half floats (the readout must equal
float16 of the EXR value exactly); the canvas holds 8-bit sRGB, so a displayed value is
known to within half an 8-bit step: the decoded bin must contain EXR x 2**stops.
"""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import numpy as np
import pytest
from conftest import CHROMIUM, NO_CHROMIUM, REPO, TEXTURES, scene_dict

from nmcompare.checks import bench
from nmcompare.cli import main
from nmcompare.io import exr
from nmcompare.present import page

ARTIFACTS = REPO / "test-artifacts" / "page"
SIZE = 32

pytestmark = pytest.mark.skipif(not CHROMIUM.exists(), reason=NO_CHROMIUM)


@pytest.fixture(scope="module")
def outputs(tmp_path_factory):
    """OUT with render, validate, bench, stress and assets.jsonl, and OUT/index.html."""
    import yaml

    root = tmp_path_factory.mktemp("page")
    camera = {**scene_dict()["camera"], "width": SIZE, "height": SIZE}
    scene = scene_dict(
        name="cube",
        camera=camera,
        objects=[
            {
                "mesh": "cube",
                "albedo": str(TEXTURES / "cube_diffuse.png"),
                "normal_map": str(TEXTURES / "cube_normal.png"),
                "tangents": "vertex",
            }
        ],
        lights=[
            {"type": "point", "position": [2.0, 3.0, 2.0], "intensity": [30.0, 30.0, 30.0]},
            {"type": "directional", "direction": [-1.0, -1.0, -0.5]},
        ],
        modes=["flat", "mitsuba", "tbn"],
    )
    path = root / "cube.yaml"
    path.write_text(yaml.safe_dump(scene, sort_keys=False))
    out = root / "out"
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(bench, "QUICK_MAX_SPP", 4)
        mp.setattr(bench, "QUICK_SIZE", SIZE)
        # The page shows no tangent timings: skip bench's 100k-triangle tangent step.
        no_tangents = {"seconds": {}, "triangles": 0, "angles": []}
        mp.setattr(bench, "tangent_costs", lambda repeat: no_tangents)
        assert main(["render", str(path), "--out", str(out)]) == 0
        assert main(["validate", str(path), "--out", str(out)]) == 0
        args = ["--modes", "flat,tbn", "--plans", "auto", "--cache", str(root / "cache")]
        assert main(["bench", str(path), "--out", str(out), "--quick", *args]) == 0
        assert main(["stress", "--quick", "--modes", "flat", "--out", str(out)]) == 0
        assert main(["furnace", "--quick", "--modes", "flat,tbn", "--out", str(out)]) == 0
    rows = [
        {"asset": "a/good.glb", "primitives": 2, "islands": 7, "verdict": "right",
         "failed": [], "renderers_off": [],
         "coverage": {"triangles_checked": 0.9875, "triangles_seen": 0.5, "islands_unseen": 1},
         "not_checked": [], "seconds": 1.5, "error": None},
        {"asset": "b/broken.obj", "primitives": 0, "islands": 0, "verdict": "error",
         "failed": [], "renderers_off": [], "coverage": None, "not_checked": [],
         "seconds": 0.01, "error": "b/broken.obj: not an OBJ file."},
    ]  # fmt: skip
    (out / "a__good_glb").mkdir()  # its per-asset outputs (issue 13's OUT/<asset-id>/)
    (out / "assets.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    assert main(["report", str(out)]) == 0
    return out


@pytest.fixture
def loaded(browser, outputs):
    """A fresh page on OUT/index.html, decoded and drawn; console errors and failed
    requests are collected in `problems`."""
    context = browser.new_context(viewport={"width": 1200, "height": 900})
    tab = context.new_page()
    problems: list[str] = []
    tab.on("console", lambda m: m.type == "error" and problems.append(f"console: {m.text}"))
    tab.on("pageerror", lambda e: problems.append(f"pageerror: {e}"))
    tab.on("requestfailed", lambda r: problems.append(f"failed: {r.url}"))
    tab.goto((outputs / "index.html").as_uri())
    tab.wait_for_function("document.body.dataset.ready", timeout=20_000)
    yield tab, problems
    context.close()


def radiance(out: Path, mode: str) -> np.ndarray:
    channels, _ = exr.read_layers(out / "cube.exr")
    return exr.stack(channels, mode, "RGB")


def canvas_pixels(tab, viewer: str) -> np.ndarray:
    data = tab.evaluate(
        """(id) => { const c = document.querySelector(`#${id} canvas.view`);
        return Array.from(c.getContext('2d').getImageData(0, 0, c.width, c.height).data); }""",
        viewer,
    )
    return np.array(data, np.uint8).reshape(SIZE, SIZE, 4)[..., :3]


def srgb8(v: np.ndarray) -> np.ndarray:
    """What page.js puts on the canvas for linear v (exposure already applied)."""
    v = np.clip(np.asarray(v, np.float64), 0.0, 1.0)
    c = np.where(v <= 0.0031308, 12.92 * v, 1.055 * v ** (1 / 2.4) - 0.055)
    return np.round(c * 255).astype(int)


def srgb_bin(k: int) -> tuple[float, float]:
    """The linear values an 8-bit sRGB code k stands for (half a step either side)."""

    def lin(c):
        c = min(max(c, 0.0), 1.0)
        return c / 12.92 if c <= 0.04045 else ((c + 0.055) / 1.055) ** 2.4

    return lin((k - 0.5) / 255), lin((k + 0.5) / 255)


def pixel_centre(tab, viewer: str, x: int, y: int) -> tuple[float, float]:
    canvas = tab.locator(f"#{viewer} canvas.view")
    canvas.scroll_into_view_if_needed()
    box = canvas.bounding_box()
    return box["x"] + (x + 0.5) * box["width"] / SIZE, box["y"] + (y + 0.5) * box["height"] / SIZE


def differing_pixel(a: np.ndarray, b: np.ndarray, columns) -> tuple[int, int]:
    """A pixel in `columns` whose 8-bit display differs most between a and b."""
    diff = np.abs(srgb8(a) - srgb8(b)).sum(-1)
    mask = np.zeros(diff.shape, bool)
    mask[:, columns] = True
    y, x = np.unravel_index(np.argmax(np.where(mask, diff, -1)), diff.shape)
    assert diff[y, x] > 10, "the test scene's modes should differ somewhere"
    return int(x), int(y)


VIEWER = "ab-cube"  # A = flat, B = tbn (the first and last mode)


def test_page_loads_without_errors_and_every_section_is_there(loaded, outputs):
    tab, problems = loaded
    ids = tab.eval_on_selector_all("section", "els => els.map(e => e.id)")
    assert ids == ["render-cube", "validate-cube", "bench", "stress", "furnace", "assets"]
    images = tab.eval_on_selector_all("img", "els => els.map(e => [e.src, e.naturalWidth])")
    assert len(images) == 5 and all(width > 0 for _, width in images), images  # 2 heat maps
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    for section in ["header", *ids]:
        shot = ARTIFACTS / f"{section}.png"
        tab.locator(f"#{section}").screenshot(path=str(shot))
        assert shot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert problems == []
    text = tab.inner_text("#header")
    assert "mitsuba 3.9.1" in text and "cube.yaml" in text and " cores" in text


def test_canvas_shows_the_exr_and_the_slider_moves_the_split(loaded, outputs):
    tab, problems = loaded
    a, b = radiance(outputs, "flat"), radiance(outputs, "tbn")
    half_a, half_b = a.astype(np.float16), b.astype(np.float16)
    before = canvas_pixels(tab, VIEWER)
    expected = np.concatenate([srgb8(half_a)[:, :16], srgb8(half_b)[:, 16:]], axis=1)
    assert np.abs(before.astype(int) - expected).max() <= 1  # split at the middle
    x, y = differing_pixel(a, b, slice(17, 28))
    tab.mouse.move(*pixel_centre(tab, VIEWER, 16, y))
    tab.mouse.down()
    tab.mouse.move(*pixel_centre(tab, VIEWER, 30, y), steps=4)
    tab.mouse.up()
    after = canvas_pixels(tab, VIEWER)
    assert np.abs(after[y, x].astype(int) - srgb8(half_a[y, x])).max() <= 1  # now A
    assert np.abs(before[y, x].astype(int) - after[y, x]).max() > 5
    assert float(tab.input_value(f"#{VIEWER} input.split")) > 0.9
    tab.select_option(f"#{VIEWER} select.sel-a", "mitsuba")  # any mode as A
    mitsuba = srgb8(radiance(outputs, "mitsuba").astype(np.float16))
    assert np.abs(mitsuba - srgb8(half_a))[:, :28].max() > 5  # so the check below can fail
    assert np.abs(canvas_pixels(tab, VIEWER)[:, :28].astype(int) - mitsuba[:, :28]).max() <= 1
    assert problems == []


def test_space_flips_a_and_b(loaded, outputs):
    tab, problems = loaded
    a, b = radiance(outputs, "flat"), radiance(outputs, "tbn")
    x, y = differing_pixel(a, b, slice(0, 15))
    tab.mouse.move(*pixel_centre(tab, VIEWER, x, y))  # makes this viewer the active one
    before = canvas_pixels(tab, VIEWER)
    tab.keyboard.press("Space")
    flipped = canvas_pixels(tab, VIEWER)
    assert np.abs(flipped[y, x].astype(int) - srgb8(b[y, x].astype(np.float16))).max() <= 1
    assert np.abs(before[y, x].astype(int) - flipped[y, x]).max() > 5
    tab.keyboard.press("Space")
    assert np.array_equal(canvas_pixels(tab, VIEWER), before)
    assert problems == []


def test_exposure_plus_one_stop_doubles_the_displayed_value(loaded, outputs):
    tab, problems = loaded
    a = radiance(outputs, "flat").astype(np.float16).astype(np.float64)
    left = a[:, :15, 0]  # red of A, left of the split
    y, x = np.argwhere((left > 0.05) & (left < 0.4))[0]
    value = a[y, x, 0]
    shown = {}
    for stops, presses in ((0, 0), (1, 2)):  # the range input steps by 0.5 stop
        for _ in range(presses):
            tab.press(f"#{VIEWER} input.exposure", "ArrowRight")
        assert tab.inner_text(f"#{VIEWER} output.stops") == f"+{stops}"
        k = int(canvas_pixels(tab, VIEWER)[y, x, 0])
        low, high = srgb_bin(k)
        assert low <= value * 2**stops <= high, (stops, k, value)
        shown[stops] = (low + high) / 2
    half_step = max(
        np.diff(srgb_bin(int(srgb8(value))))[0], np.diff(srgb_bin(int(srgb8(2 * value))))[0]
    )
    assert shown[1] / shown[0] == pytest.approx(2.0, rel=2 * half_step / value)
    assert problems == []


def test_readout_equals_the_exr_value(loaded, outputs):
    tab, problems = loaded
    a, b = radiance(outputs, "flat"), radiance(outputs, "tbn")
    for x, y in [differing_pixel(a, b, slice(0, 32)), (3, 29)]:
        tab.mouse.move(*pixel_centre(tab, VIEWER, x, y))
        readout = tab.locator(f"#{VIEWER} .readout")
        assert (int(readout.get_attribute("data-x")), int(readout.get_attribute("data-y"))) == (
            x,
            y,
        )
        shown_a = json.loads(readout.get_attribute("data-a"))
        shown_b = json.loads(readout.get_attribute("data-b"))
        assert shown_a == [float(v) for v in a[y, x].astype(np.float16)]
        assert shown_b == [float(v) for v in b[y, x].astype(np.float16)]
        assert np.allclose(shown_a, a[y, x], rtol=2**-11, atol=2**-24)
    assert problems == []


def sources(out: Path) -> dict:
    """Every JSON a table cell may come from, by its data-src name."""
    _, meta = exr.read_layers(out / "cube.validate.exr")
    _, header = exr.read_layers(out / "cube.exr")
    found = {
        "cube.validate.exr#report": json.loads(meta["report"]),
        "cube.exr#header": header,
        "bench.json": json.loads((out / "bench.json").read_text()),
        "stress.json": json.loads((out / "stress.json").read_text()),
        "furnace.json": json.loads((out / "furnace.json").read_text()),
    }
    for n, line in enumerate((out / "assets.jsonl").read_text().splitlines(), 1):
        found[f"assets.jsonl#{n}"] = json.loads(line)
    return found


def resolve(document, path: str):
    for part in path.split("/")[1:]:
        part = part.replace("~1", "/").replace("~0", "~")
        document = document[int(part)] if isinstance(document, list) else document[part]
    return document


def check_cell(found, src, path, value, text, mark, unit, step) -> None:
    """A figure's cell holds the JSON's value exactly and shows it: to 4 significant digits,
    or rounded to `step` (a whole percentage, seconds to a tenth) in its unit ("%": the
    value times 100, as the terminal prints shares)."""
    figure = float(resolve(found[src], path))
    assert float(value) == figure, (src, path)
    assert text.startswith(mark) and text.endswith(unit), (src, path, text)
    shown = float(text[len(mark) : len(text) - len(unit)])
    expected = 100 * figure if unit == "%" else figure
    if step:
        assert abs(shown - expected) <= step / 2 + 1e-9, (src, path, text)
    else:
        assert shown == pytest.approx(expected, rel=5e-4 + 1e-12, abs=1e-300), (src, path, text)


def test_every_figure_in_a_table_equals_its_json(loaded, outputs):
    tab, problems = loaded
    cells = tab.eval_on_selector_all(
        "[data-value]",
        "els => els.map(e => [e.dataset.src, e.dataset.path, e.dataset.value, e.textContent, "
        "e.dataset.mark || '', e.dataset.unit || '', Number(e.dataset.step || 0)])",
    )
    found = sources(outputs)
    by_source: dict[str, int] = {}
    for src, path, value, text, mark, unit, step in cells:
        check_cell(found, src, path, value, text, mark, unit, step)
        by_source[src] = by_source.get(src, 0) + 1
    data = found["bench.json"]
    bench_cells = 5 * len(data["references"])
    for _key, t in data["tables"].items():
        columns, grid = (
            (t["seconds"], t["errors"]) if "errors" in t else (t["targets"], t["seconds"])
        )
        bench_cells += len(columns) + sum(
            v is not None for cells in grid.values() for v, _ in cells
        )
    assert by_source["bench.json"] == bench_cells
    report = found["cube.validate.exr#report"]
    islands = sum(len(r["per_island"]) for r in report["modes"].values())
    shading = 3 if report["shading_check"] else 0
    assert by_source["cube.validate.exr#report"] == 7 * len(report["modes"]) + 6 * islands + shading
    assert by_source["cube.exr#header"] == 3  # render seconds per mode
    stress = found["stress.json"]
    figures = sum(
        r[k] is not None for c in stress["cases"] for r in c["results"] for k in page.STRESS_KEYS
    )
    assert by_source["stress.json"] == figures
    furnace = found["furnace.json"]["rows"]  # flat and tbn on the tilt and the brick map
    assert [r["label"] for r in furnace] == ["flat", "tbn", "tbn"]
    assert by_source["furnace.json"] == 5 * len(furnace)
    # islands, triangles checked, seconds; the broken asset: islands 0 and seconds
    assert by_source["assets.jsonl#1"] == 3 and by_source["assets.jsonl#2"] == 2
    assert "b/broken.obj: not an OBJ file." in tab.inner_text("#assets")
    links = tab.eval_on_selector_all("#assets a", "els => els.map(e => e.getAttribute('href'))")
    assert links == []  # a folder without an asset report has no page: never a folder listing
    assert problems == []


def test_validate_normals_are_an_ab_view_of_the_exr_layers(loaded, outputs):
    tab, problems = loaded
    channels, _ = exr.read_layers(outputs / "cube.validate.exr")
    raster = exr.stack(channels, "raster.normal", "XYZ")
    tab.mouse.move(*pixel_centre(tab, "abn-cube", 8, 16))
    readout = tab.locator("#abn-cube .readout")
    assert json.loads(readout.get_attribute("data-a")) == [
        float(v) for v in raster[16, 8].astype(np.float16)
    ]
    assert tab.input_value("#abn-cube select.sel-a") == "raster"
    options = tab.eval_on_selector_all(
        "#abn-cube select.sel-b option", "els => els.map(e => e.value)"
    )
    assert options == ["raster", "mitsuba", "tbn"]
    assert problems == []


# ---------------------------------------------------------------- without a browser
def noise_render(out: Path, modes, size: int, rng) -> None:
    channels = {}
    for mode in modes:
        for c in "RGB":
            channels[f"{mode}.{c}"] = rng.random((size, size), np.float32)
    exr.save(out / "cube.exr", channels, {"modes": ",".join(modes), "config_path": "cube.yaml"})


def test_page_size_for_the_default_scene_is_under_the_stated_limit(outputs, tmp_path):
    """scenes/cube.yaml's outputs at 512 x 512 with 4 modes, as noise that does not
    compress: an upper bound for any render of that size."""
    rng = np.random.default_rng(0)
    for name in (
        *("bench.json", "bench.png", "stress.json", "stress.png"),
        *("furnace.json", "furnace.png"),
    ):
        shutil.copy(outputs / name, tmp_path / name)
    noise_render(tmp_path, ["flat", "no_tangent", "mitsuba", "tbn"], 512, rng)
    _channels, meta = exr.read_layers(outputs / "cube.validate.exr")
    normals = {}
    for layer in ("raster", "mitsuba", "tbn"):
        for c in "XYZ":
            normals[f"{layer}.normal.{c}"] = rng.random((512, 512), np.float32) * 2 - 1
    exr.save(tmp_path / "cube.validate.exr", normals, meta)
    size = page.build(tmp_path).stat().st_size
    assert size < page.PAGE_LIMIT_BYTES, size
    html = (tmp_path / "index.html").read_text()
    assert html.count("box-filtered by 2 x 2 to 256 x 256 px") == 1


def test_downsample_is_a_box_filter_by_an_integer_factor():
    image = np.arange(6 * 4 * 1, dtype=np.float32).reshape(6, 4, 1)
    assert page.downsample_factor(600, 300) == 3 and page.downsample_factor(256, 100) == 1
    small = page.downsample(image, 2)
    assert small.shape == (3, 2, 1)
    assert small[0, 0, 0] == (0 + 1 + 4 + 5) / 4 and small[2, 1, 0] == (18 + 19 + 22 + 23) / 4
    odd = page.downsample(np.ones((5, 5, 3), np.float32), 2)
    assert odd.shape == (3, 3, 3) and np.all(odd == 1)  # the edge repeats, no dark border
    values = np.array([[[0.1, 1e5, np.nan]]], np.float32)
    back = page.unpack_half(page.pack_half(values), values.shape)
    assert back[0, 0, 0] == np.float16(0.1) and back[0, 0, 1] == 65504 and np.isnan(back[0, 0, 2])


def test_a_missing_kind_is_a_missing_section(outputs, tmp_path):
    shutil.copy(outputs / "bench.json", tmp_path / "bench.json")
    plain = {c: np.ones((4, 4), np.float32) for c in "RGB"}
    exr.save(tmp_path / "texture.exr", plain, {})  # an EXR that nmcompare did not write
    page.build(tmp_path)
    html = (tmp_path / "index.html").read_text()
    assert 'id="bench"' in html and 'id="render-' not in html and 'id="stress"' not in html
    assert "<img" not in html  # bench.png is not there: no broken image


@pytest.mark.parametrize(
    "name, content, message",
    [
        ("cube.exr", b"\x76\x2f\x31\x01garbage", "cube.exr is not a readable nmcompare output"),
        ("bench.json", b"{not json", "bench.json is not a readable nmcompare output"),
        ("stress.json", b'{"schema": 1}', "stress.json is not a readable nmcompare output"),
        ("assets.jsonl", b'{"asset": "x", "verdict": "right"}\n[1]\n', "assets.jsonl line 2"),
    ],
)
def test_a_corrupt_output_is_one_sentence_and_nothing_is_written(
    tmp_path, capsys, name, content, message
):
    (tmp_path / name).write_bytes(content)
    assert main(["report", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "index.html").exists()


def test_an_exr_too_large_for_memory_is_refused_from_its_header(
    outputs, tmp_path, capsys, monkeypatch
):
    from nmcompare.core import budget

    shutil.copy(outputs / "cube.exr", tmp_path / "cube.exr")
    channels = len(exr.read_layers(outputs / "cube.exr")[0])
    need = 8 * SIZE * SIZE * channels
    monkeypatch.setattr(budget, "available_bytes", lambda: need - 1)
    assert main(["report", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "cube.exr: reading its layers needs about" in err and len(err.splitlines()) == 1
    monkeypatch.setattr(budget, "available_bytes", lambda: need)
    assert main(["report", str(tmp_path)]) == 0


def test_an_empty_or_missing_folder_is_one_sentence(tmp_path, capsys):
    assert main(["report", str(tmp_path)]) == 2
    assert "holds no nmcompare outputs" in capsys.readouterr().err
    assert main(["report", str(tmp_path / "nope")]) == 2
    assert "is not a folder" in capsys.readouterr().err


def test_open_hands_the_file_url_to_the_browser(outputs, tmp_path, monkeypatch):
    import webbrowser

    shutil.copy(outputs / "stress.json", tmp_path / "stress.json")
    opened = []
    monkeypatch.setattr(webbrowser, "open", lambda url: opened.append(url) or True)
    assert main(["report", str(tmp_path), "--open"]) == 0
    assert opened == [(tmp_path / "index.html").resolve().as_uri()]


def test_the_page_files_are_package_data():
    """A non-editable install ships every file the package reads (pyproject's package-data):
    the page's template, script and style, and the packaged scenes, textures and meshes."""
    import tomllib

    globs = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"][
        "package-data"
    ]["nmcompare"]
    package = REPO / "nmcompare"
    shipped = {p for g in globs for p in package.glob(g)}
    files = {
        p
        for p in package.rglob("*")
        if p.is_file() and p.suffix not in (".py", ".pyc", ".c", ".so")
    }
    assert shipped == files
    names = {p.name for p in shipped}
    assert names >= {"index.html.j2", "page.js", "page.css", "cube.yaml", "cube_normal.png"}
    assert re.search(r"\bfetch\(|https?://", page.page_asset("page.js")) is None  # no network


def test_header_names_machine_versions_and_scene_of_each_result(loaded, outputs):
    """Render and validate EXRs record where they came from; the header shows it."""
    import importlib.metadata
    import os

    tab, _ = loaded
    for name in ("cube.exr", "cube.validate.exr"):
        _, meta = exr.read_layers(outputs / name)
        assert meta["config_path"] == "../cube.yaml", name
        assert meta["version.mitsuba"] == importlib.metadata.version("mitsuba"), name
        assert json.loads(meta["machine"])["cores"] == os.cpu_count(), name
    rows = tab.eval_on_selector_all(
        "table.results tbody tr", "els => els.map(e => e.innerText.split('\\t'))"
    )
    by_kind = {r[0].strip(): r for r in rows}
    mitsuba = f"mitsuba {importlib.metadata.version('mitsuba')}"
    for kind in ("render", "validate"):
        assert by_kind[kind][2].strip() == "../cube.yaml", by_kind[kind]
        assert mitsuba in by_kind[kind][3], by_kind[kind]
    assert f"{os.cpu_count()} cores" in tab.inner_text("header")


def test_an_interrupted_report_leaves_the_earlier_page(outputs, tmp_path, monkeypatch, capsys):
    """SIGINT while the page is staged (the outputs module's test hook): exit 130, one
    sentence naming DIR, the earlier index.html byte for byte, no temporary left."""
    from nmcompare.cli import main

    shutil.copy(outputs / "bench.json", tmp_path / "bench.json")
    assert main(["report", str(tmp_path)]) == 0
    earlier = (tmp_path / "index.html").read_bytes()
    monkeypatch.setenv("NMCOMPARE_TEST_SIGNAL_AT", "stage:index.html:SIGINT")
    assert main(["report", str(tmp_path)]) == 130
    err = capsys.readouterr().err
    assert f"interrupted; {tmp_path} was left as it was." in err and "Traceback" not in err
    assert (tmp_path / "index.html").read_bytes() == earlier
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bench.json", "index.html"]
