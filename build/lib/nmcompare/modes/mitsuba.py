"""`mitsuba`: Mitsuba 3.9's own `normalmap` BSDF (per-face frame, no handedness).

Its frame is per face: `s = dp/du` projected on the normal, `t = n x s`, so a mirrored UV
island reads green upside down.
"""

from __future__ import annotations

import functools

from nmcompare.core.backend import load_mitsuba
from nmcompare.modes.base import Mode, Shading, nested_bsdf, normal_texture


@functools.cache
def normal_function(variant: str):
    """`mitsuba_normal(normalmap, si, flip_invalid_normals, active)` for a Mitsuba variant:
    the world-space normal of Mitsuba's `normalmap` BSDF, as its `frame()` computes it.

    Mitsuba 3.9.1 does not expose `BSDF.sh_frame` to Python; this mirrors
    src/bsdfs/normalmap.cpp and is checked against the `aov` integrator's sh_normal.
    """
    mi = load_mitsuba(variant)
    import drjit as dr  # deferred: Dr.Jit loads with Mitsuba's variant

    def mitsuba_normal(normalmap, si, flip_invalid_normals=True, active=True):
        rgb = normalmap.eval(si, active)
        n = mi.Vector3f(rgb.x, rgb.y, rgb.z) * 2.0 - 1.0
        if flip_invalid_normals:
            flip = mi.Frame3f.cos_theta(si.wi) * dr.dot(si.wi, n) <= 0
            n = dr.select(flip, mi.Vector3f(-n.x, -n.y, n.z), n)
        return si.to_world(dr.normalize(n))

    return mitsuba_normal


def shading(mi, config, obj) -> Shading:
    texture = normal_texture(mi, obj)
    mitsuba_normal = normal_function(mi.variant())
    options = config.scene.mitsuba
    bsdf = mi.load_dict(
        {
            "type": "normalmap",
            "normalmap": texture,
            "bsdf": nested_bsdf(mi, obj),
            "flip_invalid_normals": options.flip_invalid_normals,
            "use_shadowing_function": options.use_shadowing_function,
        }
    )

    def normal(si, active=True):
        return mitsuba_normal(texture, si, options.flip_invalid_normals, active)

    def mapped(si, active=True):
        return mitsuba_normal(texture, si, False, active)

    return Shading(bsdf, normal, mapped)


MODE = Mode(
    name="mitsuba",
    summary="Mitsuba's normalmap BSDF: per-face frame s = dp/du, t = n x s, no handedness",
    shading=shading,
    uses_normal_map=True,
    tangent_frame=True,
)
