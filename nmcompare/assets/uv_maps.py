"""Pictures of an asset's checks in texture space: the UV layout with each island filled by
its status, one layer per check (and one for all checks together), and the normal map with
the failing islands outlined.

Pictures, not measurements. They are drawn on a grid of at most `MAP_SIDE` texels along
the longer side: a map is box-filtered by the integer factor ceil(side / MAP_SIDE) (a 4k
map becomes 1024 x 1024, one picture texel per 4 x 4 map texels; a map under `MIN_SIDE` is
enlarged by an integer factor instead), and the islands are drawn
by OpenGL on the same grid (`texel_raster.label_texels`: a picture texel belongs to an
island when its centre falls in one of the island's triangles, so an island smaller than a
picture texel may not show). Cost: one draw of the part's triangles for the island ids, and
one per distinct pattern of statuses (a check whose islands all share one status needs no
draw of its own), each on the picture's grid, whatever the map's size.

Parts that share a normal map share a picture (a layout); parts without one are drawn on
the unit UV square. Mirrored halves of a model often overlap in UV space: where islands
overlap, the worst status is shown (islands drawn in order of status, the worst last).

Status of an island in a check: the worst of its rows (a seam pair's row counts for both of
its islands; a row for the whole image counts for every island). A row that is only
information under a part that has a verdict (`encoding` judges the whole map, its rows
carry the figures) takes the part's verdict.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from PIL import Image, ImageDraw

from nmcompare.checks.asset import CHECKS, FAIL, INFO, NOT_APPLICABLE, PASS, UNDECIDED
from nmcompare.checks.asset.texel_raster import label_texels
from nmcompare.checks.asset.texels import WHOLE_IMAGE
from nmcompare.core.signals import import_held
from nmcompare.io.preview import _font

MAP_SIDE = 1024
"""Longest side of a UV picture, in picture texels."""
MIN_SIDE = 512
"""A map smaller than this is drawn at an integer multiple of its size (each map texel a
block of picture texels), so that outlines and labels stay legible."""
NO_MAP_SIDE = 512
"""Side of the picture of the unit UV square for parts without a normal map."""
MAX_LAYOUTS = 8
"""UV pictures per asset at most (the layouts with the most failing islands first); the
others are listed by name only."""
MAX_LABELS = 40
"""Failing islands labelled with their number per picture (the largest first)."""
OVERALL = "all"
"""The layer of every check together: each island's worst status over the checks."""

STATUS_ORDER = (NOT_APPLICABLE, INFO, PASS, UNDECIDED, FAIL)
"""Statuses from the least to the most severe: where islands overlap, the later shows."""
RANK = {s: k for k, s in enumerate(STATUS_ORDER)}
STATUS_COLOURS = {
    NOT_APPLICABLE: "#bdbdbd",
    INFO: "#8fb3d9",
    PASS: "#3a9d5d",
    UNDECIDED: "#f0b429",
    FAIL: "#d7301f",
}
"""Fill of an island by its status (sRGB), as the page's legend shows them."""
BACKGROUND = "#262626"
"""Texels no island covers."""
BORDER_GAIN = 0.45
"""Island borders (texels whose neighbour belongs to another island) are darkened so."""
OUTLINE = "#ffe000"
"""Outline of the failing islands on the normal map (with a black halo)."""


def srgb_float(colour: str) -> np.ndarray:
    """'#rrggbb' as float32 sRGB in [0, 1]."""
    return np.array([int(colour[i : i + 2], 16) for i in (1, 3, 5)], np.float32) / 255.0


@dataclass
class Layout:
    """The parts drawn in one UV picture and what was drawn."""

    map_name: str | None
    parts: list = field(default_factory=list)  # (index in the asset, CheckPart, results)
    width: int = 0
    height: int = 0
    factor: int = 1  # map texels per picture texel, along each side (a large map)
    zoom: int = 1  # picture texels per map texel, along each side (a small map)
    map_size: tuple[int, int] | None = None  # (width, height) of the map
    layers: dict[str, np.ndarray] = field(default_factory=dict)  # name -> (H, W, 3) float32
    labels: dict[str, list] = field(default_factory=dict)  # name -> [(x, y, text)]
    unlabelled: dict[str, int] = field(default_factory=dict)
    normal: np.ndarray | None = None  # the map with failing islands outlined
    failing: list[dict] = field(default_factory=list)  # {part, island, mirrored, checks}
    statuses: dict[str, dict[str, int]] = field(default_factory=dict)  # layer -> counts
    skipped: str | None = None  # why nothing was drawn


