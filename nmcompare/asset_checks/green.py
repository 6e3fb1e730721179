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

from .part import CheckPart
from .result import FAIL, PASS, UNDECIDED, CheckResult, Row, not_applicable, worst_status
from .texels import WHOLE_IMAGE, block_labels, labels_of, row_blocks

NAME = "green"
MIN_CONFIDENCE = 3.0
"""Energy ratio below which the convention is undecided. Placeholder to calibrate (see the
module `nmcompare.asset_checks`); facts.md: 10-80 on maps with clear relief, near 1 on
maps of fine noise."""
MIN_BLOCKS = 64
"""2x2 texel blocks an island needs before its ratio means anything (an 8x8 texel patch)."""
MIN_Z = 0.1
"""Texels whose decoded z is at most this are left out of the curl (slopes beyond 10)."""
MAX_CONFIDENCE = 1e6
"""Cap of the reported ratio (a synthetic exact gradient has zero curl in one reading)."""


def curl_energies(stored: np.ndarray, labels: np.ndarray | None, n_labels: int):
    """(E_opengl, E_directx, blocks) per label: sums of the squared curl of each reading over
    the 2x2 blocks wholly inside the label, in (1 / UV unit)^2, and the block counts."""
    h, w = stored.shape[:2]
    e_gl = np.zeros(n_labels)
    e_dx = np.zeros(n_labels)
    blocks = np.zeros(n_labels, np.int64)
    for r0, r1 in row_blocks(h):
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
        c_gl = (du + dv).astype(np.float64) ** 2
        c_dx = (dv - du).astype(np.float64) ** 2
        lab = block_labels(labels, r0, r1 + 1, w)
        ok = valid[:-1] & valid[1:]
        ok &= np.roll(ok, -1, axis=1)
        same = (lab[:-1] == lab[1:]) & (lab[:-1] == np.roll(lab[:-1], -1, axis=1))
        same &= lab[1:] == np.roll(lab[1:], -1, axis=1)
        keep = ok & same & (lab[:-1] >= 0)
        key = lab[:-1][keep]
        e_gl += np.bincount(key, c_gl[keep], minlength=n_labels)
        e_dx += np.bincount(key, c_dx[keep], minlength=n_labels)
        blocks += np.bincount(key, minlength=n_labels)
    return e_gl, e_dx, blocks


def _verdict(e_gl: float, e_dx: float, blocks: int):
    """(detected, confidence) from the two energies."""
    low, high = min(e_gl, e_dx), max(e_gl, e_dx)
    confidence = MAX_CONFIDENCE if low <= high / MAX_CONFIDENCE else high / low
    if high == 0 or blocks < MIN_BLOCKS:
        return "undecided", 1.0
    detected = "opengl" if e_gl < e_dx else "directx"
    return (detected if confidence >= MIN_CONFIDENCE else "undecided"), float(confidence)


def check(part: CheckPart) -> CheckResult:
    if part.normal_map is None:
        return not_applicable(NAME, part.label, "the part has no normal map", "ratio")
    labels, n_labels, ids = labels_of(part, part.normal_map.shape[:2])
    e_gl, e_dx, blocks = curl_energies(part.normal_map, labels, n_labels)
    required = "opengl" if part.container == "gltf" else part.convention
    rows = []
    orientation = part.geometry.islands[1] if labels is not None else None
    for k, island in enumerate(ids):
        detected, confidence = _verdict(e_gl[k], e_dx[k], int(blocks[k]))
        if detected == "undecided":
            status = UNDECIDED
        else:
            status = PASS if detected == required else FAIL
        values = {
            "detected": detected,
            "declared": part.convention,
            "confidence": confidence,
            "energy_opengl": float(e_gl[k] / max(blocks[k], 1)),
            "energy_directx": float(e_dx[k] / max(blocks[k], 1)),
            "blocks": int(blocks[k]),
        }
        mirrored = None if orientation is None else bool(orientation[island] < 0)
        rows.append(Row(status, confidence, island=island, mirrored=mirrored, values=values))
    total_gl, total_dx, total_blocks = float(e_gl.sum()), float(e_dx.sum()), int(blocks.sum())
    detected, confidence = _verdict(total_gl, total_dx, total_blocks)
    status = worst_status(r.status for r in rows)
    name = part.map_name or "the normal map"
    region = "the whole image" if labels is None else f"{len(rows)} island(s)"
    fix = None
    failing = [r for r in rows if r.status == FAIL]
    if failing:
        where = (
            "" if labels is None
            else f" on island(s) {', '.join(str(r.island) for r in failing[:5])}"
            + (f" (and {len(failing) - 5} more)" if len(failing) > 5 else "")
        )  # fmt: skip
        wrong = failing[0].values["detected"]
        if part.container == "gltf":
            fix = (
                f"flip the green channel of {name}{where}: it is DirectX (confidence "
                f"{failing[0].figure:.1f}), and glTF requires OpenGL"
            )
        else:
            fix = (
                f"{name}{where} reads as {wrong} (confidence {failing[0].figure:.1f}) but the "
                f"scene declares {part.convention}: flip its green channel or declare "
                f"normal_convention: {wrong}"
            )
    message = (
        f"detected {detected} over {region} (confidence {confidence:.1f}, "
        f"{total_blocks} texel blocks); declared {part.convention}"
    )
    return CheckResult(
        NAME, part.label, status, float(confidence), "ratio",
        "larger over smaller curl energy of the two green readings (whole part)",
        MIN_CONFIDENCE, message, fix, rows,
        values={"detected": detected, "declared": part.convention, "required": required,
                "region": "whole image" if labels is None else "islands"},
    )  # fmt: skip


__all__ = ["NAME", "WHOLE_IMAGE", "check", "curl_energies"]
