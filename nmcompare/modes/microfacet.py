"""`microfacet`: microfacet-based normal mapping (Schuessler, Heitz, Hanika, Dachsbacher 2017,
"Microfacet-based Normal Mapping for Robust Monte Carlo Path Tracing", ACM TOG 36(6)).

The mapped normal is `tbn`'s (same tangent frame, `TangentSpaceBSDF.world_normal`), but
instead of shading a tilted lobe that is cut at the surface, each point is a microsurface
of two facets over the smooth surface (normal w_g, the shading frame's z):

- the perturbed facet, normal w_p (the mapped normal), with the nested BSDF;
- the tangent facet, w_t = normalize(w_g <w_g, w_p> - w_p), a perfect mirror, which
  lies perpendicular to the surface and closes the groove.

With c = <w_p, w_g> and s = sqrt(1 - c^2), the projected areas per unit surface area are
a_p(w) = <w, w_p>+ / c and a_t(w) = <w, w_t>+ s / c; a ray from w first meets the
perturbed facet with probability lambda_p(w) = a_p / (a_p + a_t); a ray leaving a facet
in direction w escapes with probability G1(w) = min(1, <w, w_g> / (a_p(w) + a_t(w)))
(0 for <w, w_g> <= 0), else it meets the other facet. The model is the random walk on
the two facets that these rules define (`reference_walk`), with no limit on its length.

**The walk in closed form, for a Lambertian nested BSDF** (Mitsuba's `diffuse`, albedo rho).

1. A ray from above always reaches w_p: it meets w_p first, or it meets w_t, whose
   mirror keeps the ray's z component (w_t is horizontal), so it still travels down,
   cannot escape (G1 = 0) and meets w_p next.
2. Every event on w_p multiplies the weight by rho and leaves in a cosine-distributed
   direction about w_p, q(w) = <w, w_p>+ / pi, whatever the direction it arrived from.
   From there the ray escapes as w (probability G1(w)), or meets w_t, leaves it as the
   mirror image r(w) and escapes (G1(r(w))), or comes back to w_p, where the walk starts
   afresh. So per event on w_p the walk leaves with the density
   h(w) = q(w) G1(w) + q(r(w)) (1 - G1(r(w))) G1(w), and returns with R = 1 - integral h.
3. h(w) = c <w, w_g> / pi for every w above the surface. Proof, in the frame where
   w_p = (s, 0, c), w_t = (-1, 0, 0): the signed projected areas sum to the surface's,
   <w, w_p> / c + <w, w_t> s / c = w_z, so G1(w) = 1 wherever w faces both facets, and
   pi h(w) / c = G1(w) [a_p(w) + a_p(r(w)) (1 - G1(r(w)))], with r(w) = (-w_x, w_y, w_z):
   - w_x >= 0 (w faces away from w_t): r(w) faces w_t, so G1(r(w)) = 1 or a_p(r(w)) = 0,
     and G1(w) a_p(w) = w_z / a_p(w) * a_p(w) = w_z;
   - w_x < 0 and <w, w_p> > 0: G1(w) = 1, a_p(w) = w_z + s w_x / c, and r(w) faces
     away from w_t: a_p(r(w)) (1 - G1(r(w))) = a_p(r(w)) - w_z = -s w_x / c; sum w_z;
   - w_x < 0 and <w, w_p> <= 0: a_p(w) = 0, G1(w) = w_z / a_t(w) = c w_z / (-s w_x),
     and a_p(r(w)) - w_z = -s w_x / c, so the product is w_z.
   (Seen from outside, a Lambertian emitter on w_p looks like one on w_g: the facet
   weighting of the microsurface cancels exactly.) Hence integral h = c and R = 1 - c.
4. The walk meets w_p k >= 1 times with probability c (1 - c)^(k - 1) and leaves with
   density h / c each time, so, with rho_eff = rho c / (1 - rho (1 - c)):

       f(wi, wo) <wo, w_g> = rho h(wo) / (1 - rho R) = rho_eff <wo, w_g> / pi,

   a Lambertian BSDF about w_g: wi drops out (step 2), and so does every angle but the
   tilt. The normal map shows only as darkening where the map tilts, none at all for
   rho = 1. (`tests/test_microfacet.py` checks this against `reference_walk`: its mean
   weight is rho_eff and its directions pass `mitsuba.chi2` against cos / pi.)

So `sample` draws cos / pi about w_g and returns the weight rho_eff, `eval` is
rho_eff cos / pi and `pdf` is cos / pi: one BSDF, eval / pdf is the sample weight exactly,
and light sampling, BSDF sampling and MIS agree. `sample` keeps the 2D sample `EDGE`
from the square's border: a coordinate of exactly 0 (PCG32 returns one with probability
2^-23) puts Mitsuba's concentric map on the disk's rim, a direction in the surface plane
of pdf 0 that Mitsuba's `diffuse` returns with weight 0. That was the walk that ended
with weight 0 (about 1 in 20,000 walks at 87-degree normals, where walks are longest and
draw most samples): each such walk had an event on w_p that drew a border sample;
`reference_walk` keeps the same margin.

**Other nested BSDFs are refused** (`NotLambertian`, a `UserError` naming the object from
`shading`). Steps 2 and 4 need an outgoing distribution on w_p that forgets the incoming
direction; a glossy material (Mitsuba's `principled`, a glTF metallic-roughness
material) does not, and its walk has no closed form. The two ways to keep one BSDF there
both fall short of what this mode promises: an unbiased stochastic `eval` by random walks
(as Heitz, Hanika, d'Eon and Dachsbacher 2016 evaluate multiple scattering, "Multiple-
Scattering Microfacet BSDFs with the Smith Model") needs random numbers that Mitsuba's
`BSDF.eval` is not given and leaves `pdf` an approximation, so `sample` could not be
checked against it; evaluating only the explicit paths p, p-t and t-p (as appleseed's
`microfacetbrdfwrapper.h` does, and this mode did before) is a truncation that loses
energy (for a Lambertian it integrates to c: 0.5 at a 60-degree tilt) unless `sample`
draws only those paths. Refusing keeps every image of this mode exact; `tbn` renders any
material.

Guards: where w_p grazes or faces below the surface (<w_p, w_g> < `MIN_COS`) it is
lowered onto the cone <w_p, w_g> = `MIN_COS` (the walk stays finite: 1 / c events on w_p
on average). A viewer behind the geometric or the shading surface sees black (policy 0
of `nmcompare.modes.perturbed`: Mitsuba's one-sided `diffuse`), and light below the geometric
surface is not reflected (policy 2).
"""

