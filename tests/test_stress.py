"""`nmcompare stress`: the quick suite stays finite, the figures are measured right, and a
NaN anywhere makes the command fail."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from nmcompare import cli
from nmcompare.checks import stress
from nmcompare.core.errors import UserError
from nmcompare.data import ROOT as DATA
from nmcompare.scene.prepare import prepare_objects

HARD = sorted(p.stem for p in (DATA / "scenes" / "hard").glob("*.yaml"))


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    out = tmp_path_factory.mktemp("stress")
    code = cli.main(["stress", "--quick", "--out", str(out)])
    return code, json.loads((out / "stress.json").read_text()), out


def test_quick_suite_is_finite_and_non_negative(quick):
    code, report, _ = quick
    assert code == 0 and report["ok"] and report["problems"] == []
    rendered = [c for c in report["cases"] if c["refused"] is None]
    assert len(rendered) >= 15
    for case in rendered:
        assert [r["mode"] for r in case["results"]] == report["modes"], case["name"]
        for r in case["results"]:
            assert r["nan"] == r["inf"] == r["negative"] == 0, (case["name"], r)
            assert math.isfinite(r["max"]) and r["max"] >= 0


def test_quick_suite_covers_the_cases(quick):
    _, report, _ = quick
    names = [c["name"] for c in report["cases"]]
    assert [n for n in names if n.startswith("grazing")] == [
        f"grazing {t:g}°" for t in stress.GRAZING_QUICK
    ]
    assert [n.removeprefix("hard/") for n in names if n.startswith("hard/")] == HARD
    for name in ("slope x50", "horizon texels", "away from viewer", "8-bit 128", "texels below"):
        assert name in names
    assert "long 4096 spp" not in names  # not in --quick
    assert report["modes"] == ["flat", "no_tangent", "mitsuba", "tbn", "microfacet"]


def test_light_1e30_renders_finite_and_1e31_is_refused(quick):
    _, report, _ = quick
    cases = {c["name"]: c for c in report["cases"]}
    huge = cases["light 1e30"]
    assert huge["refused"] is None
    assert all(1e29 < r["max"] < 3.4e38 for r in huge["results"])
    refused = cases["light 1e31"]
    assert refused["results"] == [] and "at most 1e30" in refused["refused"]


def test_quick_suite_stays_under_the_bound(quick):
    """The bound holds per sample for every mode but microfacet (module docstring)."""
    _, report, _ = quick
    for case in report["cases"]:
        for r in case["results"]:
            if r["mode"] != "microfacet" and r["max_over_bound"] is not None:
                assert r["max_over_bound"] <= 1.0 + 1e-4, (case["name"], r)


def test_json_schema(quick):
    _, report, _ = quick
    assert set(report) == {"schema", "quick", "modes", "seconds", "ok", "problems", "cases"}
    assert report["schema"] == stress.SCHEMA_VERSION and report["quick"] is True
    keys = {"mode", "nan", "inf", "negative", "lit_pixels", "fringe", "max", "bound"}
    keys |= {"max_over_bound", "seconds", "same_as"}
    for case in report["cases"]:
        assert set(case) == {"name", "description", "refused", "plan", "results"}
        for r in case["results"]:
            assert set(r) == keys
            assert r["fringe"] is None or 0 <= r["fringe"] <= 1


def test_contact_sheet_has_a_row_per_case_and_a_column_per_mode(quick):
    _, report, out = quick
    with Image.open(out / "stress.png") as sheet:
        assert sheet.size == stress.sheet_size(len(report["cases"]), len(report["modes"]))
    w1, h1 = stress.sheet_size(1, 1)
    w2, h2 = stress.sheet_size(2, 3)
    assert w2 - w1 == 2 * (h2 - h1) > 0  # each row and column adds one tile and a gap


def test_measure_counts_bad_pixels_and_fringes():
    radiance = np.full((4, 4, 3), 0.5, np.float32)
    radiance[0, 0, 1] = np.nan
    radiance[0, 1] = np.inf
    radiance[1, 0, 2] = -1e-9
    radiance[2, :2] = 0.0  # two black pixels
    lit = np.zeros((4, 4), bool)
    lit[2:] = True  # 8 lit pixels, 2 of them black
    f = stress.measure("tbn", radiance, lit, bound=1.0)
    assert (f.nan, f.inf, f.negative, f.lit_pixels) == (1, 1, 1, 8)
    assert f.fringe == pytest.approx(2 / 8) and f.max == 0.5 and f.max_over_bound == 0.5
    assert f.bad
    clean = stress.measure("flat", np.zeros((2, 2, 3)), np.zeros((2, 2), bool), None)
    assert not clean.bad and clean.fringe is None and clean.max_over_bound is None


def test_a_nan_makes_stress_exit_1(tmp_path, monkeypatch):
    """A NaN injected into one mode's radiance: exit 1, counted, named in problems."""
    original_cases, original_render = stress.build_cases, stress.render_case
    monkeypatch.setattr(
        stress, "build_cases", lambda quick, folder: original_cases(quick, folder)[:1]
    )

    def poisoned(case, modes):
        result = original_render(case, modes)
        result.modes["tbn"].radiance[3, 5, 0] = np.nan
        return result

    monkeypatch.setattr(stress, "render_case", poisoned)
    code = cli.main(["stress", "--quick", "--out", str(tmp_path), "--modes", "flat,tbn"])
    report = json.loads((tmp_path / "stress.json").read_text())
    assert code == 1 and not report["ok"]
    (case,) = report["cases"]
    assert [r["nan"] for r in case["results"]] == [0, 1]
    assert report["problems"] == [f"{case['name']}/tbn: 1 nan px"]


