"""`no_tangent`: the decoded texel used directly as a world-space normal (the lab's left
image: every face sees the same normal, so they are lit alike)."""

from __future__ import annotations

from .base import Mode, Shading, perturbed_shading


def shading(mi, config, obj) -> Shading:
    return perturbed_shading(mi, obj, "WorldSpaceBSDF")


MODE = Mode(
    name="no_tangent",
    summary="the decoded texel used directly as a world-space normal",
    shading=shading,
    uses_normal_map=True,
    tangent_frame=False,
)
