"""KHR_texture_transform: the affine UV map a glTF textureInfo may carry, as 3x3 matrices.

The extension (KhronosGroup/glTF, extensions/2.0/Khronos/KHR_texture_transform/README.md)
gives `offset`, `rotation` (radians), `scale` and an optional `texCoord` that overrides the
textureInfo's set. The texture is looked up at `T * R * S * (u, v, 1)` in glTF's own UV
space (origin top-left, v down). Rotation is counter-clockwise *in that space*, which is

    R = [[cos r,  sin r, 0],
         [-sin r, cos r, 0],
         [0,      0,     1]]

(u' = cos r u + sin r v, v' = -sin r u + cos r v). The README's GLSL listing writes the
transpose; glTF issue #1563 ("KHR_texture_transform has the wrong rotation matrix") and the
implementations it lists (Babylon.js, Blender, the sample model TextureTransformTest) use
the matrix above, and so does the README's own example ("offset [0, 1], rotation pi/2,
scale 0.5 uses the lower left quadrant of the image"), which only this matrix satisfies.

nmcompare keeps UVs in the OpenGL convention (`nmcompare.core.conventions`: v_gl = 1 - v):
`opengl(m)` is the same map written for those UVs.
"""

from __future__ import annotations

import math

import numpy as np

from nmcompare.io import gltf_json as J

EXTENSION = "KHR_texture_transform"
_FLIP = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 1.0], [0.0, 0.0, 1.0]])  # v -> 1 - v


def matrix(ext: dict, path: str) -> np.ndarray:
    """The 3x3 map of one KHR_texture_transform object (glTF UV space), type-checked."""
    ox, oy = J.field(ext, "offset", path, lambda v, p: J.numbers(v, p, 2), [0.0, 0.0])
    r = J.field(ext, "rotation", path, J.number, 0.0)
    sx, sy = J.field(ext, "scale", path, lambda v, p: J.numbers(v, p, 2), [1.0, 1.0])
    c, s = math.cos(r), math.sin(r)
    translate = np.array([[1.0, 0.0, ox], [0.0, 1.0, oy], [0.0, 0.0, 1.0]])
    rotate = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])
    return translate @ rotate @ np.diag([sx, sy, 1.0])


def of_texture_info(info: dict, path: str) -> tuple[int | None, np.ndarray | None]:
    """(texCoord override or None, matrix or None) of a textureInfo's extension."""
    extensions = J.field(info, "extensions", path, J.obj, {})
    ext = J.field(extensions, EXTENSION, f"{path}.extensions", J.obj)
    if ext is None:
        return None, None
    where = f"{path}.extensions.{EXTENSION}"
    override = J.field(ext, "texCoord", where, J.integer)
    return override, matrix(ext, where)


def apply(m: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """(N, 2) UVs mapped by the 3x3 affine `m`."""
    return uv @ m[:2, :2].T + m[:2, 2]


def opengl(m: np.ndarray) -> np.ndarray:
    """A map of glTF UVs written for OpenGL-convention UVs: flip, map, flip back."""
    return _FLIP @ m @ _FLIP


def keeps_tangents(m: np.ndarray | None) -> bool:
    """Whether a mesh's own TANGENT still describes the UVs after `m`: true for offsets and
    positive scales (u' grows with u alone, v' with v alone, so dP/du' and the handedness
    keep their directions), false for a rotation or a mirroring (negative) scale."""
    if m is None:
        return True
    return bool(m[0, 1] == 0 and m[1, 0] == 0 and m[0, 0] > 0 and m[1, 1] > 0)


def relative(texture: np.ndarray | None, mesh: np.ndarray | None):
    """The OpenGL-convention map from the mesh's UVs (read through `mesh`, invertible) to a
    texture's lookup (through `texture`), as ((a, b, c), (d, e, f)); None when they agree;
    `ArithmeticError` when it overflows."""
    eye = np.eye(3)
    texture = eye if texture is None else texture
    mesh = eye if mesh is None else mesh
    with np.errstate(all="ignore"):
        rel = opengl(texture @ np.linalg.inv(mesh))
    if not np.isfinite(rel).all():
        raise ArithmeticError("the relative map overflows")
    if np.allclose(rel, eye, rtol=0, atol=1e-9):
        return None
    return tuple(tuple(float(x) for x in row) for row in rel[:2])


def invertible(m: np.ndarray) -> bool:
    det = m[0, 0] * m[1, 1] - m[0, 1] * m[1, 0]
    return bool(np.isfinite(det) and det != 0)
