"""`seams`: where a mesh edge is cut in UV space, the mapped world normal from each side.

A seam edge is a pair of faces sharing an edge by welded *position* whose sides are two UV
islands, or one island whose UVs jump across the edge. Only edges whose two sides' vertex
normals agree (within `NORMAL_AGREE_DEG` at both ends) are compared: a hard edge with split
normals is meant to crease, so it is skipped and counted. At `POINTS` points along each
seam edge each side is shaded as a renderer shades it: that side's UV, a bilinear texel
lookup with repeat wrap, that side's vertex normal, tangent and w interpolated, T made
orthogonal to N, B = sign(w) cross(N, T), mapped normal = normalize(x T + y B + z N). The
angle between the two sides' mapped normals is what an artist sees as a seam. Only seams over
smooth geometry are judged: where the two faces meet at a dihedral angle over
`MAX_DIHEDRAL_DEG` the high-poly model may have a crease the bake reproduces with shared
vertex normals (FlightHelmet's metal parts jump by 45-90 degrees across their 90-degree
edges, correctly), and a mapped-normal jump there says nothing about the seam; such edges are
skipped and counted, like hard edges. On the smooth seams the jump less the dihedral angle
(at most `MAX_DIHEDRAL_DEG`) is held to the tolerance. Statistics are
per island pair, weighted by edge length. Faces with no UV area sign have no frame and are
skipped. The frames are the file's TANGENT, else MikkTSpace's (what glTF tells a viewer to
compute), and the map is read with the declared green convention and scale.
"""

from __future__ import annotations

import numpy as np

from nmcompare.checks.asset.part import (
    CheckPart,
    angle_deg,
    bilinear_repeat,
    grouped_weighted_percentiles,
)
from nmcompare.checks.asset.result import (
    FAIL,
    NOT_APPLICABLE,
    PASS,
    UNDECIDED,
    CheckResult,
    Row,
    not_applicable,
)

