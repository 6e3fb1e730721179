"""`green`: the normal map's green convention, read from its content.

A tangent-space map baked from a height field h stores n ~ (-h_u, -h_v, 1), so its slope
field (a, b) = (-x/z, -y/z) is a gradient and its curl db/du - da/dv vanishes. Read with
green inverted the field is (a, -b), whose curl is -2 h_uv. So the two hypotheses, green
+v (OpenGL) and green -v (DirectX), are compared by the curl energy of each reading over
the island's texels; the ratio of the larger to the smaller is the confidence.

The texel grid: columns grow with u, rows grow *down* while v grows up, so d/du = W d/dcol
and d/dv = -H d/drow (UV units: a non-square map's texels are not square in UV space).
The curl is the circulation around each 2x2 block of texel centres (central differences
averaged over the block's two rows or columns): for a gradient sampled at texel centres the
two mixed-derivative estimates cancel to second order in the texel size. Blocks wrap around
the image (repeat) and count for an island only when all four texels are that island's.
Texels with z <= `MIN_Z` (slopes over 10) are left out: a normal at the horizon has no
height-field slope. A discontinuity (an island's
border in a whole-image reading, a hard crease in the bake) adds the same energy to both
readings, so it pulls the ratio toward 1 (undecided), never toward the wrong answer.
"""

from __future__ import annotations

import numpy as np

from nmcompare.checks.asset.part import CheckPart, per_map
from nmcompare.checks.asset.result import FAIL, PASS, UNDECIDED, CheckResult, Row, not_applicable
from nmcompare.checks.asset.texels import WHOLE_IMAGE, block_labels, labels_of, row_blocks

NAME = "green"
MIN_CONFIDENCE = 3.0
"""Energy ratio (pooled over a part's island blocks) below which the convention is
undecided. Measured on the Khronos glTF samples (17 maps): OpenGL at 61 (NormalTangentTest,
-MirrorTest), 27.9 (BoomBox), 3.0-6.1 (Avocado, Lantern, FlightHelmet's metal and glass,
StainedGlassLamp's frame), 1.0-2.0 on fine-noise, leather and flat maps; the two maps that
lean DirectX, StainedGlassLamp's base (2.7) and DamagedHelmet (2.2), are maps with DirectX
islands (see `ISLAND_MIN_CONFIDENCE`). Inverting green swaps the two energies exactly, so an
inverted map is caught at the confidence its intact copy reached: at 3, Avocado (4.1) and
everything above it. facts.md: 10-80 on maps with clear relief, near 1 on fine noise."""
ISLAND_MIN_CONFIDENCE = 5.0
"""The same for one island, which fails alone when it reads the other way at this
confidence (an inconsistent map). Higher than the part's: an island is a smaller sample,
and where shells are stacked in UV space its texels are shared. Measured on the Khronos
samples: on maps whose pooled reading is OpenGL, islands reading DirectX reach 4.6
(FlightHelmet's metal parts: two stacked washer shells); above 5: 5 islands of
DamagedHelmet (up to 11; KhronosGroup/glTF-Sample-Assets issue 59 reports its normal map's
light directions inconsistent between parts) and 11 + 6 islands of StainedGlassLamp's
hardware and base maps (up to 8.9; an octagonal plate's bevel there reads as DirectX by eye
too: its rim's red and green profiles run the same way from every side)."""
GEOMETRY_MIN_CORRELATION = 0.3
"""`frame_correlation` overrules a curl verdict (to undecided) when both its correlations
are at least this large and its green reading is the other one. FlightHelmet's metal,
leather and glass parts: x +0.59..+0.84, y +0.67..+0.87; Avocado +0.65 / +0.64; bakes
without smooth-normal corrections: |corr| < 0.2."""
CORRELATION_FACES = 200_000
MIN_ACTIVE_BLOCKS = 64
"""Blocks whose curl, in either reading, is above the stored values' quantisation noise
(`ACTIVE_FACTOR`) an island needs before its ratio means anything: flat regions carry no
relief, and a handful of textured texels is not evidence (NormalTangentTest has an island of
53,000 blocks whose energy is that of two quantisation-sized blocks, at ratio 0.22)."""
ACTIVE_FACTOR = 2.0
"""A block is active when |curl| > ACTIVE_FACTOR * q * (W + H), q the stored values' step
(1/255 for 8 bits): the curl a step in one texel's slope can make is about q (W + H)."""
MIN_Z = 0.1
"""Texels whose decoded z is at most this are left out of the curl (slopes beyond 10)."""
MAX_CONFIDENCE = 1e6
"""Cap of the reported ratio (a synthetic exact gradient has zero curl in one reading)."""