def test_bound_on_the_cube():
    """A point light 2 above the top face's centre, a directional light straight down,
    environment 0.1: E_geo = I h / r^3 = I / 4 (and 1), E_perp the same here."""
    from nmcompare.scene.config import parse_config

    scene = stress._scene("b", 8, 1, lights=[
        {"type": "point", "position": [0.0, 3.0, 0.0], "intensity": [8.0, 8.0, 8.0]},
        {"type": "directional", "direction": [0.0, -1.0, 0.0], "irradiance": [1.0, 1.0, 1.0]},
        {"type": "constant", "radiance": [0.1, 0.1, 0.1]}])  # fmt: skip
    config = parse_config(__import__("yaml").safe_dump(scene))
    objects = prepare_objects(config)
    e_geo, e_perp, env = stress.light_irradiance(config, objects)
    assert (e_geo, env) == pytest.approx((2.0 + 1.0, 0.1))
    # The light is behind every other face's plane (h = -1 for the sides): they get none.
    assert e_perp == pytest.approx(3.0)
    assert stress.bound("flat", config, objects, True) == pytest.approx(
        0.8 / math.pi * 3.0 + 2 * 0.8 * 0.1
    )
    assert stress.bound("flat", config, objects, False) == pytest.approx(
        (0.8 / math.pi * 3.0 + 2 * 0.8 * 0.1) / 0.2
    )


def test_compare_means_has_teeth():
    rng = np.random.default_rng(1)
    truth = rng.uniform(0, 1, (64, 64, 3))
    a, b = (truth + rng.normal(0, 0.3, truth.shape) for _ in range(2))
    long = truth + rng.normal(0, 0.3 / 8, truth.shape)  # 64x the samples
    assert abs(stress.compare_means(long, a, b, 64.0)[2]) < 4
    assert abs(stress.compare_means(long + 0.01, a, b, 64.0)[2]) > 4


def test_long_accumulation_check_on_a_small_image():
    """The long case's path (render, two short runs with other seeds, z-test), small."""
    from nmcompare.rendering.renderer import render

    with_long = [c for c in stress.build_cases(False, Path("/tmp")) if c.long]
    assert len(with_long) == 1 and with_long[0].config.scene.camera.width == 1024
    assert with_long[0].config.scene.render.spp == 4096
    case = with_long[0]
    case.config.scene.camera.width = case.config.scene.camera.height = 16
    case.config.scene.render.spp = 64
    rendered = render(case.config, ["flat", "tbn"], 64)
    figures = stress.long_check(case, ["flat", "tbn"], rendered)
    assert figures.pop("problems") == []
    for mode, f in figures.items():
        assert f["short_spp"] == 1 and abs(f["z"]) < stress.MEAN_Z, mode


def test_nan_texels_and_zero_vectors_keep_their_errors(tmp_path):
    from nmcompare.io import exr
    from nmcompare.scene.config import parse_config

    texels = np.full((4, 4, 3), 0.5, np.float32)
    texels[..., 2] = 1.0
    texels[1, 2, 0] = np.nan
    path = tmp_path / "nan.exr"
    exr.save(path, {c: texels[..., k] for k, c in enumerate("RGB")}, {})
    for normal_map, message in ((str(path), "NaN or Inf texels"), ([0.5, 0.5, 0.5], "zero vector")):
        scene = stress._scene("bad", 8, 1, objects=[{"mesh": "cube", "normal_map": normal_map}])
        config = parse_config(__import__("yaml").safe_dump(scene), tmp_path / "bad.yaml")
        with pytest.raises(UserError, match=message):
            prepare_objects(config)


def test_modes_option():
    assert stress.select_modes("tbn, flat", True) == ["tbn", "flat"]
    for text, message in (("tbn,tbn", "twice"), ("bump", "unknown mode"), (" , ", "empty")):
        with pytest.raises(UserError, match=message):
            stress.select_modes(text, False)
