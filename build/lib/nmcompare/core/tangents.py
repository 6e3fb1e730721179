"""Per-corner tangent frames (T.xyz, w) for normal mapping, three ways.

The comparison needs the frame the lab's shader implies (`face`), the classic per-vertex
average (`vertex`, Lengyel 2001) and the frame baking tools and glTF viewers use
(`mikktspace`, the results of mmikk/MikkTSpace, vectorised here; its C code is not copied).
All three return per-corner tangents (F, 3, 4) float32 following `nmcompare.core.conventions`:
xyz is unit length and orthogonal to the corner's normal, w is exactly +1 or -1 and the
bitangent is `w * cross(N, T)`.

Robustness rules shared by every method:

* Inputs with NaN/Inf, wrong shapes or out-of-range faces raise `ValueError`.
* Positions and UVs are rescaled by a power of two before any arithmetic (exact, so
  bit-identical values stay bit-identical), and every "is this zero" test is relative to
  the size of the terms that produced the value, so a mesh scaled by 1e-4 or 1e4 gives the
  same tangents.
* Where no tangent can be found (zero UV area, tangent parallel to the normal, tangents
  that cancel) the corner gets a deterministic fallback: the axis least aligned with N
  (first on ties), made orthogonal to N, with w = +1.
* A zero-length normal is not an error (trimesh leaves zero normals on vertices that only
  touch degenerate faces): N is treated as unknown, T is not projected and any unit T is
  "orthogonal" to it.
"""

from __future__ import annotations

import numpy as np

from nmcompare.core.conventions import uv_area_sign

__all__ = ["METHODS", "compute_tangents", "orthonormalize", "split_by_corner_tangents"]

METHODS = ("face", "vertex", "mikktspace")

# Relative threshold below which a length, area or sum counts as zero. Rounding noise in
# float64 is ~1e-16 relative, so 1e-9 keeps anything real and drops directions that
# would be nothing but noise (which would not be orthogonal to N after normalising).
_REL_EPS = 1e-9


# --------------------------------------------------------------------------- validation


def _check_finite(name: str, a: np.ndarray) -> None:
    bad = ~np.isfinite(a).all(axis=1)
    if bad.any():
        raise ValueError(f"{name}[{int(np.flatnonzero(bad)[0])}] is not finite")


