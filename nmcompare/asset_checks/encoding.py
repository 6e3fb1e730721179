"""`encoding`: decoded texel lengths |2 rgb - 1| of the stored values, before normalising.

A tangent-space map stores unit normals, so lengths sit at 1 up to quantisation (an 8-bit
texel moves a length by at most ~0.007). Three ways a map goes wrong, each with its figure:

* an sRGB curve: values saved through linear-to-sRGB decode too long (a flat texel
  (0.5, 0.5, 1) stored as 0.735 gives (0.47, 0.47, 1), length 1.20); values linearised as
  if sRGB decode too long the other way ((0.21, 0.21, 1) gives (-0.57, -0.57, 1), length
  1.29). Applying each inverse in turn says which happened: the one that brings the
  median length back to 1.
* negative blue: a tangent-space normal points out of the surface (z > 0); an object- or
  world-space map, or an RG map with an empty blue channel, has z < 0 on many texels.
* the normal scale (glTF normalTexture.scale, OBJ -bm) multiplies x and y before the
  shader normalises. "Wrong" is decided here as: zero or negative (zero switches the map
  off, a negative scale turns every slope by 180 degrees; glTF's own range is a positive
  number), or a scale above 1 that tilts more than `STEEP_MAX_SHARE` of the island's texels
  beyond `STEEP_DEG` from the surface normal where the stored map itself does not (at such
  tilts a lit surface shades as if it were seen edge-on: no baked relief is that steep).

Statistics per island come from histograms (`LENGTH_BINS` bins over lengths 0..2), so the
cost is one pass over the texels whatever the number of islands.
"""

from __future__ import annotations

import numpy as np

from ..conventions import linear_to_srgb, srgb_to_linear
from .part import CheckPart
from .result import FAIL, NOT_APPLICABLE, PASS, CheckResult, Row, not_applicable, worst_status
from .texels import block_labels, labels_of, row_blocks

NAME = "encoding"
LENGTH_TOLERANCE = 0.1
"""Largest |median length - 1| of an island's texels. Placeholder to calibrate (see the
module `nmcompare.asset_checks`); an sRGB curve moves it by 0.2-0.3 on flat texels."""
NEGATIVE_BLUE_MAX_SHARE = 0.01
"""Largest share of an island's texels with z < 0."""
STEEP_DEG = 75.0
STEEP_MAX_SHARE = 0.05
LENGTH_BINS = 1024
_BIN = 2.0 / LENGTH_BINS


def _histograms(stored, labels, n_labels, curve=None):
    """Per label: the length histogram (n_labels, LENGTH_BINS) and, for the stored values
    (curve None), texel counts, z < 0 counts and steep counts at scale 1 and `scale`."""
    h, w = stored.shape[:2]
    hist = np.zeros(n_labels * LENGTH_BINS, np.int64)
    for r0, r1 in row_blocks(h):
        t = stored[r0:r1, :, :3].astype(np.float32)
        if curve is not None:
            t = curve(t).astype(np.float32)
        d = t * np.float32(2) - np.float32(1)
        length = np.sqrt(np.einsum("ijk,ijk->ij", d, d))
        lab = block_labels(labels, r0, r1, w)
        keep = lab >= 0
        b = np.minimum((length[keep] / _BIN).astype(np.int64), LENGTH_BINS - 1)
        hist += np.bincount(lab[keep] * LENGTH_BINS + b, minlength=n_labels * LENGTH_BINS)
    return hist.reshape(n_labels, LENGTH_BINS)


def _counts(stored, labels, n_labels, scale):
    h, w = stored.shape[:2]
    names = ("texels", "negative_blue", "steep_stored", "steep_scaled")
    out = {k: np.zeros(n_labels, np.int64) for k in names}
    tan = np.float32(np.tan(np.radians(STEEP_DEG)))
    for r0, r1 in row_blocks(h):
        d = stored[r0:r1, :, :3].astype(np.float32) * np.float32(2) - np.float32(1)
        xy = np.sqrt(d[..., 0] ** 2 + d[..., 1] ** 2)
        z = d[..., 2]
        lab = block_labels(labels, r0, r1, w)
        keep = lab >= 0
        key = lab[keep]
        up = z[keep] > 0
        flags = {
            "texels": np.ones(len(key), bool),
            "negative_blue": z[keep] < 0,
            "steep_stored": up & (xy[keep] > tan * z[keep]),
            "steep_scaled": up & (np.float32(abs(scale)) * xy[keep] > tan * z[keep]),
        }
        for k in names:
            out[k] += np.bincount(key[flags[k]], minlength=n_labels)
    return out


def _quantile(hist: np.ndarray, q: float) -> np.ndarray:
    """Per row of a histogram, the bin centre where the cumulative count reaches q."""
    cum = np.cumsum(hist, axis=1)
    total = cum[:, -1:]
    idx = np.argmax(cum >= np.maximum(q * total, 1), axis=1)
    return np.where(total[:, 0] > 0, (idx + 0.5) * _BIN, np.nan)


CURVES = {
    "srgb_encoded": (
        srgb_to_linear,
        "values saved through the linear-to-sRGB curve: re-save {name} as linear (non-colour) "
        "data, undoing the sRGB encoding",
    ),
    "srgb_decoded": (
        linear_to_srgb,
        "values linearised as if they were sRGB colour: re-save {name} from the original "
        "without the colour conversion (apply the sRGB curve)",
    ),
}