def island_status(result, n_islands: int) -> np.ndarray:
    """(n_islands,) rank in STATUS_ORDER of each island's status in one check's result."""
    ranks = np.zeros(n_islands, np.int8)
    part_has_verdict = result.status in (FAIL, UNDECIDED, PASS)
    for row in result.rows:
        status = result.status if row.status == INFO and part_has_verdict else row.status
        rank = RANK[status]
        ids = [row.island] if row.island is not None else list(row.pair or ())
        if ids == [WHOLE_IMAGE]:
            np.maximum(ranks, rank, out=ranks)
            continue
        for i in ids:
            if 0 <= i < n_islands and rank > ranks[i]:
                ranks[i] = rank
    if not result.rows:  # a verdict for the part as a whole
        ranks[:] = RANK[result.status]
    return ranks


def group_layouts(parts, results) -> list[Layout]:
    """Parts grouped by the normal map they use (by its name and size); `results` holds
    each part's CheckResults, in the order of `parts`."""
    layouts: dict[tuple, Layout] = {}
    for k, (part, own) in enumerate(zip(parts, results, strict=True)):
        stored = part.normal_map
        key = (part.map_name, None if stored is None else stored.shape[:2])
        if stored is None:
            key = (None, None)
        layout = layouts.setdefault(key, Layout(part.map_name if stored is not None else None))
        layout.parts.append((k, part, own))
    return list(layouts.values())