from __future__ import annotations

import functools

from nmcompare.core.backend import load_mitsuba
from nmcompare.core.errors import UserError
from nmcompare.modes.base import Mode, Shading, nested_bsdf, normal_texture
from nmcompare.modes.tbn import bsdf_class as tbn_class

MIN_COS = 0.05
FLAT_SIN = 1e-4
"""w_p within this sine of w_g: the walk's tangent facet is undefined; it uses w_p = w_g
(c = 1 to float precision, where the closed form is the nested BSDF itself)."""
EDGE = 1e-6
"""`sample` and `reference_walk` clip their 2D samples to [EDGE, 1 - EDGE]: the direction
of a border sample has pdf 0 (module docstring). Moves at most 4 EDGE of the probability
onto the border's neighbours, against a test resolution of 1e-3."""
MAX_EVENTS = 4096
"""`reference_walk`'s safety cap. The walk meets w_p k times with probability
c (1 - c)^(k - 1) and makes at most 2 k + 1 events, so at c >= `MIN_COS` a walk longer than
`MAX_EVENTS` has probability (1 - c)^2047 < 1e-45: never, in float32."""
LAMBERTIAN = "SmoothDiffuse"  # Mitsuba's class name of the `diffuse` plugin


class NotLambertian(ValueError):
    """The nested BSDF is not Mitsuba's `diffuse` (see the module docstring)."""


