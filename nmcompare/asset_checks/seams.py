"""`seams`: where a mesh edge is cut in UV space, the mapped world normal from each side.

A seam edge is a pair of faces sharing an edge by welded *position* whose sides are two UV
islands, or one island whose UVs jump across the edge. Only edges whose two sides' vertex
normals agree (within `NORMAL_AGREE_DEG` at both ends) are compared: a hard edge with split
normals is meant to crease, so it is skipped and counted. At `POINTS` points along each
seam edge each side is shaded as a renderer shades it: that side's UV, a bilinear texel
lookup with repeat wrap, that side's vertex normal, tangent and w interpolated, T made
orthogonal to N, B = sign(w) cross(N, T), mapped normal = normalize(x T + y B + z N). The
angle between the two sides' mapped normals is what an artist sees as a seam; statistics
are per island pair, weighted by edge length. The frames are the file's TANGENT, else
MikkTSpace's (what glTF tells a viewer to compute), and the map is read with the declared
green convention and scale.
"""

from __future__ import annotations

import numpy as np

from .part import CheckPart, angle_deg, bilinear_repeat, grouped_weighted_percentiles
from .result import FAIL, PASS, CheckResult, Row, not_applicable

NAME = "seams"
POINTS = 4
"""Points per seam edge, at (k + 0.5) / POINTS along it (the ends are shared with other
edges)."""
NORMAL_AGREE_DEG = 1.0
"""Largest angle between the two sides' vertex normals (at each end) of a smooth seam."""
MEDIAN_TOLERANCE_DEG = 8.0
"""Largest length-weighted median jump of an island pair. facts.md (measured on correct
public models): 0.5-1 degree on a clean bake, 2-6 on a cylinder-like bake with wide padding.
Placeholder until calibrated on the Khronos models (module `nmcompare.asset_checks`)."""
P95_TOLERANCE_DEG = 20.0
"""Largest length-weighted p95 jump of an island pair. facts.md: 3 degrees on a clean bake,
4-11 on the cylinder-like one."""


def _welded_positions(positions: np.ndarray) -> np.ndarray:
    key = np.ascontiguousarray(np.asarray(positions, np.float64) + 0.0)
    rows = key.view(np.dtype((np.void, key.dtype.itemsize * 3))).ravel()
    return np.unique(rows, return_inverse=True)[1].ravel()


def seam_edges(part: CheckPart):
    """Pairs of (face, local corner at the low-id end, local corner at the high-id end) for
    each side of each edge shared by two faces through welded positions: arrays
    f1, a1, b1, f2, a2, b2 (corner indices 0..2). Non-manifold edges pair their faces in
    sorted order (k-th with k+1-th)."""
    faces = part.geometry.faces
    nf = len(faces)
    pid = _welded_positions(part.positions)[faces]  # (F, 3)
    face = np.repeat(np.arange(nf), 3)
    ca = np.tile(np.arange(3), nf)
    cb = (ca + 1) % 3
    pa, pb = pid[face, ca], pid[face, cb]
    lo_c = np.where(pa <= pb, ca, cb)
    hi_c = np.where(pa <= pb, cb, ca)
    lo, hi = np.minimum(pa, pb), np.maximum(pa, pb)
    live = lo != hi  # an edge collapsed by welding has no sides
    order = np.lexsort((face[live], hi[live], lo[live]))
    idx = np.flatnonzero(live)[order]
    same = (lo[idx[1:]] == lo[idx[:-1]]) & (hi[idx[1:]] == hi[idx[:-1]])
    same &= face[idx[1:]] != face[idx[:-1]]
    i1, i2 = idx[:-1][same], idx[1:][same]
    return face[i1], lo_c[i1], hi_c[i1], face[i2], lo_c[i2], hi_c[i2]


def _side(g, part, f, a, b, t):
    """World mapped normals (E, P, 3) along the edge from corner a to corner b of faces f."""
    faces = g.faces
    va, vb = faces[f, a], faces[f, b]
    uv = np.asarray(part.uvs, np.float64)
    n = np.asarray(part.normals, np.float64)
    tan = g.shading_tangents
    ta, tb = tan[f, a], tan[f, b]
    s = t[None, :, None]
    lerp = lambda x, y: x[:, None] * (1 - s) + y[:, None] * s  # noqa: E731
    p_uv = lerp(uv[va], uv[vb])
    p_n = lerp(n[va], n[vb])
    p_n /= np.maximum(np.linalg.norm(p_n, axis=-1, keepdims=True), 1e-30)
    p_t4 = lerp(ta, tb)
    p_t = p_t4[..., :3] - np.sum(p_t4[..., :3] * p_n, -1, keepdims=True) * p_n
    p_t /= np.maximum(np.linalg.norm(p_t, axis=-1, keepdims=True), 1e-30)
    w = np.where(p_t4[..., 3] < 0, -1.0, 1.0)
    p_b = w[..., None] * np.cross(p_n, p_t)
    local = bilinear_repeat(g.shading_map, p_uv).astype(np.float64) * 2.0 - 1.0
    mapped = local[..., :1] * p_t + local[..., 1:2] * p_b + local[..., 2:3] * p_n
    return mapped / np.maximum(np.linalg.norm(mapped, axis=-1, keepdims=True), 1e-30)