def picture_grid(layout: Layout) -> None:
    stored = layout.parts[0][1].normal_map
    if stored is None:
        layout.width = layout.height = NO_MAP_SIDE
        return
    h, w = stored.shape[:2]
    layout.map_size = (int(w), int(h))
    layout.factor = max(1, math.ceil(max(h, w) / MAP_SIDE))
    layout.zoom = max(1, MIN_SIDE // max(h, w))
    layout.width = math.ceil(w / layout.factor) * layout.zoom
    layout.height = math.ceil(h / layout.factor) * layout.zoom


def box_filter(image: np.ndarray, factor: int) -> np.ndarray:
    """(H, W, C) float32 box-filtered by `factor` (the last block repeats the edge): a sum
    of factor^2 strided views, so the only full-size copy is the edge padding of a map whose
    sides are not multiples of `factor`."""
    image = np.asarray(image)
    if factor == 1:
        return image.astype(np.float32, copy=True)
    h, w, c = image.shape
    hh, ww = math.ceil(h / factor), math.ceil(w / factor)
    if (hh * factor, ww * factor) != (h, w):
        image = np.pad(image, ((0, hh * factor - h), (0, ww * factor - w), (0, 0)), mode="edge")
    out = np.zeros((hh, ww, c), np.float32)
    for i in range(factor):
        for j in range(factor):
            out += image[i::factor, j::factor]
    out /= factor * factor
    return out


def draw_layout(layout: Layout) -> None:
    """Fill `layout`'s layers, labels, normal picture and failing islands."""
    picture_grid(layout)
    w, h = layout.width, layout.height
    names = [*CHECKS]
    ids = np.full((h, w), -1, np.int64)  # global island key, the highest drawn last
    ranks = {name: np.full((h, w), -1, np.int8) for name in [OVERALL, *names]}
    keys = []  # global key -> (asset part index, part, island)
    failing_by_layer: dict[str, set[int]] = {name: set() for name in ranks}
    statuses, uvs, faces, keys_of_face = [], [], [], []
    vertices = 0
    for k, part, own in layout.parts:
        g = part.geometry
        n = g.n_islands
        by_name = {r.name: r for r in own}
        status = {
            name: island_status(by_name[name], n) if name in by_name else np.zeros(n, np.int8)
            for name in names
        }
        status[OVERALL] = np.max(np.stack([status[name] for name in names]), axis=0)
        offset = len(keys)
        keys += [(k, part, i) for i in range(n)]
        statuses.append((offset, g.island, status))
        uvs.append(np.asarray(part.uvs, np.float64))
        faces.append(np.asarray(g.faces, np.int64) + vertices)
        keys_of_face.append(g.island + offset)
        vertices += len(part.uvs)
        for name, vector in status.items():
            failing_by_layer[name].update(offset + np.flatnonzero(vector == RANK[FAIL]))
        for i in np.flatnonzero(status[OVERALL] == RANK[FAIL]):
            layout.failing.append(
                {
                    "part": part.label,
                    "island": int(i),
                    "mirrored": bool(g.islands[1][i] < 0),
                    "checks": [name for name in names if status[name][i] == RANK[FAIL]],
                }
            )
    # Every part of the map in one draw per distinct per-face status pattern (a check
    # whose faces share one status needs none): the highest value wins where faces
    # overlap, so the global island key shows the last part's island (as drawing the parts
    # in order would) and a status rank shows the worst. Per part, 1,001 parts of one map
    # drew and read back 1,001 pictures per pattern.
    per_face = {
        name: np.concatenate([status[name][island] for _, island, status in statuses])
        for name in ranks
    }
    patterns = {v.tobytes(): v for v in per_face.values() if len(v) and not (v == v[0]).all()}
    drawn = label_texels(
        np.concatenate(uvs), np.concatenate(faces),
        [np.concatenate(keys_of_face), *patterns.values()], w, h,
    )  # fmt: skip
    if drawn is None:
        labels_ = ", ".join(part.label for _, part, _ in layout.parts[:3])
        more = f" and {len(layout.parts) - 3} more" if len(layout.parts) > 3 else ""
        layout.skipped = (
            f"the UVs of {labels_}{more} repeat the image too often to draw their islands"
        )
        return
    ids[:] = drawn[0]
    covered = ids >= 0
    by_pattern = dict(zip(patterns, drawn[1:], strict=True))
    for name, vector in per_face.items():
        if not len(vector):
            continue
        if (vector == vector[0]).all():
            ranks[name] = np.where(covered, vector[0], -1).astype(np.int8)
        else:
            ranks[name] = by_pattern[vector.tobytes()].astype(np.int8)
    border = island_borders(ids)
    palette = np.stack([srgb_float(BACKGROUND), *(srgb_float(STATUS_COLOURS[s])
                                                  for s in STATUS_ORDER)])  # fmt: skip
    centres = island_centres(layout, keys)
    many = len(layout.parts) > 1
    for name, rank in ranks.items():
        image = palette[rank.astype(np.int64) + 1]
        image[border] *= BORDER_GAIN
        layout.layers[name] = image
        layout.statuses[name] = {
            s: int(np.count_nonzero(rank == RANK[s]))
            for s in STATUS_ORDER
            if (rank == RANK[s]).any()
        }
        layout.labels[name], layout.unlabelled[name] = labels(
            failing_by_layer[name], keys, centres, many
        )
    stored = layout.parts[0][1].normal_map
    if stored is not None:
        normal = box_filter(stored[..., :3], layout.factor)
        if layout.zoom > 1:
            normal = normal.repeat(layout.zoom, axis=0).repeat(layout.zoom, axis=1)
        outline_failing(normal, ranks[OVERALL] == RANK[FAIL])
        layout.normal = normal
        layout.labels["normal"] = layout.labels[OVERALL]
        layout.unlabelled["normal"] = layout.unlabelled[OVERALL]


def island_borders(ids: np.ndarray) -> np.ndarray:
    """Texels of an island whose right or lower neighbour is another island or empty."""
    border = np.zeros(ids.shape, bool)
    right = ids[:, 1:] != ids[:, :-1]
    down = ids[1:] != ids[:-1]
    border[:, :-1] |= right
    border[:, 1:] |= right
    border[:-1] |= down
    border[1:] |= down
    return border & (ids >= 0)


def island_centres(layout: Layout, keys) -> dict[int, tuple[float, float, float]]:
    """Per global island key: its UV centroid in picture texels (x, y) and its UV area,
    area-weighted over its faces, wrapped into the image."""
    out = {}
    offset = 0
    for _, part, _ in layout.parts:
        g = part.geometry
        uv = np.asarray(part.uvs, np.float64)[g.faces]
        centre = uv.mean(axis=1)
        d1, d2 = uv[:, 1] - uv[:, 0], uv[:, 2] - uv[:, 0]
        area = np.abs(d1[:, 0] * d2[:, 1] - d2[:, 0] * d1[:, 1]) + 1e-30
        n = g.n_islands
        total = np.bincount(g.island, area, minlength=n)
        cu = np.bincount(g.island, area * centre[:, 0], minlength=n) / total
        cv = np.bincount(g.island, area * centre[:, 1], minlength=n) / total
        for i in range(n):
            x = (cu[i] % 1.0) * layout.width
            y = (1.0 - cv[i] % 1.0) * layout.height
            out[offset + i] = (float(x), float(y), float(total[i]))
        offset += n
    return out


def labels(failing: set[int], keys, centres, many_parts: bool) -> tuple[list, int]:
    """[(x, y, text)] for the largest `MAX_LABELS` failing islands and how many were left
    unlabelled; the text is the island's number ('part/island' in a shared layout)."""
    order = sorted(failing, key=lambda key: -centres[key][2])
    out = []
    for key in order[:MAX_LABELS]:
        k, _, island = keys[key]
        x, y, _ = centres[key]
        out.append((x, y, f"{k}/{island}" if many_parts else str(island)))
    return out, max(0, len(order) - MAX_LABELS)


def outline_failing(image: np.ndarray, mask: np.ndarray) -> None:
    """Draw the outline of `mask` on `image` (in place): a yellow line about 2 texels wide
    along its boundary with a black halo outside it, legible on any map."""
    if not mask.any():
        return
    ndimage = import_held("scipy.ndimage")  # held: see `import_held`
    inner = mask & ~ndimage.binary_erosion(mask, iterations=1, border_value=0)
    line = ndimage.binary_dilation(inner, iterations=1)
    halo = ndimage.binary_dilation(line, iterations=1) & ~line
    image[halo] = 0.0
    image[line] = srgb_float(OUTLINE)


def draw_layouts(parts, results) -> tuple[list[Layout], list[Layout]]:
    """(drawn, not drawn): the layouts of an asset's parts, at most `MAX_LAYOUTS` drawn,
    those whose parts hold the most failing rows first."""
    layouts = group_layouts(parts, results)

    def failing_rows(layout):
        return -sum(
            sum(row.status == FAIL for row in r.rows) + (r.status == FAIL)
            for _, _, own in layout.parts
            for r in own
        )

    ordered = sorted(layouts, key=failing_rows)  # stable: file order among equals
    drawn, left = ordered[:MAX_LAYOUTS], ordered[MAX_LAYOUTS:]
    for layout in drawn:
        draw_layout(layout)
    return drawn, left


def encode(image: np.ndarray, text: list | None = None) -> np.ndarray:
    """(H, W, 3) float32 sRGB in [0, 1] to 8-bit, with `text` [(x, y, label)] drawn on it
    (white with a black stroke, centred on (x, y))."""
    pixels = np.round(np.clip(image, 0.0, 1.0) * 255.0).astype(np.uint8)
    if not text:
        return pixels
    picture = Image.fromarray(pixels)
    draw = ImageDraw.Draw(picture)
    font = _font(max(11, min(22, image.shape[1] // 48)))
    for x, y, label in text:
        draw.text((x, y), label, fill=(255, 255, 255), font=font, anchor="mm",
                  stroke_width=2, stroke_fill=(0, 0, 0))  # fmt: skip
    return np.asarray(picture)
