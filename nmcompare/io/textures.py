"""Albedo and normal-map texels as float arrays, loaded and checked once.

Both renderers (Mitsuba and the OpenGL reference) receive the same float32 arrays, so a
texel means the same thing in both: albedo linearised here (`srgb_to_linear`), normal
maps turned into OpenGL-green texels (`adjust_encoded_normals`). Arrays are (H, W, 3)
with row 0 at the top of the image; a constant is a 1x1 image.

Texels stay integers until one table lookup turns them into float32 (`texel_table`), so
a texture costs its decoded bytes plus one float32 copy, never float64. Every format and
bit depth meets the same pixel limit, read from the header before anything is decoded.
"""

from __future__ import annotations

import contextlib
import os
import stat
import struct
from pathlib import Path

import numpy as np

from nmcompare.core.backend import import_mitsuba
from nmcompare.core.conventions import adjust_encoded_normals, texel_table
from nmcompare.core.errors import UserError, cut
from nmcompare.io.inputs import quiet

EXR_SUFFIXES = (".exr",)
MAX_IMAGE_SIZE = 16384  # OpenGL's renderbuffer limit on llvmpipe (the raster reference)
# One limit for every format and bit depth: OpenGL's largest texture on llvmpipe (the raster
# reference), 16384 x 16384. Pillow's own bomb check (89 M pixels) is lifted to it.
MAX_TEXTURE_PIXELS = MAX_IMAGE_SIZE * MAX_IMAGE_SIZE
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_BLOCK = 1 << 20  # texels per block in whole-image checks: bounded temporaries


def read_image(path: Path, where: str, srgb: bool = False) -> tuple[np.ndarray, bool]:
    """Pixels of an image file as float32 (H, W, C) and whether they are linear (EXR).

    8- and 16-bit files are scaled to [0, 1] and, with `srgb`, linearised. `where` starts
    every error sentence ("scenes/cube.yaml: objects[0].normal_map").
    """
    raw = _read_raw(Path(path), where)
    return _to_float(raw, srgb), raw.dtype == np.float32


def check_image_file(path: Path, where: str) -> None:
    """Refuse what is not a readable, non-empty regular file before opening it: opening a
    FIFO would wait forever for a writer, and a directory is not 'not found'."""
    fix = "point it at a PNG, JPEG or EXR file"
    try:
        info = os.stat(path)
    except FileNotFoundError:
        raise UserError(f"{where}: image '{path}' not found; fix the path.") from None
    except OSError as err:
        raise UserError(f"{where}: cannot read image '{path}' ({err.strerror}); {fix}.") from None
    if stat.S_ISDIR(info.st_mode):
        raise UserError(f"{where}: '{path}' is a directory, not an image; {fix}.")
    if not stat.S_ISREG(info.st_mode):
        kind = "a FIFO" if stat.S_ISFIFO(info.st_mode) else "not a regular file"
        raise UserError(f"{where}: '{path}' is {kind}, not an image file; {fix}.")
    if info.st_size == 0:
        raise UserError(f"{where}: image '{path}' is empty (0 bytes); re-export the texture.")


def _check_pixels(width: int, height: int, path: Path, where: str) -> None:
    if width * height > MAX_TEXTURE_PIXELS:
        raise UserError(
            f"{where}: image '{path}' is {width}x{height}, over the limit of "
            f"{MAX_TEXTURE_PIXELS} pixels ({MAX_IMAGE_SIZE}x{MAX_IMAGE_SIZE}); downscale it."
        )


