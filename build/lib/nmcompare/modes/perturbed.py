"""The base of nmcompare's perturbed-normal BSDFs (`tbn`, `no_tangent`, `microfacet`):
a nested BSDF evaluated in a frame whose normal the mode supplies, and the policy for
normals that point away from the viewer or the light.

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

from nmcompare.core.backend import load_mitsuba

BEND_EPSILON = 1e-2


@functools.cache
def classes(variant: str) -> SimpleNamespace:
    """`decode`, `bend_toward`, `frame_from` and the `PerturbedNormalBSDF` base class for a
    Mitsuba variant (a Python BSDF subclasses that variant's `mi.BSDF`)."""
    mi = load_mitsuba(variant)
    import drjit as dr  # deferred: Dr.Jit loads with Mitsuba's variant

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

    return SimpleNamespace(
        decode=decode,
        bend_toward=bend_toward,
        frame_from=frame_from,
        PerturbedNormalBSDF=PerturbedNormalBSDF,
    )
