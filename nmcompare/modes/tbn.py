"""`tbn`: nmcompare's TBN shader, per-vertex tangents with handedness, B = w * cross(N, T)."""

from __future__ import annotations

from .base import Mode, Shading, nested_bsdf, normal_texture


def shading(mi, config, obj) -> Shading:
    from ..shaders import shader_classes

    bsdf = shader_classes(mi.variant()).TangentSpaceBSDF(
        nested_bsdf(mi, obj), normal_texture(mi, obj)
    )
    return Shading(
        bsdf,
        lambda si, active=True: bsdf.shading_frame(si, active).n,
        lambda si, active=True: bsdf.world_normal(si, active)[0],
    )


MODE = Mode(
    name="tbn",
    summary="nmcompare's TBN shader: per-vertex tangents and handedness, B = w * cross(N, T)",
    shading=shading,
    uses_normal_map=True,
    tangent_frame=True,
)
