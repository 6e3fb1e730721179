"""A part as the asset checks see it (`CheckPart`) and what several checks derive from it
once (`Geometry`: UV islands, per-face UV derivatives, corner frames).

Conventions are `nmcompare.conventions`': UVs bottom-left origin (v up), images (H, W, C)
with row 0 at the top, B = w cross(N, T). The normal map is held as *stored* values (in
[0, 1] for 8- and 16-bit files, never linearised, green and `scale` not yet applied),
because two checks (`green`, `encoding`) judge the stored values themselves.
"""

from __future__ import annotations

import functools
import weakref
from dataclasses import dataclass

import numpy as np

from nmcompare.checks.asset.texel_raster import island_texels
from nmcompare.checks.validate import uv_islands
from nmcompare.core.conventions import adjust_encoded_normals
from nmcompare.core.tangents import compute_tangents

FLOAT32_ROUNDING = 2.0**-24
"""Relative rounding of a float32 (half an ulp): glTF stores positions and UVs in float32,
so a sign of an area smaller than what this rounding can move is not in the file."""
SIGN_MARGIN = 8.0
"""How many float32 roundings of the inputs a signed area must exceed to have a sign: the
area's rounding error is at most a few roundings of each input times the edge lengths."""


_PER_MAP: dict = {}
"""(id(map), what) -> a value derived from a whole normal map, while the map lives."""


def per_map(texels: np.ndarray, what: tuple, make):
    """`make()` once per map (by identity) and `what`, for every part that shares it.

    Parts of one material share one stored map (`load.load_parts` reads an image once), and
    what is derived from the whole image is the map's, not the part's: made per part, 64
    parts of one 4096^2 map held 64 adjusted copies of it (`validate` of
    benchmarks/bench_asset_views.py --primitives 64: 17.5 GiB peak) and computed them 64
    times. The entry goes with the map (a finalizer), so a reused id never finds it.
    """
    key = (id(texels), what)
    if key in _PER_MAP:
        return _PER_MAP[key]
    value = make()
    for array in value if isinstance(value, tuple) else (value,):
        if isinstance(array, np.ndarray):
            array.flags.writeable = False  # shared: no part may change it
    try:
        weakref.finalize(texels, _PER_MAP.pop, key, None)
    except TypeError:  # not weak-referenceable: not shared
        return value
    _PER_MAP[key] = value
    return value


@dataclass
class CheckPart:
    """One part of an asset (a glTF primitive, an OBJ material's faces), in world space.

    positions, normals (V, 3), uvs (V, 2, OpenGL convention), faces (F, 3); `tangents`
    (V, 4) is the file's TANGENT (unit xyz, w = +-1) or None. `normal_map` (H, W, 3)
    float32 holds the stored values of the part's normal map or None; `convention` is the
    green convention the file declares (glTF: always opengl), `scale` the normal scale
    (glTF normalTexture.scale, OBJ -bm). `container` is "gltf" or "obj". The texture-space
    checks look at the texels each UV island covers (`texel_raster`, drawn on first use);
    `texel_islands` (H, W) int32 gives them instead (-1: no island), and `whole_image=True`
    treats the whole image as one region (island -1).
    """

    label: str
    positions: np.ndarray
    normals: np.ndarray
    uvs: np.ndarray
    faces: np.ndarray
    tangents: np.ndarray | None = None
    normal_map: np.ndarray | None = None
    map_name: str | None = None
    convention: str = "opengl"
    scale: float = 1.0
    container: str = "gltf"
    material: str = ""
    texel_islands: np.ndarray | None = None
    whole_image: bool = False
    map_users: int = 1
    """Parts whose `normal_map` is this very array (`load.load_parts`): above 1, what is
    derived from the whole map is made once for them (`per_map`)."""

    @functools.cached_property
    def geometry(self) -> Geometry:
        return Geometry(self)


