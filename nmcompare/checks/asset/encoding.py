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

The verdict is the part's (a curve or an object-space bake is a property of the image
file); every island's figures are reported beside it. Statistics come from histograms
(`LENGTH_BINS` bins over lengths 0..2), so the cost is one pass over the texels whatever the
number of islands (two more when the lengths need a curve to explain them).
"""

from __future__ import annotations

import numpy as np

from nmcompare.checks.asset.part import CheckPart
from nmcompare.checks.asset.result import (
    FAIL,
    INFO,
    NOT_APPLICABLE,
    PASS,
    CheckResult,
    Row,
    not_applicable,
)
from nmcompare.checks.asset.texels import block_labels, labels_of, row_blocks
from nmcompare.core.conventions import linear_to_srgb, srgb_to_linear

NAME = "encoding"
LENGTH_TOLERANCE = 0.1
"""|median length - 1| over a part's texels beyond which the lengths need explaining. Measured
on the Khronos glTF samples: 0.993-1.001 on 8-bit PNG bakes, 0.97 on DamagedHelmet's JPEG,
1.04 on StainedGlassLamp's glass; an sRGB curve puts a flat texel at 1.20 or 1.29."""
CURVE_FIT = 0.05
"""A curve explains the lengths when undoing it brings the median within this of 1 (and at
least halves the distance)."""
UNEXPLAINED_TOLERANCE = 0.3
"""|median length - 1| that fails even with no curve to explain it. Shaders normalise, so a
uniform length error alone does not change the shading (Lantern's post has islands of
unnormalised texels at median 1.10-1.15); beyond 0.3 the map was not built of unit normals."""
NEGATIVE_BLUE_MAX_SHARE = 0.01
"""Largest share of a part's texels with z < 0. Correct Khronos samples: at most 0.1% over
a part (StainedGlassLamp's hardware: 11% on two small bevelled islands); an object-space
map has z < 0 on about half its texels."""
STEEP_DEG = 75.0
STEEP_MAX_SHARE = 0.05
LENGTH_BINS = 1024
_BIN = 2.0 / LENGTH_BINS


def _histograms(stored, labels, n_labels, curve=None, scale=None):
    """Per label the length histogram (n_labels, LENGTH_BINS) of the stored values (through
    `curve` when given) and, with `scale`, in the same pass, the texel counts, z < 0 counts
    and counts tilted beyond `STEEP_DEG` at scale 1 and at `scale`."""
    h, w = stored.shape[:2]
    hist = np.zeros(n_labels * LENGTH_BINS, np.int64)
    names = ("texels", "negative_blue", "steep_stored", "steep_scaled")
    counts = {k: np.zeros(n_labels, np.int64) for k in names}
    tan = np.float32(np.tan(np.radians(STEEP_DEG)))
    for r0, r1 in row_blocks(h):
        t = stored[r0:r1, :, :3].astype(np.float32)
        if curve is not None:
            t = curve(np.clip(t, 0.0, 1.0)).astype(np.float32)
        lab = block_labels(labels, r0, r1, w)
        keep = lab >= 0
        d = t[keep] * np.float32(2) - np.float32(1)  # (n, 3) texels of some island
        key = lab[keep]
        length = np.sqrt(np.einsum("ij,ij->i", d, d))
        b = np.minimum((length / _BIN).astype(np.int64), LENGTH_BINS - 1)
        hist += np.bincount(key * LENGTH_BINS + b, minlength=n_labels * LENGTH_BINS)
        if scale is None:
            continue
        xy = np.sqrt(d[:, 0] ** 2 + d[:, 1] ** 2)
        z = d[:, 2]
        up = z > 0
        counts["texels"] += np.bincount(key, minlength=n_labels)
        counts["negative_blue"] += np.bincount(key[z < 0], minlength=n_labels)
        counts["steep_stored"] += np.bincount(key[up & (xy > tan * z)], minlength=n_labels)
        steep = up & (np.float32(abs(scale)) * xy > tan * z)
        counts["steep_scaled"] += np.bincount(key[steep], minlength=n_labels)
    return hist.reshape(n_labels, LENGTH_BINS), counts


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


def _decide(hist_row, undone_rows, neg_share, steep_stored, steep_scaled, scale):
    """The problems found in one set of texels: [(problem, curve or None)]."""
    found = []
    median = float(_quantile(hist_row[None], 0.5)[0])
    if abs(median - 1.0) > LENGTH_TOLERANCE:
        fits = [
            (abs(u - 1.0), c) for c, u in undone_rows.items()
            if abs(u - 1.0) <= CURVE_FIT and abs(u - 1.0) < abs(median - 1.0) / 2
        ]  # fmt: skip
        if fits:
            found.append(("length", min(fits)[1]))
        elif abs(median - 1.0) > UNEXPLAINED_TOLERANCE:
            found.append(("length", None))
    if neg_share > NEGATIVE_BLUE_MAX_SHARE:
        found.append(("negative_blue", None))
    if scale > 1 and steep_scaled > STEEP_MAX_SHARE >= steep_stored:
        found.append(("scale", None))
    return found


