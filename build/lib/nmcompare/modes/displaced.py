"""`displaced`: the relief the normal map stands for, rendered as geometry (the truth the
other modes approximate). The object's mesh is replaced by `relief.relief_for` (height
integrated from the map, displaced along the smooth normal, island borders sealed) and
shaded `flat`: the nested diffuse with the albedo, no normal map. Its relief is concave,
so the effect plan gives it Mitsuba's `path` (shadows and interreflection are real here).

Its first-hit normal layer is the relief's geometric normal, from its own first hit; the
shared first-hit layers (position, uv, ids) stay those of the object's mesh.
"""

from __future__ import annotations

from nmcompare.core.relief import relief_for
from nmcompare.modes.base import Mode, Shading, nested_bsdf


def shading(mi, config, obj) -> Shading:
    return Shading(nested_bsdf(mi, obj), lambda si, active=True: si.n)


def geometry(config, obj):
    return relief_for(config, obj)


MODE = Mode(
    name="displaced",
    summary="the normal map's relief as real geometry, shaded flat, full transport",
    shading=shading,
    uses_normal_map=True,
    tangent_frame=False,
    changes_geometry=True,
    geometry=geometry,
    in_default=False,
)
