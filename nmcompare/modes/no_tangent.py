"""`no_tangent`: the decoded texel used directly as a world-space normal (the lab's left
image: every face sees the same normal, so they are lit alike)."""

from __future__ import annotations

from .base import Mode, Shading, nested_bsdf, normal_texture


def shading(mi, config, obj) -> Shading:
    from ..shaders import shader_classes

    bsdf = shader_classes(mi.variant()).WorldSpaceBSDF(
        nested_bsdf(mi, obj), normal_texture(mi, obj)
    )
    return Shading(
        bsdf,
        lambda si, active=True: bsdf.shading_frame(si, active).n,
        lambda si, active=True: bsdf.world_normal(si, active)[0],
    )


MODE = Mode(
    name="no_tangent",
    summary="the decoded texel used directly as a world-space normal",
    shading=shading,
    uses_normal_map=True,
    tangent_frame=False,
)
