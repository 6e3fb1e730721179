"""Pictures a person can look at: modes side by side, labelled, as in the lab's figure 1.

Top row: radiance, tonemapped (exposure, then the sRGB curve, clipped). Bottom row: the
world-space shading normal at the first hit as `n * 0.5 + 0.5`, where tangent-space
mistakes show as colour changes between modes.
"""

from __future__ import annotations

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from nmcompare.core.conventions import linear_to_srgb

LABEL_HEIGHT = 28
GAP = 4
BACKGROUND = (24, 24, 24)


def tonemap(radiance: np.ndarray, exposure: float = 1.0) -> np.ndarray:
    """Linear radiance to 8-bit sRGB."""
    srgb = linear_to_srgb(np.nan_to_num(radiance, nan=0.0) * exposure)
    return np.round(srgb * 255.0).astype(np.uint8)


def normals_to_rgb(normals: np.ndarray) -> np.ndarray:
    return np.round(np.clip(normals * 0.5 + 0.5, 0.0, 1.0) * 255.0).astype(np.uint8)


def _font(size: int):
    try:
        return ImageFont.load_default(size=size)
    except TypeError:  # Pillow without FreeType
        return ImageFont.load_default()


def side_by_side(rows: list[list[np.ndarray]], labels: list[str], row_labels=None) -> Image.Image:
    """A grid of equally sized 8-bit RGB tiles with a label above each column."""
    h, w = rows[0][0].shape[:2]
    cols = len(labels)
    margin = LABEL_HEIGHT * 3 if row_labels else 0
    canvas = Image.new(
        "RGB",
        (margin + cols * w + (cols + 1) * GAP, LABEL_HEIGHT + len(rows) * (h + GAP) + GAP),
        BACKGROUND,
    )
    draw = ImageDraw.Draw(canvas)
    font = _font(max(12, min(20, w // 14)))
    for c, label in enumerate(labels):
        x = margin + GAP + c * (w + GAP)
        draw.text(
            (x + w / 2, LABEL_HEIGHT / 2), label, fill=(235, 235, 235), font=font, anchor="mm"
        )
    for r, row in enumerate(rows):
        y = LABEL_HEIGHT + r * (h + GAP)
        if row_labels:
            draw.text((GAP, y + h / 2), row_labels[r], fill=(200, 200, 200), font=font, anchor="lm")
        for c, tile in enumerate(row):
            canvas.paste(Image.fromarray(tile), (margin + GAP + c * (w + GAP), y))
    return canvas


def modes_preview(result, exposure: float = 1.0) -> Image.Image:
    """The render's modes side by side: radiance on top, shading normals below."""
    names = list(result.modes)
    radiance = [tonemap(result.modes[m].radiance, exposure) for m in names]
    normals = [normals_to_rgb(result.modes[m].normal) for m in names]
    return side_by_side([radiance, normals], names, row_labels=["radiance", "normal"])
