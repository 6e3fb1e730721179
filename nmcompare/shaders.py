"""Shading modes: the BSDFs that perturb the shading normal, and their first-hit normals.

Four modes, one idea each (names as in the YAML `modes` list):

- `flat`: the nested BSDF as is, no normal map.
- `no_tangent`: the decoded texel used directly as a *world-space* normal, the lab's left
  image: every face sees the same normal, so they are lit alike.
- `mitsuba`: Mitsuba's `normalmap` BSDF. Its frame is per face, `s = dp/du` projected on
  the normal and `t = n x s`, with no handedness, so a mirrored UV island reads green
  upside down.
- `tbn`: `TangentSpaceBSDF`, ours. It reads per-vertex tangents and handedness signs
  (`TANGENT_ATTRIBUTE`, `SIGN_ATTRIBUTE`) and builds T, B = sign * cross(N, T), N.

Below-surface policy (our two Python BSDFs, a deliberate choice):

0. *Viewer behind the geometric surface* (`ng . wi <= 0`, the back of an open mesh): no
   perturbation; the nested BSDF decides (Mitsuba's `diffuse` is one-sided: black), so
   `tbn` and `flat` agree on which side of a surface is lit.
1. *Viewer below the perturbed surface* (`n_p . wi < BEND_EPSILON`): n_p is bent toward
   wi, `n_p + (BEND_EPSILON - n_p . wi) wi`, renormalised, just enough to face the viewer.
   The bend is continuous (zero at the threshold) and leaves every other pixel untouched,
   unlike Mitsuba's flip, which mirrors the tilt and jumps.
2. *Light below the geometric surface* (`ng . wo` and `ng . wi` of opposite signs): no
   reflection. A reflective surface cannot pass light through itself, whatever its
   normal map says; this is what stops light leaking onto faces that face away from it.
3. Light below the perturbed surface but above the geometric one: the nested BSDF's own
   rule (zero for a diffuse surface).

`sample`, `eval`, `pdf` and `eval_pdf` all apply the same frame and the same masks, so
the density of `sample` is `pdf` (checked with `mitsuba.chi2` in the tests).
"""

from __future__ import annotations

import functools
from types import SimpleNamespace

from .backend import load_mitsuba

TANGENT_ATTRIBUTE = "vertex_tangent"  # 3 floats: T, interpolated, not normalised
SIGN_ATTRIBUTE = "vertex_tangent_sign"  # 1 float: w = +1 or -1, B = w * cross(N, T)
BEND_EPSILON = 1e-2


