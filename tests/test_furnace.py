"""White furnace: each mode's energy against its derived value (nmcompare.checks.furnace)."""

from __future__ import annotations

import pytest

from nmcompare.checks.furnace import cut_lobe_albedo, run_furnace


def test_cut_lobe_albedo_is_one_plus_cos_over_two():
    for cos in (1.0, 0.8, 0.5, 0.1):
        assert abs(cut_lobe_albedo(cos) - (1 + cos) / 2) < 2e-3


@pytest.mark.parametrize(
    ("mode", "shadowing"),
    [("flat", False), ("microfacet", False), ("tbn", False), ("mitsuba", False), ("mitsuba", True)],
)
def test_furnace_matches_the_derived_value(mode, shadowing):
    """Constant 60-degree tilt: flat and microfacet give 1; tbn and mitsuba their cut lobe
    (with the policy's normal per pixel), overall and per face, within 3 standard errors."""
    figures, _ = run_furnace(mode, "tilt", seeds=6, width=48, spp=16, shadowing=shadowing)
    assert len(figures.faces) == 3
    for mean, se, expected in [
        (figures.mean, figures.se, figures.expected),
        *figures.faces.values(),
    ]:
        assert abs(mean - expected) <= max(3 * se, 1e-6), (figures.faces, figures.mean)
    if mode in ("flat", "microfacet"):
        assert figures.minimum == figures.maximum == 1.0
    else:
        assert figures.mean < 0.8  # the energy the cut lobe loses


MICROFACET_STRATEGIES = [
    ("brick", "furnace", 8),
    *(
        (case, how, spp)
        for case in ("tilt", "brick")
        for how, spp in (("light", 128), ("auto", 8), ("mis", 8), ("full", 8))
    ),
]


@pytest.mark.parametrize(("case", "integrator", "spp"), MICROFACET_STRATEGIES)
def test_microfacet_furnace_is_one_under_every_strategy(case, integrator, spp):
    """microfacet with albedo 1 keeps all energy whether light arrives by BSDF sampling,
    by light sampling alone (`bsdf.eval` over the environment's pdf), by MIS in the convex
    integrator and in --plan full (Mitsuba's path), and under --plan auto, whose closed form
    (a Lambertian of albedo rho_eff) is exact: 1 within 3 standard
    errors of at most 1e-3 (16 seeds, 64 px); each face within the Student-t bound,
    Sidak-corrected over the three faces at 1e-3."""
    from scipy import stats

    figures, _ = run_furnace("microfacet", case, seeds=16, width=64, spp=spp, integrator=integrator)
    assert abs(figures.mean - 1.0) <= max(3 * figures.se, 1e-6), (figures.mean, figures.se)
    assert figures.se <= 1e-3
    if integrator == "auto":  # the plan's closed form: L rho_eff, no variance
        assert figures.se == 0 and figures.minimum == figures.maximum
    elif integrator != "furnace":
        assert figures.se > 0  # a stochastic estimate, not the BSDF weight alone
    t = stats.t.ppf(1 - (1 - (1 - 1e-3) ** (1 / 3)) / 2, 15)
    assert len(figures.faces) == 3
    for mean, se, expected in figures.faces.values():
        assert abs(mean - expected) <= max(t * se, 1e-6), figures.faces


def test_furnace_command_writes_its_table_and_images(tmp_path):
    """`nmcompare furnace`: flat keeps every bit of energy, tbn's tilt holds its derived
    value within the stated Student-t bound, the brick row is shown but not checked."""
    import json

    from PIL import Image

    from nmcompare.cli import main

    out = tmp_path / "out"
    assert main(["furnace", "--quick", "--modes", "flat,tbn", "--out", str(out)]) == 0
    data = json.loads((out / "furnace.json").read_text())
    rows = {(r["case"], r["label"]): r for r in data["rows"]}
    assert list(rows) == [("tilt", "flat"), ("tilt", "tbn"), ("brick", "tbn")]
    flat, tbn, brick = rows.values()
    assert flat["mean"] == flat["expected"] == 1.0 and flat["se"] == 0.0
    assert 0.6 < tbn["mean"] < 0.85  # the cut lobe loses energy
    assert abs(tbn["mean"] - tbn["expected"]) <= data["t"] * tbn["se"]
    assert 4.0 < data["t"] < 6.0  # 15 degrees of freedom, Sidak over the 2 checked rows
    assert flat["checked"] and tbn["checked"] and not brick["checked"]
    assert data["ok"] and data["problems"] == []
    width, height = Image.open(out / "furnace.png").size
    assert width > 300 and height > 200


def test_furnace_command_has_microfacet_rows_for_every_strategy(tmp_path):
    """`nmcompare furnace --modes microfacet`: BSDF sampling, light sampling and MIS under
    both plans, on both maps, every row checked against 1 and passing."""
    import json

    from nmcompare.cli import main

    out = tmp_path / "out"
    assert main(["furnace", "--quick", "--modes", "microfacet", "--out", str(out)]) == 0
    data = json.loads((out / "furnace.json").read_text())
    labels = [(r["case"], r["label"]) for r in data["rows"]]
    strategies = ("", " via light sampling", " via plan auto", " via MIS (convex integrator)",
                  " via plan full (path, MIS)")  # fmt: skip
    assert labels == [(c, f"microfacet{s}") for c in ("tilt", "brick") for s in strategies]
    assert all(r["checked"] and r["expected"] == 1.0 for r in data["rows"])
    assert data["ok"], data["problems"]
    light = [r for r in data["rows"] if r["integrator"] == "light"]
    assert all(r["spp"] == 16 * data["settings"]["spp"] and r["se"] > 0 for r in light)


def test_furnace_check_fails_a_row_off_its_derived_value():
    """The check has teeth: one checked row, 15 degrees of freedom: the bound is 4.07
    standard errors, so 4 s.e. off passes and 5 s.e. off fails."""
    import numpy as np

    from nmcompare.checks.furnace import FurnaceFigures, FurnaceReport, FurnaceRow

    settings = {"width": 32, "spp": 4, "seeds": 16}
    row = FurnaceRow("tilt", "tbn")

    def report(mean):
        figures = FurnaceFigures("tbn", "tilt", mean, 0.01, 0.5, 1.0, 0.79)
        return FurnaceReport(True, settings, [(row, figures, np.zeros((2, 2)))], 1.0)

    assert report(0.79 + 0.04).failures() == []
    (problem,) = report(0.79 + 0.05).failures()
    assert "tilt tbn" in problem and "0.7900 is derived" in problem


def test_furnace_refuses_a_mode_it_has_no_row_for(tmp_path, capsys):
    from nmcompare.cli import main

    out = tmp_path / "out"
    assert main(["furnace", "--modes", "displaced", "--out", str(out)]) == 2
    assert "unknown mode 'displaced' (for furnace)" in capsys.readouterr().err
    assert main(["furnace", "--modes", "tbn,tbn", "--out", str(out)]) == 2
    assert "--modes lists 'tbn' twice (for furnace)" in capsys.readouterr().err
    assert not out.exists()
