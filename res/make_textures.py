"""Write the brick textures the lab's cube uses: `cube_diffuse.png` and `cube_normal.png`.

The lab ships a photo-sourced brick normal map we cannot redistribute, so both textures are
made here from one procedural height field: a running bond of raised, bevelled bricks with a
little noise, set in recessed mortar. Deriving the albedo and the normal map from the same
layout keeps them consistent, and lets the tests check the map against known geometry.

The normal map is tangent space, OpenGL convention (green = +y = toward +v = image up),
stored raw as round(255 * (n + 1) / 2). As the lab says, it is bluish and the bricks'
upper edges are greenish: there the height drops going up, so n_y > 0. The noise comes from
a fixed-seed numpy Generator and everything is elementwise float64, so running the script
again recreates both files bit for bit.

Usage: python res/make_textures.py [--out DIR]   (default: nmcompare/data/textures)
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from PIL import Image

from nmcompare.io.outputs import atomic_write

SIZE = 512  # texels per side; the texture tiles
ROWS = 8  # brick courses
BRICKS_PER_ROW = 4
BRICK_H = SIZE // ROWS  # 64: cell height, brick plus one mortar joint
BRICK_W = SIZE // BRICKS_PER_ROW  # 128
MORTAR_HALF = 3.0  # half a mortar joint, texels
BEVEL = 6.0  # width of the bevelled brick rim, texels
DEPTH = 4.0  # brick height above the mortar, texels (sets the bevel tilt, about 45 deg)
SEED = 20240531

DEFAULT_OUT = Path(__file__).resolve().parents[1] / "nmcompare" / "data" / "textures"


def _value_noise(rng: np.random.Generator, cells: int) -> np.ndarray:
    """Tileable noise in [-1, 1]: a cells x cells random grid, bilinear, wrapped."""
    grid = rng.uniform(-1.0, 1.0, size=(cells, cells))
    t = (np.arange(SIZE) + 0.5) * cells / SIZE - 0.5
    i0 = np.floor(t).astype(int)
    f = t - i0
    f = f * f * (3.0 - 2.0 * f)
    i0, i1 = i0 % cells, (i0 + 1) % cells
    rows = grid[i0] * (1.0 - f)[:, None] + grid[i1] * f[:, None]
    return rows[:, i0] * (1.0 - f)[None, :] + rows[:, i1] * f[None, :]


def layout() -> dict[str, np.ndarray]:
    """The brick layout, per texel (row 0 = top): ids, distances to the cell's sides, masks.

    `brick_id` numbers the bricks 0..31 (a brick cut by the texture's side is one brick).
    `top_edge` / `bottom_edge` / `left_edge` / `right_edge` are the bevel bands of each side,
    away from the corners; `brick` is everything above the mortar.
    """
    y, x = np.mgrid[0:SIZE, 0:SIZE]
    row = y // BRICK_H
    xs = (x + (row % 2) * (BRICK_W // 2)) % SIZE  # running bond: odd rows shift half a brick
    ly, lx = y % BRICK_H + 0.5, xs % BRICK_W + 0.5
    d_top, d_bottom = ly, BRICK_H - ly
    d_left, d_right = lx, BRICK_W - lx
    d = np.minimum(np.minimum(d_top, d_bottom), np.minimum(d_left, d_right))
    bevel_band = (d >= MORTAR_HALF) & (d < MORTAR_HALF + BEVEL)
    clear_x = np.minimum(d_left, d_right) > MORTAR_HALF + BEVEL
    clear_y = np.minimum(d_top, d_bottom) > MORTAR_HALF + BEVEL
    return {
        "brick_id": row * BRICKS_PER_ROW + xs // BRICK_W,
        "dist": d,
        "brick": d >= MORTAR_HALF,
        "mortar": d < MORTAR_HALF,
        "top_edge": bevel_band & clear_x & (d_top < d_bottom),
        "bottom_edge": bevel_band & clear_x & (d_bottom < d_top),
        "left_edge": bevel_band & clear_y & (d_left < d_right),
        "right_edge": bevel_band & clear_y & (d_right < d_left),
    }


def height_field(lay: dict[str, np.ndarray], rng: np.random.Generator) -> np.ndarray:
    """Height in texels: 0 in the mortar, DEPTH on the brick faces, a smooth bevel between."""
    t = np.clip((lay["dist"] - MORTAR_HALF) / BEVEL, 0.0, 1.0)
    h = DEPTH * t * t * (3.0 - 2.0 * t)
    bumps = 0.35 * _value_noise(rng, 16) + 0.12 * _value_noise(rng, 128)
    grit = 0.25 * _value_noise(rng, 256)  # the mortar is rougher
    return h + np.where(lay["brick"], bumps, grit)


def normals_from_height(h: np.ndarray) -> np.ndarray:
    """Unit tangent-space normals (H, W, 3): normalize(-dh/dx, -dh/dy_up, 1), wrapped."""
    dh_dx = (np.roll(h, -1, axis=1) - np.roll(h, 1, axis=1)) / 2.0
    dh_dy_up = (np.roll(h, 1, axis=0) - np.roll(h, -1, axis=0)) / 2.0  # row above minus below
    n = np.stack([-dh_dx, -dh_dy_up, np.ones_like(h)], axis=-1)
    return n / np.linalg.norm(n, axis=-1, keepdims=True)


def albedo(lay: dict[str, np.ndarray], h: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """sRGB albedo (H, W, 3) in [0, 1]: per-brick reds, grey mortar, blended by height."""
    n_bricks = ROWS * BRICKS_PER_ROW
    base = np.array([0.62, 0.26, 0.18])
    tint = base * rng.uniform(0.8, 1.15, size=(n_bricks, 1)) + rng.normal(0, 0.025, (n_bricks, 3))
    brick = (
        tint[lay["brick_id"]]
        * (1.0 + 0.1 * _value_noise(rng, 32) + 0.06 * _value_noise(rng, 256))[..., None]
    )
    mortar = np.array([0.55, 0.53, 0.50]) * (1.0 + 0.1 * _value_noise(rng, 128))[..., None]
    w = np.clip(h / DEPTH, 0.0, 1.0)[..., None]
    shade = 0.85 + 0.15 * w  # bevels a little darker, as grime settles there
    return np.clip((mortar * (1.0 - w) + brick * w) * shade, 0.0, 1.0)


def geometry() -> tuple[dict[str, np.ndarray], np.ndarray]:
    """The layout and the height field both textures are made from (what the tests check)."""
    lay = layout()
    return lay, height_field(lay, np.random.Generator(np.random.PCG64([SEED, 0])))


def height() -> np.ndarray:
    """The height field (SIZE, SIZE) in texels, float64, row 0 at the top, that
    `cube_normal.png` was made from (`nmcompare.core.relief` integrates the map back to it)."""
    return geometry()[1]


def textures() -> tuple[np.ndarray, np.ndarray]:
    """(diffuse, normal) as uint8 (H, W, 3) arrays, the same on every run."""
    lay, h = geometry()
    diffuse = albedo(lay, h, np.random.Generator(np.random.PCG64([SEED, 1])))
    normal = (normals_from_height(h) + 1.0) / 2.0
    return tuple(np.rint(a * 255.0).clip(0, 255).astype(np.uint8) for a in (diffuse, normal))


def _write_png(array: np.ndarray, path: Path) -> None:
    """Write atomically (a temporary file in the same folder, then a rename)."""
    atomic_write(
        path, lambda temp: Image.fromarray(array, "RGB").save(temp, format="PNG", compress_level=9)
    )


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help="output folder")
    out = parser.parse_args(argv).out
    out.mkdir(parents=True, exist_ok=True)
    diffuse, normal = textures()
    _write_png(diffuse, out / "cube_diffuse.png")
    _write_png(normal, out / "cube_normal.png")


if __name__ == "__main__":
    main()
