"""`tangent`: the file's TANGENT against the direction its UVs imply, and (information)
against MikkTSpace computed from the file's own positions, normals and UVs.

The UV direction at a corner is the face's dP/du made orthogonal to the corner's normal; the
supplied T is made orthogonal the same way (as every shader's Gram-Schmidt does). The signed
angle from the one to the other about N, averaged over the island as unit vectors weighted
by face area (a circular mean), is the island's turn. A smooth tangent is an average over
the faces around a vertex, so it leaves each face's dP/du by a few degrees both ways where
the UVs are distorted (on long fan triangles by 30 degrees or more) and the turn stays near
0; a frame rotated by a quarter turn or pointing along -u turns by 90 or 180 degrees. The
unsigned angle's area-weighted median and p95 are reported beside it.

Faces whose UV area has no sign in float32 have no dP/du and are skipped (production
files have such faces, and the vertices only they touch carry arbitrary tangents).
"""

from __future__ import annotations

import numpy as np

from nmcompare.checks.asset.part import CheckPart, angle_percentiles, project_unit
from nmcompare.checks.asset.result import (
    FAIL,
    INFO,
    NOT_APPLICABLE,
    PASS,
    UNDECIDED,
    CheckResult,
    Row,
    not_applicable,
    worst_status,
)

NAME = "tangent"
MIKK_NAME = "mikktspace"
ROTATION_TOLERANCE_DEG = 20.0
"""Largest mean turn of an island's tangents about the normal away from the UV direction
(area-weighted circular mean of the signed corner angles). Measured on the Khronos glTF
samples with TANGENT (Avocado, BoomBox, FlightHelmet, Lantern, NormalTangentMirrorTest,
WaterBottle: 499 islands): at most 12.3 degrees (Lantern, islands of long fan triangles
whose TANGENT equals MikkTSpace's; their unsigned area-weighted median is 29.6 degrees, which
is why the median is not the criterion), below 6.4 on every other island. T rotated 90
degrees about N turns by 90, T along -u by 180."""
MAX_UV_DIRECTION_NOISE_DEG = 1.0
"""Faces whose dP/du direction float32 rounding of their UVs can move by more than this
are skipped: slivers in UV space (FlightHelmet has one 24 texels long and 0.003 wide, whose
dP/du is known to about 17 degrees) have no UV direction to hold a tangent to."""
MIN_ISLAND_TRIANGLES = 3
"""Checked triangles an island needs to fail: one or two triangles of their own (Draco's UV
quantisation makes them on WaterBottle, 89 degrees from their neighbours' average tangent)
say nothing about the file's frame; they are `undecided`."""
QS = (50.0, 95.0)


def _stats(island, orientation, angle, weight, ok):
    ni = len(orientation)
    ci = np.repeat(island, 3)
    pct = angle_percentiles(ci[ok], angle[ok], weight[ok], ni, QS)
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
    well_posed = np.degrees(t["uv_direction_noise"]) <= MAX_UV_DIRECTION_NOISE_DEG
    good = t["uv_ok"] & t["geo_ok"] & well_posed
    ok = (good[:, None] & dir_ok).ravel()
    # Signed rotation of T from the UV direction about N; T along N counts as a quarter turn.
    cos = np.einsum("fci,fci->fc", uv_dir, tan)
    sin = np.einsum("fci,fci->fc", n, np.cross(uv_dir, tan))
    cos, sin = np.where(has_t, cos, 0.0).ravel(), np.where(has_t, sin, 1.0).ravel()
    angle = np.degrees(np.arctan2(np.abs(sin), cos))
    weight = np.repeat(t["area"] / 3.0, 3)
    island, orientation = g.islands
    ni = g.n_islands
    ci = np.repeat(island, 3)
    pct = _stats(island, orientation, angle, weight, ok)
    w_ok = np.where(ok, weight, 0.0)
    c_sum = np.bincount(ci, w_ok * cos, minlength=ni)
    s_sum = np.bincount(ci, w_ok * sin, minlength=ni)
    w_sum = np.bincount(ci, w_ok, minlength=ni)
    rotation = np.degrees(np.arctan2(s_sum, c_sum))
    consistency = np.hypot(c_sum, s_sum) / np.maximum(w_sum, 1e-300)
    checked = np.bincount(ci[ok], minlength=ni)
    parallel = np.bincount(ci[ok & ~has_t.ravel()], minlength=ni)
    skipped = np.bincount(island[~good], minlength=ni)
    rows = []
    for i in range(ni):
        if not checked[i]:
            rows.append(
                Row(
                    NOT_APPLICABLE,
                    None,
                    island=i,
                    mirrored=bool(orientation[i] < 0),
                    values={"triangles_skipped_degenerate": int(skipped[i])},
                )
            )
            continue
        turn = float(rotation[i])
        status = FAIL if abs(turn) > ROTATION_TOLERANCE_DEG else PASS
        if status == FAIL and checked[i] < 3 * MIN_ISLAND_TRIANGLES:
            status = UNDECIDED
        values = {
            "rotation_deg": turn,
            "consistency": float(consistency[i]),
            "median_deg": float(pct[i, 0]),
            "p95_deg": float(pct[i, 1]),
            "corners_checked": int(checked[i]),
            "corners_tangent_along_normal": int(parallel[i]),
            "triangles_skipped_degenerate": int(skipped[i]),
        }
        rows.append(Row(status, abs(turn), island=i, mirrored=bool(orientation[i] < 0),
                        values=values))  # fmt: skip
    failing = [r for r in rows if r.status == FAIL]
    measured = [r for r in rows if r.figure is not None]
    worst = max(measured, key=lambda r: r.figure, default=None)
    figure = worst.figure if worst else None
    if failing:
        w = max(failing, key=lambda r: r.figure)
        fix = (
            f"the TANGENT of island {w.island} of {part.label} is turned {w.figure:.0f} degrees "
            f"about the normal from the UV direction dP/du"
            + (f", and {len(failing) - 1} more island(s) too" if len(failing) > 1 else "")
            + ": re-export with MikkTSpace tangents"
        )
        message = f"{len(failing)} island(s) have tangents rotated away from the UV gradient"
    else:
        fix = None
        message = "tangents follow the UV gradient on every island" + (
            f" (largest mean turn {figure:.1f} degrees, island {worst.island})" if worst else ""
        )
    return CheckResult(
        NAME, part.label, worst_status(r.status for r in rows), figure, "deg",
        "largest per-island area-weighted mean turn of TANGENT from dP/du about the normal",
        ROTATION_TOLERANCE_DEG, message, fix, rows,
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
    s, m = g.supplied, g.mikktspace
    has_t = np.any(s[..., :3] != 0, axis=-1)
    cos = np.clip(np.einsum("fci,fci->fc", s[..., :3], m[..., :3]), -1.0, 1.0)
    t_angle = np.where(has_t, np.degrees(np.arccos(cos)), 90.0)
    # Both T are unit and orthogonal to N, so B = w N x T turns by the same angle as T when
    # the two w agree, and by 180 degrees minus it when they differ.
    b_angle = np.where(s[..., 3] == m[..., 3], t_angle, 180.0 - t_angle)
    frame = np.maximum(t_angle, b_angle).ravel()
    t = g.terms
    island, orientation = g.islands
    ni = g.n_islands
    ok = np.repeat(t["uv_ok"] & t["geo_ok"], 3)
    weight = np.repeat(t["area"] / 3.0, 3)
    pct = _stats(island, orientation, frame, weight, ok)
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
