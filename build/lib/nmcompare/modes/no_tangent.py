"""`no_tangent`: the decoded texel used directly as a world-space normal (the lab's left
image: every face sees the same normal, so they are lit alike)."""

from __future__ import annotations

import functools

from nmcompare.modes.base import Mode, Shading, perturbed_shading
from nmcompare.modes.perturbed import classes as perturbed_classes


@functools.cache
def bsdf_class(variant: str):
    """`WorldSpaceBSDF` for a Mitsuba variant."""
    base = perturbed_classes(variant)
    decode = base.decode

    class WorldSpaceBSDF(base.PerturbedNormalBSDF):
        """The `no_tangent` mode: the decoded texel taken as a world-space normal."""

        def world_normal(self, si, active):
            return decode(self.normalmap, si, active), si.dp_du

    return WorldSpaceBSDF


def shading(mi, config, obj) -> Shading:
    return perturbed_shading(mi, obj, bsdf_class(mi.variant()))


MODE = Mode(
    name="no_tangent",
    summary="the decoded texel used directly as a world-space normal",
    shading=shading,
    uses_normal_map=True,
    tangent_frame=False,
)