def image_size(path: Path, where: str) -> tuple[int, int]:
    """(width, height) from the file's header alone, nothing decoded: what a scene's
    textures will cost is known before any is read (`scene.SharedInputs.reserve`). A file
    this cannot size gets (0, 0): reading it gives its own sentence."""
    path = Path(path)
    check_image_file(path, where)
    try:
        if path.suffix.lower() in EXR_SUFFIXES:
            import OpenEXR

            with quiet(), OpenEXR.File(str(path), header_only=True) as file:
                low, high = file.header()["dataWindow"]
            return int(high[0] - low[0] + 1), int(high[1] - low[1] + 1)
        import warnings

        from PIL import Image

        with _pillow_limit(Image), warnings.catch_warnings():
            warnings.simplefilter("ignore", Image.DecompressionBombWarning)
            with Image.open(path) as image:  # lazy: the header only
                return image.size
    except Exception:  # any reader's failure: the load that follows names it
        return 0, 0


def _read_raw(path: Path, where: str) -> np.ndarray:
    """The file's texels as stored: uint8 or uint16 codes, or float32 (EXR); (H, W, C)."""
    check_image_file(path, where)
    if path.suffix.lower() in EXR_SUFFIXES:
        return _read_exr(path, where)
    with open(path, "rb") as file:
        head = file.read(33)
    if head.startswith(PNG_SIGNATURE):
        if len(head) < 33 or head[12:16] != b"IHDR":
            raise UserError(
                f"{where}: PNG '{path}' is truncated or corrupt (no complete header in its "
                f"{os.path.getsize(path)} bytes); re-export it."
            )
        width, height, depth, colour = struct.unpack(">IIBB", head[16:26])
        _check_pixels(width, height, path, where)
        if depth == 16 and colour in (2, 4, 6):  # Pillow would cut these to 8 bits
            return _read_png_16(path, where)
    return _read_pillow(path, where)


@contextlib.contextmanager
def _pillow_limit(image_module):
    saved = image_module.MAX_IMAGE_PIXELS
    image_module.MAX_IMAGE_PIXELS = MAX_TEXTURE_PIXELS  # warns above, refuses above twice
    try:
        yield
    finally:
        image_module.MAX_IMAGE_PIXELS = saved


def _read_pillow(path: Path, where: str) -> np.ndarray:
    import warnings

    from PIL import Image, UnidentifiedImageError

    try:
        with _pillow_limit(Image), warnings.catch_warnings():
            warnings.simplefilter("ignore", Image.DecompressionBombWarning)
            image = Image.open(path)
        with image:
            _check_pixels(*image.size, path, where)
            mode = image.mode
            if mode in ("P", "CMYK"):
                image = image.convert("RGB")
            if mode in ("I;16", "I;16B", "I;16L", "I"):
                pixels = np.asarray(image)
                if pixels.dtype != np.uint16:
                    pixels = np.clip(pixels, 0, 65535).astype(np.uint16)
            elif mode in ("L", "LA", "RGB", "RGBA", "P", "CMYK"):
                pixels = np.asarray(image, dtype=np.uint8)
            else:
                raise UserError(f"{where}: '{path}' has pixel format {mode}; save it as RGB.")
    except UnidentifiedImageError:
        raise UserError(
            f"{where}: cannot read image '{path}' (not a recognised image format); re-save it "
            "as PNG or EXR."
        ) from None
    except Image.DecompressionBombError:
        raise UserError(
            f"{where}: image '{path}' is over the limit of {MAX_TEXTURE_PIXELS} pixels "
            f"({MAX_IMAGE_SIZE}x{MAX_IMAGE_SIZE}); downscale it."
        ) from None
    except (OSError, SyntaxError, ValueError, struct.error) as err:
        reason = getattr(err, "strerror", None) or str(err)
        raise UserError(f"{where}: cannot read image '{path}' ({reason}); re-save it.") from None
    return pixels if pixels.ndim == 3 else pixels[..., None]


