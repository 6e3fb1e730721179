"""`handedness`: the file's TANGENT w against the handedness its geometry and UVs imply.

Per face corner the expected w is sign(dot(cross(N, dP/du), dP/dv)); since dP/du x dP/dv =
(e1 x e2) / uv_area, that is sign(N . (e1 x e2)) * sign(uv_area): MikkTSpace's UV-area sign
wherever the vertex normal agrees with the winding. Where it does not (N . Ng <= 0: a flipped
normal, a fold), the two definitions differ and a baker following MikkTSpace bakes with the
UV-area sign, so such corners have no expected w: skipped and counted. Faces whose UV area
or geometric area has no sign in float32 (zero or rounding-sized) are skipped and counted.
A triangle contradicts when any of its checked corners carries the other w: a shader reads
that corner's green channel upside down.
"""

from __future__ import annotations

import numpy as np

from nmcompare.checks.asset.part import CheckPart
from nmcompare.checks.asset.result import (
    FAIL,
    NOT_APPLICABLE,
    PASS,
    CheckResult,
    Row,
    not_applicable,
    worst_status,
)

NAME = "handedness"
MAX_AREA_SHARE = 0.001
"""Largest share of a part's checked surface (world area) whose triangles may contradict
the UV winding. Every contradicting triangle is one a shader renders with its green channel
inverted (at the corners with the wrong w), so the count is always reported; the share
decides. Measured on the Khronos glTF samples with TANGENT: 0 contradicting triangles on
Avocado, BoomBox, Lantern, NormalTangentMirrorTest, WaterBottle and five of FlightHelmet's
six parts; 9 of 24,177 on FlightHelmet's meshes[1] (0.029% of its area: scattered
corners whose w differs from their neighbours', islands of 1-2 triangles among them). A
lost or negated w covers whole islands: tens of percent."""


def check(part: CheckPart) -> CheckResult:
    g = part.geometry
    if g.supplied is None:
        return not_applicable(NAME, part.label, "the part has no TANGENT", "triangles")
    t = g.terms
    n = g.corner_normals  # (F, 3, 3)
    facing = np.einsum("fci,fi->fc", n, t["ng"]) > 0  # corner normal agrees with winding
    expected = np.where(t["uv_area"] < 0, -1.0, 1.0)[:, None]
    face_ok = t["uv_ok"] & t["geo_ok"]
    checked = face_ok[:, None] & facing  # (F, 3)
    wrong_corner = checked & (g.supplied[..., 3] != expected)
    wrong = wrong_corner.any(axis=1)
    any_checked = checked.any(axis=1)
    island, orientation = g.islands
    ni = g.n_islands
    area = t["area"]
    checked_area = float(area[any_checked].sum())
    wrong_area = np.bincount(island[wrong], area[wrong], minlength=ni)
    limit = MAX_AREA_SHARE * checked_area  # the part's own tolerance, in area

    def per_island(mask):
        return np.bincount(island[mask], minlength=ni)

    counts = {
        "triangles": np.bincount(island, minlength=ni),
        "checked": per_island(any_checked),
        "contradicting": per_island(wrong),
        "skipped_degenerate": per_island(~face_ok),
        "skipped_against_winding": per_island(face_ok & ~any_checked),
        "corners_contradicting": np.bincount(
            np.repeat(island, 3)[wrong_corner.ravel()], minlength=ni
        ),
    }
    part_fails = wrong_area.sum() > limit
    rows = []
    for i in range(ni):
        bad = int(counts["contradicting"][i])
        status = FAIL if part_fails and bad else PASS
        if not counts["checked"][i]:
            status = NOT_APPLICABLE  # every triangle skipped: nothing to hold w to
        values = {k: int(v[i]) for k, v in counts.items()}
        values["area_share_of_part"] = float(wrong_area[i] / max(checked_area, 1e-300))
        rows.append(
            Row(status, float(bad), island=i, mirrored=bool(orientation[i] < 0), values=values)
        )
    total = int(wrong.sum())
    failing = [r for r in rows if r.status == FAIL]
    totals = {k: int(v.sum()) for k, v in counts.items()}
    share = float(wrong_area.sum() / max(checked_area, 1e-300))
    totals["area_share"] = share
    if failing:
        worst = max(failing, key=lambda r: r.figure)
        where = (
            f"island {worst.island}"
            if len(failing) == 1
            else f"{len(failing)} islands (most on island {worst.island}: {int(worst.figure)})"
        )
        fix = (
            f"the TANGENT w of {total} triangle(s) on {where} of {part.label} contradicts "
            "their UV winding: re-export with MikkTSpace tangents"
        )
        message = (
            f"{total} of {totals['checked']} checked triangles have the wrong handedness "
            f"({100 * share:.3f}% of the area)"
        )
    else:
        fix = None
        agreed = (
            f"w agrees with the UV winding on all {totals['checked']} checked triangles"
            if not total
            else f"{total} of {totals['checked']} checked triangles contradict the UV winding "
            f"({100 * share:.3f}% of the area, within {100 * MAX_AREA_SHARE:g}%)"
        )
        message = agreed + (
            f" ({totals['skipped_degenerate']} skipped: zero UV or geometric area; "
            f"{totals['skipped_against_winding']}: normals against the winding)"
        )
    return CheckResult(
        NAME, part.label, worst_status(r.status for r in rows), 100 * share, "% of area",
        "share of the part's checked area whose triangles' w contradicts the UV winding",
        100 * MAX_AREA_SHARE, message,
        fix, rows, values=totals,
    )  # fmt: skip