def _unit(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rows of `a` made unit length, and their lengths (zero rows stay zero)."""
    length = np.sqrt(np.einsum("...i,...i->...", a, a))
    return a / np.where(length > 0, length, 1.0)[..., None], length


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.einsum("...i,...i->...", a, b)


def project_unit(v: np.ndarray, n: np.ndarray, rel: float = 1e-6):
    """v made orthogonal to unit n and unit; (result, ok) where ok says the projection kept
    more than `rel` of v's length (v not parallel to n, not zero)."""
    p = v - _dot(v, n)[..., None] * n
    unit, length = _unit(p)
    vlen = np.sqrt(_dot(v, v))
    return unit, (length > rel * vlen) & (vlen > 0)


def angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angle between unit vectors in degrees (atan2: exact near 0 and 180)."""
    return np.degrees(np.arctan2(np.sqrt(_dot(c := np.cross(a, b), c)), _dot(a, b)))


class Geometry:
    """Per-face and per-corner quantities of a part, computed on first use.

    Face terms: world edges e1, e2, the doubled signed UV area `uv_area` (negative on a
    mirrored face), the geometric normal `ng = e1 x e2` and the UV direction `dpdu`
    (dP/du times |uv_area|: the +u direction in the world). `uv_ok` / `geo_ok` say whether
    the UV area's and the geometric area's signs are determined by the float32 inputs.
    """

    def __init__(self, part: CheckPart):
        self.part = part
        self.faces = np.asarray(part.faces, np.int64)
        self.nf = len(self.faces)

    @functools.cached_property
    def islands(self) -> tuple[np.ndarray, np.ndarray]:
        """(island per face, orientation per island), `nmcompare.validate.uv_islands`."""

        p = self.part
        return uv_islands(p.positions, p.normals, p.uvs, self.faces)

    @property
    def island(self) -> np.ndarray:
        return self.islands[0]

    @property
    def n_islands(self) -> int:
        return int(self.island.max()) + 1 if self.nf else 0

    @functools.cached_property
    def terms(self) -> dict[str, np.ndarray]:
        p = np.asarray(self.part.positions, np.float64)
        uv = np.asarray(self.part.uvs, np.float64)
        f = self.faces
        e1, e2 = p[f[:, 1]] - p[f[:, 0]], p[f[:, 2]] - p[f[:, 0]]
        d1, d2 = uv[f[:, 1]] - uv[f[:, 0]], uv[f[:, 2]] - uv[f[:, 0]]
        uv_area = d1[:, 0] * d2[:, 1] - d2[:, 0] * d1[:, 1]
        ng = np.cross(e1, e2)
        # dP/du * uv_area = d2.v e1 - d1.v e2; times sign(uv_area) it points along +u.
        dpdu = (d2[:, 1, None] * e1 - d1[:, 1, None] * e2) * np.sign(uv_area)[:, None]
        uv_scale = max(float(np.abs(uv).max()) if uv.size else 0.0, 1e-30)
        p_scale = max(float(np.abs(p).max()) if p.size else 0.0, 1e-30)
        ld1, ld2 = np.linalg.norm(d1, axis=1), np.linalg.norm(d2, axis=1)
        le1, le2 = np.linalg.norm(e1, axis=1), np.linalg.norm(e2, axis=1)
        uv_noise = SIGN_MARGIN * FLOAT32_ROUNDING * uv_scale * (ld1 + ld2)
        p_noise = SIGN_MARGIN * FLOAT32_ROUNDING * p_scale * (le1 + le2)
        ng_len = np.linalg.norm(ng, axis=1)
        return {
            # dP/du's direction moves by about uv_noise / |uv_area| radians when each UV moves
            # by its float32 rounding: how well the file determines the face's UV direction.
            "uv_direction_noise": uv_noise / np.maximum(np.abs(uv_area), 1e-300),
            "uv_area": uv_area,
            "ng": ng,
            "dpdu": dpdu,
            "uv_ok": (np.abs(uv_area) > uv_noise) & (np.abs(uv_area) > 1e-9 * ld1 * ld2),
            "geo_ok": (ng_len > p_noise) & (ng_len > 1e-9 * le1 * le2),
            "area": 0.5 * ng_len,
        }

    @functools.cached_property
    def texel_islands(self) -> np.ndarray | None:
        """(H, W) island per texel of the normal map (-1: none), or None: the whole image."""
        p = self.part
        if p.texel_islands is not None:
            return np.asarray(p.texel_islands)
        if p.whole_image or p.normal_map is None:
            return None

        h, w = p.normal_map.shape[:2]
        return island_texels(p.uvs, self.faces, self.island, w, h)

    @functools.cached_property
    def corner_normals(self) -> np.ndarray:
        """(F, 3, 3) unit vertex normals at each face corner."""
        return _unit(np.asarray(self.part.normals, np.float64)[self.faces])[0]

    @functools.cached_property
    def supplied(self) -> np.ndarray | None:
        """(F, 3, 4) the file's tangents per corner, T made orthogonal to N and unit as a
        shader's Gram-Schmidt does (zero where T is parallel to N), w as +-1; None without."""
        if self.part.tangents is None:
            return None
        t = np.asarray(self.part.tangents, np.float64)[self.faces]
        xyz, ok = project_unit(t[..., :3], self.corner_normals)
        out = np.zeros(t.shape)
        out[..., :3] = np.where(ok[..., None], xyz, 0.0)
        out[..., 3] = np.where(t[..., 3] < 0, -1.0, 1.0)
        return out

    @functools.cached_property
    def mikktspace(self) -> np.ndarray:
        """(F, 3, 4) MikkTSpace from the part's own positions, normals and UVs."""

        p = self.part
        return compute_tangents(p.positions, p.normals, p.uvs, self.faces).astype(np.float64)

    @property
    def shading_tangents(self) -> np.ndarray:
        """The frames the asset means to be shaded with: its TANGENT, else MikkTSpace
        (what glTF tells a viewer to compute)."""
        return self.supplied if self.supplied is not None else self.mikktspace

    @functools.cached_property
    def shading_map(self) -> np.ndarray | None:
        """The normal map as OpenGL-green texels with `scale` applied (what a shader
        decodes with 2 v - 1), from the stored values and the declared convention."""
        p = self.part
        if p.normal_map is None:
            return None
        return per_map(
            p.normal_map,
            ("shading", p.convention, float(p.scale)),
            lambda: adjust_encoded_normals(p.normal_map[..., :3], p.convention, p.scale),
        )


ANGLE_BIN_DEG = 0.05
"""Bin width of `angle_percentiles`' histograms: percentiles of angles to 0.025 degrees."""


def angle_percentiles(group, angle, weight, n_groups: int, qs) -> np.ndarray:
    """`grouped_weighted_percentiles` of angles in [0, 180] degrees from one weighted
    histogram per group (bins of `ANGLE_BIN_DEG`, the bin's centre returned): linear in the
    corners, where the sort costs n log n; the sort is used when the histograms would
    outnumber the values."""
    bins = round(180.0 / ANGLE_BIN_DEG)
    if n_groups * bins > max(4 * len(angle), 1 << 20):
        return grouped_weighted_percentiles(group, angle, weight, n_groups, qs)
    b = np.clip((np.asarray(angle) / ANGLE_BIN_DEG).astype(np.int64), 0, bins - 1)
    hist = np.bincount(group * bins + b, weight, minlength=n_groups * bins)
    cum = np.cumsum(hist.reshape(n_groups, bins), axis=1)
    total = cum[:, -1:]
    out = np.full((n_groups, len(qs)), np.nan)
    has = total[:, 0] > 0
    for k, q in enumerate(np.asarray(qs, np.float64) / 100.0):
        idx = np.argmax(cum >= q * total * (1 - 1e-12), axis=1)
        out[has, k] = ((idx + 0.5) * ANGLE_BIN_DEG)[has]
    return out


def grouped_weighted_percentiles(
    group: np.ndarray, value: np.ndarray, weight: np.ndarray, n_groups: int, qs
) -> np.ndarray:
    """(n_groups, len(qs)) weighted percentiles (q in 0..100) of `value` per `group`: the
    smallest value whose cumulative weight reaches q% of its group's weight. One sort; NaN
    for a group with no weight."""
    qs = np.asarray(qs, np.float64) / 100.0
    out = np.full((n_groups, len(qs)), np.nan)
    keep = weight > 0
    group, value, weight = group[keep], value[keep], weight[keep]
    if not len(group):
        return out
    # One argsort of a composite key (group + value scaled into [0, 0.5]) instead of a
    # lexsort of two columns: three times faster on millions of corners, and the value's
    # order within a group is kept to 2^-30 of its range.
    lo, hi = float(value.min()), float(value.max())
    key = group + (value - lo) * (0.5 / (hi - lo) if hi > lo else 0.0)
    order = np.argsort(key)
    g, v, w = group[order], value[order], weight[order]
    cum = np.cumsum(w)
    total = np.bincount(g, w, minlength=n_groups)
    count = np.bincount(g, minlength=n_groups)
    end = np.cumsum(count)
    start = end - count
    before = np.concatenate([[0.0], cum])[start]
    has = count > 0
    for k, q in enumerate(qs):
        target = before + q * total
        idx = np.searchsorted(cum, target, side="left")
        idx = np.clip(idx, start, np.maximum(end - 1, start))
        out[has, k] = v[idx[has]]
    return out


def bilinear_repeat(texels: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Bilinear lookup with repeat wrap of (H, W, C) texels at OpenGL UVs (..., 2), texel
    centres at half-integers (as OpenGL's GL_LINEAR + GL_REPEAT samples)."""
    h, w = texels.shape[:2]
    x = uv[..., 0] * w - 0.5
    y = (1.0 - uv[..., 1]) * h - 0.5
    x0, y0 = np.floor(x), np.floor(y)
    fx, fy = (x - x0)[..., None], (y - y0)[..., None]
    x0 = x0.astype(np.int64) % w
    y0 = y0.astype(np.int64) % h
    x1, y1 = (x0 + 1) % w, (y0 + 1) % h
    t = texels
    top = t[y0, x0] * (1 - fx) + t[y0, x1] * fx
    bottom = t[y1, x0] * (1 - fx) + t[y1, x1] * fx
    return top * (1 - fy) + bottom * fy
