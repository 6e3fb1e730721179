"""`flat`: the material as is, no normal map."""

from __future__ import annotations

from nmcompare.modes.base import Mode, Shading, nested_bsdf


def shading(mi, config, obj) -> Shading:
    return Shading(nested_bsdf(mi, obj), lambda si, active=True: si.sh_frame.n)


MODE = Mode(
    name="flat",
    summary="the material as is, no normal map",
    shading=shading,
    uses_normal_map=False,
    tangent_frame=False,
)
