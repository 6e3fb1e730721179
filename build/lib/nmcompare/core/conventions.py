"""Every convention nmcompare relies on, written down once and used everywhere.

UV origin
---------
nmcompare stores UVs in the OpenGL convention: origin at the bottom-left of the
image, v growing upward (what MikkTSpace, OBJ and PLY assume). Images are stored as
numpy arrays (H, W, C) with row 0 at the *top* of the picture, as image files and
Mitsuba's `bitmap` store them. Mitsuba's `bitmap` looks up uv (0, 0) at row 0 (top-left
origin), so UVs handed to Mitsuba are `(u, 1 - v)`: see `uv_to_mitsuba`. glTF stores
top-left UVs; trimesh flips them to bottom-left on load.

Green channel
-------------
Tangent-space normal maps are decoded as `n = 2 * rgb - 1`. In an `opengl` map green
(+y) points toward +v (image up); a `directx` map stores -y, so its green is flipped
(`g -> 1 - g`) before decoding. `normal_scale` multiplies x and y (glTF
`normalTexture.scale`). Both are affine in the stored value, so they commute with
bilinear filtering: `adjust_encoded_normals` applies them to texels before any lookup.

Handedness
----------
Per-corner tangents are (T.xyz, w) with w exactly +1 or -1 and the bitangent is
`B = w * cross(N, T)` (MikkTSpace and glTF). w is the sign of the UV area
`du1 * dv2 - du2 * dv1` in the OpenGL convention: -1 on a mirrored UV island.
The lab's shader writes `B = cross(T, N)`, which is -cross(N, T) and drops w.

Colour
------
Albedo images in 8- and 16-bit formats are sRGB-encoded and linearised once
(`srgb_to_linear`, applied through the per-code table `texel_table`); EXR images are
linear. Normal maps are never linearised. The path tracer and the raster reference receive
the same float32 texels.
"""

from __future__ import annotations

import functools

import numpy as np

NORMAL_CONVENTIONS = ("opengl", "directx")
FLAT_TEXEL = (0.5, 0.5, 1.0)  # decodes to exactly (0, 0, 1)


def uv_to_mitsuba(uv: np.ndarray) -> np.ndarray:
    """OpenGL-convention UVs (bottom-left origin) to Mitsuba's bitmap UVs (top-left)."""
    uv = np.asarray(uv, dtype=np.float64)
    return np.stack([uv[..., 0], 1.0 - uv[..., 1]], axis=-1)


def uv_to_pixel(uv: np.ndarray, width: int, height: int) -> np.ndarray:
    """Continuous pixel coordinates (x right, y down, texel centres at .5) of OpenGL UVs."""
    uv = np.asarray(uv, dtype=np.float64)
    return np.stack([uv[..., 0] * width, (1.0 - uv[..., 1]) * height], axis=-1)


def adjust_encoded_normals(
    texels: np.ndarray, convention: str = "opengl", scale: float = 1.0, copy: bool = True
) -> np.ndarray:
    """Stored normal-map values turned into OpenGL-convention values with `scale` applied.

    The result still decodes with `decode_normals`; it may leave [0, 1] when scale > 1.
    With `copy=False` a float32 array is changed in place (no second full-size image).
    """
    if convention not in NORMAL_CONVENTIONS:
        raise ValueError(f"unknown normal convention {convention!r}")
    out = np.array(texels, dtype=np.float32, copy=True) if copy else np.asarray(texels, np.float32)
    if convention == "directx":
        green = out[..., 1]
        np.subtract(1.0, green, out=green)
    if scale != 1.0:
        xy = out[..., :2]  # (v * 2 - 1) * scale * 0.5 + 0.5, in place
        xy *= np.float32(scale)
        xy += np.float32(0.5 * (1.0 - scale))
    return out


def decode_normals(texels: np.ndarray, normalize: bool = True) -> np.ndarray:
    """The lab's decode, `normalize(rgb * 2 - 1)`, for OpenGL-convention texels."""
    n = np.asarray(texels, dtype=np.float64)[..., :3] * 2.0 - 1.0
    if normalize:
        n = n / np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-12)
    return n


def encode_normals(normals: np.ndarray) -> np.ndarray:
    """Unit normals to stored values in [0, 1], the inverse of `decode_normals`."""
    return np.asarray(normals, dtype=np.float64) * 0.5 + 0.5


def bitangent(normal: np.ndarray, tangent: np.ndarray, sign) -> np.ndarray:
    """B = sign * cross(N, T): the handedness rule, for numpy arrays."""
    return np.asarray(sign)[..., None] * np.cross(normal, tangent)


def uv_area_sign(uv0: np.ndarray, uv1: np.ndarray, uv2: np.ndarray) -> np.ndarray:
    """Sign of the UV area (OpenGL convention): -1 on a mirrored island, 0 if degenerate."""
    d1 = np.asarray(uv1, np.float64) - uv0
    d2 = np.asarray(uv2, np.float64) - uv0
    return np.sign(d1[..., 0] * d2[..., 1] - d2[..., 0] * d1[..., 1])


def srgb_to_linear(values: np.ndarray) -> np.ndarray:
    """The sRGB transfer function inverted (IEC 61966-2-1), for albedo textures."""
    v = np.asarray(values, dtype=np.float64)
    return np.where(v <= 0.04045, v / 12.92, ((v + 0.055) / 1.055) ** 2.4)


@functools.cache
def texel_table(bits: int, srgb: bool) -> np.ndarray:
    """float32 value of every `bits`-bit code (256 or 65536 entries): c / (2^bits - 1),
    linearised by `srgb_to_linear` when `srgb`. Decoding is then one lookup per texel."""
    codes = np.arange(2**bits, dtype=np.float64) / (2**bits - 1)
    table = (srgb_to_linear(codes) if srgb else codes).astype(np.float32)
    table.flags.writeable = False
    return table


def linear_to_srgb(values: np.ndarray) -> np.ndarray:
    """The sRGB transfer function, for previews."""
    v = np.clip(np.asarray(values, dtype=np.float64), 0.0, 1.0)
    return np.where(v <= 0.0031308, v * 12.92, 1.055 * v ** (1.0 / 2.4) - 0.055)