NAME = "seams"
POINTS = 4
"""Points per seam edge, at (k + 0.5) / POINTS along it (the ends are shared with other
edges)."""
NORMAL_AGREE_DEG = 1.0
"""Largest angle between the two sides' vertex normals (at each end) of a smooth seam."""
MEDIAN_TOLERANCE_DEG = 12.0
"""Largest length-weighted median, over an island pair's smooth seam edges, of the mapped
normal's jump less the dihedral angle. Measured on the Khronos glTF samples (Avocado,
BoomBox, DamagedHelmet, FlightHelmet, Lantern, StainedGlassLamp, WaterBottle; 175 pairs of
at least `MIN_TEXELS`): at most 10.6 degrees (a FlightHelmet cylinder 41 texels around, whose
u-wrap seam jumps 10-14 degrees all along), 8.9 on another, below 6 everywhere else;
facts.md: 0.5-1 degree on a clean bake, 2-6 on a cylinder-like bake with wide padding. 12
leaves 13% above the worst correct pair. A frame tilted by 20 degrees on one island of the
test panel jumps by 20; tilted by 30 degrees on one island of a Khronos model, its seams
measured 15-53 beyond the crease where the tilted island was the judged pair's
(benchmarks/asset_checks_table.py --broken): the dihedral allowance and the bilinear
lookup's reach into untouched texels take their share."""
MIN_TEXELS = 16.0
"""Shortest seam (summed edge lengths on the map, the shorter side's) judged: shorter seams
are a few texels of an island's border, where the bilinear lookup reads the neighbouring
chart (DamagedHelmet: a strip of 13 texels whose one side samples another chart's texels
jumps by 39 degrees); they get the status undecided, with their figures."""
MAX_DIHEDRAL_DEG = 10.0
"""Largest dihedral angle of a judged seam edge: a 36-segment cylinder's facets meet at 10
degrees. Beyond it the geometry has a crease a bake may legitimately reproduce."""
P95_TOLERANCE_DEG = None
"""The p95 is reported, not held to a tolerance: on correct models it reaches 64 degrees
(FlightHelmet, bake bleeding at sharp corners with shared normals)."""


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
    nv = int(pid.max()) + 1 if nf else 0
    ca = np.tile(np.arange(3), nf)
    cb = (ca + 1) % 3
    pa, pb = pid.ravel(), pid[:, [1, 2, 0]].ravel()
    lo_c = np.where(pa <= pb, ca, cb)
    hi_c = np.where(pa <= pb, cb, ca)
    key = np.minimum(pa, pb).astype(np.int64) * nv + np.maximum(pa, pb)
    live = np.flatnonzero(pa != pb)  # an edge collapsed by welding has no sides
    idx = live[np.argsort(key[live], kind="stable")]  # half-edges of one edge in face order
    face = idx // 3
    same = (key[idx[1:]] == key[idx[:-1]]) & (face[1:] != face[:-1])
    i1, i2 = idx[:-1][same], idx[1:][same]
    f1, f2 = i1 // 3, i2 // 3
    return f1, lo_c[i1], hi_c[i1], f2, lo_c[i2], hi_c[i2]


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
    ni = g.n_islands
    f1, a1, b1, f2, a2, b2 = seam_edges(part)
    faces = g.faces
    uv = np.asarray(part.uvs)
    n = np.asarray(part.normals, np.float64)
    n = n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-30)
    # Sides through the same two vertices are continuous unless their islands differ (a
    # mirror seam over shared vertices); only the others have UVs to compare.
    va1, vb1, va2, vb2 = faces[f1, a1], faces[f1, b1], faces[f2, a2], faces[f2, b2]
    seam = island[f1] != island[f2]
    other = np.flatnonzero(~seam & ((va1 != va2) | (vb1 != vb2)))
    seam[other] = (uv[va1[other]] != uv[va2[other]]).any(1) | (
        uv[vb1[other]] != uv[vb2[other]]
    ).any(1)
    f1, a1, b1, f2, a2, b2 = (x[seam] for x in (f1, a1, b1, f2, a2, b2))
    agree = angle_deg(n[faces[f1, a1]], n[faces[f2, a2]]) <= NORMAL_AGREE_DEG
    agree &= angle_deg(n[faces[f1, b1]], n[faces[f2, b2]]) <= NORMAL_AGREE_DEG
    uv_ok = g.terms["uv_ok"]
    flat_uv = ~(uv_ok[f1] & uv_ok[f2])  # no UV direction on a side: no frame to compare
    ng = g.terms["ng"]
    dihedral = angle_deg(ng[f1], ng[f2])  # the geometry's own crease at the edge
    creased = dihedral > MAX_DIHEDRAL_DEG
    compared = agree & ~flat_uv & ~creased
    i1, i2 = island[f1], island[f2]
    pair_all = np.minimum(i1, i2) * ni + np.maximum(i1, i2)
    keys, group = np.unique(pair_all, return_inverse=True)
    group = group.ravel()
    n_pairs = len(keys)
    kind = {
        "hard_edges_skipped": ~agree,
        "degenerate_uv_edges_skipped": agree & flat_uv,
        "creased_edges_skipped": agree & ~flat_uv & creased,
    }
    skipped = {k: np.bincount(group[v], minlength=n_pairs) for k, v in kind.items()}
    f1, a1, b1, f2, a2, b2 = (x[compared] for x in (f1, a1, b1, f2, a2, b2))
    gc = group[compared]
    t = (np.arange(POINTS) + 0.5) / POINTS
    jump = angle_deg(_side(g, part, f1, a1, b1, t), _side(g, part, f2, a2, b2, t))  # (E, P)
    crease = dihedral[compared]
    excess = np.maximum(jump - crease[:, None], 0.0)
    p = np.asarray(part.positions, np.float64)
    length = np.linalg.norm(p[faces[f1, b1]] - p[faces[f1, a1]], axis=1)
    size = np.array(part.normal_map.shape[1::-1], np.float64)  # (W, H) texels per UV unit
    texels = np.minimum(
        np.linalg.norm((uv[faces[f1, b1]] - uv[faces[f1, a1]]) * size, axis=1),
        np.linalg.norm((uv[faces[f2, b2]] - uv[faces[f2, a2]]) * size, axis=1),
    )  # the seam's length on the map, on its shorter side
    pg = np.repeat(gc, POINTS)
    weight = np.repeat(length / POINTS, POINTS)
    q = (50.0, 95.0)
    jump_pct = grouped_weighted_percentiles(pg, jump.ravel(), weight, n_pairs, q)
    excess_pct = grouped_weighted_percentiles(pg, excess.ravel(), weight, n_pairs, q)
    top = np.full(n_pairs, -np.inf)
    np.maximum.at(top, pg, jump.ravel())
    edges = np.bincount(gc, minlength=n_pairs)
    seam_len = np.bincount(gc, length, minlength=n_pairs)
    seam_texels = np.bincount(gc, texels, minlength=n_pairs)
    crease_med = grouped_weighted_percentiles(gc, crease, length, n_pairs, (50.0,))[:, 0]
    rows = []
    for k, key in enumerate(keys):
        i, j = int(key // ni), int(key % ni)
        values = {
            "edges": int(edges[k]),
            **{name: int(v[k]) for name, v in skipped.items()},
            "length": float(seam_len[k]),
            "texels": float(seam_texels[k]),
        }
        mirrored = (bool(orientation[i] < 0), bool(orientation[j] < 0))
        if not edges[k]:
            rows.append(Row(NOT_APPLICABLE, None, pair=(i, j), mirrored=mirrored, values=values))
            continue
        e_med, e_p95 = (float(x) for x in excess_pct[k])
        values.update(
            excess_median_deg=e_med,
            excess_p95_deg=e_p95,
            jump_median_deg=float(jump_pct[k, 0]),
            jump_p95_deg=float(jump_pct[k, 1]),
            jump_max_deg=float(top[k]),
            crease_median_deg=float(crease_med[k]),
        )
        status = FAIL if e_med > MEDIAN_TOLERANCE_DEG else PASS
        if seam_texels[k] < MIN_TEXELS:
            status = UNDECIDED  # too short on the map to be judged
        rows.append(Row(status, e_med, pair=(i, j), mirrored=mirrored, values=values))
    failing = [r for r in rows if r.status == FAIL]
    measured = [r for r in rows if r.figure is not None]
    worst = max(measured, key=lambda r: r.figure, default=None)
    totals = {
        "seam_edges": len(pair_all),
        "compared_edges": int(compared.sum()),
        **{name: int(v.sum()) for name, v in kind.items()},
        "island_pairs": int(n_pairs),
    }
    fix = None
    if failing:
        w = max(failing, key=lambda r: r.figure)
        i, j = w.pair
        between = f"islands {i} and {j}" if i != j else f"island {i} and itself"
        fix = (
            f"the seam between {between} of {part.label} jumps {w.figure:.0f} degrees beyond "
            f"the geometry's crease (median; p95 {w.values['excess_p95_deg']:.0f}) over "
            f"{w.values['edges']} edge(s)"
            + (f", and {len(failing) - 1} more island pair(s) jump" if len(failing) > 1 else "")
            + ": re-bake the normal map with the mesh's own tangents and normals"
        )
        message = f"{len(failing)} of {len(measured)} compared island pairs show a seam"
    else:
        message = (
            f"{totals['compared_edges']} seam edges compared ({totals['hard_edges_skipped']} "
            f"hard, {totals['creased_edges_skipped']} creased and "
            f"{totals['degenerate_uv_edges_skipped']} zero-UV-area edges skipped)"
            + (
                f"; worst median jump beyond the crease {worst.figure:.1f} degrees, islands "
                f"{worst.pair}"
                if worst
                else ""
            )
        )
    return CheckResult(
        NAME, part.label, FAIL if failing else PASS, worst.figure if worst else None, "deg",
        "largest per-pair length-weighted median of the mapped-normal jump across seams beyond "
        "the geometry's dihedral angle", MEDIAN_TOLERANCE_DEG, message, fix, rows,
        values={**totals, "min_texels": MIN_TEXELS,
                "normal_agree_deg": NORMAL_AGREE_DEG, "max_dihedral_deg": MAX_DIHEDRAL_DEG,
                "points_per_edge": POINTS},
    )  # fmt: skip