def _read_png_16(path: Path, where: str) -> np.ndarray:
    """16-bit colour PNGs through Mitsuba's libpng reader: C speed, uint16 kept as is
    (pypng unfilters in pure Python, minutes for an 8k map)."""

    mi = import_mitsuba()
    try:
        with quiet():  # libpng's own warnings go through Mitsuba's logger to stderr
            bitmap = mi.Bitmap(str(path))
        pixels = np.array(bitmap, copy=True)  # owns its memory; the bitmap goes right after
    except RuntimeError as err:
        reason = str(err).strip().splitlines()[-1] if str(err).strip() else type(err).__name__
        raise UserError(f"{where}: cannot read image '{path}' ({reason}); re-save it.") from None
    del bitmap
    if pixels.dtype != np.uint16:
        raise UserError(f"{where}: cannot read image '{path}' as 16-bit data; re-save it.")
    return pixels if pixels.ndim == 3 else pixels[..., None]


def _read_exr(path: Path, where: str) -> np.ndarray:
    import OpenEXR

    try:
        with quiet() as printed, OpenEXR.File(str(path), header_only=True) as file:
            low, high = file.header()["dataWindow"]
        _check_pixels(int(high[0] - low[0] + 1), int(high[1] - low[1] + 1), path, where)
        with quiet() as printed, OpenEXR.File(str(path), separate_channels=True) as file:
            channels = file.parts[0].channels
            names = list(channels)
            picked = [n for n in ("R", "G", "B") if n in channels] or names[:3]
            if not picked:
                raise UserError(f"{where}: EXR '{path}' has no channels; re-export it.")
            first = channels[picked[0]].pixels
            pixels = np.empty((*first.shape[:2], len(picked)), np.float32)
            for k, name in enumerate(picked):
                pixels[..., k] = channels[name].pixels
    except UserError:
        raise
    except Exception as err:  # OpenEXR raises plain RuntimeError/ValueError on bad files
        reason = cut(printed.first_line.removeprefix(f"{path}: ") or str(err), 120)
        raise UserError(f"{where}: cannot read EXR '{path}' ({reason}); re-save it.") from None
    return pixels


def _to_float(raw: np.ndarray, srgb: bool, channels: int | None = None) -> np.ndarray:
    """float32 texels: integer codes through one table lookup; a grey image is widened to
    `channels` by the lookup itself (no intermediate copy)."""
    if channels is not None and raw.shape[-1] == 1 and channels > 1:
        raw = np.broadcast_to(raw, (*raw.shape[:2], channels))
    if raw.dtype == np.float32:
        return np.ascontiguousarray(raw)
    bits = 8 if raw.dtype == np.uint8 else 16
    return texel_table(bits, srgb)[raw]


def _check_finite(pixels: np.ndarray, where: str, source: str) -> None:
    if pixels.dtype != np.float32:
        return  # integer codes are always finite
    flat = pixels.reshape(-1, pixels.shape[-1])
    for start in range(0, len(flat), _BLOCK):
        bad = ~np.isfinite(flat[start : start + _BLOCK]).all(axis=1)
        if bad.any():
            count = sum(
                int((~np.isfinite(flat[s : s + _BLOCK]).all(axis=1)).sum())
                for s in range(start, len(flat), _BLOCK)
            )
            row, col = divmod(start + int(np.argmax(bad)), pixels.shape[1])
            raise UserError(
                f"{where}: '{source}' has {count} NaN or Inf texels "
                f"(first at row {row}, column {col}); repaint or re-export it."
            )


