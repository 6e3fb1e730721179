"""`tangent`: the file's TANGENT against the direction its UVs imply, and (information)
against MikkTSpace computed from the file's own positions, normals and UVs.

The UV direction at a corner is the face's dP/du made orthogonal to the corner's normal; the
supplied T is made orthogonal the same way (as every shader's Gram-Schmidt does). Their
angle, weighted by face area, gives each island's median and p95. A smooth tangent is an
average over the faces around a vertex, so it leaves each face's dP/du by a few degrees
where the UVs are distorted; a frame rotated by a quarter turn, swapped with the
bitangent, or pointing along -u leaves it by 90 or 180 degrees on most of the island.

Faces whose UV area has no sign in float32 have no dP/du and are skipped (production
files have such faces, and the vertices only they touch carry arbitrary tangents).
"""

from __future__ import annotations

import numpy as np

from .part import CheckPart, angle_deg, grouped_weighted_percentiles, project_unit
from .result import FAIL, INFO, NOT_APPLICABLE, PASS, CheckResult, Row, not_applicable, worst_status

NAME = "tangent"
MIKK_NAME = "mikktspace"
MEDIAN_TOLERANCE_DEG = 20.0
"""Area-weighted median angle between TANGENT and the UV direction an island may have.
Placeholder until calibrated on the Khronos models (see the module `nmcompare.asset_checks`)."""
P95_TOLERANCE_DEG = 45.0
"""Area-weighted p95 of the same angle: a frame rotated on a part of an island."""
QS = (50.0, 95.0)


def _stats(island, orientation, angle, weight, ok):
    ni = len(orientation)
    ci = np.repeat(island, 3)
    pct = grouped_weighted_percentiles(ci[ok], angle[ok], weight[ok], ni, QS)
    return pct


def check(part: CheckPart) -> CheckResult:
    g = part.geometry
    if g.supplied is None:
        return not_applicable(NAME, part.label, "the part has no TANGENT", "deg")
    t = g.terms
    n = g.corner_normals
    uv_dir, dir_ok = project_unit(np.repeat(t["dpdu"][:, None], 3, axis=1), n)
    tan = g.supplied[..., :3]
    has_t = np.any(tan != 0, axis=-1)
    ok = (t["uv_ok"] & t["geo_ok"])[:, None] & dir_ok
    angle = np.where(has_t, angle_deg(tan, uv_dir), 90.0)  # T along N: a quarter turn off
    weight = np.repeat(t["area"] / 3.0, 3)
    island, orientation = g.islands
    ni = g.n_islands
    okf = ok.ravel()
    pct = _stats(island, orientation, angle.ravel(), weight, okf)
    ci = np.repeat(island, 3)
    checked = np.bincount(ci[okf], minlength=ni)
    parallel = np.bincount(ci[okf & ~has_t.ravel()], minlength=ni)
    skipped = np.bincount(island[~(t["uv_ok"] & t["geo_ok"])], minlength=ni)
    rows = []
    for i in range(ni):
        median, p95 = (float(x) for x in pct[i])
        if not checked[i]:
            status = NOT_APPLICABLE
        elif median > MEDIAN_TOLERANCE_DEG or p95 > P95_TOLERANCE_DEG:
            status = FAIL
        else:
            status = PASS
        values = {
            "median_deg": None if np.isnan(median) else median,
            "p95_deg": None if np.isnan(p95) else p95,
            "corners_checked": int(checked[i]),
            "corners_tangent_along_normal": int(parallel[i]),
            "triangles_skipped_degenerate": int(skipped[i]),
        }
        figure = None if np.isnan(median) else median
        rows.append(Row(status, figure, island=i, mirrored=bool(orientation[i] < 0), values=values))
    failing = [r for r in rows if r.status == FAIL]
    measured = [r for r in rows if r.figure is not None]
    worst = max(measured, key=lambda r: r.figure, default=None)
    figure = worst.figure if worst else None
    if failing:
        w = max(failing, key=lambda r: r.figure)
        fix = (
            f"the TANGENT of island {w.island} of {part.label} is {w.figure:.0f} degrees "
            f"(median; p95 {w.values['p95_deg']:.0f}) from the UV direction dP/du"
            + (f", and {len(failing) - 1} more island(s) too" if len(failing) > 1 else "")
            + ": re-export with MikkTSpace tangents"
        )
        message = f"{len(failing)} island(s) have tangents rotated away from the UV gradient"
    else:
        fix = None
        message = "tangents follow the UV gradient on every island" + (
            f" (worst median {figure:.1f} degrees, island {worst.island})" if worst else ""
        )
    return CheckResult(
        NAME, part.label, worst_status(r.status for r in rows), figure, "deg",
        "largest per-island area-weighted median angle between TANGENT and dP/du",
        MEDIAN_TOLERANCE_DEG, message, fix, rows,
        values={"p95_tolerance_deg": P95_TOLERANCE_DEG},
    )  # fmt: skip