def affine_interpolants(positions, values, faces, chunk: int = 1 << 16):
    """Per triangle, the affine map p -> value that interpolates `values` (V, 4) linearly.

    Returns (F, 5, 4) float32: rows 0-3 are (g_k, c_k) with value_k(p) = c_k + g_k . (p - p0),
    row 4 is (p0, 0). g_k = (v1 - v0)_k w_u + (v2 - v0)_k w_v, where w_u, w_v are the
    gradients of the barycentric coordinates u, v in the triangle's plane (from the inverse
    Gram matrix of its edges). A degenerate triangle gets g = 0 (the value at corner 0).
    Computed in float64 `chunk` faces at a time (each face on its own, so the same values):
    at once, the float64 temporaries of 1M triangles peaked at 0.6 GiB over the output.
    """
    import numpy as np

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
def shader_classes(variant: str) -> SimpleNamespace:
    """The Python BSDF classes for a Mitsuba variant (a BSDF subclasses that variant's type)."""
    mi = load_mitsuba(variant)
    import drjit as dr

    def decode(texture, si, active):
        """normalize(2 * rgb - 1) of an OpenGL-green texel, as the lab's shader does."""
        rgb = texture.eval(si, active)
        return dr.normalize(mi.Vector3f(rgb.x, rgb.y, rgb.z) * 2.0 - 1.0)

    def bend_toward(n, wi):
        """Policy 1: tilt n just enough that it faces wi (see the module docstring)."""
        c = dr.dot(n, wi)
        return dr.select(c < BEND_EPSILON, dr.normalize(n + (BEND_EPSILON - c) * wi), n)

    def frame_from(n, s_hint):
        """Frame with normal n and s along s_hint projected on n (any s if degenerate)."""
        s = s_hint - n * dr.dot(n, s_hint)
        ok = dr.squared_norm(s) > 1e-12
        fallback = mi.Frame3f(n)
        s = dr.select(ok, dr.normalize(s), fallback.s)
        return mi.Frame3f(s, dr.cross(n, s), n)

    class PerturbedNormalBSDF(mi.BSDF):
        """A nested BSDF evaluated in a frame whose normal `world_normal()` supplies."""

        def __init__(self, nested, normalmap):
            super().__init__(mi.Properties())
            self.nested = nested
            self.normalmap = normalmap
            self.m_flags = nested.m_flags
            self.m_components = [nested.flags(i) for i in range(nested.component_count())]

        def world_normal(self, si, active):
            """(unbent world-space shading normal, a hint for the frame's s axis)."""
            raise NotImplementedError

        def shading_frame(self, si, active=True):
            """The world-space frame the nested BSDF is evaluated in (policies 0 and 1)."""
            n, s_hint = self.world_normal(si, active)
            wi = si.to_world(si.wi)
            n = dr.select(dr.dot(si.n, wi) > 0, bend_toward(n, wi), si.sh_frame.n)
            return frame_from(n, s_hint)

        def _perturbed(self, si, active):
            frame = self.shading_frame(si, active)
            wi = si.to_world(si.wi)
            psi = mi.SurfaceInteraction3f(si)
            psi.sh_frame = frame
            psi.wi = frame.to_local(wi)
            return frame, psi, dr.dot(si.n, wi)

        def _toward(self, si, wo, active):
            """(perturbed interaction, wo in its frame, policy-2 mask) for a local wo."""
            frame, psi, cos_i = self._perturbed(si, active)
            wo_world = si.to_world(wo)
            valid = active & (cos_i * dr.dot(si.n, wo_world) > 0)
            return psi, frame.to_local(wo_world), valid

        def sample(self, ctx, si, sample1, sample2, active=True):
            frame, psi, cos_i = self._perturbed(si, active)
            bs, weight = self.nested.sample(ctx, psi, sample1, sample2, active)
            wo = frame.to_world(bs.wo)
            valid = active & (cos_i * dr.dot(si.n, wo) > 0) & (bs.pdf > 0)  # policy 2
            bs.wo = si.to_local(wo)
            bs.pdf = dr.select(valid, bs.pdf, 0.0)
            return bs, dr.select(valid, weight, 0.0)

        def eval(self, ctx, si, wo, active=True):
            psi, wo_p, valid = self._toward(si, wo, active)
            return dr.select(valid, self.nested.eval(ctx, psi, wo_p, valid), 0.0)

        def pdf(self, ctx, si, wo, active=True):
            psi, wo_p, valid = self._toward(si, wo, active)
            return dr.select(valid, self.nested.pdf(ctx, psi, wo_p, valid), 0.0)

        def eval_pdf(self, ctx, si, wo, active=True):
            psi, wo_p, valid = self._toward(si, wo, active)
            value, pdf = self.nested.eval_pdf(ctx, psi, wo_p, valid)
            return dr.select(valid, value, 0.0), dr.select(valid, pdf, 0.0)

        def eval_diffuse_reflectance(self, si, active=True):
            return self.nested.eval_diffuse_reflectance(si, active)

        def traverse(self, callback):
            pass  # nothing differentiable is exposed

        def to_string(self):
            return f"{type(self).__name__}[nested={self.nested}]"

    class TangentSpaceBSDF(PerturbedNormalBSDF):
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
            import numpy as np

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

    class WorldSpaceBSDF(PerturbedNormalBSDF):
        """The `no_tangent` mode: the decoded texel taken as a world-space normal."""

        def world_normal(self, si, active):
            return decode(self.normalmap, si, active), si.dp_du

    def mitsuba_normal(normalmap, si, flip_invalid_normals=True, active=True):
        """World-space normal of Mitsuba's `normalmap` BSDF, as its `frame()` computes it.

        Mitsuba 3.9.1 does not expose `BSDF.sh_frame` to Python; this mirrors
        src/bsdfs/normalmap.cpp and is checked against the `aov` integrator's sh_normal.
        """
        rgb = normalmap.eval(si, active)
        n = mi.Vector3f(rgb.x, rgb.y, rgb.z) * 2.0 - 1.0
        if flip_invalid_normals:
            flip = mi.Frame3f.cos_theta(si.wi) * dr.dot(si.wi, n) <= 0
            n = dr.select(flip, mi.Vector3f(-n.x, -n.y, n.z), n)
        return si.to_world(dr.normalize(n))

    class Packed:
        """Holds one packed texel array; textures keep it alive, the cache only weakly."""

        __slots__ = ("__weakref__", "array")

        def __init__(self, array):
            self.array = array

    import weakref

    packed_cache = weakref.WeakValueDictionary()  # id(texels) -> Packed

    def packed_texels(texels) -> Packed:
        """`texels` padded to 4 floats per texel as a Dr.Jit array, shared by the textures
        of one texels array (a model's albedo and normal map serve the `flat` scene and
        every mode's BSDFs): one 256 MB copy of a 4k map per texture held five at once
        (validate of benchmarks/bench_assets.py: peak RSS 3.46 GiB; shared: 2.66 GiB).
        Dropped when the last texture or the texels array goes; the texels must not be
        changed in place after a texture is made of them."""
        import numpy as np

        key = id(texels)
        held = packed_cache.get(key)
        if held is not None:
            return held
        h, w = texels.shape[:2]
        packed = np.zeros((h, w, 4), np.float32)
        packed[..., :3] = texels[..., :3]
        held = Packed(mi.Float(packed.ravel()))
        del packed
        try:  # an id is reused only after its array is freed: forget it then
            weakref.finalize(texels, packed_cache.pop, key, None)
        except TypeError:  # not weak-referenceable: not shared
            return held
        packed_cache[key] = held
        return held

    packed_texels.cache = packed_cache  # for the tests

    class HitMaskedTexture(mi.Texture):
        """A bitmap texture that looks up under the hit mask (`si.is_valid()`), whatever
        mask the caller passes, with its resolution as a literal.

        A BSDF masks its texture lookup by its own direction test (Mitsuba's `diffuse`
        by `cos_theta_o > 0`), so the lookups of several BSDF calls at one surface point
        are gathers under different masks, which Dr.Jit's value numbering cannot merge.
        Under one mask they are identical and the kernel does them once. The values on
        the lanes the caller masked off are discarded by the caller, as before.

        The lookup is Dr.Jit's `Texture` arithmetic (repeat wrap; bilinear at
        uv * res - 0.5, or nearest) on texels padded to 4 floats (one packet gather
        per corner), done here rather than by the inner `bitmap` (kept for `mean`,
        `max`, `resolution` and as the reference of the tests, within 2e-7): Mitsuba
        keeps the resolution in opaque variables, so two textures of one size (albedo
        and normal map) compute their texel indices twice and the wrap divides at run
        time; as literals the index work of both is one copy. Measured in
        benchmarks/bench_plan.py (--profile).
        """

        def __init__(self, inner, texels=None, filter_type="bilinear"):
            super().__init__(mi.Properties())
            self.inner = inner
            self.packed = None
            if texels is not None:
                self.held = packed_texels(texels)  # keeps the shared array alive
                self.packed = self.held.array
                self.shape, self.nearest = texels.shape[:2], filter_type == "nearest"

        def _lookup(self, si):
            active = si.is_valid()
            if self.packed is None:
                return self.inner.eval(si, active)
            h, w = self.shape

            def index(pos, n):  # repeat wrap of an integer texel coordinate
                i = mi.Int32(dr.clip(pos, -(2.0**30), 2.0**30))
                i = i & (n - 1) if n & (n - 1) == 0 else i % n
                return dr.clip(dr.select(i < 0, i + n, i), 0, n - 1)

            def texel(x, y):
                v = dr.gather(mi.Vector4f, self.packed, mi.UInt32(y * w + x), active)
                return mi.Color3f(v.x, v.y, v.z)

            u, v = si.uv.x, si.uv.y
            if self.nearest:
                return texel(index(dr.floor(u * w), w), index(dr.floor(v * h), h))
            px, py = dr.fma(u, w, -0.5), dr.fma(v, h, -0.5)
            fx, fy = dr.floor(px), dr.floor(py)
            tx, ty = px - fx, py - fy
            x0, x1 = index(fx, w), index(fx + 1.0, w)
            y0, y1 = index(fy, h), index(fy + 1.0, h)
            top = dr.lerp(texel(x0, y0), texel(x1, y0), tx)
            return dr.lerp(top, dr.lerp(texel(x0, y1), texel(x1, y1), tx), ty)

        def eval(self, si, active=True):
            return self._lookup(si)

        def eval_1(self, si, active=True):
            return self.inner.eval_1(si, si.is_valid())

        def eval_3(self, si, active=True):
            return mi.Vector3f(self._lookup(si))

        def mean(self):
            return self.inner.mean()

        def max(self):
            return self.inner.max()

        def is_spatially_varying(self):
            return self.inner.is_spatially_varying()

        def resolution(self):
            return self.inner.resolution()

        def traverse(self, callback):
            pass  # nothing differentiable is exposed

        def to_string(self):
            return f"HitMaskedTexture[{self.inner}]"

    return SimpleNamespace(
        HitMaskedTexture=HitMaskedTexture,
        packed_texels=packed_texels,
        PerturbedNormalBSDF=PerturbedNormalBSDF,
        TangentSpaceBSDF=TangentSpaceBSDF,
        WorldSpaceBSDF=WorldSpaceBSDF,
        mitsuba_normal=mitsuba_normal,
    )