def load_albedo(value, resolved: Path | None, where: str) -> np.ndarray:
    """Linear albedo (H, W, 3) float32 from an image path or an [r, g, b] triple."""
    if resolved is None:
        return np.asarray(value, np.float32).reshape(1, 1, 3)
    raw = _read_raw(resolved, where)
    _check_finite(raw, where, str(value))
    raw_is_float = raw.dtype.kind == "f"  # integer codes map into [0, 1] by construction
    if raw.shape[-1] in (2, 4):
        raw = raw[..., :-1]  # drop alpha
    pixels = _to_float(raw[..., :3], srgb=True, channels=3)  # EXR is linear: no table
    del raw
    if raw_is_float and not (pixels.min() >= 0 and pixels.max() <= 1):
        raise UserError(
            f"{where}: '{value}' has albedo texels outside [0, 1] (from {pixels.min():.3g} to "
            f"{pixels.max():.3g}); a surface reflects at most what it receives, so scale the "
            "image into [0, 1]."
        )
    return pixels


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
        adjusted = adjust_encoded_normals(pixels, convention, scale)
    else:
        raw = _read_raw(resolved, where)
        _check_finite(raw, where, str(value))
        if raw.shape[-1] < 3:
            raise UserError(
                f"{where}: '{value}' has {raw.shape[-1]} channel(s) but a normal map needs "
                "3 (RGB); export it as an RGB image."
            )
        pixels = _to_float(raw[..., :3], srgb=False)
        del raw  # the file's array was built here: adjusting it in place is safe
        adjusted = adjust_encoded_normals(pixels, convention, scale, copy=False)
        del pixels
    _check_nonzero(adjusted, where, scale)
    return np.ascontiguousarray(adjusted)


def _check_nonzero(adjusted: np.ndarray, where: str, scale: float) -> None:
    """Every texel must decode to a direction (normal_scale may cancel x and y), checked in
    blocks so the test costs no full-size temporaries."""
    flat = adjusted.reshape(-1, 3)
    for start in range(0, len(flat), _BLOCK):
        d = flat[start : start + _BLOCK] * np.float32(2.0) - np.float32(1.0)
        zero = np.einsum("ij,ij->i", d, d) < 1e-12
        if zero.any():
            row, col = divmod(start + int(np.argmax(zero)), adjusted.shape[1])
            raise UserError(
                f"{where}: texel at row {row}, column {col} decodes to a zero vector (with "
                f"normal_scale {scale}), which has no direction; a normal map's texels must "
                "encode non-zero normals."
            )


def load_channel(value, resolved: Path | None, where: str, channel: int) -> np.ndarray:
    """One linear channel (H, W, 1) float32 in [0, 1] of an image, or a number as 1x1:
    roughness (channel 1, G) and metallic (channel 2, B), glTF's packing of its
    metallicRoughnessTexture; a grey image (one or two channels) gives its one channel.
    Never linearised as sRGB (glTF defines these as linear)."""
    if resolved is None:
        return np.full((1, 1, 1), value, np.float32)
    raw = _read_raw(resolved, where)
    _check_finite(raw, where, str(value))
    colours = raw.shape[-1] - (raw.shape[-1] in (2, 4))  # alpha dropped
    index = channel if colours >= 3 else 0
    picked = raw[..., index : index + 1]
    pixels = np.ascontiguousarray(_to_float(picked, srgb=False))
    del raw, picked
    if not (pixels.min() >= 0 and pixels.max() <= 1):
        raise UserError(
            f"{where}: '{value}' has texels outside [0, 1] in the channel read (from "
            f"{pixels.min():.3g} to {pixels.max():.3g}); scale the image into [0, 1]."
        )
    return pixels


def load_emission(value, resolved: Path | None, where: str) -> np.ndarray:
    """Emitted radiance (H, W, 3) float32, linear: an sRGB PNG/JPEG (glTF's emissiveTexture,
    OBJ map_Ke) linearised, a linear EXR as is (finite, not negative), or [r, g, b] as 1x1."""
    if resolved is None:
        return np.asarray(value, np.float32).reshape(1, 1, 3)
    raw = _read_raw(resolved, where)
    _check_finite(raw, where, str(value))
    if raw.shape[-1] in (2, 4):
        raw = raw[..., :-1]
    pixels = _to_float(raw[..., :3], srgb=True, channels=3)
    del raw
    if not pixels.min() >= 0:
        raise UserError(
            f"{where}: '{value}' has negative emission texels (down to {pixels.min():.3g}); "
            "a surface cannot emit less than nothing, so clamp the image at 0."
        )
    return pixels