def check_mikktspace(part: CheckPart) -> CheckResult:
    """Information: the angle between the file's tangent frame and MikkTSpace's, per island.

    The figure is the tangent-frame angle, the larger of the T and B angles (B = w N x T,
    so a w that differs from MikkTSpace's makes it about 180 degrees): an engine that ignores
    TANGENT and recomputes MikkTSpace rotates the mapped normal's tangential part by up to
    this angle (the mapped normal itself moves by at most this angle times its tilt).
    """
    g = part.geometry
    if g.supplied is None:
        return not_applicable(MIKK_NAME, part.label, "the part has no TANGENT", "deg")
    n = g.corner_normals
    s, m = g.supplied, g.mikktspace
    b_s = s[..., 3:] * np.cross(n, s[..., :3])
    b_m = m[..., 3:] * np.cross(n, m[..., :3])
    has_t = np.any(s[..., :3] != 0, axis=-1)
    t_angle = np.where(has_t, angle_deg(s[..., :3], m[..., :3]), 90.0)
    b_angle = np.where(has_t, angle_deg(b_s, b_m), 90.0)
    frame = np.maximum(t_angle, b_angle).ravel()
    t = g.terms
    island, orientation = g.islands
    ni = g.n_islands
    ok = np.repeat(t["uv_ok"] & t["geo_ok"], 3)
    weight = np.repeat(t["area"] / 3.0, 3)
    pct = _stats(island, orientation, frame, weight, ok)
    tpct = _stats(island, orientation, t_angle.ravel(), weight, ok)
    ci = np.repeat(island, 3)
    w_differs = np.bincount(ci[ok & (s[..., 3] != m[..., 3]).ravel()], minlength=ni)
    rows = []
    for i in range(ni):
        median, p95 = pct[i]
        if np.isnan(median):
            rows.append(Row(NOT_APPLICABLE, None, island=i, mirrored=bool(orientation[i] < 0)))
            continue
        rows.append(
            Row(
                INFO,
                float(p95),
                island=i,
                mirrored=bool(orientation[i] < 0),
                values={
                    "frame_median_deg": float(median),
                    "frame_p95_deg": float(p95),
                    "tangent_median_deg": float(tpct[i][0]),
                    "tangent_p95_deg": float(tpct[i][1]),
                    "corners_w_differs": int(w_differs[i]),
                },
            )
        )
    measured = [r for r in rows if r.figure is not None]
    worst = max(measured, key=lambda r: r.figure, default=None)
    figure = worst.figure if worst else None
    message = (
        f"an engine that recomputes MikkTSpace would shade island {worst.island} with a frame "
        f"{worst.figure:.1f} degrees (p95) from the file's"
        if worst
        else "no island has faces with a UV direction"
    )
    fix = None
    if worst is not None and worst.figure > 1.0:
        fix = (
            f"engines that ignore TANGENT and recompute MikkTSpace shade island {worst.island} "
            f"of {part.label} with a frame up to {worst.figure:.0f} degrees off (p95); export "
            "MikkTSpace tangents if those engines matter"
        )
    return CheckResult(
        MIKK_NAME, part.label, INFO if measured else NOT_APPLICABLE, figure, "deg",
        "largest per-island area-weighted p95 of the tangent-frame angle (max of the T and "
        "B angles) between TANGENT and MikkTSpace", None, message, fix, rows,
    )  # fmt: skip
