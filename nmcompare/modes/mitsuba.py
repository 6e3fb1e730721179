"""`mitsuba`: Mitsuba 3.9's own `normalmap` BSDF (per-face frame, no handedness)."""

from __future__ import annotations

from .base import Mode, Shading, nested_bsdf, normal_texture


def shading(mi, config, obj) -> Shading:
    from ..shaders import shader_classes

    texture = normal_texture(mi, obj)
    classes = shader_classes(mi.variant())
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
        return classes.mitsuba_normal(texture, si, options.flip_invalid_normals, active)

    def mapped(si, active=True):
        return classes.mitsuba_normal(texture, si, False, active)

    return Shading(bsdf, normal, mapped)


MODE = Mode(
    name="mitsuba",
    summary="Mitsuba's normalmap BSDF: per-face frame s = dp/du, t = n x s, no handedness",
    shading=shading,
    uses_normal_map=True,
    tangent_frame=True,
)
