"""`tbn`: nmcompare's TBN shader, per-vertex tangents with handedness, B = w * cross(N, T).

`TangentSpaceBSDF` reads the mesh's per-vertex tangents and handedness signs
(`TANGENT_ATTRIBUTE`, `SIGN_ATTRIBUTE`) and builds T, B = sign * cross(N, T), N per hit,
on the perturbed-normal base of `nmcompare.modes.perturbed` (its below-surface policy).
"""

from __future__ import annotations

import functools

import numpy as np

from nmcompare.core.backend import load_mitsuba
from nmcompare.modes.base import Mode, Shading, perturbed_shading
from nmcompare.modes.perturbed import classes as perturbed_classes

TANGENT_ATTRIBUTE = "vertex_tangent"  # 3 floats: T, interpolated, not normalised
SIGN_ATTRIBUTE = "vertex_tangent_sign"  # 1 float: w = +1 or -1, B = w * cross(N, T)


def affine_interpolants(positions, values, faces, chunk: int = 1 << 16):
    """Per triangle, the affine map p -> value that interpolates `values` (V, 4) linearly.

    Returns (F, 5, 4) float32: rows 0-3 are (g_k, c_k) with value_k(p) = c_k + g_k . (p - p0),
    row 4 is (p0, 0). g_k = (v1 - v0)_k w_u + (v2 - v0)_k w_v, where w_u, w_v are the
    gradients of the barycentric coordinates u, v in the triangle's plane (from the inverse
    Gram matrix of its edges). A degenerate triangle gets g = 0 (the value at corner 0).
    Computed in float64 `chunk` faces at a time (each face on its own, so the same values):
    at once, the float64 temporaries of 1M triangles peaked at 0.6 GiB over the output.
    """
    out = np.zeros((len(faces), 5, 4), np.float32)
    for start in range(0, len(faces), chunk):
        f = faces[start : start + chunk]
        p0, p1, p2 = (positions[f[:, k]] for k in range(3))
        v0, v1, v2 = (values[f[:, k]] for k in range(3))
        du, dv = p1 - p0, p2 - p0
        a11 = np.einsum("ij,ij->i", du, du)
        a12 = np.einsum("ij,ij->i", du, dv)
        a22 = np.einsum("ij,ij->i", dv, dv)
        det = a11 * a22 - a12 * a12
        ok = det > 1e-30 * np.maximum(a11 * a22, 1e-300)
        inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)[:, None]
        w_u = (a22[:, None] * du - a12[:, None] * dv) * inv
        w_v = (a11[:, None] * dv - a12[:, None] * du) * inv
        g = (v1 - v0)[:, :, None] * w_u[:, None, :] + (v2 - v0)[:, :, None] * w_v[:, None, :]
        block = out[start : start + chunk]
        block[:, :4, :3] = g
        block[:, :4, 3] = v0
        block[:, 4, :3] = p0
    return out


@functools.cache
def bsdf_class(variant: str):
    """`TangentSpaceBSDF` for a Mitsuba variant."""
    mi = load_mitsuba(variant)
    import drjit as dr  # deferred: Dr.Jit loads with Mitsuba's variant

    base = perturbed_classes(variant)
    decode = base.decode

    class TangentSpaceBSDF(base.PerturbedNormalBSDF):
        """The `tbn` mode: n = normalize(T x + B y + N z), B = sign * cross(N, T).

        T and sign are the mesh's `TANGENT_ATTRIBUTE` and `SIGN_ATTRIBUTE` vertex
        attributes, interpolated linearly over each triangle as Mesh::eval_attribute_3 /
        _1 do. A linear interpolant over a triangle is an affine function of the point:
        (T, sign)(p) = c + G (p - p0), so `bind(mesh)` stores, per triangle, p0, c and the
        4x3 matrix G (20 floats, computed in float64), and a hit costs five 4-float
        gathers by `si.prim_index` and 12 multiply-adds. Recomputing the barycentric
        coordinates from the corner positions at every hit cost twelve gathers and about
        50 operations more, and two `eval_attribute` calls through `si.shape` would each
        pay a virtual call and repeat that work. Where every G is zero (each triangle's
        corners share one tangent and sign, as on the cube's faces) only c is kept: one
        gather, the same values.
        """

        def bind(self, mesh):
            params = mi.traverse(mesh)
            for key in (TANGENT_ATTRIBUTE, SIGN_ATTRIBUTE):
                if key not in params:
                    raise ValueError(f"mesh {mesh.id()} has no '{key}' attribute")
            faces = np.asarray(params["faces"], dtype=np.int64).reshape(-1, 3)
            positions = np.asarray(params["vertex_positions"], dtype=np.float64).reshape(-1, 3)
            values = np.concatenate(
                [
                    np.asarray(params[TANGENT_ATTRIBUTE], dtype=np.float64).reshape(-1, 3),
                    np.asarray(params[SIGN_ATTRIBUTE], dtype=np.float64).reshape(-1, 1),
                ],
                axis=1,
            )
            planes = affine_interpolants(positions, values, faces)
            self.tangent_plane = mi.Float(planes.ravel())
            self.tangent_constant = None
            if not np.any(planes[:, :4, :3]):
                self.tangent_constant = mi.Float(np.ascontiguousarray(planes[:, :4, 3]).ravel())

        def interpolated_tangent(self, si, active):
            """(T, sign) at the hit, as Mesh::eval_attribute_3 / _1 interpolate them."""
            if not hasattr(self, "tangent_plane"):
                raise RuntimeError("TangentSpaceBSDF.bind(mesh) must be called before rendering")
            if self.tangent_constant is not None:
                v = dr.gather(mi.Vector4f, self.tangent_constant, si.prim_index, active)
                return mi.Vector3f(v.x, v.y, v.z), v.w
            base = si.prim_index * 5
            p0 = dr.gather(mi.Vector4f, self.tangent_plane, base + 4, active)
            rel = si.p - mi.Point3f(p0.x, p0.y, p0.z)
            out = []
            for k in range(4):
                row = dr.gather(mi.Vector4f, self.tangent_plane, base + k, active)
                out.append(dr.fma(row.x, rel.x, dr.fma(row.y, rel.y, dr.fma(row.z, rel.z, row.w))))
            return mi.Vector3f(out[0], out[1], out[2]), out[3]

        def world_normal(self, si, active):
            n = si.sh_frame.n
            t, sign = self.interpolated_tangent(si, active)
            t = t - n * dr.dot(n, t)  # Gram-Schmidt: interpolation leaves T off the plane
            t = dr.select(dr.squared_norm(t) > 1e-12, dr.normalize(t), mi.Frame3f(n).s)
            b = dr.sign(sign) * dr.cross(n, t)
            m = decode(self.normalmap, si, active)
            return dr.normalize(t * m.x + b * m.y + n * m.z), t

    return TangentSpaceBSDF


def shading(mi, config, obj) -> Shading:
    return perturbed_shading(mi, obj, bsdf_class(mi.variant()))


MODE = Mode(
    name="tbn",
    summary="nmcompare's TBN shader: per-vertex tangents and handedness, B = w * cross(N, T)",
    shading=shading,
    uses_normal_map=True,
    tangent_frame=True,
)