def check(part: CheckPart) -> CheckResult:
    if part.normal_map is None:
        return not_applicable(NAME, part.label, "the part has no normal map", "length")
    stored = part.normal_map
    name = part.map_name or "the normal map"
    labels, n_labels, ids = labels_of(part, stored.shape[:2])
    hist = _histograms(stored, labels, n_labels)
    median = _quantile(hist, 0.5)
    p5, p95 = _quantile(hist, 0.05), _quantile(hist, 0.95)
    counts = _counts(stored, labels, n_labels, part.scale)
    off = np.abs(median - 1.0) > LENGTH_TOLERANCE
    undone = {}
    if np.any(off):
        for key, (curve, _) in CURVES.items():
            undone[key] = _quantile(_histograms(stored, labels, n_labels, curve), 0.5)
    texels = np.maximum(counts["texels"], 1)
    neg_share = counts["negative_blue"] / texels
    steep_stored = counts["steep_stored"] / texels
    steep_scaled = counts["steep_scaled"] / texels
    orientation = part.geometry.islands[1] if labels is not None else None
    rows, problems = [], []
    for k, island in enumerate(ids):
        if not counts["texels"][k]:
            rows.append(Row(NOT_APPLICABLE, None, island=island, values={"texels": 0}))
            continue
        found = []
        values = {
            "texels": int(counts["texels"][k]),
            "median_length": float(median[k]),
            "p5_length": float(p5[k]),
            "p95_length": float(p95[k]),
            "negative_blue_share": float(neg_share[k]),
            "steep_share_stored": float(steep_stored[k]),
            "steep_share_scaled": float(steep_scaled[k]),
            "curve": None,
        }
        if off[k]:
            fits = [
                (abs(undone[c][k] - 1.0), c) for c in CURVES
                if abs(undone[c][k] - 1.0) <= LENGTH_TOLERANCE
            ]  # fmt: skip
            curve = min(fits)[1] if fits else None
            values["curve"] = curve
            for c in CURVES:
                values[f"median_length_{c}_undone"] = float(undone[c][k])
            found.append(("length", curve))
        if neg_share[k] > NEGATIVE_BLUE_MAX_SHARE:
            found.append(("negative_blue", None))
        scale_bad = part.scale > 1 and steep_scaled[k] > STEEP_MAX_SHARE >= steep_stored[k]
        if scale_bad:
            found.append(("scale", None))
        values["problems"] = ",".join(p for p, _ in found) or None
        mirrored = None if orientation is None else bool(orientation[island] < 0)
        rows.append(
            Row(FAIL if found else PASS, float(median[k]), island=island, mirrored=mirrored,
                values=values)
        )  # fmt: skip
        problems += [(island, p, c, values) for p, c in found]
    status = worst_status(r.status for r in rows)
    scale_fix = None
    if part.scale <= 0:
        status = FAIL
        scale_fix = (
            f"the normal scale of {part.label} is {part.scale:g}: "
            + ("0 switches the normal map off" if part.scale == 0
               else "a negative scale turns every slope by 180 degrees")
            + "; set it to 1"
        )  # fmt: skip
    fixes = [scale_fix] if scale_fix else []
    where = "" if labels is None else " on island {island}"
    seen = set()
    for island, problem, curve, values in problems:
        if problem in seen:
            continue
        seen.add(problem)
        place = where.format(island=island)
        if problem == "length":
            length = values["median_length"]
            if curve:
                fixes.append(
                    f"{name}{place} decodes to median length {length:.3f}, not 1: "
                    + CURVES[curve][1].format(name=name)
                )
            else:
                fixes.append(
                    f"{name}{place} decodes to median length {length:.3f}, not 1, and no "
                    "sRGB curve explains it: re-bake it with normalised normals"
                )
        elif problem == "negative_blue":
            fixes.append(
                f"{100 * values['negative_blue_share']:.1f}% of the texels of {name}{place} have "
                "negative blue (z < 0): it is not a tangent-space normal map; bake it in "
                "tangent space"
            )
        else:
            fixes.append(
                f"normal scale {part.scale:g} tilts {100 * values['steep_share_scaled']:.0f}% of "
                f"{name}{place} beyond {STEEP_DEG:.0f} degrees (the map itself "
                f"{100 * values['steep_share_stored']:.0f}%): set the scale to 1 or re-bake "
                "the map stronger"
            )
    measured = [r for r in rows if r.figure is not None]
    worst = max(measured, key=lambda r: abs(r.figure - 1.0), default=None)
    message = (
        f"median decoded length {worst.figure:.3f} (worst island)"
        f"; negative blue up to {100 * max(r.values['negative_blue_share'] for r in measured):.2f}%"
        f"; normal scale {part.scale:g}"
        if worst else "no texel is covered by the part"
    )  # fmt: skip
    return CheckResult(
        NAME, part.label, status, worst.figure if worst else None, "length",
        "median decoded texel length |2 rgb - 1| of the worst island", LENGTH_TOLERANCE,
        message, "; ".join(fixes) or None, rows,
        values={"scale": float(part.scale), "negative_blue_max_share": NEGATIVE_BLUE_MAX_SHARE,
                "steep_deg": STEEP_DEG, "steep_max_share": STEEP_MAX_SHARE},
    )  # fmt: skip
