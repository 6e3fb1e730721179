"""White furnace: each mode's energy against its derived expected value (nmcompare.furnace)."""

from __future__ import annotations

import pytest

from nmcompare.furnace import cut_lobe_albedo, run_furnace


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