def check(part: CheckPart) -> CheckResult:
    if part.normal_map is None:
        return not_applicable(NAME, part.label, "the part has no normal map", "deg")
    g = part.geometry
    island, orientation = g.islands
    f1, a1, b1, f2, a2, b2 = seam_edges(part)
    faces = g.faces
    uv = np.asarray(part.uvs)
    n = np.asarray(part.normals, np.float64)
    n = n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-30)
    uv_cut = (uv[faces[f1, a1]] != uv[faces[f2, a2]]).any(1)
    uv_cut |= (uv[faces[f1, b1]] != uv[faces[f2, b2]]).any(1)
    seam = uv_cut | (island[f1] != island[f2])
    f1, a1, b1, f2, a2, b2 = (x[seam] for x in (f1, a1, b1, f2, a2, b2))
    agree_a = angle_deg(n[faces[f1, a1]], n[faces[f2, a2]]) <= NORMAL_AGREE_DEG
    agree_b = angle_deg(n[faces[f1, b1]], n[faces[f2, b2]]) <= NORMAL_AGREE_DEG
    smooth = agree_a & agree_b
    i1, i2 = island[f1], island[f2]
    ni = g.n_islands
    pair_all = np.minimum(i1, i2) * ni + np.maximum(i1, i2)
    hard_pairs = pair_all[~smooth]
    f1, a1, b1, f2, a2, b2 = (x[smooth] for x in (f1, a1, b1, f2, a2, b2))
    pair = pair_all[smooth]
    t = (np.arange(POINTS) + 0.5) / POINTS
    angles = angle_deg(_side(g, part, f1, a1, b1, t), _side(g, part, f2, a2, b2, t))  # (E, P)
    p = np.asarray(part.positions, np.float64)
    length = np.linalg.norm(p[faces[f1, b1]] - p[faces[f1, a1]], axis=1)
    keys, group = np.unique(np.concatenate([pair, hard_pairs]), return_inverse=True)
    group = group.ravel()
    g_smooth, g_hard = group[: len(pair)], group[len(pair) :]
    ng = len(keys)
    pg = np.repeat(g_smooth, POINTS)
    pct = grouped_weighted_percentiles(
        pg, angles.ravel(), np.repeat(length / POINTS, POINTS), ng, (50.0, 95.0)
    )
    worst = np.full(ng, np.nan)
    if len(pg):
        m = np.full(ng, -np.inf)
        np.maximum.at(m, pg, angles.ravel())
        worst = np.where(np.isfinite(m), m, np.nan)
    edges = np.bincount(g_smooth, minlength=ng)
    hard = np.bincount(g_hard, minlength=ng)
    seam_len = np.bincount(g_smooth, length, minlength=ng)
    rows = []
    for k, key in enumerate(keys):
        i, j = int(key // ni), int(key % ni)
        median, p95 = pct[k]
        compared = edges[k] > 0
        status = PASS
        if compared and (median > MEDIAN_TOLERANCE_DEG or p95 > P95_TOLERANCE_DEG):
            status = FAIL
        values = {
            "edges": int(edges[k]),
            "hard_edges_skipped": int(hard[k]),
            "length": float(seam_len[k]),
            "median_deg": float(median) if compared else None,
            "p95_deg": float(p95) if compared else None,
            "max_deg": float(worst[k]) if compared else None,
        }
        figure = float(p95) if compared else None
        mirrored = (bool(orientation[i] < 0), bool(orientation[j] < 0))
        rows.append(
            Row(status if compared else "not applicable", figure, pair=(i, j), mirrored=mirrored,
                values=values)
        )  # fmt: skip
    failing = [r for r in rows if r.status == FAIL]
    measured = [r for r in rows if r.figure is not None]
    top = max(measured, key=lambda r: r.figure, default=None)
    totals = {
        "seam_edges": len(pair_all),
        "compared_edges": len(pair),
        "hard_edges_skipped": len(hard_pairs),
        "island_pairs": int(ng),
    }
    fix = None
    if failing:
        w = max(failing, key=lambda r: r.figure)
        i, j = w.pair
        between = f"islands {i} and {j}" if i != j else f"island {i} and itself"
        fix = (
            f"the seam between {between} of {part.label} jumps by {w.values['median_deg']:.0f} "
            f"degrees (median; p95 {w.figure:.0f}) over {w.values['edges']} edge(s)"
            + (f", and {len(failing) - 1} more island pair(s) jump" if len(failing) > 1 else "")
            + ": re-bake the normal map with the mesh's own tangents and normals"
        )
        message = f"{len(failing)} of {len(measured)} compared island pairs show a seam"
    else:
        message = (
            f"{totals['compared_edges']} seam edges compared ({totals['hard_edges_skipped']} "
            "hard edges skipped)"
            + (f"; worst p95 {top.figure:.1f} degrees, islands {top.pair}" if top else "")
        )
    return CheckResult(
        NAME, part.label, FAIL if failing else PASS,
        top.figure if top else None, "deg",
        "largest per-pair length-weighted p95 of the mapped-normal jump across seams",
        P95_TOLERANCE_DEG, message, fix, rows,
        values={**totals, "median_tolerance_deg": MEDIAN_TOLERANCE_DEG,
                "normal_agree_deg": NORMAL_AGREE_DEG, "points_per_edge": POINTS},
    )  # fmt: skip