def value_step(stored: np.ndarray) -> float:
    """The step between stored values: 1/255 or 1/65535 when every value is a multiple of it
    (8- or 16-bit images), else 2^-12 (float images, JPEG decoded to 8 bits is 1/255)."""
    sample = np.asarray(stored[:: max(1, stored.shape[0] // 64), :: max(1, stored.shape[1] // 64)])
    for levels in (255, 65535):
        codes = sample * levels
        if np.allclose(codes, np.round(codes), atol=1e-3):
            return 1.0 / levels
    return 2.0**-12


def _block_curls(stored: np.ndarray, r0: int, r1: int):
    """(c_opengl, c_directx, ok) of the 2x2 blocks whose top-left texel is in rows
    r0..r1-1 (rows and columns wrap): each reading's squared curl, float32, and whether all
    four texels are usable (decoded z > MIN_Z)."""
    h, w = stored.shape[:2]
    rows = np.arange(r0, r1 + 1) % h  # one more row: the blocks' lower texels
    t = stored[rows, :, :3].astype(np.float32) * np.float32(2) - np.float32(1)
    z = t[..., 2]
    valid = z > MIN_Z
    zs = np.where(valid, z, np.float32(1))
    a = np.where(valid, -t[..., 0] / zs, np.float32(0))
    b = np.where(valid, -t[..., 1] / zs, np.float32(0))
    del t, z, zs
    # b's column differences, averaged over the block's two rows
    db = np.roll(b, -1, axis=1) - b
    db_dcol = np.float32(0.5) * (db[:-1] + db[1:])
    da = a[1:] - a[:-1]  # a's row differences, averaged over the block's two columns
    da_drow = np.float32(0.5) * (da + np.roll(da, -1, axis=1))
    del db, da, a, b
    du = np.float32(w) * db_dcol  # d b / d u
    dv = np.float32(h) * da_drow  # -(d a / d v)
    ok = valid[:-1] & valid[1:]
    ok &= np.roll(ok, -1, axis=1)
    return np.square(du + dv), np.square(dv - du), ok


def curl_field(stored: np.ndarray):
    """`_block_curls` of the whole map: made once for the parts that share a map
    (`part.per_map`), 9 bytes a texel, instead of once per part."""
    blocks = [_block_curls(stored, r0, r1) for r0, r1 in row_blocks(stored.shape[0])]
    return tuple(np.concatenate(column) for column in zip(*blocks, strict=True))


def curl_energies(stored: np.ndarray, labels: np.ndarray | None, n_labels: int, field=None):
    """(E_opengl, E_directx, blocks, active) per label: sums of the squared curl of each
    reading over the 2x2 blocks wholly inside the label, in (1 / UV unit)^2, the block
    counts, and the counts of blocks above the quantisation noise. `field`: the map's
    `curl_field`, when the caller has it."""
    h, w = stored.shape[:2]
    e_gl = np.zeros(n_labels)
    e_dx = np.zeros(n_labels)
    blocks = np.zeros(n_labels, np.int64)
    active = np.zeros(n_labels, np.int64)
    noise = ACTIVE_FACTOR * value_step(stored) * (w + h)
    for r0, r1 in row_blocks(h):
        if field is None:
            c_gl, c_dx, ok = _block_curls(stored, r0, r1)
        else:
            c_gl, c_dx, ok = (column[r0:r1] for column in field)
        lab = block_labels(labels, r0, r1 + 1, w)
        same = (lab[:-1] == lab[1:]) & (lab[:-1] == np.roll(lab[:-1], -1, axis=1))
        same &= lab[1:] == np.roll(lab[1:], -1, axis=1)
        keep = ok & same & (lab[:-1] >= 0)
        key = lab[:-1][keep]
        e_gl += np.bincount(key, c_gl[keep], minlength=n_labels)
        e_dx += np.bincount(key, c_dx[keep], minlength=n_labels)
        blocks += np.bincount(key, minlength=n_labels)
        loud = np.maximum(c_gl, c_dx)[keep] > noise**2
        active += np.bincount(key[loud], minlength=n_labels)
    return e_gl, e_dx, blocks, active


def _verdict(e_gl: float, e_dx: float, active: int, threshold: float):
    """(detected, confidence) from the two energies."""
    low, high = min(e_gl, e_dx), max(e_gl, e_dx)
    confidence = MAX_CONFIDENCE if low <= high / MAX_CONFIDENCE else high / low
    if high == 0 or active < MIN_ACTIVE_BLOCKS:
        return "undecided", 1.0
    detected = "opengl" if e_gl < e_dx else "directx"
    return (detected if confidence >= threshold else "undecided"), float(confidence)


def frame_correlation(part: CheckPart) -> tuple[float, float]:
    """(corr_x, corr_y): a second, independent reading of the green channel.

    A bake onto a low-poly mesh with smooth vertex normals stores, besides the relief, the
    turn from the interpolated normal back to the flat face (its geometric normal Ng), so
    over many faces the map's stored x follows Ng . T and its y follows +-Ng . B, the sign
    being the green convention (+ for OpenGL). Area-weighted correlations over the faces
    (every k-th of a large part, `CORRELATION_FACES`), the map's nearest texel at each face's
    UV centroid, the part's tangent frames (TANGENT, else MikkTSpace). Near 0 when the bake
    stores relief only (or the normals are flat).
    """
    g = part.geometry
    # Every k-th face: a correlation's standard error over n faces is at most 1 / sqrt(n).
    pick = slice(None, None, max(1, g.nf // CORRELATION_FACES))
    frames = g.shading_tangents[pick]
    n = g.corner_normals[pick].mean(axis=1)
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-30)
    t = frames[..., :3].mean(axis=1)
    t -= np.sum(t * n, axis=1, keepdims=True) * n
    t /= np.maximum(np.linalg.norm(t, axis=1, keepdims=True), 1e-30)
    w = np.where(frames[..., 3].sum(axis=1) < 0, -1.0, 1.0)
    b = w[:, None] * np.cross(n, t)
    area = g.terms["area"][pick]
    ng = g.terms["ng"][pick] / np.maximum(2.0 * area, 1e-300)[:, None]
    h, w_ = part.normal_map.shape[:2]
    centre = np.asarray(part.uvs)[g.faces[pick]].mean(axis=1)  # nearest texel: a correlation
    col = np.floor(centre[:, 0] * w_).astype(np.int64) % w_
    row = np.floor((1.0 - centre[:, 1]) * h).astype(np.int64) % h
    m = part.normal_map[row, col, :2].astype(np.float64) * 2.0 - 1.0
    weight = area * (g.terms["uv_ok"] & g.terms["geo_ok"])[pick]

    def corr(x, y):
        if not weight.sum():
            return 0.0
        x = x - np.average(x, weights=weight)
        y = y - np.average(y, weights=weight)
        den = np.sqrt(np.sum(weight * x * x) * np.sum(weight * y * y))
        return float(np.sum(weight * x * y) / den) if den > 0 else 0.0

    return corr(m[:, 0], np.sum(ng * t, axis=1)), corr(m[:, 1], np.sum(ng * b, axis=1))


def check(part: CheckPart) -> CheckResult:
    if part.normal_map is None:
        return not_applicable(NAME, part.label, "the part has no normal map", "ratio")
    labels, n_labels, ids = labels_of(part, part.normal_map.shape[:2])
    field = None
    if part.map_users > 1:  # the map's curls once for its parts (`part.per_map`)
        field = per_map(part.normal_map, ("curl",), lambda: curl_field(part.normal_map))
    e_gl, e_dx, blocks, active = curl_energies(part.normal_map, labels, n_labels, field)
    required = "opengl" if part.container == "gltf" else part.convention
    rows = []
    orientation = part.geometry.islands[1] if labels is not None else None
    for k, island in enumerate(ids):
        detected, confidence = _verdict(
            e_gl[k],
            e_dx[k],
            int(active[k]),
            MIN_CONFIDENCE if labels is None else ISLAND_MIN_CONFIDENCE,
        )
        if detected == "undecided":
            status = UNDECIDED
        else:
            status = PASS if detected == required else FAIL
        values = {
            "detected": detected,
            "confidence": confidence,
            "energy_opengl": float(e_gl[k] / max(blocks[k], 1)),
            "energy_directx": float(e_dx[k] / max(blocks[k], 1)),
            "blocks": int(blocks[k]),
            "active_blocks": int(active[k]),
        }
        mirrored = None if orientation is None else bool(orientation[island] < 0)
        rows.append(Row(status, confidence, island=island, mirrored=mirrored, values=values))
    total_gl, total_dx = float(e_gl.sum()), float(e_dx.sum())
    detected, confidence = _verdict(total_gl, total_dx, int(active.sum()), MIN_CONFIDENCE)
    corr_x, corr_y = frame_correlation(part)
    geometry_says = None
    if abs(corr_x) >= GEOMETRY_MIN_CORRELATION and abs(corr_y) >= GEOMETRY_MIN_CORRELATION:
        geometry_says = "opengl" if corr_y > 0 else "directx"
    vetoed = detected != "undecided" and geometry_says not in (None, detected)
    if detected == "undecided" or vetoed:
        status = UNDECIDED
    else:
        status = PASS if detected == required else FAIL
    failing = [r for r in rows if r.status == FAIL]
    if failing and labels is not None:
        status = FAIL  # islands that read the other way: an inconsistent map
    name = part.map_name or "the normal map"
    region = "the whole image" if labels is None else f"{len(rows)} island(s)"
    fix = None
    if status == FAIL:
        wrong = "directx" if required == "opengl" else "opengl"
        worst = max(failing, key=lambda r: r.figure) if failing else None
        where = ""
        if failing and (detected != wrong or len(failing) < len(rows)):
            where = f" on island(s) {', '.join(str(r.island) for r in failing[:5])}" + (
                f" (and {len(failing) - 5} more)" if len(failing) > 5 else ""
            )
        # islands named: their own confidence (the part's pooled one may be the other way)
        shown = (
            f"island confidence up to {worst.figure:.1f}"
            if worst and where
            else f"confidence {confidence:.1f}"
        )
        if part.container == "gltf":
            fix = (
                f"flip the green channel of {name}{where}: "
                f"{'they read' if where else 'it is'} DirectX ({shown}), and glTF requires OpenGL"
            )
        else:
            fix = (
                f"{name}{where} reads as {wrong} ({shown}) but the scene "
                f"declares {part.convention}: flip its green channel or declare "
                f"normal_convention: {wrong}"
            )
    message = (
        f"detected {detected} over {region} (confidence {confidence:.1f}, "
        f"{int(active.sum())} active texel blocks)"
        + (f", {len(failing)} island(s) reading {failing[0].values['detected']}" if failing else "")
        + f"; frame correlation x {corr_x:+.2f}, y {corr_y:+.2f}"
        + (" contradicts it: undecided" if vetoed else "")
        + f"; declared {part.convention}"
    )
    return CheckResult(
        NAME, part.label, status, float(confidence), "ratio",
        "larger over smaller curl energy of the two green readings (whole part)",
        MIN_CONFIDENCE, message, fix, rows,
        values={"detected": detected, "declared": part.convention, "required": required,
                "region": "whole image" if labels is None else "islands",
                "island_min_confidence": ISLAND_MIN_CONFIDENCE,
                "frame_correlation_x": corr_x, "frame_correlation_y": corr_y,
                "frame_reading": geometry_says},
    )  # fmt: skip


__all__ = ["NAME", "WHOLE_IMAGE", "check", "curl_energies"]
