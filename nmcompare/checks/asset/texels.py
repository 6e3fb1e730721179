"""Texel regions of a part's normal map: which UV island covers each texel, and the
block-wise walk over texels that keeps temporaries small on 8k maps."""

from __future__ import annotations

import numpy as np

WHOLE_IMAGE = -1
"""The island number of the one region used when no UV raster tells which texels each
island covers (`CheckPart.texel_islands` is None): the whole image."""
ROW_BLOCK = 256
"""Image rows handled at once: a 16k-wide map costs 16 MB per float32 temporary."""


def labels_of(part, shape) -> tuple[np.ndarray | None, int, list[int]]:
    """(labels or None for the whole image, number of label values, island ids in order).

    With labels, texel label k >= 0 is island k and -1 is uncovered; without (`whole_image`,
    or UVs repeated too often to draw), every texel belongs to `WHOLE_IMAGE`, counted as
    label 0 here.
    """
    labels = part.geometry.texel_islands
    if labels is None:
        return None, 1, [WHOLE_IMAGE]
    if labels.shape != tuple(shape):
        raise ValueError(f"texel_islands has shape {labels.shape}, the map {tuple(shape)}")
    n = part.geometry.n_islands
    return labels, n, list(range(n))


def block_labels(labels: np.ndarray | None, r0: int, r1: int, width: int) -> np.ndarray:
    """Labels of rows r0..r1-1 (row indices wrap), 0 everywhere without labels."""
    if labels is None:
        return np.zeros((r1 - r0, width), np.int64)
    h = labels.shape[0]
    return labels[np.arange(r0, r1) % h].astype(np.int64)


def row_blocks(height: int, block: int = ROW_BLOCK):
    for r0 in range(0, height, block):
        yield r0, min(r0 + block, height)


def from_texel_faces(texel_face: np.ndarray, island: np.ndarray) -> np.ndarray:
    """(H, W) int32 island per texel from a UV raster's face index per texel (-1: none)."""
    texel_face = np.asarray(texel_face)
    out = np.full(texel_face.shape, -1, np.int32)
    covered = texel_face >= 0
    out[covered] = island[texel_face[covered]]
    return out
