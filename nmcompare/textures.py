"""Albedo and normal-map texels as float arrays, loaded and checked once.

Both renderers (Mitsuba and the OpenGL reference) receive the same float32 arrays, so a
texel means the same thing in both: albedo linearised here (`srgb_to_linear`), normal
maps turned into OpenGL-green texels (`adjust_encoded_normals`). Arrays are (H, W, 3)
with row 0 at the top of the image; a constant is a 1x1 image.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .conventions import adjust_encoded_normals, srgb_to_linear
from .errors import UserError

EXR_SUFFIXES = (".exr",)


def read_image(path: Path, where: str) -> tuple[np.ndarray, bool]:
    """Pixels of an image file as float32 (H, W, C) and whether they are linear (EXR).

    8- and 16-bit files are scaled to [0, 1]. `where` starts every error sentence
    ("scenes/cube.yaml: objects[0].normal_map").
    """
    if path.suffix.lower() in EXR_SUFFIXES:
        return _read_exr(path, where), True
    if _is_16_bit_colour_png(path):
        return _read_png_16(path, where), False
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(path) as image:
            mode = image.mode
            if mode in ("I;16", "I;16B", "I;16L", "I"):
                pixels = np.asarray(image, dtype=np.float32)[..., None] / 65535.0
            elif mode in ("L", "LA", "RGB", "RGBA", "P", "CMYK"):
                if mode in ("P", "CMYK"):
                    image = image.convert("RGB")
                pixels = np.asarray(image, dtype=np.float32) / 255.0
            else:
                raise UserError(f"{where}: '{path}' has pixel format {mode}; save it as RGB.")
    except UnidentifiedImageError:
        raise UserError(
            f"{where}: cannot read image '{path}' (not a recognised image format); re-save it "
            "as PNG or EXR."
        ) from None
    except Image.DecompressionBombError:
        raise UserError(
            f"{where}: image '{path}' is too large to load safely (over "
            f"{Image.MAX_IMAGE_PIXELS} pixels); downscale it."
        ) from None
    except (OSError, SyntaxError) as err:
        reason = getattr(err, "strerror", None) or str(err)
        raise UserError(f"{where}: cannot read image '{path}' ({reason}); re-save it.") from None
    if pixels.ndim == 2:
        pixels = pixels[..., None]
    return pixels, False


def _is_16_bit_colour_png(path: Path) -> bool:
    """True for 16-bit grey+alpha, RGB or RGBA PNGs, which Pillow reduces to 8 bits."""
    try:
        with open(path, "rb") as file:
            head = file.read(26)
    except OSError:
        return False
    is_png = head[:8] == b"\x89PNG\r\n\x1a\n" and head[12:16] == b"IHDR"
    return is_png and head[24] == 16 and head[25] in (2, 4, 6)


def _read_png_16(path: Path, where: str) -> np.ndarray:
    import png  # pypng: keeps all 16 bits

    try:
        width, height, rows, info = png.Reader(filename=str(path)).asDirect()
        pixels = np.vstack([np.asarray(row, np.uint16) for row in rows])
    except (png.Error, OSError) as err:
        raise UserError(f"{where}: cannot read image '{path}' ({err}); re-save it.") from None
    planes = info["planes"]
    return pixels.reshape(height, width, planes).astype(np.float32) / 65535.0


def _read_exr(path: Path, where: str) -> np.ndarray:
    import OpenEXR

    try:
        with OpenEXR.File(str(path), separate_channels=True) as file:
            channels = file.parts[0].channels
            names = list(channels)
            picked = [n for n in ("R", "G", "B") if n in channels] or names[:3]
            pixels = np.stack([np.asarray(channels[n].pixels, np.float32) for n in picked], -1)
    except UserError:
        raise
    except Exception as err:  # OpenEXR raises plain RuntimeError/ValueError on bad files
        raise UserError(f"{where}: cannot read EXR '{path}' ({err}); re-save it.") from None
    return pixels


def _check_finite(pixels: np.ndarray, where: str, source: str) -> None:
    bad = ~np.isfinite(pixels)
    if bad.any():
        row, col, _ = np.argwhere(bad)[0]
        raise UserError(
            f"{where}: '{source}' has {int(bad.any(-1).sum())} NaN or Inf texels "
            f"(first at row {row}, column {col}); repaint or re-export it."
        )


def load_albedo(value, resolved: Path | None, where: str) -> np.ndarray:
    """Linear albedo (H, W, 3) float32 from an image path or an [r, g, b] triple."""
    if resolved is None:
        return np.asarray(value, np.float32).reshape(1, 1, 3)
    pixels, linear = read_image(resolved, where)
    _check_finite(pixels, where, str(value))
    if pixels.shape[-1] in (2, 4):
        pixels = pixels[..., :-1]  # drop alpha
    if pixels.shape[-1] == 1:
        pixels = np.repeat(pixels, 3, axis=-1)
    pixels = pixels[..., :3]
    if not linear:
        pixels = srgb_to_linear(pixels)
    return np.ascontiguousarray(pixels, dtype=np.float32)


def load_normal_map(
    value, resolved: Path | None, where: str, convention: str, scale: float
) -> np.ndarray | None:
    """OpenGL-green encoded normal texels (H, W, 3) float32, or None without a map.

    Stored values are raw (never linearised): a PNG texel c/255 and an EXR value alike
    decode as 2 * value - 1.
    """
    if value is None:
        return None
    if resolved is None:
        pixels = np.asarray(value, np.float32).reshape(1, 1, 3)
        if np.any(pixels > 1):
            raise UserError(f"{where}: a constant texel's values must lie in [0, 1].")
    else:
        pixels, _ = read_image(resolved, where)
        _check_finite(pixels, where, str(value))
        if pixels.shape[-1] < 3:
            raise UserError(
                f"{where}: '{value}' has {pixels.shape[-1]} channel(s) but a normal map needs "
                "3 (RGB); export it as an RGB image."
            )
        pixels = pixels[..., :3]
    adjusted = adjust_encoded_normals(pixels, convention, scale)
    length = np.linalg.norm(adjusted * 2.0 - 1.0, axis=-1)  # after normal_scale, which may
    if np.any(length < 1e-6):  # cancel x and y
        row, col = np.argwhere(length < 1e-6)[0]
        raise UserError(
            f"{where}: texel at row {row}, column {col} decodes to a zero vector (with "
            f"normal_scale {scale}), which has no direction; a normal map's texels must "
            "encode non-zero normals."
        )
    return np.ascontiguousarray(adjusted)