def check(part: CheckPart) -> CheckResult:
    if part.normal_map is None:
        return not_applicable(NAME, part.label, "the part has no normal map", "length")
    stored = part.normal_map
    name = part.map_name or "the normal map"
    labels, n_labels, ids = labels_of(part, stored.shape[:2])
    hist, counts = _histograms(stored, labels, n_labels, scale=part.scale)
    whole = hist.sum(axis=0)
    total = {k: int(v.sum()) for k, v in counts.items()}
    undone, undone_whole = {}, {}
    if abs(float(_quantile(whole[None], 0.5)[0]) - 1.0) > LENGTH_TOLERANCE:
        for key, (curve, _) in CURVES.items():
            h, _ = _histograms(stored, labels, n_labels, curve)
            undone[key] = _quantile(h, 0.5)
            undone_whole[key] = float(_quantile(h.sum(axis=0)[None], 0.5)[0])
    n = max(total["texels"], 1)
    found = _decide(
        whole, undone_whole, total["negative_blue"] / n, total["steep_stored"] / n,
        total["steep_scaled"] / n, part.scale,
    )  # fmt: skip
    median = _quantile(hist, 0.5)
    p5, p95 = _quantile(hist, 0.05), _quantile(hist, 0.95)
    texels = np.maximum(counts["texels"], 1)
    orientation = part.geometry.islands[1] if labels is not None else None
    rows = []
    for k, island in enumerate(ids):
        mirrored = None if orientation is None else bool(orientation[island] < 0)
        if not counts["texels"][k]:
            rows.append(Row(NOT_APPLICABLE, None, island=island, mirrored=mirrored,
                            values={"texels": 0}))  # fmt: skip
            continue
        values = {
            "texels": int(counts["texels"][k]),
            "median_length": float(median[k]),
            "p5_length": float(p5[k]),
            "p95_length": float(p95[k]),
            "negative_blue_share": float(counts["negative_blue"][k] / texels[k]),
            "steep_share_stored": float(counts["steep_stored"][k] / texels[k]),
            "steep_share_scaled": float(counts["steep_scaled"][k] / texels[k]),
        }
        for c, u in undone.items():
            values[f"median_length_{c}_undone"] = float(u[k])
        rows.append(Row(INFO, float(median[k]), island=island, mirrored=mirrored, values=values))
    part_median = float(_quantile(whole[None], 0.5)[0])
    figures = {
        "texels": total["texels"],
        "median_length": part_median,
        "p5_length": float(_quantile(whole[None], 0.05)[0]),
        "p95_length": float(_quantile(whole[None], 0.95)[0]),
        "negative_blue_share": total["negative_blue"] / n,
        "steep_share_stored": total["steep_stored"] / n,
        "steep_share_scaled": total["steep_scaled"] / n,
        **{f"median_length_{c}_undone": u for c, u in undone_whole.items()},
        "scale": float(part.scale),
    }
    fixes = []
    if part.scale <= 0:
        fixes.append(
            f"the normal scale of {part.label} is {part.scale:g}: "
            + ("0 switches the normal map off" if part.scale == 0
               else "a negative scale turns every slope by 180 degrees")
            + "; set it to 1"
        )  # fmt: skip
    for problem, curve in found:
        if problem == "length" and curve:
            fixes.append(
                f"{name} decodes to median length {part_median:.3f}, not 1 "
                f"({undone_whole[curve]:.3f} with the curve undone): "
                + CURVES[curve][1].format(name=name)
            )
        elif problem == "length":
            fixes.append(
                f"{name} decodes to median length {part_median:.3f}, not 1, and no sRGB curve "
                "explains it: re-bake it with normalised normals"
            )
        elif problem == "negative_blue":
            fixes.append(
                f"{100 * figures['negative_blue_share']:.1f}% of the texels of {name} have "
                "negative blue (z < 0): it is not a tangent-space normal map; bake it in "
                "tangent space"
            )
        else:
            fixes.append(
                f"normal scale {part.scale:g} tilts {100 * figures['steep_share_scaled']:.0f}% "
                f"of {name} beyond {STEEP_DEG:.0f} degrees (the map itself "
                f"{100 * figures['steep_share_stored']:.0f}%): set the scale to 1 or re-bake "
                "the map stronger"
            )
    status = FAIL if fixes else PASS
    message = (
        f"median decoded length {part_median:.3f} over {total['texels']} texels"
        f"; negative blue {100 * figures['negative_blue_share']:.2f}%"
        f"; normal scale {part.scale:g}"
        + (f"; problems: {', '.join(p for p, _ in found)}" if found else "")
    )
    return CheckResult(
        NAME, part.label, status, part_median, "length",
        "median decoded texel length |2 rgb - 1| over the part's texels", LENGTH_TOLERANCE,
        message, "; ".join(fixes) or None, rows,
        values={**figures, "curve_fit": CURVE_FIT, "unexplained_tolerance": UNEXPLAINED_TOLERANCE,
                "negative_blue_max_share": NEGATIVE_BLUE_MAX_SHARE, "steep_deg": STEEP_DEG,
                "steep_max_share": STEEP_MAX_SHARE},
    )  # fmt: skip