def _as_float_array(name: str, a, width: int) -> np.ndarray:
    try:
        arr = np.asarray(a, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a numeric array of shape (V, {width})") from exc
    if arr.ndim != 2 or arr.shape[1] != width:
        raise ValueError(f"{name} must have shape (V, {width}), got {arr.shape}")
    return arr


def _validate(positions, normals, uvs, faces):
    """Arrays as float64/int64 with shapes, finiteness and face indices checked."""
    p = _as_float_array("positions", positions, 3)
    n = _as_float_array("normals", normals, 3)
    t = _as_float_array("uvs", uvs, 2)
    if not (len(p) == len(n) == len(t)):
        raise ValueError(
            f"positions, normals and uvs must have the same length, "
            f"got {len(p)}, {len(n)} and {len(t)}"
        )
    f = np.asarray(faces)
    if f.size == 0 and f.ndim <= 2:
        f = f.reshape(0, 3)
    if f.ndim != 2 or f.shape[1] != 3:
        raise ValueError(f"faces must have shape (F, 3), got {f.shape}")
    if not np.issubdtype(f.dtype, np.integer):
        raise ValueError(f"faces must be an integer array, got dtype {f.dtype}")
    for name, a in (("positions", p), ("normals", n), ("uvs", t)):
        _check_finite(name, a)
    if f.size:
        lo, hi = int(f.min()), int(f.max())
        if lo < 0 or hi >= len(p):
            bad = int(np.flatnonzero(((f < 0) | (f >= len(p))).any(axis=1))[0])
            raise ValueError(
                f"faces[{bad}] = {f[bad].tolist()} indexes outside the {len(p)} vertices"
            )
    return p, n, t, f.astype(np.int64)


# ------------------------------------------------------------------------------ helpers


def _pow2_rescale(a: np.ndarray) -> np.ndarray:
    """`a` times a power of two bringing its largest magnitude near 1: exact, no overflow."""
    m = float(np.max(np.abs(a))) if a.size else 0.0
    if m == 0.0:
        return a.copy()
    return np.ldexp(a, -np.frexp(m)[1])


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.einsum("ij,ij->i", a, b)


def _norm(a: np.ndarray) -> np.ndarray:
    return np.sqrt(_dot(a, a))


def _unit_rows(a: np.ndarray) -> np.ndarray:
    """Rows scaled to unit length; zero rows stay zero (max-abs prescale avoids underflow)."""
    m = np.max(np.abs(a), axis=1, keepdims=True)
    safe = np.where(m > 0, m, 1.0)
    s = a / safe
    length = _norm(s)[:, None]
    return np.where(length > 0, s / np.where(length > 0, length, 1.0), 0.0)


def _project_unit(v: np.ndarray, n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """v projected on the plane of unit n and normalised; (result, ok). Not ok -> zero row."""
    vp = v - _dot(v, n)[:, None] * n
    lv, lp = _norm(v), _norm(vp)
    ok = (lp > _REL_EPS * lv) & (lv > 0)
    return np.where(ok[:, None], vp / np.where(ok, lp, 1.0)[:, None], 0.0), ok


def _fallback(n: np.ndarray) -> np.ndarray:
    """The axis least aligned with unit n (first on ties), made orthogonal to n."""
    k = np.argmin(np.abs(n), axis=1)
    a = np.zeros_like(n)
    a[np.arange(len(n)), k] = 1.0
    t = a - _dot(a, n)[:, None] * n  # |t|^2 = 1 - n_k^2 >= 2/3 for unit n, 1 for n = 0
    return t / _norm(t)[:, None]


def _finalize(t: np.ndarray, n: np.ndarray, w: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """(m, 4) float32 frames: t made orthonormal to n, fallback where invalid or degenerate."""
    tp, ok = _project_unit(t, n)
    ok &= valid
    out = np.empty((len(t), 4), dtype=np.float64)
    out[:, :3] = np.where(ok[:, None], tp, _fallback(n)) + 0.0  # no -0.0
    out[:, 3] = np.where(ok & (w < 0), -1.0, 1.0)
    return out.astype(np.float32)


def orthonormalize(normals: np.ndarray, tangents: np.ndarray) -> np.ndarray:
    """Given (m, 4) tangents (a file's, say), the frames nmcompare uses: T Gram-Schmidt
    against N and unit, the deterministic fallback where T is parallel to N or zero, and
    w exactly +1 or -1 (from its sign; a zero w counts as +1)."""
    n = np.asarray(normals, np.float64).reshape(-1, 3)
    t = np.asarray(tangents, np.float64).reshape(-1, 4)
    if len(n) != len(t):
        raise ValueError(f"{len(n)} normals but {len(t)} tangents")
    _check_finite("normals", n)
    n = _unit_rows(n)
    valid = np.isfinite(t).all(axis=1)
    t = np.where(valid[:, None], t, 0.0)
    w = np.where(t[:, 3] < 0, -1.0, 1.0)
    return _finalize(t[:, :3], n, w, valid)


def _face_terms(p: np.ndarray, uv: np.ndarray, faces: np.ndarray):
    """Per-face UV derivative terms shared by the methods.

    Returns (vos, vot, area, area_ok, vos_ok, vot_ok): vos = d2.v*e1 - d1.v*e2 and
    vot = d1.u*e2 - d2.u*e1 are dp/du and dp/dv times the doubled signed UV area.
    """
    p0, p1, p2 = p[faces[:, 0]], p[faces[:, 1]], p[faces[:, 2]]
    t0, t1, t2 = uv[faces[:, 0]], uv[faces[:, 1]], uv[faces[:, 2]]
    e1, e2 = p1 - p0, p2 - p0
    d1, d2 = t1 - t0, t2 - t0
    area = d1[:, 0] * d2[:, 1] - d2[:, 0] * d1[:, 1]
    area_ok = np.abs(area) > _REL_EPS * _norm(d1) * _norm(d2)
    vos = d2[:, 1, None] * e1 - d1[:, 1, None] * e2
    vot = d1[:, 0, None] * e2 - d2[:, 0, None] * e1
    le1, le2 = _norm(e1), _norm(e2)
    vos_ok = _norm(vos) > _REL_EPS * (np.abs(d2[:, 1]) * le1 + np.abs(d1[:, 1]) * le2)
    vot_ok = _norm(vot) > _REL_EPS * (np.abs(d1[:, 0]) * le2 + np.abs(d2[:, 0]) * le1)
    return vos, vot, area, area_ok, vos_ok, vot_ok


# ------------------------------------------------------------------------------ methods


def _tangents_face(p, n, uv, faces):
    """One frame per face from the lab's formula, Gram-Schmidt per corner."""
    vos, _, _, area_ok, vos_ok, _ = _face_terms(p, uv, faces)
    sign = uv_area_sign(uv[faces[:, 0]], uv[faces[:, 1]], uv[faces[:, 2]])
    t = vos * sign[:, None]  # same direction as f * vos with f = 1 / area
    ok = np.repeat(area_ok & vos_ok, 3)
    frames = _finalize(np.repeat(t, 3, axis=0), n[faces.ravel()], np.repeat(sign, 3), ok)
    return frames.reshape(-1, 3, 4)


def _tangents_vertex(p, n, uv, faces):
    """Lengyel's per-vertex sums of dp/du and dp/dv, by vertex index (no welding)."""
    vos, vot, area, area_ok, _, _ = _face_terms(p, uv, faces)
    inv = np.where(area_ok, 1.0 / np.where(area_ok, area, 1.0), 0.0)
    tf, bf = vos * inv[:, None], vot * inv[:, None]
    idx, nv = faces.ravel(), len(p)

    def accumulate(x):
        return np.stack(
            [np.bincount(idx, np.repeat(x[:, k], 3), minlength=nv) for k in range(x.shape[1])],
            axis=1,
        )

    t_acc = accumulate(tf)
    b_acc = accumulate(bf)
    mag = accumulate(_norm(tf)[:, None])[:, 0]
    tp = t_acc - _dot(t_acc, n)[:, None] * n
    # Relative to the summed magnitudes so that opposite tangents cancelling (a welded
    # mirror seam) is seen as "no tangent", not as a noise direction.
    valid = (_norm(tp) > _REL_EPS * mag) & (mag > 0)
    # The handedness test is relative too: on a welded mirror seam the summed bitangent
    # can cancel to rounding noise, whose sign would depend on face order and scale.
    b_mag = accumulate(_norm(bf)[:, None])[:, 0]
    side = _dot(np.cross(n, tp), b_acc)
    w = np.where(side < -_REL_EPS * _norm(tp) * b_mag, -1.0, 1.0)
    frames = _finalize(t_acc, n, w, valid)
    return frames[faces]


def _weld(positions, normals, uvs, faces):
    """Welded id per corner: equal when position, normal and UV are all identical."""
    key = np.concatenate([positions, normals, uvs], axis=1) + 0.0  # -0.0 == 0.0, as in C
    key = np.ascontiguousarray(key)
    rows = key.view(np.dtype((np.void, key.dtype.itemsize * key.shape[1]))).ravel()
    _, inverse = np.unique(rows, return_inverse=True)
    return inverse.ravel()[faces.ravel()]


def _pair_half_edges(a: np.ndarray, b: np.ndarray):
    """Pairs (h1, h2) of half-edges a->b and b->a, MikkTSpace's greedy pairing.

    MikkTSpace sorts the edges of one undirected edge by face number and matches each
    unmatched one with the first later unmatched one running the other way. That greedy
    rule pairs the k-th a->b half-edge with the k-th b->a half-edge (in face order), which
    is what is computed here with sorts instead of a loop.
    """
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    fwd = (a < b).astype(np.int64)
    m = int(hi.max()) + 1 if len(hi) else 1
    key2 = (lo * m + hi) * 2 + fwd
    order = np.argsort(key2, kind="stable")
    sk = key2[order]
    start = np.ones(len(sk), dtype=bool)
    start[1:] = sk[1:] != sk[:-1]
    pos = np.arange(len(sk))
    rank = pos - np.maximum.accumulate(np.where(start, pos, 0))
    edge_start = np.ones(len(sk), dtype=bool)
    edge_start[1:] = (sk[1:] >> 1) != (sk[:-1] >> 1)
    edge_id = np.cumsum(edge_start) - 1
    code = edge_id * (len(sk) + 1) + rank
    is_f = (sk & 1) == 1
    cf, hf = code[is_f], order[is_f]
    cr, hr = code[~is_f], order[~is_f]  # both sorted by (edge, rank)
    if len(cr) == 0 or len(cf) == 0:
        return np.empty(0, np.int64), np.empty(0, np.int64)
    j = np.minimum(np.searchsorted(cr, cf), len(cr) - 1)
    hit = cr[j] == cf
    return hf[hit], hr[j[hit]]


def _components(n: int, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Connected-component label (smallest member) of n nodes joined by edges a-b.

    Hooking of roots plus pointer jumping: a handful of vectorised passes.
    """
    parent = np.arange(n)
    while len(a):
        ra, rb = parent[a], parent[b]
        diff = ra != rb
        a, b, ra, rb = a[diff], b[diff], ra[diff], rb[diff]
        if not len(a):
            break
        np.minimum.at(parent, np.maximum(ra, rb), np.minimum(ra, rb))
        while True:
            pp = parent[parent]
            if np.array_equal(pp, parent):
                break
            parent = pp
    return parent


_ADOPT_LAYERS = 32


def _adopt_orientation(orient: np.ndarray, fa: np.ndarray, fb: np.ndarray) -> None:
    """Give faces with orient 0 the orientation of their edge-neighbours, in place.

    MikkTSpace: a face without a usable tangent takes the orientation of the first group
    that reaches it. Here, order-independently: breadth first from the faces that have one,
    each face takes the majority of its already-oriented neighbours (+1 on ties). After
    `_ADOPT_LAYERS` layers (only huge zero-UV regions get there) every remaining connected
    region takes the majority of the oriented faces around it, in one step.
    """
    nf = len(orient)
    adj_a, adj_b = np.concatenate([fa, fb]), np.concatenate([fb, fa])
    for _ in range(_ADOPT_LAYERS):
        keep = orient[adj_a] == 0
        adj_a, adj_b = adj_a[keep], adj_b[keep]
        m = orient[adj_b] != 0
        if not m.any():
            return
        s = np.bincount(adj_a[m], orient[adj_b[m]], minlength=nf)
        reached = np.bincount(adj_a[m], minlength=nf) > 0
        orient[reached] = np.where(s[reached] >= 0, 1, -1)
    keep = orient[adj_a] == 0
    adj_a, adj_b = adj_a[keep], adj_b[keep]
    inner = orient[adj_b] == 0
    region = _components(nf, adj_a[inner], adj_b[inner])
    m = ~inner
    s = np.bincount(region[adj_a[m]], orient[adj_b[m]], minlength=nf)
    reached = np.bincount(region[adj_a[m]], minlength=nf) > 0
    todo = (orient == 0) & reached[region]
    orient[todo] = np.where(s[region[todo]] >= 0, 1, -1)


# ------------------------------------------------------------ MikkTSpace's subgroups

# At its default 180 degree threshold MikkTSpace keeps face t out of corner f's average
# when their projected, normalised vOs (or vOt) have a float32 dot product <= cos(180) =
# -1.0f. Float32 unit vectors can only reach that within ~1e-3 rad of exactly opposite;
# candidates are searched within this window (radians) and then tested exactly.
_OPPOSITE_WINDOW = 0.02


def _f32_dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row dot products in float32, summed x, y, z in that order (as mikktspace.c)."""
    return a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1] + a[:, 2] * b[:, 2]


def _f32_normalize(v: np.ndarray) -> np.ndarray:
    """mikktspace.c's `if (VNotZero(v)) v = Normalize(v)` in float32."""
    nz = (np.abs(v) > np.finfo(np.float32).tiny).any(axis=1)
    length = np.sqrt(_f32_dot(v, v))
    inv = np.float32(1.0) / np.where(nz & (length > 0), length, np.float32(1.0))
    return np.where(nz[:, None], inv[:, None] * v, v)


def _f32_face_dirs(p32: np.ndarray, uv32: np.ndarray, faces: np.ndarray):
    """Per face the unit vOs and vOt of mikktspace.c's InitTriInfo, in float32."""
    v1, v2, v3 = p32[faces[:, 0]], p32[faces[:, 1]], p32[faces[:, 2]]
    t1, t2, t3 = uv32[faces[:, 0]], uv32[faces[:, 1]], uv32[faces[:, 2]]
    t21x, t21y = (t2[:, 0] - t1[:, 0])[:, None], (t2[:, 1] - t1[:, 1])[:, None]
    t31x, t31y = (t3[:, 0] - t1[:, 0])[:, None], (t3[:, 1] - t1[:, 1])[:, None]
    d1, d2 = v2 - v1, v3 - v1
    area = t21x[:, 0] * t31y[:, 0] - t21y[:, 0] * t31x[:, 0]
    fs = np.where(area > 0, np.float32(1.0), np.float32(-1.0))
    vos = t31y * d1 - t21y * d2
    vot = (-t31x) * d1 + t21x * d2

    def scaled(v):
        length = np.sqrt(_f32_dot(v, v))
        nz = length > np.finfo(np.float32).tiny
        return np.where(nz[:, None], (fs / np.where(nz, length, 1))[:, None] * v, 0)

    return scaled(vos).astype(np.float32), scaled(vot).astype(np.float32)


def _f32_project(v: np.ndarray, n: np.ndarray) -> np.ndarray:
    """mikktspace.c's projection on the plane of n and normalisation, in float32."""
    return _f32_normalize(v - _f32_dot(n, v)[:, None] * n)


def _plane_angles(v: np.ndarray, n: np.ndarray):
    """(row, bucket, angle) entries locating directions v round normals n (unit or zero).

    With a normal, the angle is measured in its tangent plane (bucket 0). With a zero
    normal nothing is projected, so a direction is located by its angle in the xy plane
    (bucket 1, |z| < 0.95) and/or in the yz plane (bucket 2, |z| > 0.85): two nearly
    opposite directions always share one of the two.
    """
    e1 = _fallback(n)
    e2 = np.cross(n, e1)
    has_n = _dot(n, n) > 0
    rows = [np.flatnonzero(has_n)]
    angles = [np.arctan2(_dot(v, e2)[rows[0]], _dot(v, e1)[rows[0]])]
    buckets = [np.zeros(len(rows[0]), np.int64)]
    for bucket, sel, (i, j) in (
        (1, ~has_n & (np.abs(v[:, 2]) < 0.95), (0, 1)),
        (2, ~has_n & (np.abs(v[:, 2]) > 0.85), (1, 2)),
    ):
        r = np.flatnonzero(sel)
        rows.append(r)
        angles.append(np.arctan2(v[r, j], v[r, i]))
        buckets.append(np.full(len(r), bucket, np.int64))
    return np.concatenate(rows), np.concatenate(buckets), np.concatenate(angles)


def _near_opposite(group: np.ndarray, v: np.ndarray, n: np.ndarray, pairs: bool):
    """Rows whose direction v has a nearly opposite one (within `_OPPOSITE_WINDOW`) in the
    same group: a boolean mask, or with pairs=True the candidate pairs (i, j), i != j."""
    rows, bucket, ang = _plane_angles(v, n)
    gid = np.unique(group[rows] * 3 + bucket, return_inverse=True)[1].ravel()
    # Entries near +-pi are repeated one turn away so a window never wraps.
    w = _OPPOSITE_WINDOW
    lo_wrap, hi_wrap = ang < -np.pi + w, ang > np.pi - w
    rows = np.concatenate([rows, rows[lo_wrap], rows[hi_wrap]])
    gid_all = np.concatenate([gid, gid[lo_wrap], gid[hi_wrap]])
    ang_all = np.concatenate([ang, ang[lo_wrap] + 2 * np.pi, ang[hi_wrap] - 2 * np.pi])
    key = gid_all * 16.0 + (ang_all + 4.0)
    order = np.argsort(key, kind="stable")
    skey = key[order]
    opp = np.where(ang < 0, ang + np.pi, ang - np.pi)  # in [-pi, pi)
    q = gid * 16.0 + (opp + 4.0)
    lo = np.searchsorted(skey, q - w, side="left")
    hi = np.searchsorted(skey, q + w, side="right")
    count = hi - lo
    base = rows[: len(gid)]
    if not pairs:
        mask = np.zeros(len(v), bool)
        mask[base[count > 0]] = True
        return mask
    total = int(count.sum())
    first = np.repeat(np.cumsum(count) - count, count)
    i = np.repeat(base, count)
    j = rows[order[np.repeat(lo, count) + np.arange(total) - first]]
    keep = i != j
    return i[keep], j[keep]


def _subgroup_corrections(label, good_c, nc, n32c, vos32, vot32, contrib, wgt):
    """What MikkTSpace's angular subgroups leave out of each corner's group average.

    For each good corner c (a row of `good_c`), the sum of `contrib * wgt` and of `wgt`
    over the good corners d of its group whose float32 projected vOs or vOt is exactly
    opposite to c's (dot <= -1.0f), as (corners, sums (m, 3), weights (m,)) for the m
    corners where something is left out. `contrib` is the float64 unit projected vOs.
    Only groups that fail a cheap test are searched, only nearly opposite corners are
    tested exactly, and corners with equal float32 directions are tested once, so the
    cost stays linear in practice.
    """
    nc3 = len(label)
    nothing = np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros(0)
    gc = np.flatnonzero(good_c)
    if len(gc) < 2:
        return nothing
    root = np.zeros(nc3, bool)
    root[label[gc]] = True
    lab = (np.cumsum(root) - 1)[label[gc]]  # dense group number per good corner
    ng = int(lab.max()) + 1
    face = gc // 3
    n32 = n32c[gc]
    b = _f32_project(vot32[face], n32)
    # Cheap first cut: if every direction of a group has a dot product > 0.01 with the
    # direction of the group's sum, no two of them are opposite (a float32 dot <= -1
    # needs |a + a'| < 2e-3). Tested on vOs (float64 here) and vOt.
    box = np.zeros(len(gc), bool)
    for v in (contrib[gc], b):
        total = np.stack([np.bincount(lab, v[:, k], minlength=ng) for k in range(3)], axis=1)
        along = np.einsum("ij,ij->i", v, total[lab])
        worst = np.full(ng, np.inf)
        np.minimum.at(worst, lab, along / np.maximum(_norm(total), 1e-300)[lab])
        box |= worst[lab] <= 0.01
        del total, along, worst
    if not box.any():
        return nothing
    gc, lab, face, n32, b = gc[box], lab[box], face[box], n32[box], b[box]
    a = _f32_project(vos32[face], n32)
    nu = nc[gc]
    cand = _near_opposite(lab, a.astype(np.float64), nu, False)
    cand |= _near_opposite(lab, b.astype(np.float64), nu, False)
    if not cand.any():
        return nothing
    # Representatives: candidate corners with equal group and float32 directions.
    ci = np.flatnonzero(cand)
    key = np.concatenate([lab[ci, None], a[ci].view(np.int32), b[ci].view(np.int32)], axis=1)
    _, rep_first, rep_of = np.unique(key, axis=0, return_index=True, return_inverse=True)
    rep_of = rep_of.ravel()
    ra, rb, rlab = a[ci][rep_first], b[ci][rep_first], lab[ci][rep_first]
    rn = nu[ci][rep_first]
    nr = len(rep_first)
    corners = gc[ci]
    rep_sum = np.stack(
        [np.bincount(rep_of, contrib[corners, k] * wgt[corners], minlength=nr) for k in range(3)],
        axis=1,
    )
    rep_w = np.bincount(rep_of, wgt[corners], minlength=nr)
    i1, j1 = _near_opposite(rlab, ra.astype(np.float64), rn, True)
    i2, j2 = _near_opposite(rlab, rb.astype(np.float64), rn, True)
    code = np.unique(np.concatenate([i1 * nr + j1, i2 * nr + j2]))
    i, j = code // nr, code % nr
    apart = (_f32_dot(ra[i], ra[j]) <= -1.0) | (_f32_dot(rb[i], rb[j]) <= -1.0)
    i, j = i[apart], j[apart]
    # The test is symmetric; make sure both directions are there exactly once.
    code = np.unique(np.concatenate([i * nr + j, j * nr + i]))
    i, j = code // nr, code % nr
    corr_sum = np.stack([np.bincount(i, rep_sum[j, k], minlength=nr) for k in range(3)], axis=1)
    corr_w = np.bincount(i, rep_w[j], minlength=nr)
    return corners, corr_sum[rep_of], corr_w[rep_of]


def _f32_inputs(p, uv, n_orig, n_unit):
    """Positions, UVs and normals as mikktspace.c sees them: float32.

    Positions and UVs are the power-of-two-rescaled ones (the same float32 arithmetic
    up to that exact scale, without overflow); normals are the given ones where they are
    unit to 1e-3 (mikktspace.c projects with them as given), the unit ones elsewhere.
    """
    length = _norm(n_orig)
    as_given = np.abs(length - 1.0) < 1e-3
    n32 = np.where(as_given[:, None], n_orig, n_unit).astype(np.float32)
    return p.astype(np.float32), uv.astype(np.float32), n32


def _tangents_mikktspace(p_orig, n_orig, uv_orig, p, n, uv, faces):
    """MikkTSpace's result, vectorised (see `compute_tangents` for what differs)."""
    nf = len(faces)
    corners = faces.ravel()
    wid = _weld(p_orig, n_orig, uv_orig, faces)  # (3F,) welded vertex per corner
    nc = n[corners]  # unit normal per corner

    # Degenerate: two positions bit-identical. Such triangles take part in nothing.
    q = p_orig[faces]
    degen = (q[:, 0] == q[:, 1]).all(1) | (q[:, 0] == q[:, 2]).all(1) | (q[:, 1] == q[:, 2]).all(1)

    vos, _, area, area_ok, vos_ok, vot_ok = _face_terms(p, uv, faces)
    good = area_ok & vos_ok & vot_ok & ~degen  # the rest is MikkTSpace's GROUP_WITH_ANY
    orient = np.where(good, np.where(area > 0, 1, -1), 0).astype(np.int64)

    # Neighbours across welded edges with opposite winding, non-degenerate faces only.
    live = np.flatnonzero(~degen)
    hf = np.repeat(live, 3)
    hi_ = np.tile(np.arange(3), len(live))
    ha = wid[hf * 3 + hi_]
    hb = wid[hf * 3 + (hi_ + 1) % 3]
    h1, h2 = _pair_half_edges(ha, hb)
    fa, fb = hf[h1], hf[h2]

    _adopt_orientation(orient, fa, fb)

    # Corners around one welded vertex are grouped when their faces share an edge at that
    # vertex and have the same orientation: connected components over corners.
    same = orient[fa] == orient[fb]
    fa, fb, ia, ib = fa[same], fb[same], hi_[h1[same]], hi_[h2[same]]
    link_a = np.concatenate([fa * 3 + ia, fa * 3 + (ia + 1) % 3])
    link_b = np.concatenate([fb * 3 + (ib + 1) % 3, fb * 3 + ib])
    label = _components(3 * nf, link_a, link_b)

    # Contribution of good corners: face tangent projected on the vertex normal, unit,
    # weighted by the corner angle measured in the tangent plane.
    good_c = np.repeat(good, 3)
    tdir = vos * np.where(area > 0, 1.0, -1.0)[:, None]
    tproj, _ = _project_unit(np.repeat(tdir, 3, axis=0), nc)
    pc = p[corners].reshape(nf, 3, 3)
    prev = pc[:, [2, 0, 1]].reshape(-1, 3)
    nxt = pc[:, [1, 2, 0]].reshape(-1, 3)
    cur = pc.reshape(-1, 3)
    v1, _ = _project_unit(prev - cur, nc)
    v2, _ = _project_unit(nxt - cur, nc)
    angle = np.arccos(np.clip(_dot(v1, v2), -1.0, 1.0))
    wgt = np.where(good_c, angle, 0.0)
    lg = label[good_c]
    sums = np.stack(
        [np.bincount(lg, tproj[good_c, k] * wgt[good_c], minlength=3 * nf) for k in range(3)],
        axis=1,
    )
    angle_sum = np.bincount(lg, wgt[good_c], minlength=3 * nf)
    has_good = np.bincount(lg, minlength=3 * nf) > 0

    # MikkTSpace's subgroups: a good corner leaves out the faces of its group whose
    # float32 vOs or vOt is exactly opposite to its own.
    f32 = _f32_inputs(p, uv, n_orig, n)
    vos32, vot32 = _f32_face_dirs(f32[0], f32[1], faces)
    # (astype: bincount of nothing is an integer array)
    t, weight = sums[label].astype(np.float64), angle_sum[label].astype(np.float64)
    c, left_sum, left_w = _subgroup_corrections(
        label, good_c, nc, f32[2][corners], vos32, vot32, tproj, wgt
    )
    t[c] -= left_sum
    weight[c] -= left_w
    valid = has_good[label] & (_norm(t) > _REL_EPS * weight)
    w = np.repeat(orient, 3).astype(np.float64)
    frames = _finalize(t, nc, w, valid)

    # Degenerate triangles copy the frame of the first corner (in face order) of a
    # non-degenerate triangle with the same welded vertex; fallback if there is none.
    if degen.any():
        dc = np.flatnonzero(np.repeat(degen, 3))
        src_c = np.flatnonzero(~np.repeat(degen, 3))
        uw, first = np.unique(wid[src_c], return_index=True)
        k = np.searchsorted(uw, wid[dc])
        k = np.minimum(k, max(len(uw) - 1, 0))
        found = (uw[k] == wid[dc]) if len(uw) else np.zeros(len(dc), bool)
        frames[dc[found]] = frames[src_c[first[k[found]]]]
        lost = dc[~found]
        frames[lost] = _finalize(
            np.zeros((len(lost), 3)), nc[lost], np.ones(len(lost)), np.zeros(len(lost), bool)
        )
    return frames.reshape(nf, 3, 4)


# ------------------------------------------------------------------------------- public


def compute_tangents(positions, normals, uvs, faces, method: str = "mikktspace") -> np.ndarray:
    """Per-corner tangents (F, 3, 4) float32 of a triangle mesh: (T.xyz, w), B = w N x T.

    positions (V, 3), normals (V, 3), uvs (V, 2) in the OpenGL convention (origin
    bottom-left), faces (F, 3) integer. `method` is one of `METHODS`:

    face
        The lab's per-triangle formula T = f (d2.v e1 - d1.v e2), f = 1 / UV area, made
        orthogonal to each corner's normal; w = sign of the UV area. Zero UV area: fallback.
    vertex
        Lengyel 2001: per vertex index (the mesh as given, no welding) sum dp/du and dp/dv
        of the faces using it, Gram-Schmidt against the vertex normal, w = sign of
        dot(cross(N, T), sum dp/dv). Every corner of a vertex gets the same frame, so on a
        welded mirror seam the two sides' tangents cancel or one side wins, and one side
        gets the wrong handedness: the flaw MikkTSpace's splitting fixes.
    mikktspace
        MikkTSpace (mmikk/MikkTSpace, default 180 degree threshold), triangles only:

        * corners are welded only when position, normal and UV are bit-identical (on the
          values given; MikkTSpace sees them as float32);
        * per face, vOs = dp/du direction (sign of the UV area folded in); faces with zero
          UV area or no dp/du or dp/dv are "group with anything" and add to no average;
        * triangles with two bit-identical positions are degenerate: left out of all
          grouping, each corner copies the frame of the first non-degenerate corner (in
          face order) at the same welded vertex, as MikkTSpace does;
        * grouping is the faithful one: around a welded vertex, corners of faces that
          share an edge (welded, opposite winding) and have the same orientation are
          joined, transitively (connected components), so mirror seams split while
          separate fans of one orientation at a vertex stay separate;
        * a group's tangent is the sum of its good faces' vOs, each projected on the
          vertex normal, normalised and weighted by the corner angle in the tangent plane.

        Where this differs from MikkTSpace: (1) MikkTSpace lets a zero-UV-area face take
        the orientation of whichever group reaches it first in its traversal (its one
        admitted order dependency); here it takes the majority orientation of its
        edge-neighbours, breadth first from the good faces, +1 on ties, so the result does
        not depend on face order. (2) Corners that MikkTSpace leaves at its default
        ((1, 0, 0), w = -1, not orthogonal to N) or at a zero vector (every tangent in
        the group projects to zero, or the tangents left in its subgroup cancel exactly)
        get the fallback frame with w = +1. (3) Subgroups by the angular threshold are
        formed as MikkTSpace forms them at 180 degrees: a good corner's average leaves out
        the good faces of its group whose projected, normalised vOs or vOt has a float32
        dot product <= -1 with its own (mikktspace.c: `fCosS > fThresCos && fCosT >
        fThresCos` with fThresCos = (float)cos(pi) = -1.0f). Only that test follows
        mikktspace.c's float32 arithmetic step by step (on the float32 inputs, positions
        and UVs rescaled by a power of two, normals as given where they are unit to
        1e-3), so, as there, whether two nearly opposite tangents split can depend on
        which corner a face lists first. Exactly opposite tangents come from an off-pole
        UV pole or a fold; where the tangents left nearly cancel, MikkTSpace's float32
        sum keeps fewer digits than this float64 one. (4) Zero tests are relative (1e-9)
        where MikkTSpace compares with FLT_MIN, and the arithmetic is float64, so
        near-degenerate slivers whose float32 tangent is rounding noise can differ (a
        UV sphere's pole rows, whose positions differ by sin(pi)). (5) MikkTSpace's
        BuildNeighborsFast never sub-sorts the last run of edges (those with the largest
        first welded index), so it can miss an adjacency there and split a vertex into two
        groups; every edge is paired here. Checked against mikktspace.c compiled with that
        fix: equal to float32 rounding (1.6e-7) on meshes without zero-UV-area faces,
        slivers or cancelling tangents, exactly opposite ones included.
        Non-manifold edges are paired like MikkTSpace (k-th with k-th in face order), so
        there, as in MikkTSpace, face order matters.
    """
    if method not in METHODS:
        raise ValueError(f"unknown tangent method {method!r}, expected one of {METHODS}")
    p0, n0, uv0, f = _validate(positions, normals, uvs, faces)
    if len(f) == 0:
        return np.zeros((0, 3, 4), dtype=np.float32)
    p, uv, n = _pow2_rescale(p0), _pow2_rescale(uv0), _unit_rows(n0)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        if method == "face":
            out = _tangents_face(p, n, uv, f)
        elif method == "vertex":
            out = _tangents_vertex(p, n, uv, f)
        else:
            out = _tangents_mikktspace(p0, n0, uv0, p, n, uv, f)
    if not np.isfinite(out).all():  # cannot happen by construction; refuse to hand it out
        raise AssertionError("compute_tangents produced a non-finite tangent")
    return out


def split_by_corner_tangents(positions, normals, uvs, faces, corner_tangents):
    """Per-vertex arrays that reproduce per-corner frames exactly.

    Renderers interpolate per-vertex attributes, so a vertex whose corners carry different
    tangents (xyz or w, compared bit for bit with -0.0 == 0.0) is duplicated, once per
    distinct tangent; a vertex whose corners agree stays shared. Returns (positions,
    normals, uvs, tangents (V', 4) float32, faces (F, 3) uint32); new vertices are ordered
    by original vertex index, vertices no face uses are dropped.
    """
    _, _, _, f = _validate(positions, normals, uvs, faces)
    ct = np.asarray(corner_tangents, dtype=np.float32)
    if ct.shape != (len(f), 3, 4):
        raise ValueError(f"corner_tangents must have shape ({len(f)}, 3, 4), got {ct.shape}")
    flat = ct.reshape(-1, 4) + np.float32(0.0)  # -0.0 -> 0.0
    if not np.isfinite(flat).all():
        bad = int(np.flatnonzero(~np.isfinite(flat).all(axis=1))[0])
        raise ValueError(f"corner_tangents[{bad // 3}, {bad % 3}] is not finite")
    vid = f.ravel()
    bits = np.ascontiguousarray(flat).view(np.uint32)
    order = np.lexsort((bits[:, 3], bits[:, 2], bits[:, 1], bits[:, 0], vid))
    sv, sb = vid[order], bits[order]
    new = np.ones(len(order), dtype=bool)
    new[1:] = (sv[1:] != sv[:-1]) | (sb[1:] != sb[:-1]).any(axis=1)
    ids = np.cumsum(new) - 1
    new_index = np.empty(len(order), dtype=np.int64)
    new_index[order] = ids
    src = sv[new]
    pos_in = np.asarray(positions)
    nrm_in = np.asarray(normals)
    uv_in = np.asarray(uvs)
    return (
        pos_in[src].copy(),
        nrm_in[src].copy(),
        uv_in[src].copy(),
        flat[order][new].copy(),
        new_index.reshape(-1, 3).astype(np.uint32),
    )