@functools.cache
def microfacet_class(variant: str):
    """The Python BSDF class for a Mitsuba variant, on `tbn`'s base class."""
    mi = load_mitsuba(variant)
    import drjit as dr  # deferred: Dr.Jit loads with Mitsuba's variant

    base = tbn_class(variant)

    def reflect(v, n):
        return v - 2.0 * dr.dot(v, n) * n

    def inside(u):
        return dr.clip(u, EDGE, 1.0 - EDGE)

    class MicrofacetNormalBSDF(base):
        """Microfacet-based normal mapping around `TangentSpaceBSDF`'s mapped normal, for a
        Lambertian nested BSDF: Lambertian about w_g with albedo rho_eff (module docstring)."""

        def __init__(self, nested, normalmap):
            name = nested.class_name()
            if name != LAMBERTIAN:
                raise NotLambertian(
                    f"microfacet-based normal mapping is exact only on a Lambertian material "
                    f"(Mitsuba's diffuse), not {name}"
                )
            super().__init__(nested, normalmap)

        # --- the microsurface, in the local shading frame (w_g = +z) -------------------
        def microsurface(self, si, active):
            """(w_p, w_t, flat, world frame of the perturbed facet), all local but the frame."""
            n_world, s_hint = self.world_normal(si, active)
            wp = si.sh_frame.to_local(n_world)
            sin_xy = dr.sqrt(dr.square(wp.x) + dr.square(wp.y))
            flat = (sin_xy < FLAT_SIN) & (wp.z > 0)
            # Lower a grazing / below-surface normal onto the cone cos = MIN_COS (one
            # pointing straight down, toward +x: only its cosine matters to the BSDF).
            low = wp.z < MIN_COS
            some = sin_xy > 0
            hx = dr.select(some, wp.x * dr.rcp(dr.maximum(sin_xy, 1e-30)), 1.0)
            hy = dr.select(some, wp.y * dr.rcp(dr.maximum(sin_xy, 1e-30)), 0.0)
            side = dr.sqrt(1.0 - MIN_COS * MIN_COS)
            wp = dr.select(low, mi.Vector3f(hx * side, hy * side, MIN_COS), wp)
            wp = dr.select(flat, mi.Vector3f(0.0, 0.0, 1.0), dr.normalize(wp))
            inv = dr.rcp(dr.maximum(dr.sqrt(dr.square(wp.x) + dr.square(wp.y)), 1e-30))
            wt = dr.select(
                flat, mi.Vector3f(1.0, 0.0, 0.0), mi.Vector3f(-wp.x * inv, -wp.y * inv, 0.0)
            )
            frame = _frame_from(si.sh_frame.to_world(wp), s_hint)
            return wp, wt, flat, frame

        def tilt_cosine(self, si, active):
            """c = <w_p, w_g> after the guards (`microsurface`'s w_p.z, without its frame)."""
            n_world, _ = self.world_normal(si, active)
            c = dr.dot(n_world, si.sh_frame.n)
            return dr.clip(c, MIN_COS, 1.0)

        def effective_albedo(self, si, active=True):
            """rho_eff = rho c / (1 - rho (1 - c)), written (1 - rho) + rho c below so that
            rho = 1 gives 1 exactly. rho is clipped to [0, 1]: above 1 the walk's series
            diverges where rho (1 - c) >= 1."""
            rho = dr.clip(self.nested.eval_diffuse_reflectance(si, active), 0.0, 1.0)
            c = self.tilt_cosine(si, active)
            return rho * c / ((1.0 - rho) + rho * c)

        @staticmethod
        def projected(w, wp, wt):
            """(a_p(w), a_t(w))."""
            ap = dr.maximum(dr.dot(w, wp), 0.0) / wp.z
            at = dr.maximum(dr.dot(w, wt), 0.0) * dr.sqrt(dr.maximum(1.0 - wp.z * wp.z, 0.0)) / wp.z
            return ap, at

        def lambda_p(self, w, wp, wt):
            ap, at = self.projected(w, wp, wt)
            total = ap + at
            return dr.select(total > 0, ap / dr.maximum(total, 1e-30), 0.0)

        def g1(self, w, wp, wt):
            ap, at = self.projected(w, wp, wt)
            g = dr.minimum(1.0, w.z / dr.maximum(ap + at, 1e-30))
            return dr.select(w.z > 0, g, 0.0)

        def _front(self, si, active):
            """Policy 0: the viewer is in front of both the geometric and shading surface."""
            return active & (dr.dot(si.n, si.to_world(si.wi)) > 0) & (si.wi.z > 0)

        def _valid(self, si, wo, active):
            front = self._front(si, active)
            return front & (wo.z > 0) & (dr.dot(si.n, si.to_world(wo)) > 0)  # policy 2

        # --- the BSDF: Lambertian about w_g, albedo rho_eff --------------------------------
        def sample(self, ctx, si, sample1, sample2, active=True):
            front = self._front(si, active)
            wo = mi.warp.square_to_cosine_hemisphere(inside(sample2))
            pdf = mi.warp.square_to_cosine_hemisphere_pdf(wo)
            valid = front & (pdf > 0) & (dr.dot(si.n, si.to_world(wo)) > 0)  # policy 2
            bs = mi.BSDFSample3f()
            bs.wo = wo
            bs.pdf = dr.select(valid, pdf, 0.0)
            bs.eta = 1.0
            bs.sampled_type = mi.UInt32(+mi.BSDFFlags.DiffuseReflection)
            bs.sampled_component = mi.UInt32(0)
            weight = self.effective_albedo(si, valid)
            return bs, dr.select(valid, weight, 0.0)

        def eval(self, ctx, si, wo, active=True):
            valid = self._valid(si, wo, active)
            value = self.effective_albedo(si, valid) * (dr.inv_pi * wo.z)
            return dr.select(valid, value, 0.0)

        def pdf(self, ctx, si, wo, active=True):
            valid = self._valid(si, wo, active)
            return dr.select(valid, dr.inv_pi * wo.z, 0.0)

        def eval_pdf(self, ctx, si, wo, active=True):
            valid = self._valid(si, wo, active)
            value = self.effective_albedo(si, valid) * (dr.inv_pi * wo.z)
            return dr.select(valid, value, 0.0), dr.select(valid, dr.inv_pi * wo.z, 0.0)

        def eval_diffuse_reflectance(self, si, active=True):
            return self.effective_albedo(si, active)

        # --- the model's definition, for the tests ----------------------------------------
        def reference_walk(self, ctx, si, sample1, sample2, active=True, max_events=MAX_EVENTS):
            """(direction out, weight, events, escaped) of the model's random walk from si.wi
            (local), untruncated: what the closed form above sums. Not used to render.

            Every event on w_p multiplies the weight by the nested BSDF's sample weight (1
            on the mirror); the walk ends when the ray escapes. `max_events` < MAX_EVENTS
            truncates it; a walk still inside at the cap returns weight 0.
            """
            wp, wt, flat, frame = self.microsurface(si, active)
            wi = si.wi
            seed = dr.reinterpret_array(mi.UInt32, sample1)
            rng = mi.PCG32(
                size=dr.width(sample1),
                initstate=mi.UInt64(seed)
                + (mi.UInt64(dr.reinterpret_array(mi.UInt32, sample2.x)) << 32),
                initseq=mi.UInt64(dr.reinterpret_array(mi.UInt32, sample2.y)),
            )
            on_p = sample1 < self.lambda_p(wi, wp, wt)
            d = -wi  # the ray's direction of travel
            weight = mi.Spectrum(1.0)
            events = mi.UInt32(0)
            alive = mi.Bool(active)
            escaped = mi.Bool(False)
            first = mi.Bool(True)

            def cond(d, weight, events, alive, escaped, on_p, first, rng):
                return alive

            def body(d, weight, events, alive, escaped, on_p, first, rng):
                u = dr.select(first, sample2, mi.Point2f(rng.next_float32(), rng.next_float32()))
                psi = mi.SurfaceInteraction3f(si)
                psi.sh_frame = frame
                psi.wi = frame.to_local(si.sh_frame.to_world(-d))
                # A ray reaches w_p from its front; rounding can put a grazing one a hair
                # behind it: lift it onto the facet rather than lose the walk.
                psi.wi = dr.normalize(mi.Vector3f(psi.wi.x, psi.wi.y, dr.maximum(psi.wi.z, 1e-6)))
                bs, w = self.nested.sample(ctx, psi, rng.next_float32(), inside(u), alive & on_p)
                d_p = si.sh_frame.to_local(frame.to_world(bs.wo))
                ok_p = bs.pdf > 0
                d_new = dr.select(on_p, d_p, reflect(d, wt))
                weight = dr.select(alive & on_p, dr.select(ok_p, weight * w, 0.0), weight)
                d = dr.select(alive, d_new, d)
                events = dr.select(alive, events + 1, events)
                out = alive & (rng.next_float32() < self.g1(d, wp, wt))
                escaped |= out
                dead = alive & dr.all(weight == 0)
                alive = alive & ~out & ~dead & (events < max_events)
                on_p = ~on_p
                first = mi.Bool(False)
                return d, weight, events, alive, escaped, on_p, first, rng

            d, weight, events, alive, escaped, on_p, first, rng = dr.while_loop(
                (d, weight, events, alive, escaped, on_p, first, rng), cond, body
            )
            weight = dr.select(escaped, weight, 0.0)
            # The flat case: the nested BSDF as is (its own sampling, in the shading frame).
            bs0, w0 = self.nested.sample(ctx, si, sample1, inside(sample2), active & flat)
            d = dr.select(flat, bs0.wo, d)
            weight = dr.select(flat, dr.select(bs0.pdf > 0, w0, 0.0), weight)
            escaped = dr.select(flat, bs0.pdf > 0, escaped)
            return d, weight, events, escaped

    def _frame_from(n, s_hint):
        s = s_hint - n * dr.dot(n, s_hint)
        ok = dr.squared_norm(s) > 1e-12
        s = dr.select(ok, dr.normalize(s), mi.Frame3f(n).s)
        return mi.Frame3f(s, dr.cross(n, s), n)

    return MicrofacetNormalBSDF


def shading(mi, config, obj) -> Shading:

    try:
        bsdf = microfacet_class(mi.variant())(nested_bsdf(mi, obj), normal_texture(mi, obj))
    except NotLambertian as exc:
        raise UserError(
            f"{config.path}: objects[{obj.index}]: {exc}; render this object in mode tbn, or "
            "give it `material: diffuse` (`--material diffuse` for a mesh file)."
        ) from None

    # It shades about the surface's own normal (a Lambertian about w_g, albedo rho_eff);
    # validate holds the mapped normal w_p (tbn's frame) to the reference.
    return Shading(
        bsdf,
        lambda si, active=True: si.sh_frame.n,
        lambda si, active=True: bsdf.world_normal(si, active)[0],
    )


MODE = Mode(
    name="microfacet",
    summary="microfacet-based normal mapping (Schuessler et al. 2017) on tbn's frame, all "
    "orders in closed form: Lambertian of albedo rho c / (1 - rho (1 - c))",
    shading=shading,
    uses_normal_map=True,
    tangent_frame=True,
    in_default=False,
)
